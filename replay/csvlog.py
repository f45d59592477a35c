"""CSV gyro logs: the format ``gyrod simulate`` writes and ``--replay``/``analyze`` read.

Format: a header line, then one row per sample, comma separated.  Optional ``.gz``.  Lines
before the header that start with ``#`` (a logger's export notes) are skipped.

* a time column: ``t_us`` / ``timestamp_us`` (integer microseconds) or ``t_s`` (seconds);
* gyro columns whose names carry their unit: ``gx_dps gy_dps gz_dps`` (deg/s) or
  ``gx_rad_s gy_rad_s gz_rad_s`` (rad/s), for **any non-empty subset of the axes** (a
  single-axis gyro logs ``t_s,gz_dps``).  Units are converted, never guessed: a column
  named ``gx`` with no unit is an error, and so is a gyro-like column whose unit suffix is
  not one of these (``gy_dsp``): refused with the columns found, unless the caller names the
  axes to use (``--axes``).  An axis is present when its column is there and
  holds at least one number: a column that is empty (or ``nan``) throughout, as the
  recorder writes for an axis the input did not measure, is an absent axis;
* optional ``temp_c``, ``seq``, ``flags``;
* optional accelerometer columns, also named with their unit: ``ax_g ay_g az_g`` (standard
  gravity, 9.80665 m/s^2), ``ax_mg``, or ``ax_m_s2`` (all three or none);
* any other column is ignored.

Rates are returned in rad/s, acceleration in m/s^2, time in integer microseconds; an absent
axis is NaN throughout (:attr:`CsvLog.axes` names the present ones).
"""

from __future__ import annotations

import gzip
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from gyrod.errors import InputError
from gyrod.samples import ALL_AXES, AXES, RAD_PER_DEG, SampleBlock
from gyrod.timing import Timing, estimate_timing

from .units import G0_M_S2

#: unit suffix of a gyro column -> factor to rad/s
RATE_UNITS = {"dps": RAD_PER_DEG, "rad_s": 1.0, "mrad_s": 1e-3}
#: unit suffix of an accelerometer column -> factor to m/s^2
ACCEL_UNITS = {"g": G0_M_S2, "mg": G0_M_S2 / 1000, "m_s2": 1.0}
TIME_COLUMNS = {"t_us": 1, "timestamp_us": 1, "time_us": 1, "t_s": 1_000_000}
#: fewest samples a log needs: a depth-4 wavelet decomposition and an AR(2) fit
MIN_SAMPLES = 64


@dataclass(frozen=True, slots=True)
class CsvLog:
    """A loaded log: the samples, the measured sample rate and where they came from.
    ``rate_columns``: each axis's column name, ``""`` for an absent axis; ``axes``: the
    present axes (indices, ascending)."""

    source: str
    samples: SampleBlock
    rate_hz: float
    rate_columns: tuple[str, str, str]
    #: (n, 3) acceleration in m/s^2 at the same times, when the log has accelerometer columns
    accel_m_s2: np.ndarray | None = None
    axes: tuple[int, ...] = ALL_AXES
    #: the time column's timing (:func:`gyrod.timing.estimate_timing`; ``rate_hz`` is its rate)
    timing: Timing | None = None


def _open_text(path: Path) -> io.TextIOBase:
    if path.suffix == ".gz":
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8")
    return open(path, encoding="utf-8", newline="")  # noqa: SIM115


def _map_columns(source: str, header: list[str], line: int = 1,
                 explicit_axes: bool = False) -> tuple[int, int, list[int], float, dict[str, int]]:
    """Column indexes: time, its scale, the gyro columns x, y, z (-1 for an axis with none),
    the rate factor to rad/s and the optional columns.  ``line``: the header's line number;
    ``explicit_axes``: the caller names the axes, so a gyro-like column of unknown unit is
    left out rather than refused."""
    names = [h.strip().lower() for h in header]
    time_idx, time_scale = -1, 0
    for name, scale in TIME_COLUMNS.items():
        if name in names:
            time_idx, time_scale = names.index(name), scale
            break
    if time_idx < 0:
        raise InputError(source, f"no time column (want one of {', '.join(TIME_COLUMNS)}; "
                                 f"columns found: {', '.join(h.strip() for h in header)})", line)
    rate_idx: list[int] = []
    factor = 0.0
    for axis in "xyz":
        found = [
            (i, RATE_UNITS[n[3:]]) for i, n in enumerate(names)
            if n.startswith(f"g{axis}_") and n[3:] in RATE_UNITS
        ]
        if not found:
            unitless = [n for n in names if n in (f"g{axis}", f"gyro_{axis}", f"{axis}gyro")]
            if unitless:
                raise InputError(source, f"gyro column '{unitless[0]}' names no unit "
                                         f"(rename it g{axis}_dps or g{axis}_rad_s)", line)
            unknown = [h.strip() for h, n in zip(header, names, strict=True) if n.startswith(f"g{axis}_")]
            if unknown and not explicit_axes:
                want = ", ".join(f"g{axis}_{u}" for u in RATE_UNITS)
                raise InputError(source, f"column '{unknown[0]}' looks like the {axis} gyro but its unit is not "
                                         f"one gyrod reads (want {want}; columns found: "
                                         f"{', '.join(h.strip() for h in header)}): rename it, or name the axes "
                                         "to use with --axes", line)
            rate_idx.append(-1)  # no gyro on this axis
            continue
        idx, f = found[0]
        if factor and f != factor:
            raise InputError(source, "gyro columns mix units", line)
        rate_idx.append(idx)
        factor = f
    if all(i < 0 for i in rate_idx):
        raise InputError(source, "no gyro column (want one or more of gx_dps, gy_dps, gz_dps, "
                                 "or gx_rad_s, gy_rad_s, gz_rad_s)", line)
    extra: dict[str, int] = {n: names.index(n) for n in ("temp_c", "seq", "flags") if n in names}
    for unit in ACCEL_UNITS:
        cols = [f"a{axis}_{unit}" for axis in "xyz"]
        if all(c in names for c in cols):
            for axis, c in zip("xyz", cols, strict=True):
                extra[f"accel_{axis}"] = names.index(c)
            extra["accel_unit_" + unit] = names.index(cols[0])
            break
    return time_idx, time_scale, rate_idx, factor, extra


