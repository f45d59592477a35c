"""The host side of :mod:`gyrod.hotpath.mavlink_kernel`: the kernels behind the interfaces of
the Python code they replace, for the tests, the benchmark and integration.

* :func:`dialect_tables`: CRC_EXTRA by message id from pymavlink's dialect, after checking
  the layouts the kernels hard-code against pymavlink's definitions;
* :class:`HighresImuEncoder`: :func:`gyrod.outputs.mavout.encode_highres_imu`'s contract,
  and NAMED_VALUE_FLOAT frames on the same sequence (:meth:`HighresImuEncoder.encode_named_floats`);
* :class:`RawImuParser`: ``MavlinkDriver.feed`` + ``MessageSorter``;
* :func:`read_tlog_raw_imu`: :class:`gyrod.replay.tlog.TlogReader`'s samples and counts.

These allocate (at construction, and when a call is larger than any before); the kernels
they call do not.  pymavlink is imported by :func:`dialect_tables`, not at import.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.hotpath.crypto import SCHEDULE_WORDS
from gyrod.hotpath.mavlink_kernel import (
    CARRY_BYTES,
    HIGHRES_IMU_CRC_EXTRA,
    HIGHRES_IMU_FORMAT,
    HIGHRES_IMU_ID,
    MAX_HIGHRES_FRAME,
    MAX_NAMED_VALUE_FLOAT_FRAME,
    MIN_RAW_IMU_FRAME,
    N_MAV_COUNTERS,
    N_PARSE_STATE,
    NAMED_VALUE_FLOAT_CRC_EXTRA,
    NAMED_VALUE_FLOAT_FORMAT,
    NAMED_VALUE_FLOAT_ID,
    NAMED_VALUE_FLOAT_NAME_LEN,
    RAW_IMU_CRC_EXTRA,
    RAW_IMU_FORMAT,
    RAW_IMU_ID,
    SCRATCH_BYTES,
    STREAM_SLOTS,
    UPDATED_TEMPERATURE,
    UPDATED_XGYRO,
    UPDATED_YGYRO,
    UPDATED_ZGYRO,
    EncState,
    I64Array,
    MavCounter,
    ParseMode,
    ParseState,
    encode_highres_imu_block,
    encode_named_value_floats,
    parse_mavlink_chunks,
    parse_tlog,
    tlog_index_offsets,
)
from gyrod.samples import SampleBlock, SampleFlag


def dialect_tables() -> npt.NDArray[np.int16]:
    """CRC_EXTRA by message id for the dialect pymavlink's connections parse with (-1: an
    id it does not know), after checking the layouts this module hard-codes against
    pymavlink's definitions (RuntimeError when they differ)."""
    from gyrod.mavlink import dialect as mav  # noqa: PLC0415 - pymavlink only where needed

    mp = mav.mavutil.mavlink.mavlink_map
    raw = mp[RAW_IMU_ID]
    hi = mav.common.MAVLink_highres_imu_message
    nvf = mav.common.MAVLink_named_value_float_message
    checks = (
        (getattr(raw, "msgname", "RAW_IMU"), "RAW_IMU"),
        (str(raw.unpacker.format), RAW_IMU_FORMAT),
        (raw.crc_extra, RAW_IMU_CRC_EXTRA),
        (mav.common.MAVLINK_MSG_ID_HIGHRES_IMU, HIGHRES_IMU_ID),
        (str(hi.unpacker.format), HIGHRES_IMU_FORMAT),
        (hi.crc_extra, HIGHRES_IMU_CRC_EXTRA),
        (mav.common.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, NAMED_VALUE_FLOAT_ID),
        (str(nvf.unpacker.format), NAMED_VALUE_FLOAT_FORMAT),
        (nvf.crc_extra, NAMED_VALUE_FLOAT_CRC_EXTRA),
        (int(mav.HighresImuUpdated.XGYRO), UPDATED_XGYRO),
        (int(mav.HighresImuUpdated.YGYRO), UPDATED_YGYRO),
        (int(mav.HighresImuUpdated.ZGYRO), UPDATED_ZGYRO),
        (int(mav.HighresImuUpdated.TEMPERATURE), UPDATED_TEMPERATURE),
    )
    for got, want in checks:
        if got != want:
            raise RuntimeError(f"pymavlink's definitions differ from gyrod.hotpath.mavlink_kernel: {got!r} != {want!r}")
    tab = np.full(max(mp) + 1, -1, np.int16)
    for msg_id, cls in mp.items():
        tab[msg_id] = cls.crc_extra
    return tab


