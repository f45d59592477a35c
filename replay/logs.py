"""The one log-reading layer every command uses: a path in, gyro samples out.

``analyze``, ``compare``, ``evaluate --noise``, ``emulate`` and the daemon's ``--replay`` all
read logs through here, so that each reads every log type the same way:

* :func:`sniff` (:mod:`gyrod.replay.sniff`) recognises the type from the content;
* :func:`load_log` reads a whole log into a :class:`GyroLog` (the analysis commands);
* :func:`open_blocks` yields it as :class:`~gyrod.samples.SampleBlock` s (replay, emulate);
* :func:`load_noise_dps` is what ``gyrod evaluate --noise`` needs.

Which gyro stream of a log is read is one :class:`LogSelect` for every type (message or
topic, instance, sender, truncation policy); its defaults pick the preferred stream the log
holds.  Every reader raises :class:`~gyrod.errors.InputError` (exit 2, one line naming the
file and what was found in it) for a file that is no log, is cut short, or holds no gyro data.

Types, and what each yields (rad/s, integer us of sensor time; details in each module):

=================  ==========================================================================
CSV (``.csv``,     :mod:`gyrod.replay.csvlog`: ``t_us``/``t_s``, ``gx_dps``/``gx_rad_s``...,
``.csv.gz``)       optional ``temp_c``, accelerometer ``ax_g``/``ax_m_s2``...
MAVLink tlog       :mod:`gyrod.replay.tlog`: RAW_IMU, SCALED_IMU/2/3, HIGHRES_IMU; instance,
                   sender; accelerometer from the same message
PX4 ULog           :mod:`gyrod.replay.ulog`: ``sensor_gyro`` (preferred) or ``sensor_combined``;
                   instance; accelerometer ``sensor_accel`` / ``sensor_combined``
DataFlash ``.BIN`` :mod:`gyrod.replay.dataflash`: ``IMU`` (preferred) or ``GYR``; instance;
                   temperature (IMU); accelerometer ``IMU`` / ``ACC``
ROS bags           :mod:`gyrod.replay.rosbag`: ROS 1 ``.bag``, ROS 2 bag directories, ``.db3``,
                   ``.mcap``: ``sensor_msgs/msg/Imu`` on ``topic`` (default: the first Imu
                   topic); time ``header.stamp`` or receive time; accelerometer from the same
                   message; a bag cut short is read up to the cut (said in ``notes``)
=================  ==========================================================================

Axes: a log may hold any non-empty subset of x, y, z (a CSV with ``gz_dps`` only; a board
with one or two gyros).  The record keeps three columns, an absent axis NaN throughout; which
axes are present is said explicitly: :attr:`GyroLog.axes` (names), :attr:`LogBlocks.axes`
(indices, what the daemon hands the pipeline).  An axis is present when the log has it and it
holds at least one finite rate (a CSV column empty throughout is absent; tlog blocks are
streamed, so a tlog's axes are those selected).  :attr:`LogSelect.axes` (``--axes x``,
``--axes xz``) uses only the axes named, for logs whose messages always carry three (tlog,
ULog, DataFlash) as for CSV; naming an axis the log does not have is an :class:`InputError`.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.errors import InputError
from gyrod.samples import (
    ALL_AXES,
    AXES,
    DEG_PER_RAD,
    SampleBlock,
    SampleFlag,
    axes_name,
    check_axes,
)
from gyrod.timing import Timing, TimingKind, estimate_timing, rate_hz

from .binstream import LoadedGyro, TruncationPolicy, gap_flags
from .rosbag import BagTime
from .sniff import LogKind, sniff

log = logging.getLogger("gyrod")

#: fewest samples a log needs for analysis: a depth-4 wavelet decomposition and an AR(2) fit
MIN_SAMPLES = 64
DEFAULT_BLOCK_SIZE = 256

#: the message or topic names each log type accepts in :attr:`LogSelect.message`
MESSAGES = {
    LogKind.TLOG: ("RAW_IMU", "SCALED_IMU", "HIGHRES_IMU"),
    LogKind.ULOG: ("sensor_gyro", "sensor_combined"),
    LogKind.DATAFLASH: ("IMU", "GYR"),
    LogKind.CSV: (),
    LogKind.ROS1: (),
    LogKind.ROS2: (),
    LogKind.MCAP: (),
}
#: the reader container of each bag kind (:func:`gyrod.replay.rosbag.read_bag`)
BAG_CONTAINERS = {LogKind.ROS1: "ros1", LogKind.ROS2: "rosbag2", LogKind.MCAP: "mcap"}


class RawUnits(enum.Enum):
    """Units of a tlog's RAW_IMU gyro fields (as :class:`gyrod.drivers.mavlink_in.RawImuUnits`)."""

    MRAD_S = "mrad_s"
    COUNTS = "counts"


