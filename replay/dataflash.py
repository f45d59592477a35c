"""ArduPilot DataFlash logs (``.BIN``): IMU and GYR gyro samples, accelerometer, temperature.

gyrod parses the framing itself, in one forward pass over anything with ``read(n)``
(:mod:`gyrod.replay.binstream`); pymavlink's ``DFReader`` is the independent reference
its tests compare with.

Framing: every message is ``A3 95 type payload``; its length (header included) and
layout come from an earlier ``FMT`` message (type 128: ``Type B, Length B, Name 4s,
Format 16s, Columns 64s``), the first message of every log.  Field codes (little-endian,
packed) are those of ArduPilot's ``LogStructure.h``: ``b B h H i I f d q Q`` as in
``struct``, ``n N Z`` strings of 4 / 16 / 64 bytes, ``c C e E`` int16 / uint16 / int32 /
uint32 x 0.01, ``L`` int32 x 1e-7, ``M`` uint8, ``a`` int16[32].  ``FMTU`` (units and
multipliers per field, via ``UNIT`` and ``MULT``) is used, where the log has it, to check
that gyro fields are in rad/s (or to convert deg/s).  Bytes that are not a known message
header are skipped to the next ``A3 95`` and counted (``bad_bytes``), as DFReader does.

Messages read (``message``):

* ``IMU`` (default): ``TimeUS, I, GyrX, GyrY, GyrZ`` rad/s, ``AccX..Z`` m/s^2, ``T`` deg C;
  instance ``I`` (older logs without ``I`` write instances 1 and 2 as ``IMU2``, ``IMU3``);
  ArduPilot logs it at 25-400 Hz (``INS_LOG_BAT_*`` aside);
* ``GYR``: the batch sampler's / raw-IMU logging's high-rate samples (``INS_RAW_LOG_OPT``,
  ``INS_LOG_BAT_OPT``): ``TimeUS, I, SampleUS, GyrX..Z`` rad/s, time ``SampleUS``; its
  accelerometer twin is ``ACC`` (``AccX..Z`` m/s^2).  No temperature.

Time is ArduPilot's boot time in integer microseconds.
"""

from __future__ import annotations

import dataclasses
import math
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

HEAD = b"\xa3\x95"
FMT_TYPE = 128
FMT_LENGTH = 89
GYRO_MESSAGES = ("IMU", "GYR")

#: DataFlash field code -> (numpy type, multiplier or None)
_CODES: dict[str, tuple[str, float | None]] = {
    "b": ("i1", None), "B": ("u1", None), "M": ("u1", None),
    "h": ("<i2", None), "H": ("<u2", None), "i": ("<i4", None), "I": ("<u4", None),
    "q": ("<i8", None), "Q": ("<u8", None), "f": ("<f4", None), "d": ("<f8", None),
    "n": ("S4", None), "N": ("S16", None), "Z": ("S64", None),
    "c": ("<i2", 0.01), "C": ("<u2", 0.01), "e": ("<i4", 0.01), "E": ("<u4", 0.01),
    "L": ("<i4", 1e-7), "a": ("(32,)<i2", None),
}
#: gyro unit labels of ArduPilot's UNIT table -> factor to rad/s
_GYRO_UNITS = {"rad/s": 1.0, "deg/s": math.pi / 180.0}


@dataclass(frozen=True)
class DfFormat:
    """One FMT: message type id, total length (header included), name, codes, columns."""

    type_id: int
    length: int
    name: str
    codes: str
    columns: tuple[str, ...]

    def dtype(self) -> np.dtype:
        """The packed payload layout (after the 3-byte header) as a numpy dtype."""
        names, fmts = [], []
        for code, col in zip(self.codes, self.columns, strict=False):
            names.append(col)
            fmts.append(_CODES[code][0])
        return np.dtype({"names": names, "formats": fmts})


@dataclass
class DfCounters:
    """What one pass over a DataFlash log met."""

    messages: int = 0  #: framed messages of a known format
    bad_bytes: int = 0  #: bytes skipped to find the next message header
    unknown_types: int = 0  #: headers of a type no FMT defined (skipped byte-wise)
    truncated_bytes: int = 0  #: bytes of a message cut by the end of the file (policy KEEP)


