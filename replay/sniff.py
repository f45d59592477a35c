"""What kind of file a log is, from its first bytes (magic numbers), not its name.

Pure: :func:`sniff_bytes` looks at the head of a file and names its kind or, for a file
that is no log, what it looks like instead (``"a PNG image"``); :func:`sniff` is the I/O
edge that reads the head and turns "not a log" into an :class:`~gyrod.errors.InputError`.

Recognised logs:

* ULog (PX4): ``b"ULog\\x01\\x12\\x35"`` then a version byte;
* DataFlash (ArduPilot ``.BIN``): a message header ``A3 95`` whose first message is the FMT
  of FMT (type 128);
* MAVLink telemetry log (``.tlog``): no magic of its own; an 8-byte big-endian UNIX time in
  microseconds (a plausible date, 1990-2100) followed by a MAVLink 1 (``FE``) or MAVLink 2
  (``FD``) frame start;
* ROS 1 bag: the line ``#ROSBAG V2.0``; MCAP: the magic ``89 4D 43 41 50 30 0D 0A``; ROS 2
  bag: a directory with ``metadata.yaml`` (:func:`sniff` only), or an SQLite database with
  the ``topics`` and ``messages`` tables of rosbag2's ``.db3`` storage;
* CSV: text (UTF-8, no NUL byte) whose first line has a comma; gzip-compressed CSV is
  recognised by the gzip magic ``1F 8B`` and the text inside.
"""

from __future__ import annotations

import enum
import gzip
import sqlite3
import struct
import zlib
from pathlib import Path

from gyrod.errors import InputError

#: bytes read from the head of a file to decide its kind
HEAD_BYTES = 512
ULOG_MAGIC = b"ULog\x01\x12\x35"
DATAFLASH_HEAD = b"\xa3\x95\x80"
GZIP_MAGIC = b"\x1f\x8b"
#: plausible tlog time stamps: 1990-01-01 .. 2100-01-01 in us since the UNIX epoch
TLOG_T_MIN_US = 631_152_000_000_000
TLOG_T_MAX_US = 4_102_444_800_000_000
MAVLINK_STX = (0xFE, 0xFD)
ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SQLITE_MAGIC = b"SQLite format 3\x00"
#: the tables of rosbag2's SQLite storage
DB3_TABLES = frozenset({"topics", "messages"})

#: magic numbers of common files that are not logs, for a message that says what was found
_NOT_LOGS: tuple[tuple[bytes, str], ...] = (
    (b"\x89PNG\r\n\x1a\n", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"GIF8", "a GIF image"),
    (b"%PDF", "a PDF document"),
    (b"PK\x03\x04", "a ZIP archive"),
    (b"\x7fELF", "an ELF executable"),
    (b"RRF", "a rerun recording (.rrd)"),
    (b"BZh", "a bzip2 archive"),
    (b"\xfd7zXZ\x00", "an xz archive"),
    (b"\x93NUMPY", "a NumPy .npy array"),
    (b"\x89HDF", "an HDF5 file"),
    (b"#ROSBAG", "a ROS 1 bag of a format other than 2.0"),
)


class LogKind(enum.Enum):
    """The log formats gyrod reads."""

    CSV = "CSV"
    TLOG = "MAVLink tlog"
    ULOG = "PX4 ULog"
    DATAFLASH = "ArduPilot DataFlash"
    ROS1 = "ROS 1 bag"
    ROS2 = "ROS 2 bag"
    MCAP = "MCAP"

    @property
    def is_bag(self) -> bool:
        """A ROS bag (its gyro stream is chosen by topic)."""
        return self in (LogKind.ROS1, LogKind.ROS2, LogKind.MCAP)


def _looks_like_tlog(head: bytes) -> bool:
    if len(head) < 9:
        return False
    (t_us,) = struct.unpack(">Q", head[:8])
    return TLOG_T_MIN_US <= t_us <= TLOG_T_MAX_US and head[8] in MAVLINK_STX


def _text_kind(head: bytes) -> str | None:
    """None when ``head`` is CSV-like text, else what it is."""
    if b"\x00" in head:
        return "binary data"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as e:
        # a multi-byte character cut by the head's end is still text
        if e.start < len(head) - 3:
            return "binary data"
        text = head[: e.start].decode("utf-8")
    # the first line that is not a comment (loggers' exports often start with '# ...' notes)
    first = next((line for line in text.splitlines() if not line.startswith("#")), "")
    if "," not in first:
        return "text without comma-separated columns"
    return None