@dataclass(frozen=True, slots=True)
class LogSelect:
    """Which gyro stream of a log to read.

    ``message``   tlog: RAW_IMU / SCALED_IMU / HIGHRES_IMU; ULog: sensor_gyro /
                  sensor_combined; DataFlash: IMU / GYR; None (default): the first of those
                  the log holds for ``instance``.  CSV logs hold one stream: must be None.
    ``instance``  IMU instance, 0-based (tlog SCALED_IMU/2/3 = 0/1/2, RAW_IMU and HIGHRES_IMU
                  their ``id``; ULog multi-instance; DataFlash ``I``).
    ``system_id``, ``component_id``  tlog only: the sender (None = any).
    ``raw_units``, ``counts_to_rad_s``  tlog RAW_IMU only (ArduPilot sends mrad/s).
    ``truncated`` what to do with a ULog or DataFlash log cut inside a record.
    ``axes``      the gyro axes to use (ascending indices, e.g. (0,) = x); None: every axis
                  the log has.  Naming an axis the log lacks is an InputError.
    ``topic``     ROS bags only: the ``sensor_msgs/msg/Imu`` topic (None: the first the bag has).
    ``bag_time``  ROS bags only: ``header`` (``header.stamp``, default) or ``receive`` (the
                  bag's receive time).
    """

    message: str | None = None
    instance: int = 0
    system_id: int | None = None
    component_id: int | None = None
    raw_units: RawUnits = RawUnits.MRAD_S
    counts_to_rad_s: float | None = None
    truncated: TruncationPolicy = TruncationPolicy.ERROR
    axes: tuple[int, ...] | None = None
    topic: str | None = None
    bag_time: BagTime = BagTime.HEADER

    def check(self, kind: LogKind, source: str) -> None:
        """InputError for a choice that does not apply to a log of ``kind``."""
        if self.axes is not None:
            try:
                check_axes(self.axes)
            except ValueError as e:
                raise InputError(source, str(e)) from None
        if kind.is_bag:
            if self.message is not None or self.instance != 0:
                raise InputError(source, f"a {kind.value} has Imu topics, no message or instance to choose "
                                         "(choose a topic with --topic)")
        elif self.topic is not None:
            raise InputError(source, f"a {kind.value} log has no topics (--topic is for ROS bags)")
        if kind is LogKind.CSV:
            if self.message is not None or self.instance != 0:
                raise InputError(source, "a CSV log holds one gyro stream: no message or instance to choose")
            return
        if self.message is not None and self.message not in MESSAGES[kind]:
            raise InputError(source, f"{kind.value} logs have no gyro message {self.message!r} "
                                     f"(want {' or '.join(MESSAGES[kind])})")
        if kind is not LogKind.TLOG and (self.system_id is not None or self.component_id is not None):
            raise InputError(source, f"{kind.value} logs have no MAVLink senders to choose from")
        if self.instance < 0:
            raise InputError(source, f"instance must be 0 or more, got {self.instance}")


