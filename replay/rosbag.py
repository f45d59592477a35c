"""ROS bags: ``sensor_msgs/msg/Imu`` from ROS 1 ``.bag``, ROS 2 bag directories, ``.db3`` and ``.mcap``.

Containers are read by maintained pure-Python libraries, no ROS install needed (the ``ros``
extra: ``pip install 'gyrod[ros]'``), imported only when a bag is read:

* ROS 2 bag directory (``metadata.yaml``) and bare ``.db3``: ``rosbags`` (``rosbags.rosbag2``);
* bare ``.mcap``: Foxglove's ``mcap`` stream reader, in one forward pass, so that a file cut
  short (a recorder killed before it wrote the summary) is read up to its last complete
  record;
* ROS 1 ``.bag`` (format 2.0): a forward scan of its records here (header fields, chunks
  uncompressed, bz2 or lz4), because ``rosbags.rosbag1`` refuses a bag whose index at the
  end is missing ("index looks damaged"), which is what a recorder that died leaves; the
  tests compare this scan with ``rosbags.rosbag1`` on complete bags.

The Imu message itself is decoded here by two pure functions with the fixed layouts of the
two wire formats (:func:`decode_imu_ros1`, :func:`decode_imu_cdr`); the tests compare them
with ``rosbags``' deserialisers.  What is read per topic (:class:`ImuStream`):

* time, integer microseconds: ``header.stamp`` (:attr:`BagTime.HEADER`, default: when the
  sensor sampled) or the bag's receive time (:attr:`BagTime.RECEIVE`: when the recorder got
  the message);
* ``angular_velocity`` x, y, z in rad/s (ROS's unit, REP 103);
* ``linear_acceleration`` x, y, z in m/s^2; NaN for a message whose
  ``linear_acceleration_covariance[0]`` is -1 (sensor_msgs' "not provided"); a topic whose
  acceleration is zero throughout has no accelerometer either.

A stamp that does not advance (backwards or repeated) is kept, in bag order, and counted
(``stamps_not_advancing``): the layers above flag and drop it like any other input's.

One pass reads every Imu topic (:func:`read_bag`): :func:`imu_topics` lists them, and
:meth:`BagContents.stream` gives one topic's samples, so a reader of several IMUs takes one
stream per topic.  Every problem is an :class:`~gyrod.errors.InputError` naming the bag:
no Imu topic (naming the topics and types found), a topic that is not there or of another
type, a bag directory whose storage files are missing, a file that is no bag.  A bag cut
short or corrupt part way is read up to that point and says where it stopped
(:attr:`BagContents.stopped`).
"""

from __future__ import annotations

import array
import bz2
import enum
import math
import sqlite3
import struct
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.errors import InputError

IMU_TYPE = "sensor_msgs/msg/Imu"
#: the ROS 1 name of the same type (ROS 1 bags say ``sensor_msgs/Imu``)
IMU_TYPE_ROS1 = "sensor_msgs/Imu"
#: md5 of the ROS 1 sensor_msgs/Imu definition (the layout :func:`decode_imu_ros1` reads)
IMU_MD5_ROS1 = "6a62c6daae103f4ff57a132d6f95cec2"
INSTALL_HINT = "reading ROS bags needs: pip install 'gyrod[ros]'"
ROS1_MAGIC = b"#ROSBAG V2.0\n"
MCAP_MAGIC = b"\x89MCAP0\r\n"

#: doubles before angular_velocity (orientation 4, its covariance 9), and before
#: linear_acceleration (+ angular_velocity 3, its covariance 9); 37 doubles in all
_AV_AT = 13 * 8
#: what a decoder returns: (stamp ns, wx, wy, wz rad/s, ax, ay, az m/s^2)
_Decoded = tuple[int, float, float, float, float, float, float]
_LA_AT = 25 * 8
_BODY = 37 * 8


class BagTime(enum.Enum):
    """Which time a sample gets: the sensor's ``header.stamp`` or the recorder's receive time."""

    HEADER = "header"
    RECEIVE = "receive"


# ---------------------------------------------------------------------------- pure decoding