class HighresImuEncoder:
    """:func:`gyrod.outputs.mavout.encode_highres_imu`'s contract over the kernel, with the
    encoder state (sequence number, signing timestamp) held here instead of in a pymavlink
    ``MAVLink`` object.  ``signing_key`` (32 bytes) signs on ``link_id`` from
    ``timestamp`` (10 us units since 2015-01-01; the caller keeps it ahead of the wall
    clock, as :func:`gyrod.mavlink.signing.setup_outgoing` does once)."""

    def __init__(self, system_id: int = 1, component_id: int = 200, imu_id: int = 0, *,
                 signing_key: bytes | None = None, link_id: int = 0, timestamp: int = 0, seq: int = 0) -> None:
        dialect_tables()  # the layout check
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError("signing key must be 32 bytes")
        self.ids = np.array([system_id, component_id, imu_id], np.int64)
        self.sign = signing_key is not None
        self.sign_int = int(self.sign)  #: the kernel's ``sign`` argument
        self.key = np.frombuffer(signing_key, np.uint8).copy() if signing_key else np.zeros(32, np.uint8)
        self.link_id = int(link_id)
        self.state = np.array([seq % 256, timestamp, -1], np.int64)
        self.scratch = np.zeros(SCRATCH_BYTES, np.uint8)
        self.w = np.zeros(SCHEDULE_WORDS, np.int64)
        self._alloc(64)
        self.named_out = np.zeros(16 * MAX_NAMED_VALUE_FLOAT_FRAME, np.uint8)

    def _alloc(self, n: int) -> None:
        self.out = np.zeros(n * MAX_HIGHRES_FRAME, np.uint8)
        self.ends = np.zeros(n, np.int64)

    def ensure(self, n: int) -> None:
        """Room for ``n`` frames in :attr:`out` / :attr:`ends` (grown, never shrunk)."""
        if n > self.ends.shape[0]:
            self._alloc(2 * n)

    def kernel_args(self, temp_mask: int) -> tuple[Any, ...]:
        """:func:`encode_highres_imu_block`'s arguments after the rows, as :meth:`encode_rows`
        passes them (for a compiled caller, :mod:`gyrod.compiled_path.rows_kernel`; the arrays are
        replaced when :meth:`ensure` grows them)."""
        return (temp_mask, self.ids, self.key, self.sign_int, self.link_id, self.state, self.out, self.ends,
                self.scratch, self.w)

    def encode_rows(self, t_us: I64Array, rate_rad_s: npt.NDArray[np.float64], temp_c: npt.NDArray[np.float64],
                    flags: npt.NDArray[np.uint32], temp_mask: int) -> tuple[int, int]:
        """The kernel over rows the caller has typed (C-contiguous int64, float64 (n, 3),
        float64, uint32; the temperature sent only where ``flags & temp_mask``, or wherever
        finite with ``temp_mask`` 0): frames into :attr:`out`, their ends into :attr:`ends`.
        Returns (bytes written, index of the first sample pymavlink would refuse or -1); the
        frames before that sample are written and the state advanced past them."""
        self.ensure(t_us.shape[0])
        nbytes = encode_highres_imu_block(t_us, rate_rad_s, temp_c, flags, *self.kernel_args(temp_mask))
        if nbytes < 0:  # pragma: no cover - ensure() sized the buffers
            raise RuntimeError("encode_highres_imu_block: work arrays too small")
        return int(nbytes), int(self.state[EncState.FIRST_BAD])

    def encode_named_floats(self, names: npt.NDArray[np.uint8], values: npt.NDArray[np.float64],
                            time_boot_ms: int) -> tuple[int, int]:
        """NAMED_VALUE_FLOAT frames, ``names[i]`` = ``values[i]`` (uint8 (k, 10) from
        :func:`named_float_names`, float64 k, both C-contiguous), into :attr:`named_out`
        after the frames of :meth:`encode_rows` in sequence.  Returns (bytes written, index
        of the first value pymavlink would refuse (finite beyond float32) or -1); the frames
        before it are written and the state advanced past them."""
        k = values.shape[0]
        if self.named_out.shape[0] < k * MAX_NAMED_VALUE_FLOAT_FRAME:
            self.named_out = np.zeros(2 * k * MAX_NAMED_VALUE_FLOAT_FRAME, np.uint8)
        nbytes = encode_named_value_floats(names, values, time_boot_ms, self.ids, self.key, self.sign_int,
                                           self.link_id, self.state, self.named_out, self.scratch, self.w)
        if nbytes < 0:
            raise ValueError(f"encode_named_value_floats: names must be uint8 (>= {k}, "
                             f"{NAMED_VALUE_FLOAT_NAME_LEN})")
        return int(nbytes), int(self.state[EncState.FIRST_BAD])

    @property
    def seq(self) -> int:
        return int(self.state[EncState.SEQ])

    @property
    def timestamp(self) -> int:
        return int(self.state[EncState.SIGN_TS])

    def encode(self, t_us: npt.ArrayLike, rate_rad_s: npt.ArrayLike, temp_c: npt.ArrayLike | None = None,
               temp_valid: npt.ArrayLike | None = None) -> tuple[bytes, npt.NDArray[np.intp]]:
        """The frames back to back and each frame's end offset (as encode_highres_imu).
        ValueError for a sample pymavlink refuses (the frames before it are encoded and
        the state advanced, as pymavlink's exception leaves its encoder)."""
        t = np.ascontiguousarray(t_us, np.int64)
        n = t.shape[0]
        r = np.ascontiguousarray(rate_rad_s, np.float64).reshape(n, 3)
        tc = np.full(n, np.nan) if temp_c is None else np.ascontiguousarray(temp_c, np.float64)
        mask = 0
        flags = np.zeros(n, np.uint32)
        if temp_valid is not None:
            mask = int(SampleFlag.TEMP_VALID)
            flags = np.where(np.asarray(temp_valid, bool), np.uint32(mask), np.uint32(0)).astype(np.uint32)
        nbytes, bad = self.encode_rows(t, r, tc, flags, mask)
        if bad >= 0:
            raise ValueError(f"sample {bad}: t_us {int(t[bad])} or a value out of MAVLink's range "
                             "(time_usec >= 0, float32)")
        return self.out[:nbytes].tobytes(), self.ends[:n].astype(np.intp)