@dataclass(frozen=True)
class AccelSeries:
    """Accelerometer samples of a log: time (us), acceleration (n, 3) in m/s^2, rate (Hz)."""

    t_us: npt.NDArray[np.int64]
    accel_m_s2: npt.NDArray[np.float64]
    rate_hz: float
    stream: str


@dataclass(frozen=True)
class GyroLog:
    """A whole log's gyro samples and what they are.

    ``stream``         what was read, e.g. ``sensor_combined[0]``, ``IMU[0]``,
                       ``RAW_IMU id 0 (mrad/s)``, ``gx_dps,gy_dps,gz_dps``.
    ``samples``        the samples in file order (out-of-order ones removed, see ``notes``).
    ``rate_hz``        the sample rate (``timing.rate_hz``: the median interval's for device
                       timestamps, the count clock's for host arrival timestamps).
    ``timing``         the time column's timing (:func:`gyrod.timing.estimate_timing`).
    ``axes``           the axes present (names, a non-empty subset of ``x y z``): selected
                       (:attr:`LogSelect.axes`) and holding any finite rate; the others are
                       NaN throughout.
    ``rate_columns``   each axis's name in the log, for messages (``""`` for an absent axis).
    ``accel``          the accelerometer, when the log has one and it was asked for.
    ``accel_note``     where the accelerometer came from, or why there is none.
    ``counters``       the reader's counts (messages, corrupt frames, dropouts...).
    ``notes``          things a user should know (samples dropped, gaps).
    ``topic``          the Imu topic read, for a ROS bag (``""`` otherwise).
    """

    source: str
    kind: LogKind
    stream: str
    samples: SampleBlock
    rate_hz: float
    axes: tuple[str, ...]
    rate_columns: tuple[str, str, str]
    accel: AccelSeries | None = None
    accel_note: str = ""
    counters: dict[str, int] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    topic: str = ""
    timing: Timing | None = None

    def where(self, index: int) -> tuple[str, int | None]:
        """(problem suffix, line) locating sample ``index``: a CSV line number, else the
        sample number."""
        if self.kind is LogKind.CSV:
            return "", index + 2
        return f" at sample {index}", None

    @property
    def axis_indices(self) -> tuple[int, ...]:
        """:attr:`axes` as indices (0 = x)."""
        return tuple(AXES.index(a) for a in self.axes)

    def axis_rad_s(self, axis: int) -> npt.NDArray[np.float64]:
        """One axis's rate in rad/s; :class:`InputError` for an axis the log does not have,
        or at its first NaN or inf."""
        if AXES[axis] not in self.axes:
            raise InputError(self.source, f"no {AXES[axis]} gyro (the log's gyro axes: {', '.join(self.axes)})")
        col = self.samples.rate_rad_s[:, axis]
        finite = np.isfinite(col)
        if not finite.all():
            bad = int(np.flatnonzero(~finite)[0])
            at, line = self.where(bad)
            raise InputError(self.source, f"{self.rate_columns[axis]} is not finite (NaN or inf){at}", line)
        return np.asarray(col, np.float64)

    def axis_dps(self, axis: int) -> npt.NDArray[np.float64]:
        """One axis's rate in deg/s (see :meth:`axis_rad_s`)."""
        return self.axis_rad_s(axis) * DEG_PER_RAD


# ---------------------------------------------------------------------------- readers


def _tlog_source(sel: LogSelect) -> dict[str, Any]:
    from gyrod.drivers.mavlink_in import RawImuUnits  # noqa: PLC0415

    return {"instance": sel.instance, "system_id": sel.system_id, "component_id": sel.component_id,
            "raw_units": RawImuUnits(sel.raw_units.value), "counts_to_rad_s": sel.counts_to_rad_s}


