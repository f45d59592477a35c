"""MAVLink telemetry logs (``.tlog``): the selected IMU message as SampleBlocks.

A tlog is a sequence of (8-byte big-endian UNIX time in us, MAVLink frame) records, as
QGroundControl and MAVProxy write them; pymavlink's ``mavlogfile`` reads it.  The samples'
time is the *sensor* time in the message (RAW_IMU ``time_usec``, SCALED_IMU ``time_boot_ms``),
never the log's wall-clock stamps.  Decoding and units are those of
:mod:`gyrod.drivers.mavlink_in` (RAW_IMU in mrad/s by default, as ArduPilot sends it), and
so is the selection: message, instance (SCALED_IMU / 2 / 3 = 0 / 1 / 2; RAW_IMU and
HIGHRES_IMU by their ``id``), sender system and component.

With no source given, the message is chosen from what the log holds (:func:`choose_source`):
RAW_IMU, else SCALED_IMU of the instance, else HIGHRES_IMU; that costs one extra pass.

Accelerometer (``collect_accel``): the same message's ``xacc..zacc`` in m/s^2 (RAW_IMU and
SCALED_IMU in mG as ArduPilot sends them, HIGHRES_IMU in m/s^2 where ``fields_updated``
says so); none for RAW_IMU in raw counts (their scale is unknown).

Corrupt frames (CRC errors, unknown ids) are counted in ``counters.bad_data``; they never stop
the reader.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gyrod.drivers.mavlink_in import (
    ImuMessage,
    ImuSource,
    MavlinkCounters,
    MessageSorter,
    RawImuUnits,
    message_time_us,
)
from gyrod.errors import InputError
from gyrod.mavlink import dialect as mav
from gyrod.samples import SampleBlock

from .units import G0_M_S2

_IMU_TYPES = ("RAW_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "HIGHRES_IMU")
_ACC_BITS = (0x1, 0x2, 0x4)


@dataclass
class TlogScan:
    """What a tlog holds: message counts by type, IMU messages by (type, instance, system,
    component), corrupt frames."""

    types: Counter[str] = field(default_factory=Counter)
    imu: Counter[tuple[str, int, int, int]] = field(default_factory=Counter)
    bad_data: int = 0

    def describe(self, limit: int = 6) -> str:
        if not self.types:
            return "no MAVLink message"
        shown = ", ".join(f"{t} {n}" for t, n in self.types.most_common(limit))
        more = f" and {len(self.types) - limit} more types" if len(self.types) > limit else ""
        return f"messages {shown}{more}"

    def count(self, source: ImuSource) -> int:
        """IMU messages that ``source`` selects."""
        return sum(n for key, n in self.imu.items() if source.selects(*key))


def _open(path: Path) -> Any:
    try:
        return mav.mavutil.mavlink_connection(str(path), robust_parsing=True)
    except OSError as e:
        raise InputError(str(path), f"cannot read: {e.strerror or e}") from None


def scan_tlog(path: str | Path) -> TlogScan:
    """One pass over a tlog: see :class:`TlogScan`."""
    p = Path(path)
    if not p.is_file():
        raise InputError(str(path), "no such file")
    s = TlogScan()
    conn = _open(p)
    try:
        while (msg := conn.recv_msg()) is not None:
            t = msg.get_type()
            if t == "BAD_DATA":
                s.bad_data += 1
                continue
            s.types[t] += 1
            if t in _IMU_TYPES:
                inst = int(getattr(msg, "id", 0)) if t in ("RAW_IMU", "HIGHRES_IMU") else 0
                s.imu[(t, inst, msg.get_srcSystem(), msg.get_srcComponent())] += 1
    finally:
        conn.close()
    return s


def choose_source(s: TlogScan, source: str, message: ImuMessage | None = None, instance: int = 0,
                  system_id: int | None = None, component_id: int | None = None,
                  raw_units: RawImuUnits = RawImuUnits.MRAD_S,
                  counts_to_rad_s: float | None = None) -> ImuSource:
    """The :class:`ImuSource` to read: ``message`` if given, else the first of RAW_IMU,
    SCALED_IMU, HIGHRES_IMU with samples for ``instance`` and the sender.  Raises
    :class:`InputError` naming what the log holds when nothing matches."""
    kinds = [message] if message is not None else list(ImuMessage)
    for kind in kinds:
        if kind is ImuMessage.SCALED_IMU and not 0 <= instance <= 2:
            continue
        src = ImuSource(kind, instance, system_id, component_id, raw_units, counts_to_rad_s)
        if s.count(src):
            return src
    have = sorted({f"{t} id {i} from {sy}/{co}" if t in ("RAW_IMU", "HIGHRES_IMU") else f"{t} from {sy}/{co}"
                   for (t, i, sy, co) in s.imu})
    sender = ""
    if system_id is not None or component_id is not None:
        sender = f" from system {system_id if system_id is not None else 'any'} / component " \
                 f"{component_id if component_id is not None else 'any'}"
    want = " or ".join(k.value for k in kinds)
    if have:
        raise InputError(source, f"no gyro data in {want} instance {instance}{sender}; "
                                 f"the log has {', '.join(have)}")
    raise InputError(source, f"no gyro data: no RAW_IMU, SCALED_IMU or HIGHRES_IMU message; found "
                             f"{s.describe()} ({s.bad_data} corrupt frames)")


def accel_of(msg: Any, source: ImuSource) -> tuple[float, float, float] | None:
    """The accelerometer of a message ``source`` selects, m/s^2 (NaN for an axis HIGHRES_IMU
    marks not updated); None for RAW_IMU in raw counts."""
    if source.message is ImuMessage.RAW_IMU and source.raw_units is RawImuUnits.COUNTS:
        return None
    k = 1.0 if source.message is ImuMessage.HIGHRES_IMU else G0_M_S2 * 1e-3
    a = [float(msg.xacc) * k, float(msg.yacc) * k, float(msg.zacc) * k]
    if source.message is ImuMessage.HIGHRES_IMU:
        upd = int(msg.fields_updated)
        a = [v if upd & bit else math.nan for v, bit in zip(a, _ACC_BITS, strict=True)]
    return a[0], a[1], a[2]


class TlogReader:
    """Iterate a tlog as blocks of at most ``block_size`` samples of ``source`` (None: chosen
    from the log's content by :func:`choose_source`, which reads the file once first).

    ``counters`` fills in as the file is read (complete once iteration ends); with
    ``collect_accel`` the selected message's accelerometer goes to ``accel_t_us`` /
    ``accel_m_s2`` (lists, m/s^2).
    """

    def __init__(self, path: str | Path, source: ImuSource | None = None,
                 block_size: int = 256, collect_accel: bool = False) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(str(path), "no such file")
        if source is None:
            source = choose_source(scan_tlog(self.path), str(path))
        self.source = source
        self.block_size = max(1, int(block_size))
        self.counters = MavlinkCounters()
        self.collect_accel = collect_accel
        self.accel_t_us: list[int] = []
        self.accel_m_s2: list[tuple[float, float, float]] = []

    def _accel(self, msg: Any) -> None:
        t_us = message_time_us(msg, self.source)
        if t_us is None:
            return
        a = accel_of(msg, self.source)
        if a is not None:
            self.accel_t_us.append(t_us)
            self.accel_m_s2.append(a)

    def __iter__(self) -> Iterator[SampleBlock]:
        conn = _open(self.path)
        sorter = MessageSorter(self.source, self.counters)
        try:
            while True:
                msg = conn.recv_msg()
                if msg is None:
                    break
                sorter.add(msg)
                if self.collect_accel:
                    self._accel(msg)
                if len(sorter.t) >= self.block_size:
                    yield sorter.take_block()
            last = sorter.take_block()
            if len(last):
                yield last
        finally:
            conn.close()


def read_tlog(path: str | Path, source: ImuSource | None = None,
              block_size: int = 256) -> Iterator[SampleBlock]:
    """Blocks of the selected IMU message from a tlog (see :class:`TlogReader`)."""
    return iter(TlogReader(path, source, block_size))


def imu_instances(s: TlogScan, source: str, want: tuple[int, ...] | None = None, system_id: int | None = None,
                  component_id: int | None = None, raw_units: RawImuUnits = RawImuUnits.MRAD_S,
                  counts_to_rad_s: float | None = None) -> list[tuple[int, ImuSource]]:
    """(instance, source) of the IMU instances a tlog holds, as ArduPilot numbers them: instance 0 RAW_IMU (else
    SCALED_IMU), 1 SCALED_IMU2, 2 SCALED_IMU3; a log without those, HIGHRES_IMU by its ``id``
    (in id order).  ``want``: those instances only (None: every one).  :class:`InputError`
    naming what the log holds when one asked for is absent or the log has none."""
    kw: dict[str, Any] = {"system_id": system_id, "component_id": component_id, "raw_units": raw_units,
                          "counts_to_rad_s": counts_to_rad_s}
    found: dict[int, ImuSource] = {}
    first = [ImuSource(ImuMessage.RAW_IMU, 0, **kw), ImuSource(ImuMessage.SCALED_IMU, 0, **kw)]
    for cand in first:
        if s.count(cand):
            found[0] = cand
            break
    for inst in (1, 2):
        cand = ImuSource(ImuMessage.SCALED_IMU, inst, **kw)
        if s.count(cand):
            found[inst] = cand
    if not found:
        ids = sorted({i for (t, i, _, _) in s.imu if t == "HIGHRES_IMU"})
        for i in ids:
            cand = ImuSource(ImuMessage.HIGHRES_IMU, i, **kw)
            if s.count(cand):
                found[i] = cand
    if not found:
        raise InputError(source, f"no gyro data: no RAW_IMU, SCALED_IMU/2/3 or HIGHRES_IMU message; found "
                                 f"{s.describe()} ({s.bad_data} corrupt frames)")
    if want is None:
        return [(i, found[i]) for i in sorted(found)]
    missing = [i for i in want if i not in found]
    if missing:
        raise InputError(source, f"no IMU instance {', '.join(map(str, missing))}; the log has instances "
                                 f"{', '.join(map(str, sorted(found)))} (try --imus all)")
    return [(i, found[i]) for i in want]


class TlogMultiReader:
    """A tlog's IMU instances (``sources``, e.g. from :func:`imu_instances`) as lists of
    blocks, one per instance, each list covering about ``block_size`` samples in all; every
    instance decoded as :class:`TlogReader` decodes one."""

    def __init__(self, path: str | Path, sources: list[ImuSource], block_size: int = 256) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(str(path), "no such file")
        self.sources = list(sources)
        self.block_size = max(1, int(block_size))
        self.counters = MavlinkCounters()

    def __iter__(self) -> Iterator[list[SampleBlock]]:
        from gyrod.drivers.mavlink_in import MultiSorter  # noqa: PLC0415

        conn = _open(self.path)
        sorter = MultiSorter(self.sources, self.counters)
        try:
            while (msg := conn.recv_msg()) is not None:
                sorter.add(msg)
                if sorter.pending >= self.block_size:
                    yield sorter.take_blocks()
            if sorter.pending:
                yield sorter.take_blocks()
        finally:
            conn.close()
