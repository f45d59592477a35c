"""Cost per frame of the compiled hot-path kernels (``gyrod.hotpath``) next to the Python
code they replace, measured in the same run.

Cases, each at several frames per wake-up (what one read or one block hands over):

* serial decoder: :func:`decode_serial` called on preallocated arrays (the hot-path shape)
  vs :class:`~gyrod.drivers.adxrs300.StreamDecoder` (the same kernel behind its Python
  interface, a SampleBlock copied out per call); binary and ascii, the emulator's bytes of a
  simulated log from a three-gyro board and from a one-gyro (x) board (channels not fitted:
  NaN, the mask path);
* HIGHRES_IMU encoder: :func:`gyrod.outputs.mavout.encode_highres_imu` over pymavlink vs
  :func:`encode_highres_imu_block`, unsigned and signed;
* RAW_IMU parser: pymavlink's ``parse_buffer`` + MessageSorter per datagram (what
  ``MavlinkDriver.feed`` does) vs :func:`parse_mavlink_chunks`, unsigned and signed (guard).

Times are the best of five runs of a whole loop over the pieces (``time.perf_counter``), in
us per frame; on a shared machine the best run is the least disturbed one.  The kernels are
compiled (or loaded from numba's cache) before timing.  Run it as ``python -m
gyrod.lab.hotpath_bench`` (``--json``, ``--frames N``).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from gyrod.console import out
from gyrod.lab.timing import best_time_s

Report = Callable[[str], None] | None



def _serial_case(fmt_name: str, per_read: int, n_frames: int, axes: tuple[int, ...] = (0, 1, 2)) -> dict[str, float]:
    from gyrod.drivers.adxrs300 import AdcModel, StreamDecoder, WireFormat
    from gyrod.drivers.adxrs300.serial_kernel import (
        CARRY_BYTES,
        N_COUNTERS,
        SerialFormat,
        decode_serial,
        model_arrays,
        new_state,
        required_capacity,
    )
    from gyrod.lab.emulate import encode_block
    from gyrod.lab.simulate import simulate_adxrs300

    fmt = WireFormat(fmt_name)
    block = simulate_adxrs300(duration_s=n_frames / 1000.0, rate_hz=1000.0, seed=1)
    data = encode_block(block, 0, fmt, AdcModel(), axes=axes)
    # cut at frame boundaries, per_read frames per piece (one wake-up each)
    rec = len(data) // len(block) if fmt is WireFormat.BINARY else None
    if rec is not None:
        cuts = list(range(0, len(data) + 1, rec * per_read))
    else:
        ends = [i + 1 for i, b in enumerate(data) if b == 0x0A]
        cuts = [0] + ends[per_read - 1 :: per_read]
    if cuts[-1] != len(data):
        cuts.append(len(data))
    raw = [data[a:b] for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    kfmt = int(SerialFormat.BINARY if fmt is WireFormat.BINARY else SerialFormat.ASCII)
    lo_hi, model = model_arrays()
    longest = max(len(r) for r in raw)
    rows = required_capacity(SerialFormat(kfmt), CARRY_BYTES, longest) + 1
    outs = (np.zeros(rows, np.int64), np.zeros(rows, np.int64), np.zeros((rows, 4), np.uint16),
            np.zeros((rows, 3)), np.zeros(rows), np.zeros(rows, np.uint32))
    work = np.zeros(CARRY_BYTES + longest, np.uint8)
    arrays = [np.frombuffer(r, np.uint8).copy() for r in raw]

    def kernel() -> None:
        state, counters = new_state(), np.zeros(N_COUNTERS, np.int64)
        for a in arrays:  # the copy stands for the read into work[held:] (os.readv / recv_into)
            held = state[0]
            work[held : held + a.shape[0]] = a
            decode_serial(work, a.shape[0], kfmt, state, lo_hi, model, *outs, counters)

    def wrapper() -> None:
        d = StreamDecoder(fmt)
        for p in raw:
            d.feed(p)

    kernel()
    wrapper()
    n = len(block)
    return {"kernel_us": best_time_s(kernel) / n * 1e6, "wrapper_us": best_time_s(wrapper) / n * 1e6}


def _encoder_case(per_block: int, n_frames: int, signed: bool) -> dict[str, float]:
    from gyrod.hotpath.mavlink_kernel import (
        MAX_HIGHRES_FRAME,
        SCRATCH_BYTES,
        encode_highres_imu_block,
    )
    from gyrod.mavlink import dialect as mav
    from gyrod.outputs.mavout import encode_highres_imu

    rng = np.random.default_rng(3)
    t = np.cumsum(rng.integers(900, 1100, n_frames)).astype(np.int64)
    r = rng.normal(0, 0.3, (n_frames, 3))
    tc = 30.0 + rng.normal(0, 0.1, n_frames)
    valid = np.ones(n_frames, bool)
    flags = np.full(n_frames, 0x80, np.uint32)
    key = bytes(range(32))
    blocks = [(a, min(a + per_block, n_frames)) for a in range(0, n_frames, per_block)]
    py_blocks = [(t[a:b], r[a:b], tc[a:b], valid[a:b]) for a, b in blocks]
    k_blocks = [(t[a:b], r[a:b], tc[a:b], flags[a:b]) for a, b in blocks]
    ids = np.array([1, 200, 0], np.int64)
    karr = np.frombuffer(key, np.uint8).copy()
    outbuf = np.zeros(per_block * MAX_HIGHRES_FRAME, np.uint8)
    ends = np.zeros(per_block, np.int64)
    scratch = np.zeros(SCRATCH_BYTES, np.uint8)
    w = np.zeros(64, np.int64)

    def python() -> None:
        enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=200)
        if signed:
            enc.signing.secret_key, enc.signing.sign_outgoing, enc.signing.timestamp = key, True, 1
        for tb, rb, cb, vb in py_blocks:
            encode_highres_imu(enc, tb, rb, cb, vb)

    def kernel() -> None:
        state = np.array([0, 1, -1], np.int64)
        for tb, rb, cb, fb in k_blocks:
            encode_highres_imu_block(tb, rb, cb, fb, 0x80, ids, karr, signed, 0, state, outbuf, ends, scratch, w)

    kernel()
    return {"python_us": best_time_s(python) / n_frames * 1e6, "kernel_us": best_time_s(kernel) / n_frames * 1e6}


def _parser_case(per_wake: int, n_frames: int, signed: bool) -> dict[str, float]:
    from gyrod.drivers.mavlink_in import ImuSource, MavlinkCounters, MessageSorter
    from gyrod.hotpath.mavlink_host import RawImuParser
    from gyrod.hotpath.mavlink_kernel import CARRY_BYTES, parse_mavlink_chunks
    from gyrod.mavlink import dialect as mav
    from gyrod.mavlink.signing import SignatureGuard, now_timestamp

    key = bytes(range(32))
    enc = mav.mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    ts0 = now_timestamp() + 100_000
    if signed:
        enc.signing.secret_key, enc.signing.sign_outgoing, enc.signing.timestamp = key, True, ts0
    frames = []
    for k in range(n_frames):
        frames.append(bytes(enc.raw_imu_encode(1000 * k, 1, 2, 1000, 10 + k % 50, -20, 30, 4, 5, 6, 0, 3100).pack(enc)))
        enc.seq = (enc.seq + 1) % 256
    wakes = [frames[a : a + per_wake] for a in range(0, n_frames, per_wake)]
    source = ImuSource()
    joined = [np.frombuffer(b"".join(w), np.uint8).copy() for w in wakes]
    ends = [np.cumsum([len(f) for f in w]).astype(np.int64) for w in wakes]
    work = np.zeros(CARRY_BYTES + max(a.shape[0] for a in joined), np.uint8)
    mode = 1 | (2 if signed else 0)  # ParseMode.DATAGRAM | VERIFY

    def python() -> None:
        parser = mav.mavutil.mavlink.MAVLink(None)
        parser.robust_parsing = True
        sorter = MessageSorter(source, MavlinkCounters())
        guard = SignatureGuard(key, clock=time.time) if signed else None
        for w in wakes:
            for d in w:
                data = guard.filter(d, datagram=True) if guard is not None else d
                for m in parser.parse_buffer(data) or ():
                    sorter.add(m)
            sorter.take_block()

    p = RawImuParser(source, signing_key=key if signed else None, guard_timestamp=now_timestamp())
    fresh = p.state.copy()

    def kernel() -> None:
        p.state[:] = fresh  # a new link each run (the signed case would reject the replay)
        for data, e in zip(joined, ends, strict=True):  # the copy stands for recvmmsg into work[held:]
            held = p.state[0]
            work[held : held + data.shape[0]] = data
            parse_mavlink_chunks(work, data.shape[0], e, mode, p.state, p.crc_tab, p.src, p.scale, p.key, p.streams,
                                 p.scratch, p.w, p.digest, p.out_t_us, p.out_rate, p.out_temp, p.out_flags, p.counts)

    kernel()
    return {"python_us": best_time_s(python) / n_frames * 1e6, "kernel_us": best_time_s(kernel) / n_frames * 1e6}


def bench_hotpath(report: Report = None, *, n_frames: int = 20_000) -> dict[str, Any]:
    """Every case above; ``report`` (e.g. :func:`gyrod.console.out`) gets one line per
    result as it is measured.  Returns the figures (us per frame) as a dict."""
    res: dict[str, Any] = {}

    def line(text: str) -> None:
        if report is not None:
            report(text)

    for fmt in ("binary", "ascii"):
        for board, axes in (("", (0, 1, 2)), ("x", (0,))):
            for k in (1, 4, 64):
                r = _serial_case(fmt, k, n_frames, axes)
                res[f"serial_{fmt}_{board + '_' if board else ''}{k}"] = r
                line(f"serial {fmt:6s} {board or 'xyz':3s} {k:3d} frames/read: kernel {r['kernel_us']:5.2f} us/frame, "
                     f"StreamDecoder (the kernel behind its Python API) {r['wrapper_us']:5.2f}")
    for signed in (False, True):
        for k in (1, 4, 64):
            r = _encoder_case(k, n_frames, signed)
            name = "signed" if signed else "unsigned"
            res[f"encoder_{name}_{k}"] = r
            line(f"HIGHRES_IMU {name:8s} {k:3d} frames/block: pymavlink {r['python_us']:6.2f} us/frame, kernel "
                 f"{r['kernel_us']:5.2f} ({r['python_us'] / r['kernel_us']:.0f}x)")
    for signed in (False, True):
        for k in (1, 16):
            r = _parser_case(k, n_frames, signed)
            name = "signed" if signed else "unsigned"
            res[f"raw_imu_{name}_{k}"] = r
            line(f"RAW_IMU in {name:8s} {k:3d} datagrams/wake-up: pymavlink + MessageSorter {r['python_us']:6.2f} "
                 f"us/frame, kernel {r['kernel_us']:5.2f} ({r['python_us'] / r['kernel_us']:.0f}x)")
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gyrod.lab.hotpath_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--frames", type=int, default=20_000, help="frames per timing case")
    args = p.parse_args(argv)
    res = bench_hotpath(None if args.json else out, n_frames=args.frames)
    if args.json:
        out(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