def _select_axes(block: SampleBlock, sel: LogSelect, source: str, stream: str) -> tuple[SampleBlock, tuple[int, ...]]:
    """The block with only the present axes (selected, and holding a finite rate) and those
    axes; InputError for a selected axis with no data, or for no gyro data at all."""
    have = tuple(a for a in ALL_AXES if np.isfinite(block.rate_rad_s[:, a]).any())
    if sel.axes is not None:
        missing = [AXES[a] for a in sel.axes if a not in have]
        if missing:
            has = f"it has {axes_name(have)}" if have else "it has no finite gyro rate"
            raise InputError(source, f"no {' or '.join(missing)} gyro data in {stream} ({has})")
        have = check_axes(sel.axes)
    if not have:
        raise InputError(source, f"no gyro data in {stream}: every rate is NaN or inf")
    return block.with_axes(have), have


def _tlog_reader(path: Path, sel: LogSelect, block_size: int, collect_accel: bool) -> Any:
    from gyrod.drivers.mavlink_in import ImuMessage, ImuSource  # noqa: PLC0415 (pymavlink only for tlogs)
    from gyrod.errors import ConfigError  # noqa: PLC0415

    from .tlog import TlogReader, choose_source, scan_tlog  # noqa: PLC0415

    try:
        message = None if sel.message is None else ImuMessage(sel.message)
        ImuSource(message or ImuMessage.RAW_IMU, **_tlog_source(sel))  # ConfigError for a bad choice
        # one pass to choose (or, for a named message, to check that the log has it)
        src = choose_source(scan_tlog(path), str(path), message, **_tlog_source(sel))
    except ConfigError as e:
        raise InputError(str(path), str(e)) from None
    return TlogReader(path, dataclasses.replace(src, axes=sel.axes or ALL_AXES), block_size, collect_accel)


def _load_binary(kind: LogKind, p: Path, sel: LogSelect, with_accel: bool = False) -> LoadedGyro:
    """A ULog or DataFlash log's gyro stream (and accelerometer), read whole."""
    if kind is LogKind.ULOG:
        from .ulog import load_ulog  # noqa: PLC0415

        return load_ulog(p, sel.message, sel.instance, sel.truncated, with_accel=with_accel)
    from .dataflash import load_dataflash  # noqa: PLC0415

    return load_dataflash(p, sel.message, sel.instance, sel.truncated, with_accel=with_accel)


def _load_bag(kind: LogKind, p: Path, sel: LogSelect, with_accel: bool = False) -> LoadedGyro:
    """A ROS bag's Imu topic (``sel.topic``, default the first), read whole: what could be
    read of a bag cut short or corrupt part way (logged, and said in ``notes``)."""
    from .rosbag import IMU_TYPE, read_bag  # noqa: PLC0415

    bag = read_bag(p, BAG_CONTAINERS[kind])
    topic = bag.choose(sel.topic)
    s = bag.stream(topic, sel.bag_time)
    notes: list[str] = []
    if bag.stopped:
        notes.append(f"the bag stopped at {bag.stopped}: read the {s.t_us.shape[0]} {topic} messages before it")
        log.warning("%s: %s", p, notes[-1])
    imu = bag.imu_topics
    if len(imu) > 1 and sel.topic is None:
        notes.append(f"{len(imu)} Imu topics ({', '.join(imu)}): read {topic} (choose one with --topic)")
    if s.undecodable:
        notes.append(f"{s.undecodable} {topic} messages that do not decode as {IMU_TYPE} skipped")
    if s.stamps_not_advancing:
        notes.append(f"{s.stamps_not_advancing} {topic} time stamps ({s.time.value}) that go backwards or repeat")
    if s.t_us.shape[0] == 0:
        raise InputError(str(p), f"no {IMU_TYPE} message on {topic} could be decoded"
                                 + (f" before {bag.stopped}" if bag.stopped else ""))
    block = SampleBlock.build(s.t_us, s.rate_rad_s, flags=gap_flags(s.t_us))
    stamp = "header.stamp" if s.time is BagTime.HEADER else "receive time"
    counters = {"messages": sum(t.messages for t in bag.topics), "imu_messages": int(s.t_us.shape[0]),
                "undecodable": s.undecodable, "stamps_not_advancing": s.stamps_not_advancing}
    names = (f"{topic}.angular_velocity.x", f"{topic}.angular_velocity.y", f"{topic}.angular_velocity.z")
    has_accel = bool(np.isfinite(s.accel_m_s2).any() and np.nanmax(np.abs(s.accel_m_s2)) > 0)
    accel_t = s.t_us if with_accel and has_accel else None
    accel = s.accel_m_s2 if with_accel and has_accel else None
    return LoadedGyro(block, f"{topic} ({stamp})", names, accel_t, accel, f"{topic} linear_acceleration",
                      counters, tuple(notes))


