"""Cost of one diagnostics call of the daemon: 14 NAMED_VALUE_FLOAT values at once, sent
the old way (one ``send_named_float`` per value: pymavlink's ``named_value_float_encode`` +
``pack`` and one datagram each, as :class:`~gyrod.outputs.mavout.MavlinkSink` did before
:meth:`~gyrod.outputs.mavout.MavlinkSink.send_named_floats`) and the new way (one compiled
call, one datagram), unsigned and signed, to a UDP socket on 127.0.0.1.

The old path is reproduced here as it was (the sink's rate limit, name check, ``float`` /
NaN, then ``_send_message``); the new path is the sink's own method.  The sink's clock
advances 0.1 s per call, so the rate limit (10 Hz) passes every value, as in the daemon.
Parts of the new path are timed alone too: the kernel call (``encode_named_floats``) and
one ``send`` of its datagram.  Times: the best of ``--repeat`` batches of ``--calls`` calls
(:func:`gyrod.lab.timing.best_time_s`), the receiver drained between batches (untimed), in
us per 14-value call.  That is a warm cache, which the daemon's call 10 times a second does
not have: ``--cold`` times each call alone after writing over 32 MB (untimed), as the other
work between two diagnostics calls evicts the encoders' code and data, and gives the median
and the best call.  Kernels from a library built ahead of time when ``GYROD_KERNEL_DIR``
holds one (the guard's cost included), else numba's JIT.  Run it as ``python -m
gyrod.lab.named_float_bench`` (``--json``).
"""

from __future__ import annotations

import argparse
import json
import math
import socket
from typing import Any

from gyrod.console import out
from gyrod.lab.timing import best_time_s

#: the daemon's diagnostics (gyrod.daemon._send_diagnostics), three axes
NAMES = ("in_errors", "model_src", "bias_x", "bias_y", "bias_z", "alpha_x", "alpha_y", "alpha_z",
         "still_x", "still_y", "still_z", "vib_hz_x", "vib_hz_y", "vib_hz_z")


def _old_send_named_float(sink: Any, name: str, value: float, time_boot_ms: int) -> bool:
    """``MavlinkSink.send_named_float`` before ``send_named_floats`` (commit ec7e17a)."""
    from gyrod.errors import ConfigError  # noqa: PLC0415

    raw = name.encode("ascii", errors="strict") if name.isascii() else b""
    if not raw or len(raw) > 10:
        raise ConfigError(f"NAMED_VALUE_FLOAT name {name!r} must be 1-10 ASCII characters")
    now = sink._clock()
    last = sink._named_last.get(name)
    if last is not None and now - last < sink._min_named_interval_s - 1e-6:
        sink.counters.rate_limited += 1
        return False
    sink._named_last[name] = now
    v = float(value) if math.isfinite(value) else math.nan
    msg = sink._enc.named_value_float_encode(int(time_boot_ms) & 0xFFFFFFFF, raw, v)
    return bool(sink._send_message(msg))


def _drain(sock: socket.socket) -> int:
    n = 0
    while True:
        try:
            sock.recv(65536)
        except BlockingIOError:
            return n
        n += 1


def _case(signed: bool, calls: int, repeat: int, cold: bool = False) -> dict[str, float]:
    import numpy as np  # noqa: PLC0415

    from gyrod.outputs.mavout import MavlinkSink  # noqa: PLC0415

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    clock = [1000.0]

    def tick() -> float:
        clock[0] += 0.1
        return clock[0]

    sink = MavlinkSink(f"udpout:127.0.0.1:{rx.getsockname()[1]}", signing_key=bytes(range(32)) if signed else None,
                       clock=tick)
    rng = np.random.default_rng(3)
    values = {n: float(v) for n, v in zip(NAMES, rng.normal(0.0, 1.0, len(NAMES)), strict=True)}
    values["vib_hz_z"] = math.nan  # an axis without a vibration line
    ms = [0]

    def old() -> None:
        for _ in range(calls):
            ms[0] += 100
            for name, v in values.items():
                _old_send_named_float(sink, name, v, ms[0])

    def new() -> None:
        for _ in range(calls):
            ms[0] += 100
            sink.send_named_floats(values, ms[0])

    hi = sink._hi
    names = sink._named_set(tuple(values))
    vals = np.array(list(values.values()))

    def kernel() -> None:
        for _ in range(calls):
            hi.encode_named_floats(names, vals, 1234)

    nbytes, _ = hi.encode_named_floats(names, vals, 1234)
    view = hi.named_out.data[:nbytes]

    def send() -> None:
        for _ in range(calls):
            sink._sock.send(view)

    if cold:
        calls = 1
        junk = np.zeros(32 << 20, np.uint8)

    def timed(fn: Any) -> float:
        fn()  # warm: compiled, caches filled
        if cold:
            times = []
            for _ in range(repeat):
                _drain(rx)
                np.add(junk, 1, out=junk)  # evict the caches
                times.append(best_time_s(fn, repeat=1))
            return float(np.median(times)) * 1e6
        best = math.inf
        for _ in range(repeat):
            _drain(rx)
            best = min(best, best_time_s(fn, repeat=1))
        return best / calls * 1e6

    try:
        res = {"old_us": timed(old), "new_us": timed(new), "kernel_us": timed(kernel), "send_us": timed(send)}
        assert sink.counters.rate_limited == 0 and sink.counters.dropped == 0, sink.counters
    finally:
        sink.close()
        rx.close()
    res["ratio"] = res["old_us"] / res["new_us"]
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gyrod.lab.named_float_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--calls", type=int, default=20, help="14-value calls per timed batch (default 20)")
    p.add_argument("--repeat", type=int, default=200, help="batches; the best counts (default 200)")
    p.add_argument("--cold", action="store_true", help="each call alone after evicting the caches: the median")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    from gyrod.estimators import jit  # noqa: PLC0415
    from gyrod.hotpath import mavlink_kernel  # noqa: PLC0415

    res: dict[str, Any] = {"kernels": "library" if jit.using_library(mavlink_kernel) else "jit", "values": len(NAMES)}
    for signed in (False, True):
        res["signed" if signed else "unsigned"] = _case(signed, a.calls, a.repeat, a.cold)
    if a.json:
        out(json.dumps(res))
        return 0
    how = f"median of {a.repeat} calls, each after evicting the caches" if a.cold else f"best of {a.repeat} batches"
    res["timing"] = how
    out(f"{len(NAMES)} NAMED_VALUE_FLOAT values per call, kernels: {res['kernels']}; us per call ({how})")
    for case in ("unsigned", "signed"):
        r = res[case]
        out(f"  {case:8s}  old {r['old_us']:7.1f}   new {r['new_us']:6.1f}   (kernel {r['kernel_us']:5.1f}, "
            f"send {r['send_us']:5.1f})   x{r['ratio']:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