def decode_imu_ros1(raw: bytes | memoryview) -> _Decoded:
    """One ROS 1 ``sensor_msgs/Imu``: (stamp ns, wx, wy, wz rad/s, ax, ay, az m/s^2).

    Layout (ROS 1 serialisation, little-endian, packed): header (uint32 seq, uint32 secs,
    uint32 nsecs, string frame_id as uint32 length + bytes), then 37 float64.  The acceleration
    is NaN when ``linear_acceleration_covariance[0]`` is -1 (not provided).  ValueError for a
    message too short for that layout."""
    if len(raw) < 16:
        raise ValueError(f"{len(raw)} bytes is too short for a sensor_msgs/Imu")
    _, sec, nsec, n = struct.unpack_from("<IIII", raw, 0)
    at = 16 + n
    if len(raw) < at + _BODY:
        raise ValueError(f"{len(raw)} bytes is too short for a sensor_msgs/Imu with a {n}-byte frame_id")
    wx, wy, wz = struct.unpack_from("<3d", raw, at + _AV_AT)
    ax, ay, az, cov0 = struct.unpack_from("<4d", raw, at + _LA_AT)
    if cov0 == -1.0:
        ax = ay = az = math.nan
    return sec * 1_000_000_000 + nsec, wx, wy, wz, ax, ay, az


def decode_imu_cdr(raw: bytes | memoryview) -> _Decoded:
    """One ROS 2 ``sensor_msgs/msg/Imu`` in CDR: (stamp ns, wx, wy, wz rad/s, ax, ay, az m/s^2).

    Layout: a 4-byte encapsulation header (byte 1: 1 little-endian, 0 big-endian), then,
    aligned relative to byte 4: int32 sec, uint32 nanosec, string frame_id (uint32 length
    with the NUL, bytes), padding to 8, 37 float64.  The acceleration is NaN when
    ``linear_acceleration_covariance[0]`` is -1.  ValueError for another encapsulation or a
    message too short for that layout."""
    if len(raw) < 16:
        raise ValueError(f"{len(raw)} bytes is too short for a sensor_msgs/msg/Imu")
    if raw[1] not in (0, 1) or raw[0] != 0:
        raise ValueError(f"CDR encapsulation {bytes(raw[:2]).hex()} is not plain CDR")
    e = "<" if raw[1] == 1 else ">"
    sec, nsec, n = struct.unpack_from(e + "iII", raw, 4)
    at = 4 + ((12 + n + 7) & ~7)
    if len(raw) < at + _BODY:
        raise ValueError(f"{len(raw)} bytes is too short for a sensor_msgs/msg/Imu with a {n}-byte frame_id")
    wx, wy, wz = struct.unpack_from(e + "3d", raw, at + _AV_AT)
    ax, ay, az, cov0 = struct.unpack_from(e + "4d", raw, at + _LA_AT)
    if cov0 == -1.0:
        ax = ay = az = math.nan
    return sec * 1_000_000_000 + nsec, wx, wy, wz, ax, ay, az


def _fields(header: bytes) -> dict[str, bytes]:
    """A ROS 1 record header's ``name=value`` fields (each prefixed by its uint32 length)."""
    out: dict[str, bytes] = {}
    i = 0
    while i + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, i)
        f = header[i + 4:i + 4 + n]
        if len(f) < n or b"=" not in f:
            raise ValueError("a header field is cut or has no '='")
        k, _, v = f.partition(b"=")
        out[k.decode("latin-1")] = v
        i += 4 + n
    return out


# ---------------------------------------------------------------------------- what is read


@dataclass(frozen=True)
class BagTopic:
    """One topic of a bag: ``name``, ``msgtype`` (ROS 2 spelling, ``pkg/msg/Type``) and the
    number of messages read."""

    name: str
    msgtype: str
    messages: int


@dataclass(frozen=True)
class ImuStream:
    """One Imu topic's messages in bag order: ``t_us`` (the time :class:`BagTime` chose,
    integer us), ``rate_rad_s`` (n, 3), ``accel_m_s2`` (n, 3); ``stamps_not_advancing``
    counts samples whose time is not after every earlier one (kept)."""

    topic: str
    time: BagTime
    t_us: npt.NDArray[np.int64]
    rate_rad_s: npt.NDArray[np.float64]
    accel_m_s2: npt.NDArray[np.float64]
    stamps_not_advancing: int
    undecodable: int


@dataclass
class _Collect:
    """One Imu topic's decoded messages, packed (8 bytes a number, not a Python object each)."""

    stamp_ns: array.array[int] = field(default_factory=lambda: array.array("q"))
    recv_ns: array.array[int] = field(default_factory=lambda: array.array("q"))
    values: array.array[float] = field(default_factory=lambda: array.array("d"))  #: wx wy wz ax ay az ...
    undecodable: int = 0