def _load_block(kind: LogKind, p: Path, sel: LogSelect) -> SampleBlock:
    """The gyro samples of a CSV, ULog, DataFlash log or ROS bag as one block, as recorded."""
    if kind.is_bag:
        return _load_bag(kind, p, sel).samples
    if kind is LogKind.CSV:
        from .csvlog import load_csv_log  # noqa: PLC0415

        return load_csv_log(p, strict=False, explicit_axes=sel.axes is not None).samples
    return _load_binary(kind, p, sel).samples


def _accel_series(t: npt.NDArray[np.int64] | None, a: npt.NDArray[np.float64] | None,
                  stream: str) -> AccelSeries | None:
    if t is None or a is None or t.shape[0] < 2:
        return None
    keep: npt.NDArray[np.bool_] = np.asarray(np.isfinite(a).all(axis=1))
    keep[1:] &= t[1:] > np.maximum.accumulate(t)[:-1]
    t, a = t[keep], a[keep]
    try:
        return AccelSeries(t, a, rate_hz(t), stream)
    except ValueError:
        return None


def _drop_out_of_order(block: SampleBlock) -> tuple[SampleBlock, int]:
    """Remove samples whose time is not after every time before them (or flagged so)."""
    t = block.t_us
    keep: npt.NDArray[np.bool_] = np.asarray((block.flags & np.uint32(SampleFlag.OUT_OF_ORDER)) == 0)
    if t.shape[0] >= 2:
        keep[1:] &= t[1:] > np.maximum.accumulate(t)[:-1]
    if keep.all():
        return block, 0
    idx = np.flatnonzero(keep)
    out = SampleBlock(block.t_us[idx], block.rate_rad_s[idx], block.temp_c[idx], block.seq[idx],
                      block.flags[idx])
    return out, int(t.shape[0] - idx.size)


