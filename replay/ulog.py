"""PX4 ULog files (``.ulg``): gyro (and accelerometer) samples with the log's real timestamps.

gyrod parses the ULog framing itself (https://docs.px4.io/main/en/dev_log/ulog_file_format.html),
in one forward pass over anything with ``read(n)`` (:mod:`gyrod.replay.binstream`); pyulog is
the independent reference its tests compare with.  Why not pyulog: it reads a file cut in the
middle without saying so (it prints a warning on stdout and returns what it got), and a
reader must tell a clean end from a truncated file.

Framing: a 16-byte header (magic ``ULog 01 12 35``, version, start time), then messages of
``uint16 size, uint8 type, payload[size]``.  Used here: ``F`` (format definitions), ``A``
(subscriptions: multi_id, msg_id, topic name), ``R`` (unsubscribe), ``D`` (data: msg_id,
then the topic's fields, little-endian, packed; trailing ``_padding`` fields are not
written), ``I`` (information: ``sys_name``, ``ver_hw``), ``O`` (dropout, ms).  Every other
type is skipped by its size, and a type the spec does not name is counted
(``unknown_types``) and skipped too, as the spec asks.

Topics (rad/s and m/s^2 as PX4 logs them):

* gyro: ``sensor_gyro`` instance ``instance`` preferred (``x y z``, ``temperature`` deg C,
  time ``timestamp_sample`` where the log has it, else ``timestamp``); else
  ``sensor_combined`` (``gyro_rad[3]``, ``timestamp``; no temperature);
* accelerometer: ``sensor_accel`` of the same instance (``x y z``), else ``sensor_combined``
  (``accelerometer_m_s2[3]`` at ``timestamp + accelerometer_timestamp_relative``).

Time is PX4's boot time in integer microseconds.  A sample after an interval longer than
``gap_factor`` times the median interval gets ``GAP_BEFORE``.
"""

from __future__ import annotations

import dataclasses
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from gyrod.errors import InputError
from gyrod.samples import SampleBlock

from .binstream import (
    ChunkReader,
    Corrupt,
    LoadedGyro,
    Readable,
    Truncated,
    TruncationPolicy,
    gap_flags,
    pick_gyro,
    scan_file,
    truncation_notes,
)

HEADER_BYTES = 16
ULOG_MAGIC = b"ULog\x01\x12\x35"
#: message types of the ULog spec (definitions and data sections)
KNOWN_TYPES = frozenset(b"BFIMPQARDLCSO")
GYRO_TOPICS = ("sensor_gyro", "sensor_combined")
#: sensor_combined's "no accelerometer sample" relative time stamp
RELATIVE_TIMESTAMP_INVALID = 0x7FFFFFFF

_BASE = {
    "int8_t": "i1", "uint8_t": "u1", "int16_t": "<i2", "uint16_t": "<u2", "int32_t": "<i4",
    "uint32_t": "<u4", "int64_t": "<i8", "uint64_t": "<u8", "float": "<f4", "double": "<f8",
    "bool": "u1", "char": "S1",
}


@dataclass
class ULogCounters:
    """What one pass over a ULog met."""

    messages: int = 0  #: framed messages after the header
    data_messages: int = 0  #: ``D`` messages of any topic
    unknown_types: int = 0  #: messages of a type the spec does not name (skipped)
    unsubscribed_data: int = 0  #: ``D`` messages whose msg_id no ``A`` message announced
    bad_size: int = 0  #: ``D`` messages of the selected topic whose size differs from the rest
    dropouts: int = 0  #: ``O`` messages (the logger lost data)
    dropout_ms: int = 0  #: their total duration
    truncated_bytes: int = 0  #: bytes of a record cut by the end of the file (policy KEEP)


@dataclass
class ULogScan:
    """The inventory of a ULog: formats, subscriptions, message counts per topic."""

    version: int
    formats: dict[str, str] = field(default_factory=dict)
    #: format name -> byte offset of the (last) ``F`` message defining it
    format_offsets: dict[str, int] = field(default_factory=dict)
    #: msg_id -> (topic, multi_id)
    topics: dict[int, tuple[str, int]] = field(default_factory=dict)
    #: msg_id -> D messages
    data_counts: dict[int, int] = field(default_factory=dict)
    info: dict[str, str] = field(default_factory=dict)
    counters: ULogCounters = field(default_factory=ULogCounters)
    truncated: Truncated | None = None

    def topic_counts(self) -> dict[tuple[str, int], int]:
        """(topic, instance) -> data messages."""
        out: dict[tuple[str, int], int] = {}
        for mid, key in self.topics.items():
            out[key] = out.get(key, 0) + self.data_counts.get(mid, 0)
        return out

    def msg_ids(self, topic: str, instance: int) -> list[int]:
        return [mid for mid, key in self.topics.items() if key == (topic, instance)]

    def describe(self, limit: int = 6) -> str:
        """The busiest topics, for a message that says what the log holds."""
        counts = sorted(self.topic_counts().items(), key=lambda kv: -kv[1])
        if not counts:
            return "no logged topic"
        shown = ", ".join(f"{t}[{i}] {n}" for (t, i), n in counts[:limit])
        more = f" and {len(counts) - limit} more" if len(counts) > limit else ""
        return f"topics {shown}{more}"