@dataclass
class DfScan:
    """The inventory of a DataFlash log."""

    formats: dict[int, DfFormat] = field(default_factory=dict)
    #: message name -> count
    counts: dict[str, int] = field(default_factory=dict)
    #: message name -> {instance: count} for messages with an ``I`` column
    instances: dict[str, dict[int, int]] = field(default_factory=dict)
    units: dict[str, str] = field(default_factory=dict)  #: UNIT id -> label
    mults: dict[str, float] = field(default_factory=dict)  #: MULT id -> factor
    #: FMTU: type id -> (unit ids, mult ids)
    fmtu: dict[int, tuple[str, str]] = field(default_factory=dict)
    counters: DfCounters = field(default_factory=DfCounters)
    truncated: Truncated | None = None

    def by_name(self, name: str) -> DfFormat | None:
        return next((f for f in self.formats.values() if f.name == name), None)

    def describe(self, limit: int = 6) -> str:
        skip = {"FMT", "FMTU", "UNIT", "MULT", "PARM"}
        counts = sorted(((n, c) for n, c in self.counts.items() if n not in skip), key=lambda kv: -kv[1])
        if not counts:
            return "no data messages"
        shown = ", ".join(f"{n} {c}" for n, c in counts[:limit])
        more = f" and {len(counts) - limit} more" if len(counts) > limit else ""
        return f"messages {shown}{more}"

    def field_factor(self, name: str, column: str) -> float | None:
        """Factor to rad/s of a gyro column per FMTU (None when the log has no FMTU for it);
        ValueError for a unit that is no angular rate."""
        fmt = self.by_name(name)
        if fmt is None or fmt.type_id not in self.fmtu:
            return None
        uids, mids = self.fmtu[fmt.type_id]
        i = fmt.columns.index(column)
        if i >= len(uids):
            return None
        label = self.units.get(uids[i], "")
        if label not in _GYRO_UNITS:
            raise ValueError(f"{name}.{column} is logged in {label or 'unknown units'!r}, not rad/s")
        mult = self.mults.get(mids[i], 1.0) if i < len(mids) else 1.0
        # '-' (0): no multiplier applies; '?' unknown (1); codes that scale (c, e, L) carry their own
        if mult == 0.0 or _CODES[fmt.codes[i]][1] is not None or fmt.codes[i] in "fd":
            mult = 1.0
        return _GYRO_UNITS[label] * mult


def _parse_fmt(payload: bytes) -> DfFormat:
    type_id, length = payload[0], payload[1]
    name = payload[2:6].rstrip(b"\x00").decode("ascii", "replace")
    codes = payload[6:22].rstrip(b"\x00").decode("ascii", "replace")
    cols = tuple(payload[22:86].rstrip(b"\x00").decode("ascii", "replace").split(","))
    return DfFormat(type_id, length, name, codes, cols)


def _str(v: bytes) -> str:
    return v.rstrip(b"\x00").decode("ascii", "replace")


def iter_messages(reader: ChunkReader, formats: dict[int, DfFormat],
                  counters: DfCounters) -> Iterator[tuple[int, int, bytes]]:
    """``(offset, type id, payload)`` of every message, learning FMTs into ``formats`` on the
    way (a FMT is learnt only when its codes are known, one per column).  Skips (and
    counts) bytes that are no message header; raises :class:`Truncated` when the stream ends
    inside a message."""
    while True:
        start = reader.offset
        hdr = reader.peek(3)
        if len(hdr) < 3:
            if not hdr:
                return
            if HEAD.startswith(hdr[:2]):
                raise Truncated(start, 3, len(hdr))
            counters.bad_bytes += len(hdr)
            reader.skip(len(hdr))
            return
        if hdr[:2] != HEAD:
            counters.bad_bytes += reader.find(HEAD)
            continue
        mtype = hdr[2]
        fmt = formats.get(mtype)
        length = FMT_LENGTH if mtype == FMT_TYPE else (fmt.length if fmt else 0)
        if length < 3:
            counters.unknown_types += 1
            reader.skip(1)
            counters.bad_bytes += 1 + reader.find(HEAD)
            continue
        reader.skip(3)
        payload = reader.take_more(start, length - 3)
        if mtype == FMT_TYPE:
            f = _parse_fmt(payload)
            if (f.codes and all(c in _CODES for c in f.codes) and len(f.codes) == len(f.columns)
                    and f.length >= 3):
                formats[f.type_id] = f
        counters.messages += 1
        yield start, mtype, payload