def load_log(path: str | Path, select: LogSelect | None = None, *, with_accel: bool = False,
             min_samples: int = MIN_SAMPLES) -> GyroLog:
    """Read the gyro stream ``select`` picks from the log at ``path`` (type from its content).

    Samples whose time does not advance are removed (counted in ``notes``); NaN rates are
    kept (``NOT_FINITE``) for the caller to refuse per axis (:meth:`GyroLog.axis_rad_s`).
    Raises :class:`InputError` for a file that is missing, no log, cut short (policy
    ``ERROR``), holds no gyro data or fewer than ``min_samples`` samples.
    """
    sel = select or LogSelect()
    source = str(path)
    p = Path(path)
    kind = sniff(p)
    sel.check(kind, source)
    accel_t: npt.NDArray[np.int64] | None = None
    accel: npt.NDArray[np.float64] | None = None
    accel_stream = ""
    notes: list[str] = []
    counters: dict[str, int]
    if kind is LogKind.CSV:
        from .csvlog import load_csv_log  # noqa: PLC0415

        c = load_csv_log(p, strict=False, explicit_axes=sel.axes is not None)
        block, stream, names = c.samples, ",".join(n for n in c.rate_columns if n), c.rate_columns
        counters = {"rows": len(block)}
        if c.accel_m_s2 is not None:
            accel_t, accel, accel_stream = c.samples.t_us, c.accel_m_s2, "accelerometer columns"
    elif kind is LogKind.TLOG:
        reader = _tlog_reader(p, sel, 4096, with_accel)
        block = SampleBlock.concat(list(reader))
        src = reader.source
        unit = "rad/s" if src.type_name == "HIGHRES_IMU" else (
            "raw counts" if sel.raw_units is RawUnits.COUNTS and src.type_name == "RAW_IMU" else "mrad/s")
        inst = "" if src.type_name.startswith("SCALED") else f" id {src.instance}"
        stream = f"{src.type_name}{inst} ({unit})"
        names = (f"{src.type_name}.xgyro", f"{src.type_name}.ygyro", f"{src.type_name}.zgyro")
        counters = dataclasses.asdict(reader.counters)
        if reader.accel_t_us:
            accel_t = np.array(reader.accel_t_us, np.int64)
            accel = np.array(reader.accel_m_s2, np.float64)
            accel_stream = f"{src.type_name} xacc..zacc"
        if reader.counters.bad_data:
            notes.append(f"{reader.counters.bad_data} corrupt MAVLink frames skipped")
    else:  # ULog, DataFlash, ROS bags
        g = _load_bag(kind, p, sel, with_accel) if kind.is_bag else _load_binary(kind, p, sel, with_accel)
        block, stream, names, counters = g.samples, g.stream, g.rate_columns, g.counters
        accel_t, accel, accel_stream = g.accel_t_us, g.accel_m_s2, g.accel_stream
        notes.extend(g.notes)
    block, dropped = _drop_out_of_order(block)
    if dropped:
        notes.append(f"{dropped} samples whose time did not advance removed")
    if len(block) < min_samples:
        raise InputError(source, f"only {len(block)} gyro samples in {stream}; at least {min_samples} are needed")
    try:
        timing = estimate_timing(block.t_us)
    except ValueError as e:
        raise InputError(source, f"{stream}: {e}") from None
    if timing.kind is TimingKind.ARRIVAL:
        notes.append(f"timing: {timing.describe()}")
    gaps = int(np.count_nonzero(block.flags & np.uint32(SampleFlag.GAP_BEFORE)))
    if gaps:
        notes.append(f"{gaps} gap{'s' if gaps > 1 else ''} in the sample times (analysed as if contiguous)")
    block, present = _select_axes(block, sel, source, "the log" if kind is LogKind.CSV else stream)
    axes = tuple(AXES[a] for a in present)
    names = tuple(n if a in present else "" for a, n in enumerate(names))  # type: ignore[assignment]
    acc = None
    accel_note = ""
    if with_accel:
        acc = _accel_series(accel_t, accel, accel_stream)
        accel_note = (f"accelerometer from {accel_stream}" if acc is not None
                      else f"the {kind.value} log has no accelerometer samples in {stream}"
                      if kind is not LogKind.CSV else "the CSV log has no accelerometer columns "
                      "(ax_g, ax_mg or ax_m_s2)")
    topic = stream.rsplit(" (", 1)[0] if kind.is_bag else ""  # _load_bag names the stream "TOPIC (time)"
    return GyroLog(source, kind, stream, block, timing.rate_hz, axes, (names[0], names[1], names[2]),
                   acc, accel_note, counters, tuple(notes), topic, timing)


class LogBlocks(Iterator[SampleBlock]):
    """The blocks of a log (an iterator) and ``axes``, the gyro axes they carry (ascending
    indices; the other columns NaN throughout): what a replay hands the pipeline."""

    def __init__(self, blocks: Iterator[SampleBlock], axes: tuple[int, ...]) -> None:
        self._blocks = blocks
        self.axes = axes

    def __iter__(self) -> LogBlocks:
        return self

    def __next__(self) -> SampleBlock:
        return next(self._blocks)