def _first_bad_line(source: str, lines: list[str], ncols: int, first_line: int = 2) -> InputError:
    """Scan text rows (the first is line ``first_line``) to name the first row loadtxt refused."""
    for i, line in enumerate(lines, start=first_line):
        cells = line.strip().split(",")
        if not line.strip():
            continue
        if len(cells) < ncols:
            return InputError(source, f"expected {ncols} columns, found {len(cells)}", i)
        for c in cells:
            try:
                float(c)
            except ValueError:
                return InputError(source, f"not a number: {c!r}", i)
    return InputError(source, "could not parse the rows")


def _read_fast(p: Path, names: list[str], skip: int = 0) -> np.ndarray | None:
    """The selected columns as float64 (n, k) via pyarrow's C++ reader (NaN for 'nan'
    and empty cells), after ``skip`` comment lines; None when pyarrow refuses the file, so
    that the checked reader can name the offending line."""
    try:
        table = pacsv.read_csv(
            p, read_options=pacsv.ReadOptions(skip_rows=skip), convert_options=pacsv.ConvertOptions(
                include_columns=names, column_types=dict.fromkeys(names, pa.float64())))
    except (pa.ArrowInvalid, pa.ArrowKeyError, OSError, EOFError, gzip.BadGzipFile):
        return None
    out = np.empty((table.num_rows, table.num_columns))  # filled column by column, chunk by chunk
    for i in range(table.num_columns):
        pos = 0
        for chunk in table.column(i).chunks:
            m = len(chunk)
            out[pos : pos + m, i] = chunk.to_numpy(zero_copy_only=False)  # nulls (empty cells) as NaN
            pos += m
    return out


def _read_checked(p: Path, source: str, usecols: list[int], skip: int = 0) -> np.ndarray:
    """The slow reader: line by line, with the line number of the first bad row (after
    ``skip`` comment lines and the header)."""
    try:
        with _open_text(p) as f:
            body = f.read().splitlines()[skip + 1:]
    except (OSError, UnicodeDecodeError, EOFError, gzip.BadGzipFile) as e:
        raise InputError(source, f"cannot read: {e}") from None
    while body and not body[-1].strip():
        body.pop()
    if len(body) < MIN_SAMPLES:
        raise InputError(source, f"only {len(body)} samples; at least {MIN_SAMPLES} are needed",
                         skip + len(body) + 1)
    try:
        return np.loadtxt(io.StringIO("\n".join(body)), delimiter=",", usecols=usecols, ndmin=2, dtype=np.float64)
    except ValueError:
        raise _first_bad_line(source, body, max(usecols) + 1, skip + 2) from None