def scan(stream: Readable, policy: TruncationPolicy = TruncationPolicy.ERROR) -> DfScan:
    """Walk every message once: formats, counts per message and instance, units.  Raises
    ValueError for a stream that does not start with a FMT message, :class:`Corrupt` for a
    unit message that does not decode, and :class:`Truncated` for a cut stream under
    ``ERROR`` (under ``KEEP`` the cut is recorded in ``truncated``)."""
    reader = ChunkReader(stream)
    if reader.peek(3) != HEAD + bytes([FMT_TYPE]):
        raise ValueError("no DataFlash FMT message at the start")
    s = DfScan()
    inst_col: dict[int, int | None] = {}
    try:
        for start, mtype, payload in iter_messages(reader, s.formats, s.counters):
            fmt = s.formats.get(mtype)
            if fmt is None:
                continue
            s.counts[fmt.name] = s.counts.get(fmt.name, 0) + 1
            if mtype not in inst_col:
                inst_col[mtype] = _instance_offset(fmt)
            off = inst_col[mtype]
            if off is not None and off < len(payload):
                per = s.instances.setdefault(fmt.name, {})
                per[payload[off]] = per.get(payload[off], 0) + 1
            if fmt.name in ("UNIT", "MULT", "FMTU"):
                try:
                    _learn_units(s, fmt, payload)
                except (ValueError, KeyError, IndexError, AttributeError, OverflowError) as e:
                    raise Corrupt(start, f"a {fmt.name} message ({fmt.codes} {','.join(fmt.columns)}): {e}") from None
    except Truncated as t:
        if policy is TruncationPolicy.ERROR:
            raise
        s.truncated = t
        s.counters.truncated_bytes = t.got
    return s


def _instance_offset(fmt: DfFormat) -> int | None:
    """Byte offset of a uint8 ``I`` column in the payload, or None."""
    if "I" not in fmt.columns:
        return None
    i = fmt.columns.index("I")
    if fmt.codes[i] not in "BM":
        return None
    return sum(np.dtype(_CODES[c][0]).itemsize for c in fmt.codes[:i])


def _learn_units(s: DfScan, fmt: DfFormat, payload: bytes) -> None:
    try:
        rec = np.frombuffer(payload, dtype=fmt.dtype(), count=1)[0]
    except ValueError:
        return
    if fmt.name == "UNIT":
        s.units[chr(int(rec["Id"]))] = _str(rec["Label"])
    elif fmt.name == "MULT":
        s.mults[chr(int(rec["Id"]))] = float(rec["Mult"])
    else:
        s.fmtu[int(rec["FmtType"])] = (_str(rec["UnitIds"]), _str(rec["MultIds"]))


def collect(stream: Readable, names: set[str]) -> dict[str, list[bytes]]:
    """The payloads of every message named in ``names``, in order; stops quietly at a cut
    message (:func:`scan` decides about truncation first)."""
    reader = ChunkReader(stream)
    formats: dict[int, DfFormat] = {}
    out: dict[str, list[bytes]] = {n: [] for n in names}
    try:
        for _, mtype, payload in iter_messages(reader, formats, DfCounters()):
            fmt = formats.get(mtype)
            if fmt is not None and fmt.name in out:
                out[fmt.name].append(payload)
    except Truncated:
        pass
    return out


def records(fmt: DfFormat, payloads: list[bytes]) -> np.ndarray:
    """Payloads of one format as a numpy record array (scaled codes not yet scaled)."""
    dt = fmt.dtype()
    if dt.itemsize != fmt.length - 3:
        raise ValueError(f"{fmt.name}: FMT length {fmt.length} does not match its codes {fmt.codes!r}")
    return np.frombuffer(b"".join(payloads), dtype=dt)


def column(fmt: DfFormat, rec: np.ndarray, name: str) -> npt.NDArray[np.float64]:
    """One numeric column, with the code's own multiplier (c, e, L...) applied."""
    i = fmt.columns.index(name)
    mult = _CODES[fmt.codes[i]][1]
    v = np.asarray(rec[name], np.float64)
    return v * mult if mult is not None else v


# ---------------------------------------------------------------------------- file level


