"""ROS bag fixtures written at test time by ``rosbags``' own writers (ROS 1 ``.bag``, ROS 2
``.db3`` and ``.mcap`` bag directories), from samples the tests take from real recordings.

Messages are built and serialised by ``rosbags`` (its typestore), independently of gyrod's
decoders.  Nothing here is committed data: every file is made in the test's ``tmp_path``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt

IMU = "sensor_msgs/msg/Imu"


def _store(ros1: bool):  # type: ignore[no-untyped-def]
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def imu_message(ts, stamp_ns: int, w: Sequence[float], a: Sequence[float], frame: str = "imu_link"):  # type: ignore[no-untyped-def]
    """A sensor_msgs/msg/Imu of the typestore ``ts``."""
    Imu = ts.types[IMU]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Quat = ts.types["geometry_msgs/msg/Quaternion"]
    Vec = ts.types["geometry_msgs/msg/Vector3"]
    kw = {"seq": 0} if "seq" in Header.__dataclass_fields__ else {}
    stamp = Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
    return Imu(header=Header(**kw, stamp=stamp, frame_id=frame),
               orientation=Quat(x=0.0, y=0.0, z=0.0, w=1.0), orientation_covariance=np.array([-1.0, *[0.0] * 8]),
               angular_velocity=Vec(x=float(w[0]), y=float(w[1]), z=float(w[2])),
               angular_velocity_covariance=np.zeros(9),
               linear_acceleration=Vec(x=float(a[0]), y=float(a[1]), z=float(a[2])),
               linear_acceleration_covariance=np.zeros(9))


def write_bag(path: Path, kind: str, t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64],
              accel_m_s2: npt.NDArray[np.float64] | None = None, topic: str = "/imu/data",
              recv_offset_ns: int = 1_500_000, extra_topics: dict[str, npt.NDArray[np.float64]] | None = None,
              other: bool = True, compression: str = "") -> Path:
    """Write the samples as sensor_msgs/msg/Imu on ``topic`` into a bag of ``kind``: ``ros1``
    (a ``.bag`` file), ``db3`` or ``mcap`` (a ROS 2 bag directory).  Receive time = stamp +
    ``recv_offset_ns``.  ``extra_topics``: more Imu topics (same times, these rates);
    ``other``: also a ``std_msgs/msg/String`` topic, so that the bag holds a non-Imu topic;
    ``compression``: ROS 1 chunk compression, ``bz2`` or ``lz4`` (default none)."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    ros1 = kind == "ros1"
    ts = _store(ros1)
    acc = np.zeros_like(rate_rad_s) if accel_m_s2 is None else accel_m_s2
    topics = {topic: rate_rad_s, **(extra_topics or {})}
    ser = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if ros1:
        writer = Writer1(path)
        if compression:
            writer.set_compression(Writer1.CompressionFormat[compression.upper()])
    else:
        writer = Writer2(path, version=9, storage_plugin=StoragePlugin.SQLITE3 if kind == "db3" else StoragePlugin.MCAP)
    with writer as w:
        conns = {name: w.add_connection(name, IMU, typestore=ts) for name in topics}
        text = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts) if other else None
        for i in range(t_us.shape[0]):
            stamp = int(t_us[i]) * 1000
            for name, rates in topics.items():
                w.write(conns[name], stamp + recv_offset_ns, ser(imu_message(ts, stamp, rates[i], acc[i]), IMU))
            if text is not None and i % 100 == 0:
                msg = ts.types["std_msgs/msg/String"](data=f"sample {i}")
                w.write(text, stamp + recv_offset_ns, ser(msg, "std_msgs/msg/String"))
    return path


def storage_file(bag_dir: Path) -> Path:
    """The one ``.db3`` or ``.mcap`` file of a ROS 2 bag directory."""
    (f,) = [p for p in bag_dir.iterdir() if p.suffix in (".db3", ".mcap")]
    return f