@dataclass(frozen=True)
class BagContents:
    """What one pass over a bag read: every topic (:class:`BagTopic`), every Imu topic's
    messages, and where reading stopped early (``stopped``: ``""`` for a bag read to its
    end)."""

    source: str
    container: str
    topics: tuple[BagTopic, ...]
    _imu: dict[str, _Collect]
    stopped: str = ""

    @property
    def imu_topics(self) -> tuple[str, ...]:
        """The topics of type ``sensor_msgs/msg/Imu``, in the bag's order."""
        return tuple(t.name for t in self.topics if t.msgtype == IMU_TYPE)

    def describe(self) -> str:
        """The topics and types, for a message that says what the bag holds."""
        if not self.topics:
            return "no topic"
        return ", ".join(f"{t.name} ({t.msgtype}, {t.messages})" for t in self.topics)

    def choose(self, topic: str | None) -> str:
        """The Imu topic to read: ``topic``, or the only one, or the first (with several, the
        choice is said in the stream name).  InputError for a bag with no Imu topic (naming
        what it has), or a ``topic`` that is absent or of another type."""
        imu = self.imu_topics
        if topic is not None:
            have = {t.name: t for t in self.topics}
            if topic not in have:
                raise InputError(self.source, f"no topic {topic!r} in the bag; Imu topics: "
                                              f"{', '.join(imu) if imu else 'none'} (found {self.describe()})")
            if have[topic].msgtype != IMU_TYPE:
                raise InputError(self.source, f"topic {topic} is {have[topic].msgtype}, not {IMU_TYPE}: gyrod reads "
                                              f"only Imu messages (Imu topics: {', '.join(imu) if imu else 'none'})")
            return topic
        if not imu:
            cut = f" before {self.stopped}" if self.stopped else ""
            raise InputError(self.source, f"no {IMU_TYPE} topic in the bag{cut}; found {self.describe()}")
        return imu[0]

    def stream(self, topic: str, time: BagTime = BagTime.HEADER) -> ImuStream:
        """One Imu topic's samples (``topic`` must be one of :attr:`imu_topics`)."""
        c = self._imu[topic]
        ns = np.frombuffer(c.stamp_ns if time is BagTime.HEADER else c.recv_ns, np.int64)
        t_us = ns // 1000
        v = np.frombuffer(c.values, np.float64).reshape(-1, 6)
        back = 0
        if t_us.shape[0] >= 2:
            back = int(np.count_nonzero(t_us[1:] <= np.maximum.accumulate(t_us)[:-1]))
        return ImuStream(topic, time, t_us, v[:, :3].copy(), v[:, 3:].copy(), back, c.undecodable)


# ---------------------------------------------------------------------------- containers

#: (topic, msgtype, receive ns, payload, decoder); msgtype in ROS 2 spelling
_Message = tuple[str, str, int, bytes | memoryview, Callable[[Any], _Decoded]]


