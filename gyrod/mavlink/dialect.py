"""The one place gyrod imports pymavlink.

``MAVLINK20=1`` is set (unless the environment already says otherwise) *before*
``pymavlink.mavutil`` is imported: mavutil picks its wire protocol at import time, and
without it RAW_IMU / HIGHRES_IMU lose their MAVLink 2 extension fields (``id``,
``temperature``).  Import pymavlink anywhere else in gyrod and that guarantee is gone:
import :mod:`gyrod.mavlink.dialect` instead.

Dialects: ``common`` below is the MAVLink 2 *common* dialect, used for every constant gyrod
names and for the encoder of :mod:`gyrod.outputs.mavout`.  Connections opened through mavutil use
mavutil's own dialect (``ardupilotmega`` unless ``MAVLINK_DIALECT`` says otherwise), a
superset of common, so that logs and links from ArduPilot decode without
"unknown message" noise.
"""

from __future__ import annotations

import enum
import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common  # noqa: E402

from gyrod.errors import ConfigError, DeviceError  # noqa: E402

if float(mavutil.mavlink.WIRE_PROTOCOL_VERSION) < 2:  # pragma: no cover - import-order guard
    raise ImportError(
        "pymavlink.mavutil was imported before gyrod.mavlink.dialect without MAVLINK20=1; "
        "import gyrod.mavlink.dialect first (or set MAVLINK20=1)"
    )

__all__ = [
    "HighresImuUpdated",
    "MavAutopilot",
    "MavCmd",
    "MavState",
    "MavType",
    "MsgId",
    "common",
    "mavutil",
    "open_connection",
]


class MsgId(enum.IntEnum):
    """MAVLink message ids gyrod reads or writes."""

    HEARTBEAT = common.MAVLINK_MSG_ID_HEARTBEAT
    SCALED_IMU = common.MAVLINK_MSG_ID_SCALED_IMU
    RAW_IMU = common.MAVLINK_MSG_ID_RAW_IMU
    COMMAND_LONG = common.MAVLINK_MSG_ID_COMMAND_LONG
    HIGHRES_IMU = common.MAVLINK_MSG_ID_HIGHRES_IMU
    SCALED_IMU2 = common.MAVLINK_MSG_ID_SCALED_IMU2
    SCALED_IMU3 = common.MAVLINK_MSG_ID_SCALED_IMU3
    NAMED_VALUE_FLOAT = common.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT


class MavState(enum.IntEnum):
    """MAV_STATE values gyrod reports in its HEARTBEAT."""

    UNINIT = common.MAV_STATE_UNINIT
    BOOT = common.MAV_STATE_BOOT
    CALIBRATING = common.MAV_STATE_CALIBRATING
    STANDBY = common.MAV_STATE_STANDBY
    ACTIVE = common.MAV_STATE_ACTIVE
    CRITICAL = common.MAV_STATE_CRITICAL
    EMERGENCY = common.MAV_STATE_EMERGENCY


class MavType(enum.IntEnum):
    """MAV_TYPE values gyrod uses."""

    GCS = common.MAV_TYPE_GCS
    ONBOARD_CONTROLLER = common.MAV_TYPE_ONBOARD_CONTROLLER
    IMU = common.MAV_TYPE_IMU  # 40
    QUADROTOR = common.MAV_TYPE_QUADROTOR


class MavAutopilot(enum.IntEnum):
    INVALID = common.MAV_AUTOPILOT_INVALID
    ARDUPILOTMEGA = common.MAV_AUTOPILOT_ARDUPILOTMEGA


class MavCmd(enum.IntEnum):
    SET_MESSAGE_INTERVAL = common.MAV_CMD_SET_MESSAGE_INTERVAL


class HighresImuUpdated(enum.IntFlag):
    """HIGHRES_IMU ``fields_updated`` bits (HIGHRES_IMU_UPDATED_FLAGS of the common dialect)."""

    XACC = common.HIGHRES_IMU_UPDATED_XACC
    YACC = common.HIGHRES_IMU_UPDATED_YACC
    ZACC = common.HIGHRES_IMU_UPDATED_ZACC
    XGYRO = common.HIGHRES_IMU_UPDATED_XGYRO
    YGYRO = common.HIGHRES_IMU_UPDATED_YGYRO
    ZGYRO = common.HIGHRES_IMU_UPDATED_ZGYRO
    TEMPERATURE = common.HIGHRES_IMU_UPDATED_TEMPERATURE

    @classmethod
    def gyro(cls) -> HighresImuUpdated:
        """The three gyro bits (0x38)."""
        return cls.XGYRO | cls.YGYRO | cls.ZGYRO


#: pymavlink connection kinds that take HOST:PORT
HOST_PORT_KINDS = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
#: other kinds pymavlink reads, passed through as they are
OTHER_KINDS = ("mcast", "ws", "wss", "wsserver")


def check_connection_string(url: str) -> None:
    """ConfigError (one line, with the forms that work) for a connection string pymavlink
    would refuse with a Python error: an unknown ``KIND:`` prefix, or a HOST:PORT kind whose
    host is empty or whose port is not 1..65535.  A path (serial device, tlog) is left to the
    open, which names the file."""
    kind, sep, rest = url.partition(":")
    if not sep or url.startswith(("/", ".")):
        return
    forms = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial device path"
    if kind in OTHER_KINDS:
        return
    if kind not in HOST_PORT_KINDS:
        raise ConfigError(f"MAVLink link {url!r}: unknown kind {kind!r}; use {forms} (e.g. udpin:127.0.0.1:14551)")
    host, sep, port = rest.rpartition(":")
    # where it listens, an empty host binds every interface and port 0 picks a free one, as in pymavlink
    listens = kind in ("udpin", "udp", "tcpin")
    low = 0 if listens else 1
    if not sep or not (host or listens) or not port.isdigit() or not low <= int(port) < 65536:
        raise ConfigError(f"MAVLink link {url!r}: want {kind}:HOST:PORT with a port {low}..65535 "
                          "(e.g. udpin:127.0.0.1:14551)")


def open_connection(
    url: str,
    *,
    source_system: int = 1,
    source_component: int = 200,
    baud: int = 115200,
    **kwargs: object,
) -> mavutil.mavfile:
    """Open a pymavlink connection from a connection string (``udpin:0.0.0.0:14550``,
    ``udpout:host:port``, ``tcp:host:port``, ``/dev/ttyACM0``, a ``.tlog`` path, ...)
    with our own system and component ids (1..255, 0..255).

    Raises :class:`ConfigError` for a malformed string or id, :class:`DeviceError` when
    the port or socket cannot be opened.
    """
    if not 1 <= source_system <= 255 or not 0 <= source_component <= 255:
        raise ConfigError(
            f"mavlink ids out of range: system {source_system} (1..255), "
            f"component {source_component} (0..255)"
        )
    check_connection_string(url)
    try:
        return mavutil.mavlink_connection(
            url,
            baud=baud,
            source_system=source_system,
            source_component=source_component,
            **kwargs,
        )
    except ValueError as e:
        raise ConfigError(f"bad MAVLink connection string {url!r}: {e}") from None
    except OSError as e:
        raise DeviceError(f"cannot open MAVLink link {url!r}: {e}") from None
