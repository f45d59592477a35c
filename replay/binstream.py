"""Reading binary logs from anything with ``read(n)``: clean end of file told from truncation;
and what the ULog and DataFlash readers share at file level.

:class:`ChunkReader` buffers a byte stream (a file, ``io.BytesIO``, a gzip stream) in
large chunks, so that framing code can take, peek and skip a few bytes at a time without a
system call per message.  It never seeks: the framing of ULog and DataFlash logs is
parsed in one forward pass.

End of file is one of two things, kept apart on purpose:

* :meth:`ChunkReader.take` returns ``None`` when the stream ends *between* records: a
  clean end;
* it raises :class:`Truncated` when the stream ends *inside* a record (fewer bytes than
  the record's header announced): the file was cut.

What to do about a cut file is one :class:`TruncationPolicy` for every reader.  A record
that is framed but does not decode (a payload too short for its type, a format that names
no known type) is :class:`Corrupt`; :func:`scan_file` turns both, and a file of another
kind, into one :class:`~gyrod.errors.InputError` naming the file and the byte offset.

Shared at file level: :func:`scan_file`, :func:`pick_gyro` (which gyro stream, and the
error that says what the log holds when none fits), :class:`LoadedGyro` (what either
reader returns), :func:`gap_flags` and :func:`truncation_notes`.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
import numpy.typing as npt

from gyrod.errors import InputError
from gyrod.samples import SampleBlock, SampleFlag

S = TypeVar("S")
T = TypeVar("T")

#: bytes per read() on the underlying stream
CHUNK_BYTES = 1 << 20


class Readable(Protocol):
    def read(self, n: int = -1, /) -> bytes: ...


class TruncationPolicy(enum.Enum):
    """What a reader does with a log that ends inside a record.

    ``ERROR`` (default): an :class:`~gyrod.errors.InputError` naming the byte offset, before
    any sample is delivered (readers scan the framing first).  ``KEEP``: deliver every
    complete record before the cut and count the cut bytes (``truncated_bytes``).
    """

    ERROR = "error"
    KEEP = "keep"


class Truncated(Exception):
    """The stream ended inside a record: ``offset`` is where the record began, ``want``
    the bytes it needed, ``got`` the bytes that were there."""

    def __init__(self, offset: int, want: int, got: int) -> None:
        self.offset, self.want, self.got = offset, want, got
        super().__init__(f"ends inside a record at byte {offset} ({got} of {want} bytes present)")


class Corrupt(Exception):
    """A framed record whose content does not decode: ``offset`` is where it began,
    ``what`` says what was wrong."""

    def __init__(self, offset: int, what: str) -> None:
        self.offset, self.what = offset, what
        super().__init__(f"the record at byte {offset} does not decode: {what}")


def scan_file(path: Path, scan: Callable[[Readable, TruncationPolicy], S], kind: str,
              policy: TruncationPolicy) -> S:
    """Run a reader's one-pass ``scan`` over the file at ``path``.  :class:`InputError`
    naming the file for one that cannot be read, is no ``kind`` (``scan`` raises
    ValueError), holds a :class:`Corrupt` record or is :class:`Truncated` (policy
    ``ERROR``; ``scan`` raises it then)."""
    source = str(path)
    try:
        with open(path, "rb") as f:
            return scan(f, policy)
    except OSError as e:
        raise InputError(source, f"cannot read: {e.strerror or e}") from None
    except Corrupt as c:
        raise InputError(source, f"corrupt {kind}: {c}") from None
    except ValueError as e:
        raise InputError(source, f"not a {kind}: {e}") from None
    except Truncated as t:
        raise InputError(source, f"truncated {kind}: {t}: the file was cut short") from None


class ChunkReader:
    """Forward-only buffered reading of ``stream``; ``offset`` is the stream position of
    the next byte :meth:`take` returns."""

    def __init__(self, stream: Readable, chunk_bytes: int = CHUNK_BYTES) -> None:
        self._stream = stream
        self._chunk = max(1, int(chunk_bytes))
        self._buf = b""
        self._pos = 0
        self._eof = False
        self.offset = 0

    def _fill(self, n: int) -> int:
        """Make at least ``n`` bytes available if the stream has them; returns how many are."""
        avail = len(self._buf) - self._pos
        while avail < n and not self._eof:
            more = self._stream.read(max(self._chunk, n - avail))
            if not more:
                self._eof = True
                break
            self._buf = self._buf[self._pos:] + more
            self._pos = 0
            avail = len(self._buf)
        return avail

    def take(self, n: int) -> bytes | None:
        """The next ``n`` bytes; ``None`` at a clean end (no byte left); :class:`Truncated`
        when some but fewer than ``n`` bytes are left."""
        avail = self._fill(n)
        if avail == 0 and n > 0:
            return None
        if avail < n:
            raise Truncated(self.offset, n, avail)
        out = self._buf[self._pos:self._pos + n]
        self._pos += n
        self.offset += n
        return out

    def take_more(self, start: int, n: int) -> bytes:
        """The next ``n`` bytes of a record that began at ``start``: a short stream is
        always :class:`Truncated` here (the record's header was already read)."""
        avail = self._fill(n)
        if avail < n:
            raise Truncated(start, self.offset - start + n, self.offset - start + avail)
        out = self._buf[self._pos:self._pos + n]
        self._pos += n
        self.offset += n
        return out

    def peek(self, n: int) -> bytes:
        """Up to ``n`` next bytes without consuming them (fewer near the end)."""
        avail = self._fill(n)
        return self._buf[self._pos:self._pos + min(n, avail)]

    def skip(self, n: int) -> None:
        """Drop up to ``n`` bytes (fewer near the end)."""
        avail = self._fill(n)
        k = min(n, avail)
        self._pos += k
        self.offset += k

    def find(self, pattern: bytes, limit: int = CHUNK_BYTES) -> int:
        """Skip forward to the next occurrence of ``pattern`` (at most ``limit`` bytes at a
        time); returns the number of bytes skipped.  At the end, skips everything."""
        skipped = 0
        while True:
            avail = self._fill(len(pattern))
            if avail < len(pattern):
                self.skip(avail)
                return skipped + avail
            i = self._buf.find(pattern, self._pos, self._pos + min(avail, limit))
            if i >= 0:
                k = i - self._pos
                self.skip(k)
                return skipped + k
            k = max(1, min(avail, limit) - len(pattern) + 1)
            self.skip(k)
            skipped += k


# ---------------------------------------------------------------------------- file level


class Inventory(Protocol):
    """What a reader's one-pass scan says about a log (``ULogScan``, ``DfScan``)."""

    truncated: Truncated | None
    counters: Any  # has ``messages``

    def describe(self, limit: int = 6) -> str: ...


@dataclass(frozen=True)
class LoadedGyro:
    """The gyro (and accelerometer) samples of one ULog or DataFlash log, and what was read.

    ``stream``        what was read, e.g. ``sensor_combined[0]``, ``IMU[0]``;
    ``rate_columns``  each axis's field name in the log;
    ``accel_*``       the accelerometer (time us, (n, 3) m/s^2, its topic or message; None
                      and ``""`` when there is none or it was not asked for);
    ``counters``      the reader's counts; ``notes`` what a user should know (a cut, dropouts,
                      skipped bytes).
    """

    samples: SampleBlock
    stream: str
    rate_columns: tuple[str, str, str]
    accel_t_us: npt.NDArray[np.int64] | None
    accel_m_s2: npt.NDArray[np.float64] | None
    accel_stream: str
    counters: dict[str, int]
    notes: tuple[str, ...]


def gap_flags(t_us: npt.NDArray[np.int64], gap_factor: float = 2.0) -> npt.NDArray[np.uint32]:
    """``GAP_BEFORE`` where an interval exceeds ``gap_factor`` times the median interval."""
    flags = np.zeros(t_us.shape[0], np.uint32)
    if t_us.shape[0] >= 2:
        dt = np.diff(t_us)
        pos = dt[dt > 0]
        if pos.size:
            gap = np.flatnonzero(dt > gap_factor * float(np.median(pos))) + 1
            flags[gap] |= np.uint32(SampleFlag.GAP_BEFORE)
    return flags


def truncation_notes(scan: Inventory) -> list[str]:
    """The note for a log read under ``KEEP`` that was cut (none for a complete one)."""
    t = scan.truncated
    return [] if t is None else [f"file cut short at byte {t.offset}: read what is before it"]


def pick_gyro(source: str, scan: Inventory, what: str, known: Sequence[str], wanted: str | None,
              instance: int, find: Callable[[str], T | None], have: Iterable[str], noun: str) -> T:
    """The first of ``wanted`` (None: every ``known`` name, in order of preference) that
    ``find`` finds for ``instance``.  :class:`InputError` otherwise: for a name that is not
    ``known`` (``what``, e.g. ``ULog gyro topic``, must be one of them), naming the gyro
    streams the log does have (``have``, e.g. ``IMU[1]``), or, with none, what it holds
    (``noun``: what is counted, ``samples`` or ``messages``)."""
    candidates = [wanted] if wanted else list(known)
    for name in candidates:
        if name not in known:
            raise InputError(source, f"{what} must be one of {', '.join(known)}, not {name!r}")
        got = find(name)
        if got is not None:
            return got
    streams = sorted(have)
    want = " or ".join(f"{name}[{instance}]" for name in candidates)
    if streams:
        raise InputError(source, f"no gyro data in {want}; the log has {', '.join(streams)} "
                                 "(choose one of those with --message / --instance)")
    trunc = " before the cut" if scan.truncated else ""
    raise InputError(source, f"no gyro data: no {want} {noun}{trunc}; found {scan.describe()} "
                             f"({scan.counters.messages} messages)")