def sniff_bytes(head: bytes, gunzipped: bytes | None = None, sqlite_tables: frozenset[str] | None = None,
                ) -> LogKind | str:
    """The kind of a file from its first bytes, or a short description of what it is when
    it is no log (``"an empty file"``, ``"a PNG image"``, ``"binary data"``).

    ``gunzipped``: for a gzip file, the head of its decompressed content (``None`` when it
    could not be decompressed); needed to tell a gzipped CSV from other gzip files.
    ``sqlite_tables``: for an SQLite database, its table names (``None``: unreadable); needed
    to tell a rosbag2 ``.db3`` from other databases.
    """
    if not head:
        return "an empty file"
    if head.startswith(ROS1_MAGIC):
        return LogKind.ROS1
    if head.startswith(MCAP_MAGIC):
        return LogKind.MCAP
    if head.startswith(SQLITE_MAGIC):
        if sqlite_tables is None:
            return "an SQLite database that does not open (cut short or corrupt: SQLite reads no part of it)"
        if DB3_TABLES <= sqlite_tables:
            return LogKind.ROS2
        return "an SQLite database that is no ROS 2 bag (no topics and messages tables)"
    if head.startswith(ULOG_MAGIC):
        return LogKind.ULOG
    if head.startswith(ULOG_MAGIC[:4]):
        return "a truncated ULog header"
    if head.startswith(DATAFLASH_HEAD):
        return LogKind.DATAFLASH
    if head.startswith(GZIP_MAGIC):
        if gunzipped is None:
            return "a gzip file that does not decompress"
        inner = sniff_bytes(gunzipped)
        if inner is LogKind.CSV:
            return LogKind.CSV
        what = inner.value if isinstance(inner, LogKind) else inner
        return f"a gzip file holding {what} (only CSV is read compressed)"
    for magic, what in _NOT_LOGS:
        if head.startswith(magic):
            return what
    if _looks_like_tlog(head):
        return LogKind.TLOG
    if head[0] in MAVLINK_STX:
        return "a raw MAVLink byte stream without tlog time stamps"
    text = _text_kind(head)
    if text is None:
        return LogKind.CSV
    return text


def _gunzip_head(path: Path) -> bytes | None:
    try:
        with gzip.open(path, "rb") as f:
            return f.read(HEAD_BYTES)
    except (OSError, EOFError, zlib.error):
        return None


def _sqlite_tables(path: Path) -> frozenset[str] | None:
    """The table names of an SQLite file, opened read-only (None when it does not open)."""
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
        try:
            rows = con.execute("SELECT name FROM sqlite_master WHERE type = 'table'").fetchall()
        finally:
            con.close()
    except sqlite3.Error:
        return None
    return frozenset(str(r[0]) for r in rows)


def sniff(path: str | Path) -> LogKind:
    """The kind of the log at ``path``, recognised by its content.  Raises
    :class:`InputError` naming the file and what it holds when it is missing, empty or no
    log gyrod reads."""
    p = Path(path)
    if p.is_dir():
        if (p / "metadata.yaml").is_file() or any(q.suffix in (".db3", ".mcap") for q in p.iterdir()):
            return LogKind.ROS2  # the reader checks metadata.yaml and the storage files it names
        raise InputError(str(path), "a directory that is no ROS 2 bag (no metadata.yaml, .db3 or .mcap in it)")
    if not p.is_file():
        raise InputError(str(path), "no such file" if not p.exists() else "not a regular file")
    try:
        with open(p, "rb") as f:
            head = f.read(HEAD_BYTES)
    except OSError as e:
        raise InputError(str(path), f"cannot read: {e.strerror or e}") from None
    kind = sniff_bytes(head, _gunzip_head(p) if head.startswith(GZIP_MAGIC) else None,
                       _sqlite_tables(p) if head.startswith(SQLITE_MAGIC) else None)
    if isinstance(kind, LogKind):
        return kind
    raise InputError(str(path), f"not a gyro log: {kind} (gyrod reads CSV, CSV.gz, MAVLink .tlog, "
                                "PX4 .ulg, ArduPilot DataFlash .BIN, ROS 1 .bag, ROS 2 bags and .db3, MCAP)")