def _variant(s: DfScan, base: str, instance: int) -> tuple[str, int | None] | None:
    """(message name, I value or None) holding instance ``instance`` of ``base``."""
    if s.counts.get(base, 0) and base in s.instances:
        return (base, instance) if s.instances[base].get(instance, 0) else None
    if instance == 0 and s.counts.get(base, 0):
        return base, None
    legacy = f"{base}{instance + 1}"  # IMU2, IMU3 in logs without an I column
    if instance > 0 and s.counts.get(legacy, 0):
        return legacy, None
    return None


def _pick(s: DfScan, source: str, message: str | None, instance: int) -> tuple[str, int | None]:
    have = (f"{m}[{i}]" for m in GYRO_MESSAGES for i, n in s.instances.get(m, {}).items() if n)
    return pick_gyro(source, s, "DataFlash gyro message", GYRO_MESSAGES, message, instance,
                     lambda m: _variant(s, m, instance), have, "messages")


def _select(fmt: DfFormat, rec: np.ndarray, inst: int | None) -> np.ndarray:
    if inst is None or "I" not in fmt.columns:
        return rec
    return rec[rec["I"] == inst]


def _xyz(fmt: DfFormat, payloads: list[bytes], inst: int | None, prefix: str
         ) -> tuple[np.ndarray, npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """(records, time us, (n, 3) columns ``prefix`` X, Y, Z) of one message's payloads, of
    instance ``inst`` (None: all); the time is ``SampleUS`` where the message has it, else
    ``TimeUS``.  ValueError or KeyError for a layout or column the message lacks."""
    rec = _select(fmt, records(fmt, payloads), inst)
    t_us = np.asarray(rec["SampleUS" if "SampleUS" in fmt.columns else "TimeUS"], np.int64)
    return rec, t_us, np.column_stack([column(fmt, rec, prefix + c) for c in "XYZ"])


def load_dataflash(path: str | Path, message: str | None = None, instance: int = 0,
                   policy: TruncationPolicy = TruncationPolicy.ERROR, gap_factor: float = 2.0,
                   with_accel: bool = False) -> LoadedGyro:
    """The gyro samples of a DataFlash log (see the module docstring) and, with
    ``with_accel``, its accelerometer samples.  ``message``: ``IMU`` / ``GYR`` or None (the
    preferred one present).  Raises :class:`InputError` for a missing, cut (policy
    ``ERROR``) or non-DataFlash file, and for one with no gyro samples, naming what it holds."""
    p = Path(path)
    source = str(path)
    if not p.is_file():
        raise InputError(source, "no such file")
    s = scan_file(p, scan, "DataFlash log", policy)
    name, inst = _pick(s, source, message, instance)
    accel_name = ""
    if with_accel:
        accel_name = name if name.startswith("IMU") else "ACC"
        if not s.counts.get(accel_name, 0):
            accel_name = ""
    with open(p, "rb") as f:
        got = collect(f, {name} | ({accel_name} if accel_name else set()))
    fmt = s.by_name(name)
    assert fmt is not None
    try:
        rec, t_us, rate = _xyz(fmt, got[name], inst, "Gyr")
        factors = [s.field_factor(name, c) for c in ("GyrX", "GyrY", "GyrZ")]  # FMTU: rad/s or deg/s
        rate = rate * np.array([1.0 if k is None else k for k in factors])
    except (ValueError, KeyError) as e:
        raise InputError(source, f"{name}: {e}") from None
    temp = column(fmt, rec, "T") if "T" in fmt.columns else None
    block = SampleBlock.build(t_us, rate, temp, flags=gap_flags(t_us, gap_factor))
    acc_t: npt.NDArray[np.int64] | None = None
    acc: npt.NDArray[np.float64] | None = None
    if accel_name:
        afmt = s.by_name(accel_name)
        assert afmt is not None
        try:
            _, acc_t, acc = _xyz(afmt, got[accel_name], inst, "Acc")
        except (ValueError, KeyError):
            acc_t, acc, accel_name = None, None, ""
    notes = truncation_notes(s)
    if s.counters.bad_bytes:
        notes.append(f"{s.counters.bad_bytes} corrupt bytes skipped")
    return LoadedGyro(block, f"{name}[{instance}]", (f"{name}.GyrX", f"{name}.GyrY", f"{name}.GyrZ"), acc_t, acc,
                      accel_name, dataclasses.asdict(s.counters), tuple(notes))