# ---------------------------------------------------------------------------- framing (pure)


def parse_header(head: bytes) -> tuple[int, int]:
    """(version, start time in us) of a 16-byte ULog file header; ValueError if it is none."""
    if len(head) < HEADER_BYTES or not head.startswith(ULOG_MAGIC):
        raise ValueError("no ULog file header")
    version = head[7]
    (t0,) = struct.unpack_from("<Q", head, 8)
    return version, int(t0)


def iter_messages(reader: ChunkReader) -> Iterator[tuple[int, int, bytes]]:
    """``(offset, type, payload)`` of every message after the file header.  Ends at a
    clean end of the stream; raises :class:`Truncated` when the stream ends inside one."""
    while True:
        start = reader.offset
        hdr = reader.take(3)
        if hdr is None:
            return
        size, mtype = struct.unpack("<HB", hdr)
        payload = reader.take_more(start, size) if size else b""
        yield start, mtype, payload


def parse_format(text: str) -> tuple[str, list[tuple[str, int, str]]]:
    """A ``F`` message's ``name:type field;...`` as (name, [(type, count, field), ...])
    (``count`` 0 for a scalar)."""
    name, _, body = text.partition(":")
    fields: list[tuple[str, int, str]] = []
    for item in body.split(";"):
        item = item.strip()
        if not item:
            continue
        typ, _, fname = item.rpartition(" ")
        count = 0
        if typ.endswith("]") and "[" in typ:
            typ, _, n = typ[:-1].partition("[")
            count = int(n)
        fields.append((typ, count, fname))
    return name, fields


def _type_size(formats: dict[str, str], typ: str, depth: int = 0) -> int:
    if typ in _BASE:
        return np.dtype(_BASE[typ]).itemsize
    if depth > 16 or typ not in formats:
        raise ValueError(f"unknown ULog type {typ!r}")
    _, fields = parse_format(formats[typ])
    return sum(_type_size(formats, t, depth + 1) * max(c, 1) for t, c, _ in fields)


def field_layout(formats: dict[str, str], topic: str) -> dict[str, tuple[int, str, int]]:
    """Top-level fields of ``topic``: name -> (byte offset after the msg_id, numpy base
    type or ``""`` for a nested type, count (0 = scalar))."""
    _, fields = parse_format(formats[topic])
    out: dict[str, tuple[int, str, int]] = {}
    off = 0
    for typ, count, fname in fields:
        out[fname] = (off, _BASE.get(typ, ""), count)
        off += _type_size(formats, typ) * max(count, 1)
    return out


def scan(stream: Readable, policy: TruncationPolicy = TruncationPolicy.ERROR) -> ULogScan:
    """Walk every message of a ULog stream once: formats, subscriptions, counts.

    Raises ValueError for a stream with no ULog header, :class:`Corrupt` for a message too
    short for its type or a format that does not parse, and :class:`Truncated` for a cut
    stream under ``ERROR`` (under ``KEEP`` the cut is recorded in ``truncated``)."""
    reader = ChunkReader(stream)
    head = reader.take(HEADER_BYTES) or b""
    version, _ = parse_header(head)
    s = ULogScan(version)
    c = s.counters
    try:
        for off, mtype, payload in iter_messages(reader):
            c.messages += 1
            try:
                if mtype == 0x44:  # 'D'
                    c.data_messages += 1
                    (mid,) = struct.unpack_from("<H", payload)
                    if mid in s.topics:
                        s.data_counts[mid] = s.data_counts.get(mid, 0) + 1
                    else:
                        c.unsubscribed_data += 1
                elif mtype == 0x46:  # 'F'
                    name, _ = parse_format(payload.decode("utf-8", "replace"))
                    s.formats[name] = payload.decode("utf-8", "replace")
                    s.format_offsets[name] = off
                elif mtype == 0x41:  # 'A'
                    multi, mid = struct.unpack_from("<BH", payload)
                    s.topics[mid] = (payload[3:].decode("utf-8", "replace"), multi)
                elif mtype == 0x49:  # 'I'
                    klen = payload[0]
                    key = payload[1:1 + klen].decode("utf-8", "replace")
                    kname = key.rpartition(" ")[2]
                    if key.startswith("char[") and kname in ("sys_name", "ver_hw"):
                        s.info[kname] = payload[1 + klen:].decode("utf-8", "replace").rstrip("\x00")
                elif mtype == 0x4F:  # 'O'
                    c.dropouts += 1
                    c.dropout_ms += struct.unpack_from("<H", payload)[0] if len(payload) >= 2 else 0
                elif mtype not in KNOWN_TYPES:
                    c.unknown_types += 1
            except (struct.error, IndexError, ValueError) as e:
                raise Corrupt(off, f"a {len(payload)}-byte {chr(mtype)!r} message: {e}") from None
    except Truncated as t:
        if policy is TruncationPolicy.ERROR:
            raise
        s.truncated = t
        c.truncated_bytes = t.got
    return s