def named_float_names(names: Sequence[str]) -> npt.NDArray[np.uint8]:
    """NAMED_VALUE_FLOAT names as the kernel takes them: uint8 (k, 10), ASCII padded with zero
    bytes.  ValueError for a name that is not 1-10 ASCII characters."""
    out = np.zeros((len(names), NAMED_VALUE_FLOAT_NAME_LEN), np.uint8)
    for i, name in enumerate(names):
        raw = name.encode("ascii") if isinstance(name, str) and name.isascii() else b""
        if not 1 <= len(raw) <= NAMED_VALUE_FLOAT_NAME_LEN:
            raise ValueError(f"NAMED_VALUE_FLOAT name {name!r} must be 1-{NAMED_VALUE_FLOAT_NAME_LEN} "
                             "ASCII characters")
        out[i, : len(raw)] = np.frombuffer(raw, np.uint8)
    return out


def source_array(source: Any) -> tuple[I64Array, float]:
    """``src`` and ``scale`` of the parser for a RAW_IMU :class:`gyrod.drivers.mavlink_in.ImuSource`."""
    from gyrod.mavlink.imu import ImuMessage  # noqa: PLC0415

    if source.message is not ImuMessage.RAW_IMU:
        raise ValueError(f"the compiled parser reads RAW_IMU, not {source.type_name}")
    src = np.array([-1 if source.system_id is None else source.system_id,
                    -1 if source.component_id is None else source.component_id, source.instance], np.int64)
    return src, float(source.rate_scale)