def load_csv_log(path: str | Path, *, strict: bool = True, explicit_axes: bool = False) -> CsvLog:
    """Read a CSV gyro log.

    ``strict`` (analysis): a NaN or inf rate is an :class:`InputError` naming its line.
    Not strict (replay): such rows are kept and flagged ``NOT_FINITE`` for the daemon
    to count and drop.  ``explicit_axes``: the caller names the axes to use (``--axes``), so
    a gyro-like column of unknown unit is left out instead of refused.  Raises
    :class:`InputError` for a missing, empty or too short file, a row that is not numbers,
    or unknown / unit-less columns.
    """
    p = Path(path)
    source = str(path)
    if not p.is_file():
        raise InputError(source, "no such file")
    skip = 0  # comment lines before the header
    try:
        with _open_text(p) as f:
            first = f.readline()
            while first.startswith("#"):
                skip += 1
                first = f.readline()
    except (OSError, UnicodeDecodeError, EOFError, gzip.BadGzipFile) as e:
        raise InputError(source, f"cannot read: {e}") from None
    if not first.strip():
        raise InputError(source, "empty file" if not skip else f"no header line after {skip} comment lines",
                         skip + 1 if skip else None)
    header = first.rstrip("\r\n").split(",")
    time_idx, time_scale, rate_map, factor, extra = _map_columns(source, header, skip + 1, explicit_axes)
    accel_unit = next((k[len("accel_unit_"):] for k in extra if k.startswith("accel_unit_")), None)
    extra = {k: v for k, v in extra.items() if not k.startswith("accel_unit_")}
    have = [a for a in ALL_AXES if rate_map[a] >= 0]  # axes with a gyro column
    rate_idx = [rate_map[a] for a in have]
    k_rate = len(rate_idx)
    usecols = [time_idx, *rate_idx, *extra.values()]
    data = _read_fast(p, [header[i] for i in usecols], skip)
    if data is None:
        data = _read_checked(p, source, usecols, skip)
    if data.shape[0] < MIN_SAMPLES:
        raise InputError(source, f"only {data.shape[0]} samples; at least {MIN_SAMPLES} are needed",
                         skip + data.shape[0] + 1)
    t_raw = data[:, 0]
    if not np.isfinite(t_raw).all():
        bad = int(np.flatnonzero(~np.isfinite(t_raw))[0])
        raise InputError(source, "time is not a finite number", skip + bad + 2)
    t_us = np.rint(t_raw * time_scale).astype(np.int64)
    rate = np.full((data.shape[0], 3), np.nan)
    rate[:, have] = data[:, 1:1 + k_rate] * factor
    # a column with no number in it is an axis that is not there (the recorder writes one empty)
    axes = tuple(a for a in have if np.isfinite(rate[:, a]).any())
    if not axes:
        raise InputError(source, f"no gyro data: {', '.join(header[i].strip() for i in rate_idx)} "
                                 "hold no numbers")
    finite = np.isfinite(rate[:, list(axes)]).all(axis=1)
    if strict and not finite.all():
        bad = int(np.flatnonzero(~finite)[0])
        col = header[rate_map[axes[int(np.flatnonzero(~np.isfinite(rate[bad, list(axes)]))[0])]]].strip()
        raise InputError(source, f"{col} is not finite (NaN or inf)", skip + bad + 2)
    cols = {name: data[:, 1 + k_rate + k] for k, name in enumerate(extra)}
    temp = cols.get("temp_c")
    seq = cols["seq"].astype(np.int64) if "seq" in cols else None
    flags = cols["flags"].astype(np.uint32) if "flags" in cols else None
    block = SampleBlock.build(t_us, rate, temp, seq, flags, axes=axes)
    accel = None
    if accel_unit is not None:
        accel = np.column_stack([cols[f"accel_{a}"] for a in "xyz"]) * ACCEL_UNITS[accel_unit]
    try:
        timing = estimate_timing(t_us)
    except ValueError as e:
        raise InputError(source, str(e)) from None
    rate_hz = timing.rate_hz
    if not math.isfinite(rate_hz):
        raise InputError(source, "cannot measure the sample rate from the time column")
    names = tuple(header[rate_map[a]].strip() if a in axes else "" for a in ALL_AXES)
    return CsvLog(source, block, rate_hz, (names[0], names[1], names[2]), accel, axes, timing)


def write_csv_log(path: str | Path, samples: SampleBlock, *, unit: str = "dps",
                  axes: tuple[int, ...] | None = None) -> None:
    """Write samples as a CSV log (``t_us``, a gyro column in ``unit`` per axis, ``temp_c``).
    ``axes``: the axes to write (default: those holding any finite rate); the others get
    no column."""
    if unit not in RATE_UNITS:
        raise ValueError(f"unit must be one of {sorted(RATE_UNITS)}")
    if axes is None:
        axes = tuple(a for a in ALL_AXES if np.isfinite(samples.rate_rad_s[:, a]).any()) or ALL_AXES
    cols_axes = list(axes)
    rate = samples.rate_rad_s[:, cols_axes] / RATE_UNITS[unit]
    header = ",".join(["t_us", *(f"g{AXES[a]}_{unit}" for a in cols_axes), "temp_c"])
    cols = np.column_stack([samples.t_us.astype(np.float64), rate, samples.temp_c])
    opener = gzip.open if str(path).endswith(".gz") else open
    with opener(path, "wt", encoding="utf-8", newline="") as f:
        np.savetxt(f, cols, delimiter=",", header=header, comments="",
                   fmt=["%d", *(["%.9g"] * len(cols_axes)), "%.4f"])