def collect(stream: Readable, msg_ids: set[int]) -> dict[int, list[bytes]]:
    """The payloads (after the msg_id) of every ``D`` message of ``msg_ids``, in order; stops
    quietly at a cut record (:func:`scan` decides about truncation first)."""
    reader = ChunkReader(stream)
    reader.take(HEADER_BYTES)
    out: dict[int, list[bytes]] = {m: [] for m in msg_ids}
    try:
        for _, mtype, payload in iter_messages(reader):
            if mtype == 0x44:
                (mid,) = struct.unpack_from("<H", payload)
                if mid in out:
                    out[mid].append(payload[2:])
    except Truncated:
        pass
    return out


def columns(formats: dict[str, str], topic: str, payloads: list[bytes], wanted: list[str],
            counters: ULogCounters | None = None) -> dict[str, np.ndarray]:
    """Decode ``wanted`` top-level fields of ``payloads`` (``D`` messages of ``topic``, all of
    one size: messages of another size are counted in ``bad_size`` and left out) as arrays;
    an array field comes back (n, count).  A field the topic lacks is left out."""
    layout = field_layout(formats, topic)
    if not payloads:
        return {}
    sizes = np.fromiter((len(p) for p in payloads), np.int64, len(payloads))
    size = int(np.bincount(sizes).argmax())
    keep = [p for p in payloads if len(p) == size]
    if counters is not None:
        counters.bad_size += len(payloads) - len(keep)
    names, fmts, offs = [], [], []
    for w in wanted:
        if w not in layout:
            continue
        off, base, count = layout[w]
        if not base:
            continue
        item = np.dtype((base, (count,))) if count else np.dtype(base)
        if off + item.itemsize > size:
            continue  # cut off with the trailing padding: not in this log's data
        names.append(w)
        fmts.append(item)
        offs.append(off)
    dt = np.dtype({"names": names, "formats": fmts, "offsets": offs, "itemsize": size})
    rec = np.frombuffer(b"".join(keep), dtype=dt)
    return {n: np.asarray(rec[n]) for n in names}


# ---------------------------------------------------------------------------- file level


def _pick_topic(s: ULogScan, source: str, topic: str | None, instance: int) -> str:
    counts = s.topic_counts()

    def find(t: str) -> str | None:
        return t if counts.get((t, instance), 0) > 0 and t in s.formats else None

    have = {f"{t}[{i}]" for (t, i), n in counts.items() if t in GYRO_TOPICS and n > 0}
    return pick_gyro(source, s, "ULog gyro topic", GYRO_TOPICS, topic, instance, find, have, "samples")


def _gyro_columns(s: ULogScan, topic: str, payloads: list[bytes]
                  ) -> tuple[np.ndarray | None, np.ndarray | None, npt.NDArray[np.float64] | None]:
    """(time, (n, 3) rate, temperature) columns of the gyro topic (None where absent);
    ValueError when its format does not lay out."""
    if topic == "sensor_gyro":
        cols = columns(s.formats, topic, payloads, ["timestamp", "timestamp_sample", "x", "y", "z",
                                                    "temperature"], s.counters)
        rate = np.column_stack([cols[k] for k in "xyz"]) if all(k in cols for k in "xyz") else None
        temp = cols["temperature"].astype(np.float64) if "temperature" in cols else None
        return cols.get("timestamp_sample", cols.get("timestamp")), rate, temp
    cols = columns(s.formats, topic, payloads, ["timestamp", "gyro_rad"], s.counters)
    return cols.get("timestamp"), cols.get("gyro_rad"), None