class RawImuParser:
    """``MavlinkDriver.feed`` + ``MessageSorter`` over :func:`parse_mavlink_chunks`: feed
    byte chunks, take the samples as a :class:`SampleBlock`; ``counters()`` in
    MavlinkCounters' names.  ``signing_key``: verify as SignatureGuard does, its clock
    starting at ``guard_timestamp`` (10 us units since 2015; :func:`gyrod.mavlink.signing.now_timestamp`)."""

    def __init__(self, source: Any, *, signing_key: bytes | None = None, allow_unsigned: bool = False,
                 guard_timestamp: int = 0) -> None:
        self.crc_tab = dialect_tables()
        self.src, self.scale = source_array(source)
        self.mode = ParseMode.NONE
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError("signing key must be 32 bytes")
            self.mode |= ParseMode.VERIFY | (ParseMode.ALLOW_UNSIGNED if allow_unsigned else ParseMode.NONE)
        self.key = np.frombuffer(signing_key, np.uint8).copy() if signing_key else np.zeros(0, np.uint8)
        self.state = np.zeros(N_PARSE_STATE, np.int64)
        self.state[ParseState.EXPECTED] = 8  # pymavlink's HEADER_LEN_V1 + 2
        self.state[ParseState.GUARD_TS] = guard_timestamp
        self.streams = np.zeros((STREAM_SLOTS, 2), np.int64)
        self.scratch = np.zeros(SCRATCH_BYTES, np.uint8)
        self.w = np.zeros(SCHEDULE_WORDS, np.int64)
        self.digest = np.zeros(32, np.uint8)
        self.counts = np.zeros(N_MAV_COUNTERS, np.int64)
        self._blocks: list[SampleBlock] = []
        self.work = np.zeros(CARRY_BYTES + 65536, np.uint8)
        self._seq = np.zeros(0, np.int64)  # rows' sequence numbers for a compiled caller: none (-1)
        self._ends = np.zeros(1, np.int64)  # one chunk's end, for a compiled caller
        self._alloc(1024)

    def _alloc(self, rows: int) -> None:
        self.out_t_us = np.zeros(rows, np.int64)
        self.out_rate = np.zeros((rows, 3), np.float64)
        self.out_temp = np.zeros(rows, np.float64)
        self.out_flags = np.zeros(rows, np.uint32)

    def rows_args(self, capacity: int) -> tuple[Any, ...]:
        """The RAW_IMU component's arguments of :func:`gyrod.compiled_path.rows_kernel.raw_imu_rows_step`
        (one datagram a call, parsed into :attr:`out_t_us` ... rows 0..n-1), room made for
        ``capacity`` rows; the arrays are replaced when a later call needs more."""
        if capacity > self.out_t_us.shape[0]:
            self._alloc(capacity)
        if self._seq.shape[0] < self.out_t_us.shape[0]:
            self._seq = np.full(self.out_t_us.shape[0], -1, np.int64)
        return (self.work, self.state, self.out_t_us, self._seq, self.out_rate, self.out_temp, self.out_flags,
                self._ends, int(self.mode | ParseMode.DATAGRAM), self.crc_tab, self.src, self.scale, self.key,
                self.streams, self.scratch, self.w, self.digest, self.counts)

    def rows_block(self, n: int) -> SampleBlock:
        """Rows 0..n-1 of the last parse into the row arrays as a new :class:`SampleBlock` (copies)."""
        return SampleBlock(self.out_t_us[:n].copy(), self.out_rate[:n].copy(), self.out_temp[:n].copy(),
                           np.full(n, -1, np.int64), self.out_flags[:n].copy())

    def feed_chunks(self, chunks: list[bytes], *, datagram: bool = False) -> int:
        """Parse ``chunks`` in order (each one ``feed`` call); returns the samples they gave."""
        joined = b"".join(chunks)
        held = int(self.state[ParseState.HELD])
        if held + len(joined) > self.work.shape[0]:
            work = np.zeros(2 * (held + len(joined)), np.uint8)
            work[:held] = self.work[:held]
            self.work = work
        if joined:
            self.work[held : held + len(joined)] = np.frombuffer(joined, np.uint8)  # as recv_into would
        ends = np.cumsum([len(c) for c in chunks], dtype=np.int64)
        need = (held + len(joined)) // MIN_RAW_IMU_FRAME + 1
        if need > self.out_t_us.shape[0]:
            self._alloc(2 * need)
        mode = int(self.mode | (ParseMode.DATAGRAM if datagram else ParseMode.NONE))
        n = parse_mavlink_chunks(self.work, len(joined), ends, mode, self.state, self.crc_tab, self.src, self.scale,
                                 self.key, self.streams, self.scratch, self.w, self.digest, self.out_t_us,
                                 self.out_rate, self.out_temp, self.out_flags, self.counts)
        if n < 0:  # pragma: no cover - the capacity was ensured above
            raise RuntimeError("parse_mavlink_chunks: work arrays too small")
        if n:
            self._blocks.append(self.rows_block(int(n)))
        return int(n)

    def feed(self, data: bytes, *, datagram: bool = False) -> int:
        return self.feed_chunks([data], datagram=datagram)

    def reset_framing(self) -> None:
        """A new link (a reopen): the bytes held of an unfinished frame are dropped and the
        frame search starts afresh, as a new pymavlink parser does; the signing streams, the
        newest sample time (out-of-order marking) and the counters stay."""
        self.state[ParseState.HELD] = 0
        self.state[ParseState.EXPECTED] = 8

    def take_block(self) -> SampleBlock:
        """The samples parsed since the last call."""
        block = SampleBlock.concat(self._blocks)
        self._blocks = []
        return block

    def counters(self) -> dict[str, int]:
        """Every counter by its :class:`MavCounter` name, lower case."""
        return {c.name.lower(): int(self.counts[c]) for c in MavCounter}


