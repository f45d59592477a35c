"""The log-selection options the desk commands share (``analyze``, ``compare``, ``emulate``).

Not a command itself (it is not in :data:`gyrod.commands.COMMANDS`): it adds one argument
group to a command's parser and turns the parsed options into a
:class:`gyrod.replay.LogSelect`.  The daemon has the same choices as configuration keys
(``message``, ``imu_instance``, ``source_system``, ``source_component``, ``axes``).
"""

from __future__ import annotations

import argparse

from gyrod.errors import InputError
from gyrod.replay import BagTime, LogSelect, RawUnits, TruncationPolicy
from gyrod.samples import parse_axes

LOG_TYPES_HELP = ("CSV (plain or .gz), MAVLink .tlog, PX4 .ulg, ArduPilot DataFlash .BIN, ROS 1 .bag, "
                  "ROS 2 bag directory, .db3 or .mcap; the type is recognised from the content")


def add_log_options(p: argparse.ArgumentParser) -> None:
    """Add the ``log selection`` group: message, instance, sender, RAW_IMU units, truncation,
    ROS bag topic and time, axes."""
    g = p.add_argument_group("log selection (tlog, ULog, DataFlash, ROS bags; --axes for every log)")
    g.add_argument("--message", metavar="NAME", default=None,
                   help="gyro message or topic: tlog RAW_IMU|SCALED_IMU|HIGHRES_IMU, ULog "
                        "sensor_gyro|sensor_combined, DataFlash IMU|GYR (default: the first of these "
                        "the log holds)")
    g.add_argument("--instance", type=int, default=0, metavar="N",
                   help="IMU instance, 0-based (tlog SCALED_IMU/2/3 = 0/1/2, RAW_IMU/HIGHRES_IMU id; "
                        "ULog multi-instance; DataFlash I); default 0")
    g.add_argument("--source-system", type=int, default=None, metavar="ID",
                   help="tlog: only messages from this MAVLink system id")
    g.add_argument("--source-component", type=int, default=None, metavar="ID",
                   help="tlog: only messages from this MAVLink component id")
    g.add_argument("--raw-imu-units", choices=[u.value for u in RawUnits], default="mrad_s",
                   help="tlog RAW_IMU gyro units: mrad_s (ArduPilot, default) or counts")
    g.add_argument("--raw-imu-counts-to-rad-s", type=float, default=None, metavar="X",
                   help="rad/s per count with --raw-imu-units counts")
    g.add_argument("--truncated", choices=[t.value for t in TruncationPolicy], default="error",
                   help="a ULog or DataFlash log cut inside a record: error (default) or keep what "
                        "is before the cut")
    g.add_argument("--topic", metavar="TOPIC", default=None,
                   help="ROS bags: the sensor_msgs/msg/Imu topic to read (default: the first Imu topic; "
                        "the topics found are said when there are several)")
    g.add_argument("--bag-time", choices=[t.value for t in BagTime], default="header",
                   help="ROS bags: sample time from header.stamp (header, default: when the sensor "
                        "sampled) or the bag's receive time (receive)")
    g.add_argument("--axes", metavar="AXES", default=None,
                   help="gyro axes to use, e.g. x or xz: the others are left out as if not measured "
                        "(default: every axis the log has; a CSV has those it has columns for)")


def log_select(args: argparse.Namespace) -> LogSelect:
    """The :class:`LogSelect` of the options :func:`add_log_options` added (InputError for a
    bad ``--axes``)."""
    axes = None
    if args.axes is not None:
        try:
            axes = parse_axes(args.axes)
        except ValueError as e:
            raise InputError("--axes", str(e)) from None
    return LogSelect(
        message=args.message,
        instance=args.instance,
        system_id=args.source_system,
        component_id=args.source_component,
        raw_units=RawUnits(args.raw_imu_units),
        counts_to_rad_s=args.raw_imu_counts_to_rad_s,
        truncated=TruncationPolicy(args.truncated),
        axes=axes,
        topic=args.topic,
        bag_time=BagTime(args.bag_time),
    )