def _accel_columns(s: ULogScan, topic: str, payloads: list[bytes]
                   ) -> tuple[npt.NDArray[np.int64] | None, npt.NDArray[np.float64] | None]:
    """(time, (n, 3) m/s^2) of the accelerometer topic, or (None, None) when it lacks them."""
    if topic == "sensor_accel":
        ac = columns(s.formats, topic, payloads, ["timestamp", "timestamp_sample", "x", "y", "z"])
        at = ac.get("timestamp_sample", ac.get("timestamp"))
        if at is None or not all(k in ac for k in "xyz"):
            return None, None
        return np.asarray(at, np.int64), np.column_stack([ac[k] for k in "xyz"]).astype(np.float64)
    ac = columns(s.formats, topic, payloads, ["timestamp", "accelerometer_timestamp_relative", "accelerometer_m_s2"])
    if "timestamp" not in ac or "accelerometer_m_s2" not in ac:
        return None, None
    rel = ac.get("accelerometer_timestamp_relative")
    t = np.asarray(ac["timestamp"], np.int64)
    ok = np.ones(t.shape[0], bool)
    if rel is not None:
        ok = rel != RELATIVE_TIMESTAMP_INVALID
        t = t + rel.astype(np.int64)
    return t[ok], np.asarray(ac["accelerometer_m_s2"], np.float64)[ok]


def load_ulog(path: str | Path, topic: str | None = None, instance: int = 0,
              policy: TruncationPolicy = TruncationPolicy.ERROR, gap_factor: float = 2.0,
              with_accel: bool = False) -> LoadedGyro:
    """The gyro samples of a ULog (see the module docstring) and, with ``with_accel``,
    its accelerometer samples.  ``topic``: ``sensor_gyro`` / ``sensor_combined`` or None
    (the preferred one present).  Raises :class:`InputError` for a missing, cut (policy
    ``ERROR``) or non-ULog file, and for one with no gyro samples, naming what it holds."""
    p = Path(path)
    source = str(path)
    if not p.is_file():
        raise InputError(source, "no such file")
    s = scan_file(p, scan, "ULog", policy)
    chosen = _pick_topic(s, source, topic, instance)
    gyro_ids = s.msg_ids(chosen, instance)
    accel_topic = ""
    accel_ids: list[int] = []
    if with_accel:
        counts = s.topic_counts()
        for name in (("sensor_accel", "sensor_combined") if chosen == "sensor_gyro" else ("sensor_combined",)):
            if counts.get((name, instance), 0) > 0 and name in s.formats:
                accel_topic, accel_ids = name, s.msg_ids(name, instance)
                break
    with open(p, "rb") as f:
        got = collect(f, set(gyro_ids) | set(accel_ids))
    payloads = [b for mid in gyro_ids for b in got[mid]]
    try:
        t, rate, temp = _gyro_columns(s, chosen, payloads)
    except (ValueError, IndexError) as e:
        raise InputError(source, f"corrupt ULog: {chosen} does not decode with its format (the F message at "
                                 f"byte {s.format_offsets.get(chosen)}): {e}") from None
    if t is None or rate is None:
        raise InputError(source, f"ULog topic {chosen} has no time or gyro fields")
    t_us = np.asarray(t, np.int64)
    order = np.argsort(t_us, kind="stable") if np.any(np.diff(t_us) < 0) else None
    if order is not None:  # several msg_ids for one topic: merge by time
        t_us, rate = t_us[order], rate[order]
        temp = temp[order] if temp is not None else None
    block = SampleBlock.build(t_us, np.asarray(rate, np.float64), temp, flags=gap_flags(t_us, gap_factor))
    acc_t: npt.NDArray[np.int64] | None = None
    acc: npt.NDArray[np.float64] | None = None
    if accel_ids:
        try:
            acc_t, acc = _accel_columns(s, accel_topic, [b for mid in accel_ids for b in got[mid]])
        except (ValueError, IndexError):
            acc_t, acc = None, None  # an accelerometer topic that does not decode: none (the gyro is read)
    names = (("x", "y", "z") if chosen == "sensor_gyro" else tuple(f"gyro_rad[{i}]" for i in range(3)))
    notes = truncation_notes(s)
    if s.counters.dropouts:
        notes.append(f"the logger recorded {s.counters.dropouts} dropouts ({s.counters.dropout_ms} ms)")
    return LoadedGyro(block, f"{chosen}[{instance}]", (f"{chosen}.{names[0]}", f"{chosen}.{names[1]}",
                      f"{chosen}.{names[2]}"), acc_t, acc, accel_topic if acc is not None else "",
                      dataclasses.asdict(s.counters), tuple(notes))
