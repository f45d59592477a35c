"""The ``mcap:PATH`` output: the filtered rate as ROS 2 ``sensor_msgs/msg/Imu`` in an MCAP file.

What Foxglove and the ``ros2 bag`` tools open directly: profile ``ros2``, every channel with
its schema (encoding ``ros2msg``, the full message definition text) and messages in ``cdr``
(little-endian CDR, the ROS 2 default).  Written with Foxglove's ``mcap`` writer (the ``ros``
extra), imported only when an MCAP output is configured.  Three topics, one message per
filtered sample on each (so each topic has as many messages as ``csv:PATH`` has rows):

``/gyrod/imu``          ``sensor_msgs/msg/Imu``: ``angular_velocity`` = the compensated rate,
                        rad/s (x, y, z; NaN on an axis the input does not measure);
                        ``orientation_covariance[0]`` and ``linear_acceleration_covariance[0]``
                        are -1 (sensor_msgs' "not provided"), the angular-velocity covariance 0
                        ("unknown").
``/gyrod/imu_raw``      the same with the raw input rate.
``/gyrod/diagnostics``  ``gyrod_msgs/msg/AxisDiagnostics`` (definition :data:`DIAG_MSGDEF`, in
                        the file): per axis the bias removed (rad/s), the STILL decision (the
                        output there is 0 or the vibration line), the tracked vibration line (Hz,
                        0 for none), the fuzzy weight alpha; and the sample's flags.

Time: ``header.stamp`` and the MCAP log and publish times are the sample's sensor time (``t_us``
as ns), not wall time, so a replay gives the same file each run.  Frame id ``gyro``.

Crash safety: messages go into chunks (zstd-compressed), and a chunk is closed and flushed to
the file at least once a second of wall time (:data:`FLUSH_EVERY_S`, the ``--record``
pattern).  A ``kill -9`` leaves a file without its summary, readable in one forward pass up
to its last complete chunk (``gyrod`` reads it so; ``mcap recover`` rebuilds the index).

The messages are encoded here, per block, with numpy: the layouts are fixed (frame id
``gyro``), so each block is one structured array whose rows are the CDR messages; the tests
decode them with ``rosbags`` and with ``mcap-ros2-support``, independently.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt

from gyrod.errors import ConfigError
from gyrod.outputs.files import FLUSH_EVERY_S
from gyrod.pipeline import OutputBlock
from gyrod.samples import ALL_AXES, SampleFlag

INSTALL_HINT = "writing MCAP needs: pip install 'gyrod[ros]'"
IMU_TOPIC = "/gyrod/imu"
RAW_TOPIC = "/gyrod/imu_raw"
DIAG_TOPIC = "/gyrod/diagnostics"
IMU_TYPE = "sensor_msgs/msg/Imu"
DIAG_TYPE = "gyrod_msgs/msg/AxisDiagnostics"
FRAME_ID = b"gyro\x00"  # CDR strings carry their NUL
#: chunk size (bytes, uncompressed) at which a chunk is closed even within the second
CHUNK_BYTES = 1 << 20

_SEP = "=" * 80 + "\n"
_HEADER_DEFS = (_SEP + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
                + _SEP + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
#: the ros2msg schema of sensor_msgs/msg/Imu with its dependencies (as ``ros2 bag record`` writes it)
IMU_MSGDEF = ("std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\n"
              "geometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\n"
              "geometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n"
              + _HEADER_DEFS
              + _SEP + "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
              + _SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n")
#: gyrod's per-axis diagnostics (x, y, z; NaN / false on an axis the input does not measure)
DIAG_MSGDEF = ("std_msgs/Header header\n"
               "float64[3] bias_rad_s\n"
               "bool[3] still\n"
               "float64[3] vib_hz\n"
               "float64[3] alpha\n"
               "uint32 flags\n" + _HEADER_DEFS)

# CDR layouts, offsets from the start of the message (a 4-byte encapsulation header, then
# fields aligned to their size relative to byte 4); frame id "gyro" (5 bytes with its NUL)
IMU_DTYPE = np.dtype({
    "names": ["enc", "sec", "nanosec", "frame_len", "frame", "q", "q_cov", "w", "w_cov", "a", "a_cov"],
    "formats": [("u1", 4), "<i4", "<u4", "<u4", "S5", ("<f8", 4), ("<f8", 9), ("<f8", 3), ("<f8", 9), ("<f8", 3),
                ("<f8", 9)],
    "offsets": [0, 4, 8, 12, 16, 28, 60, 132, 156, 228, 252],
    "itemsize": 324,
})
DIAG_DTYPE = np.dtype({
    "names": ["enc", "sec", "nanosec", "frame_len", "frame", "bias", "still", "vib", "alpha", "flags"],
    "formats": [("u1", 4), "<i4", "<u4", "<u4", "S5", ("<f8", 3), ("u1", 3), ("<f8", 3), ("<f8", 3), "<u4"],
    "offsets": [0, 4, 8, 12, 16, 28, 52, 60, 84, 108],
    "itemsize": 112,
})
_CDR_LE = np.array([0, 1, 0, 0], np.uint8)


def _stamped(dtype: np.dtype[Any], t_us: npt.NDArray[np.int64]) -> npt.NDArray[Any]:
    """Zeroed messages of ``dtype`` with the encapsulation header, stamp and frame id set."""
    m = np.zeros(t_us.shape[0], dtype)
    m["enc"] = _CDR_LE
    m["sec"] = t_us // 1_000_000
    m["nanosec"] = (t_us % 1_000_000) * 1000
    m["frame_len"] = len(FRAME_ID)
    m["frame"] = FRAME_ID
    return m


def encode_imu(t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64]) -> npt.NDArray[Any]:
    """``sensor_msgs/msg/Imu`` CDR messages, one row per sample (``.tobytes()`` of a row is
    the message): angular_velocity = ``rate_rad_s`` (n, 3), orientation and acceleration
    marked not provided (covariance[0] = -1)."""
    m = _stamped(IMU_DTYPE, t_us)
    m["q"][:, 3] = 1.0
    m["q_cov"][:, 0] = -1.0
    m["w"] = rate_rad_s
    m["a_cov"][:, 0] = -1.0
    return m


def encode_diagnostics(out: OutputBlock) -> npt.NDArray[Any]:
    """``gyrod_msgs/msg/AxisDiagnostics`` CDR messages of an output block, one per sample."""
    m = _stamped(DIAG_DTYPE, out.t_us)
    m["bias"] = np.nan
    m["vib"] = np.nan
    m["alpha"] = np.nan
    for a in ALL_AXES:
        ax = out.axes[a]
        if ax is None:
            continue
        m["bias"][:, a] = ax.bias_rad_s
        m["vib"][:, a] = ax.vib_hz_array
        m["alpha"][:, a] = ax.alpha
        m["still"][:, a] = (out.flags & np.uint32(SampleFlag.still(a))) != 0
    m["flags"] = out.flags
    return m


class McapSink:
    """``mcap:PATH``: the filtered rate, the raw rate and the per-axis diagnostics, one message
    per filtered sample on each of three topics (see the module docstring).  ``rows``: the
    samples written (messages per topic)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.spec = f"mcap:{path}"
        try:
            from mcap.well_known import MessageEncoding, Profile, SchemaEncoding  # noqa: PLC0415
            from mcap.writer import CompressionType, Writer  # noqa: PLC0415
        except ImportError:
            raise ConfigError(f"out mcap:{path}: {INSTALL_HINT}") from None
        try:
            self._file: BinaryIO = open(Path(path), "wb")  # noqa: SIM115 (closed in close())
        except OSError as e:
            raise ConfigError(f"cannot open {path} for writing: {e.strerror}") from None
        self._w = Writer(self._file, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self._w.start(profile=Profile.ROS2, library="gyrod")
        imu = self._w.register_schema(IMU_TYPE, SchemaEncoding.ROS2, IMU_MSGDEF.encode())
        diag = self._w.register_schema(DIAG_TYPE, SchemaEncoding.ROS2, DIAG_MSGDEF.encode())
        cdr = MessageEncoding.CDR
        self._imu = self._w.register_channel(IMU_TOPIC, cdr, imu)
        self._raw = self._w.register_channel(RAW_TOPIC, cdr, imu)
        self._diag = self._w.register_channel(DIAG_TOPIC, cdr, diag)
        self._w.flush()  # header, schemas and channels on disk before the first sample
        self.rows = 0
        self._last_flush = time.monotonic()

    def write(self, out: OutputBlock) -> None:
        n = len(out)
        if n == 0:
            return
        ns = out.t_us * 1000
        add = self._w.add_message
        for channel, msgs in ((self._imu, encode_imu(out.t_us, out.rate_rad_s)),
                              (self._raw, encode_imu(out.t_us, out.raw_rad_s)),
                              (self._diag, encode_diagnostics(out))):
            raw = msgs.tobytes()
            size = msgs.dtype.itemsize
            for i in range(n):
                t = int(ns[i])
                add(channel, log_time=t, data=raw[i * size:(i + 1) * size], publish_time=t, sequence=self.rows + i)
        self.rows += n
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Close the chunk in progress and flush it when a second has passed since the last."""
        now = time.monotonic()
        if now - self._last_flush >= FLUSH_EVERY_S:
            self._w.flush()
            self._last_flush = now

    def close(self) -> None:
        """Write the last chunk, the summary and the footer, and close the file."""
        try:
            self._w.finish()
        finally:
            self._file.close()