def _ros2_type(msgtype: str) -> str:
    """``pkg/Type`` (ROS 1) as ``pkg/msg/Type``; a ROS 2 name unchanged."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


class _Stop(Exception):
    """Reading stopped early: ``where`` says where and why."""

    def __init__(self, where: str) -> None:
        self.where = where
        super().__init__(where)


def _scan_ros1(path: Path, topics: dict[str, list[Any]]) -> Iterator[_Message]:
    """The messages of a ROS 1 bag (format 2.0) in file order, by a forward scan of its
    records; connection topics and types go into ``topics`` (name -> [msgtype, count]).
    :class:`_Stop` at a record cut short or one that does not decode."""
    conns: dict[int, tuple[str, str, bool]] = {}  # conn id -> topic, type, decodable as Imu

    def records(buf: bytes | memoryview, base: int, what: str) -> Iterator[tuple[int, dict[str, bytes], memoryview]]:
        mv = memoryview(buf)
        i = 0
        while i < len(mv):
            if i + 4 > len(mv):
                raise _Stop(f"a record cut short at byte {base + i}{what}")
            (hl,) = struct.unpack_from("<I", mv, i)
            if i + 8 + hl > len(mv):
                raise _Stop(f"a record cut short at byte {base + i}{what}")
            try:
                h = _fields(bytes(mv[i + 4:i + 4 + hl]))
            except ValueError as e:
                raise _Stop(f"a corrupt record header at byte {base + i}{what} ({e})") from None
            (dl,) = struct.unpack_from("<I", mv, i + 4 + hl)
            start = i + 8 + hl
            if start + dl > len(mv):
                raise _Stop(f"a record cut short at byte {base + i}{what}")
            yield base + i, h, mv[start:start + dl]
            i = start + dl

    def connection(h: dict[str, bytes], data: memoryview) -> None:
        cid = struct.unpack("<I", h["conn"])[0]
        if cid in conns:
            return
        d = _fields(bytes(data))
        name = h["topic"].decode("utf-8", "replace")
        typ = _ros2_type(d.get("type", b"").decode("utf-8", "replace"))
        md5 = d.get("md5sum", b"").decode("latin-1")
        if typ == IMU_TYPE and md5 not in (IMU_MD5_ROS1, "*"):
            typ = f"{IMU_TYPE} (another definition, md5 {md5})"
        conns[cid] = (name, typ, typ == IMU_TYPE)
        topics.setdefault(name, [typ, 0])

    def message(h: dict[str, bytes], data: memoryview) -> Iterator[_Message]:
        cid = struct.unpack("<I", h["conn"])[0]
        sec, nsec = struct.unpack("<II", h["time"])
        name, typ, imu = conns[cid]
        topics[name][1] += 1
        if imu:
            yield name, typ, sec * 1_000_000_000 + nsec, data, decode_imu_ros1

    size = path.stat().st_size
    with open(path, "rb") as f:
        if f.read(len(ROS1_MAGIC)) != ROS1_MAGIC:
            raise _Stop("the start: no '#ROSBAG V2.0' line")
        while True:
            off = f.tell()
            head = f.read(4)
            if not head:
                return
            (hl,) = struct.unpack("<I", head.ljust(4, b"\0"))
            if len(head) < 4 or off + 8 + hl > size:
                raise _Stop(f"a record cut short at byte {off} of {size}")
            try:
                h = _fields(f.read(hl))
            except ValueError as e:
                raise _Stop(f"a corrupt record header at byte {off} ({e})") from None
            (dl,) = struct.unpack("<I", f.read(4))
            if f.tell() + dl > size:
                raise _Stop(f"a record cut short at byte {off} of {size}")
            op = h.get("op", b"\x00")[0]
            if op not in (0x02, 0x05, 0x07):
                f.seek(dl, 1)
                continue
            body = f.read(dl)
            try:
                if op == 0x07:
                    connection(h, memoryview(body))
                elif op == 0x02:
                    yield from message(h, memoryview(body))
                else:
                    comp = h.get("compression", b"none").decode()
                    if comp not in ("none", "bz2", "lz4"):
                        raise _Stop(f"a chunk at byte {off} with unknown compression {comp!r}")
                    try:
                        inner = body if comp == "none" else bz2.decompress(body) if comp == "bz2" else _lz4(body)
                    except (OSError, ValueError, RuntimeError) as e:
                        raise _Stop(f"a chunk at byte {off} that does not decompress ({comp}: {e})") from None
                    for _, ih, ib in records(inner, 0, f" of the chunk at byte {off}"):
                        iop = ih.get("op", b"\x00")[0]
                        if iop == 0x07:
                            connection(ih, ib)
                        elif iop == 0x02:
                            yield from message(ih, ib)
            except (KeyError, struct.error, ValueError) as e:
                raise _Stop(f"a corrupt record at byte {off} ({type(e).__name__}: {e})") from None


def _lz4(body: bytes | memoryview) -> bytes:
    import lz4.frame  # noqa: PLC0415 (a dependency of rosbags; only for lz4 chunks)

    out: bytes = lz4.frame.decompress(bytes(body))
    return out


def _scan_mcap(path: Path, topics: dict[str, list[Any]]) -> Iterator[_Message]:
    """The messages of an MCAP file in file order (Foxglove's stream reader, one forward
    pass); :class:`_Stop` where the file is cut or a record does not decode."""
    try:
        from mcap.exceptions import McapError  # noqa: PLC0415
        from mcap.records import Channel, Message, Schema  # noqa: PLC0415
        from mcap.stream_reader import StreamReader  # noqa: PLC0415
    except ImportError:
        raise InputError(str(path), INSTALL_HINT) from None
    schemas: dict[int, tuple[str, str]] = {}
    chans: dict[int, tuple[str, str, bool]] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=1 << 30)
        it = iter(reader.records)
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except (McapError, EOFError, ValueError, struct.error, OSError, RuntimeError) as e:
                raise _Stop(f"byte {f.tell()} of {path.stat().st_size} ({type(e).__name__}: {e})") from None
            if isinstance(rec, Schema):
                schemas[rec.id] = (rec.name, rec.encoding)
            elif isinstance(rec, Channel):
                name, enc = schemas.get(rec.schema_id, ("", ""))
                typ = _ros2_type(name)
                chans[rec.id] = (rec.topic, typ, typ == IMU_TYPE and rec.message_encoding == "cdr")
                topics.setdefault(rec.topic, [typ, 0])
            elif isinstance(rec, Message):
                if rec.channel_id not in chans:
                    continue
                name, typ, imu = chans[rec.channel_id]
                topics[name][1] += 1
                if imu:
                    yield name, typ, rec.log_time, rec.data, decode_imu_cdr


def _scan_rosbag2(path: Path, topics: dict[str, list[Any]]) -> Iterator[_Message]:
    """The messages of a ROS 2 bag directory or ``.db3`` (``rosbags``); :class:`_Stop` where
    the storage stops decoding."""
    try:
        from rosbags.rosbag2 import Reader  # noqa: PLC0415
        from rosbags.rosbag2.errors import ReaderError  # noqa: PLC0415
    except ImportError:
        raise InputError(str(path), INSTALL_HINT) from None
    source = str(path)
    if path.is_dir():
        files = _check_bag_dir(path)
        if all(f.suffix == ".mcap" for f in files):  # forward reads: a file cut short is read to the cut
            for f in files:
                yield from _scan_mcap(f, topics)
            return
    with tempfile.TemporaryDirectory(prefix="gyrod-db3-") as tmp:
        if path.is_file() and path.suffix != ".db3":  # rosbags picks the storage by the name's suffix
            link = Path(tmp) / "bag.db3"
            link.symlink_to(path.resolve())
            path = link
        try:
            yield from _rosbag2_messages(Reader, ReaderError, path, source, topics)
        except _Unopenable as e:  # a database cut short: read its rows as far as they go
            files = [path] if path.is_file() else _check_bag_dir(path)
            if not all(f.suffix == ".db3" for f in files):
                raise InputError(source, f"not a readable ROS 2 bag: {e}") from None
            for f in files:
                yield from _scan_sqlite(f, topics, str(e))


class _Unopenable(Exception):
    """rosbags could not open the bag."""


def _scan_sqlite(path: Path, topics: dict[str, list[Any]], why: str) -> Iterator[_Message]:
    """The messages of a rosbag2 SQLite file that ``rosbags`` could not open (``why``), read
    straight from its ``topics`` and ``messages`` tables in storage order; :class:`_Stop` at
    the first row that does not read."""
    try:
        con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    except sqlite3.Error as e:
        raise InputError(str(path), f"not a readable ROS 2 bag: {why}; {e}") from None
    try:
        try:
            conns = {int(i): (str(n), str(t), str(f)) for i, n, t, f in
                     con.execute("SELECT id, name, type, serialization_format FROM topics")}
        except sqlite3.Error as e:
            raise InputError(str(path), f"not a readable ROS 2 bag: {why}; its topics table: {e}") from None
        for name, typ, _ in conns.values():
            topics.setdefault(name, [typ, 0])
        n = 0
        try:
            rows = con.execute("SELECT topic_id, timestamp, data FROM messages")
        except sqlite3.Error as e:
            raise _Stop(f"the start of the messages table of {path.name} (SQLite: {e})") from None
        while True:
            try:
                row = rows.fetchone()
            except sqlite3.Error as e:
                raise _Stop(f"message {n} of {path.name} (SQLite: {e})") from None
            if row is None:
                return
            n += 1
            name, typ, fmt = conns.get(int(row[0]), ("", "", ""))
            if not name:
                continue
            topics[name][1] += 1
            if typ == IMU_TYPE and fmt == "cdr":
                yield name, typ, int(row[1]), bytes(row[2]), decode_imu_cdr
    finally:
        con.close()


def _rosbag2_messages(reader_cls: Any, reader_error: type[Exception], path: Path, source: str,
                      topics: dict[str, list[Any]]) -> Iterator[_Message]:
    try:
        reader = reader_cls(path)
        reader.open()
    except (reader_error, sqlite3.DatabaseError) as e:
        raise _Unopenable(str(e)) from None
    except (OSError, KeyError, ValueError) as e:
        raise InputError(source, f"not a readable ROS 2 bag: {e}") from None
    try:
        imu: dict[int, bool] = {}
        for c in reader.connections:
            topics.setdefault(c.topic, [c.msgtype, 0])
            imu[c.id] = c.msgtype == IMU_TYPE and c.ext.serialization_format == "cdr"
        n = 0
        it = iter(reader.messages())
        while True:
            try:
                conn, t_ns, raw = next(it)
            except StopIteration:
                return
            except (reader_error, sqlite3.DatabaseError, OSError, ValueError) as e:
                raise _Stop(f"message {n} ({type(e).__name__}: {e})") from None
            n += 1
            topics[conn.topic][1] += 1
            if imu[conn.id]:
                yield conn.topic, conn.msgtype, t_ns, raw, decode_imu_cdr
    finally:
        reader.close()


def _check_bag_dir(path: Path) -> list[Path]:
    """The storage files of a bag directory as ``metadata.yaml`` lists them; InputError for a
    directory without ``metadata.yaml`` or whose storage files are missing."""
    meta = path / "metadata.yaml"
    storage = sorted(p.name for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    if not meta.is_file():
        hint = (f"; it has {', '.join(storage)}: read that file directly, or run 'ros2 bag reindex'"
                if storage else "")
        raise InputError(str(path), f"a directory without metadata.yaml is no ROS 2 bag{hint}")
    text = meta.read_text("utf-8", "replace")
    named = [line.split("-", 1)[1].strip() for line in _section(text, "relative_file_paths")]
    missing = [n for n in named if not (path / Path(n).name).is_file()]
    if missing or not named:
        what = f"{', '.join(missing)} missing" if missing else "metadata.yaml lists no storage file"
        raise InputError(str(path), f"a ROS 2 bag directory without its storage: {what} "
                                    f"(found {', '.join(storage) if storage else 'no .db3 or .mcap file'})")
    return [path / Path(n).name for n in named]


def _section(text: str, key: str) -> list[str]:
    """The ``- item`` lines of a YAML list ``key:`` (enough for metadata.yaml's file list)."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.strip() == f"{key}:":
            out = []
            for nxt in lines[i + 1:]:
                if not nxt.strip().startswith("- "):
                    break
                out.append(nxt.strip())
            return out
    return []


def read_bag(path: str | Path, container: str) -> BagContents:
    """Read every topic's message count and every Imu topic's messages from the bag at
    ``path`` in one pass.  ``container``: ``ros1``, ``mcap`` or ``rosbag2`` (a directory or
    ``.db3``), as :func:`gyrod.replay.sniff.sniff` recognised it.  A bag cut short or corrupt
    part way is read up to there (``stopped`` says where); InputError for one that cannot be
    opened at all."""
    p = Path(path)
    topics: dict[str, list[Any]] = {}
    imu: dict[str, _Collect] = {}
    scan = {"ros1": _scan_ros1, "mcap": _scan_mcap, "rosbag2": _scan_rosbag2}[container]
    stopped = ""
    try:
        for name, _typ, recv_ns, raw, decode in scan(p, topics):
            c = imu.get(name)
            if c is None:
                c = imu[name] = _Collect()
            try:
                got = decode(raw)
            except (ValueError, struct.error):
                c.undecodable += 1
                continue
            c.stamp_ns.append(got[0])
            c.recv_ns.append(recv_ns)
            c.values.extend(got[1:])
    except _Stop as s:
        stopped = s.where
    except OSError as e:
        raise InputError(str(p), f"cannot read: {e.strerror or e}") from None
    listed = tuple(BagTopic(n, t, k) for n, (t, k) in topics.items())
    for t in listed:  # an Imu topic whose messages all failed to decode still counts as one
        if t.msgtype == IMU_TYPE:
            imu.setdefault(t.name, _Collect())
    return BagContents(str(p), container, listed, imu, stopped)


def imu_topics(path: str | Path, container: str) -> tuple[str, ...]:
    """The ``sensor_msgs/msg/Imu`` topics of a bag (see :func:`read_bag`)."""
    return read_bag(path, container).imu_topics