def open_blocks(path: str | Path, select: LogSelect | None = None,
                block_size: int = DEFAULT_BLOCK_SIZE) -> LogBlocks:
    """The gyro samples of a log as blocks of at most ``block_size``, in file order, as a
    replay delivers them (out-of-order and non-finite samples kept, flagged, for the
    daemon to count and drop), with the axes they carry (:class:`LogBlocks`).

    The file is checked when this is called: :class:`InputError` for a missing file, one
    that is no log, is cut short (policy ``ERROR``), holds no gyro data or lacks an axis
    ``select`` names, before any block.
    """
    sel = select or LogSelect()
    source = str(path)
    p = Path(path)
    kind = sniff(p)
    sel.check(kind, source)
    step = max(1, int(block_size))
    if kind is LogKind.TLOG:
        return LogBlocks(iter(_tlog_reader(p, sel, step, False)), sel.axes or ALL_AXES)
    block, axes = _select_axes(_load_block(kind, p, sel), sel, source, "the log")
    return LogBlocks((block.slice(i, i + step) for i in range(0, len(block), step)), axes)


def load_noise_dps(path: str | Path, select: LogSelect | None = None) -> tuple[npt.NDArray[np.float64], float, str]:
    """What ``gyrod evaluate --noise`` needs: the (n, 3) gyro record in deg/s, its sample
    rate in Hz and the source name.  An axis the log does not have (or ``select.axes`` leaves
    out) is NaN throughout; every present axis must be finite throughout (:class:`InputError`
    naming the first bad sample otherwise).  Which axes are present: the columns that are
    finite (``np.isfinite(rate).all(axis=0)``), or :func:`load_log`'s ``axes``."""
    log = load_log(path, select)
    rate = np.full((len(log.samples), 3), np.nan)
    for a in log.axis_indices:
        rate[:, a] = log.axis_dps(a)
    return rate, log.rate_hz, log.source


# ---------------------------------------------------------------------------- several instances

#: highest IMU instance looked for in a DataFlash or ULog log by :func:`load_instances`
MAX_INSTANCE = 7


def load_instances(path: str | Path, want: tuple[int, ...] | None = None,
                   select: LogSelect | None = None) -> list[tuple[int, GyroLog]]:
    """(instance, whole log) of several IMU instances of a DataFlash (``IMU`` / ``GYR`` ``I``)
    or ULog (``sensor_gyro`` multi-instance) log, each read exactly as :func:`load_log` reads
    one; ``want`` None: every instance 0..:data:`MAX_INSTANCE` the log holds, all of the
    message instance 0 (or the lowest) was read from.  :class:`InputError` naming what the log
    holds for an instance asked for that it lacks, or when it has none."""
    sel = select or LogSelect()
    kind = sniff(path)
    if kind not in (LogKind.DATAFLASH, LogKind.ULOG):
        raise InputError(str(path), f"several IMU instances are read from DataFlash, ULog and tlog logs, "
                                    f"not {kind.value} logs")
    got: list[tuple[int, GyroLog]] = []
    message = sel.message
    for i in (want if want is not None else range(MAX_INSTANCE + 1)):
        try:
            log = load_log(path, dataclasses.replace(sel, instance=i, message=message))
        except InputError:
            if want is not None:
                raise
            continue
        message = message or log.stream.split("[", 1)[0]
        got.append((i, log))
    if not got:
        raise InputError(str(path), "no gyro data in any IMU instance 0-7")
    return got


def instance_windows(blocks: list[SampleBlock], span_us: int = 100_000) -> Iterator[list[SampleBlock]]:
    """Several instances' whole records as lists of blocks, one per instance, each list
    covering the next ``span_us`` of sensor time (what a live link delivers in that time)."""
    starts = [int(b.t_us[0]) for b in blocks if len(b)]
    ends = [int(b.t_us[-1]) for b in blocks if len(b)]
    if not starts:
        return
    t = min(starts)
    idx = [0] * len(blocks)
    while t <= max(ends):
        t_next = t + span_us
        out = []
        for k, b in enumerate(blocks):
            j = int(np.searchsorted(b.t_us, t_next, side="left"))
            out.append(b.slice(idx[k], j))
            idx[k] = j
        yield out
        t = t_next