def read_tlog_raw_imu(path: str | Path, source: Any, rows_per_call: int = 4096) -> tuple[SampleBlock, dict[str, int]]:
    """A tlog's samples of the RAW_IMU ``source`` and the counters, as
    :class:`gyrod.replay.tlog.TlogReader` reads them: ``mavlink_connection`` opens a tlog
    as ``mavmmaplog``, whose index pass (:func:`tlog_index_offsets`) reads a message of
    every type first and leaves pymavlink's parser state behind; then :func:`parse_tlog`
    from the start."""
    crc_tab = dialect_tables()
    src, scale = source_array(source)
    file = np.fromfile(Path(path), np.uint8)  # writable, like every buffer the kernels get
    state = np.zeros(N_PARSE_STATE, np.int64)
    state[ParseState.EXPECTED] = 8
    times = np.array([math.nan, math.nan])
    carry = np.zeros(CARRY_BYTES, np.uint8)
    counts = np.zeros(N_MAV_COUNTERS, np.int64)
    t = np.zeros(rows_per_call, np.int64)
    r = np.zeros((rows_per_call, 3))
    tc = np.zeros(rows_per_call)
    fl = np.zeros(rows_per_call, np.uint32)
    if file.shape[0]:
        offsets = np.zeros(crc_tab.shape[0], np.int64)
        scratch_counts = np.zeros(N_MAV_COUNTERS, np.int64)
        for ofs in offsets[: tlog_index_offsets(file, crc_tab, offsets)].tolist():
            state[ParseState.FILE_POS] = ofs
            state[ParseState.DONE] = 0
            parse_tlog(file, state, times, carry, crc_tab, src, scale, t, r, tc, fl, scratch_counts, 1)
        state[ParseState.FILE_POS] = 0  # _rewind: the file goes back to 0, the parser state stays
        state[ParseState.DONE] = 0
        state[ParseState.HAVE_NEWEST] = 0  # the index pass feeds no MessageSorter
        state[ParseState.NEWEST_T_US] = 0
    blocks: list[SampleBlock] = []
    while state[ParseState.DONE] == 0:
        n = parse_tlog(file, state, times, carry, crc_tab, src, scale, t, r, tc, fl, counts, 0)
        if n > 0:
            blocks.append(SampleBlock(t[:n].copy(), r[:n].copy(), tc[:n].copy(), np.full(n, -1, np.int64),
                                      fl[:n].copy()))
    return SampleBlock.concat(blocks), {c.name.lower(): int(counts[c]) for c in MavCounter}


def prepare_encoder() -> None:
    """Compile (or load) the HIGHRES_IMU and NAMED_VALUE_FLOAT encoders for the types the sink passes."""
    t = np.arange(4, dtype=np.int64)
    r = np.zeros((4, 3))
    names = named_float_names(["bias_x", "vib_hz_z"])
    for key in (None, bytes(range(32))):
        enc = HighresImuEncoder(signing_key=key)
        enc.encode(t, r, np.full(4, 20.0), np.ones(4, bool))
        enc.encode_named_floats(names, np.array([0.5, math.nan]), 1234)


def prepare_parser() -> bytes:
    """Compile (or load) the RAW_IMU parser (``MavlinkDriver``'s, by default); returns the
    frames it parsed (four HIGHRES_IMU, skipped)."""
    from gyrod.mavlink.imu import ImuMessage, ImuSource  # noqa: PLC0415

    frames, _ = HighresImuEncoder().encode(np.arange(4, dtype=np.int64), np.zeros((4, 3)))
    parser = RawImuParser(ImuSource(ImuMessage.RAW_IMU))
    parser.feed(frames, datagram=True)  # HIGHRES_IMU frames: parsed and skipped
    parser.take_block()
    return frames


def prepare() -> None:
    """Compile (or load) every MAVLink kernel the daemon and the host classes call from
    Python, for the argument types they pass: the ahead-of-time build
    (:mod:`gyrod.kernel_build`) exports exactly what this compiled."""
    from gyrod.mavlink.imu import ImuMessage, ImuSource  # noqa: PLC0415

    prepare_encoder()
    frames = prepare_parser()
    with tempfile.TemporaryDirectory(prefix="gyrod-prepare-") as tmp:
        log = Path(tmp) / "prepare.tlog"
        log.write_bytes(b"".join(int(k).to_bytes(8, "big") + frames[:40] for k in range(2)))
        read_tlog_raw_imu(log, ImuSource(ImuMessage.RAW_IMU))
