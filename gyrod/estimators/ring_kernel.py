"""The two fixed-size rings of the steady state, one compiled writer each.

* :func:`ring_extend`: the pipeline's ring of recent samples (:class:`gyrod.ring.RingBuffer`),
  time and three rates per slot;
* :func:`line_push`: a line search's window of the bias-compensated measurement z - b
  (:class:`gyrod.estimators.ratekf.LineSearch`).

Both are called from Python (the class methods) and from :func:`gyrod.hotpath.active_kernel.ms_rate_active`
(inlined there), so the Python path and the compiled steady state write the rings with the same
code.  Units: ``t_us`` sensor time in integer microseconds, rates rad/s.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from gyrod.estimators.jit import njit

F64Array = npt.NDArray[np.float64]
I64Array = npt.NDArray[np.int64]


@njit(cache=True)
def ring_extend(ring_t_us: I64Array, ring_rate_rad_s: F64Array, t_us: I64Array, rate_rad_s: F64Array, n: int,
                pos_count: I64Array, at: int) -> None:
    """Append samples 0..n-1 (``t_us`` int64[n], ``rate_rad_s`` float64[n, 3]) to the ring
    ``ring_t_us`` int64[cap] / ``ring_rate_rad_s`` float64[cap, 3]; the oldest fall out when
    it is full, only the newest ``cap`` are written when ``n >= cap``.  A rate that is not
    finite is stored as NaN (an unusable sample).  ``pos_count[at]`` is the write position and
    ``pos_count[at + 1]`` the samples held, both advanced (the position by ``n`` modulo
    ``cap``)."""
    cap = ring_t_us.shape[0]
    pos = pos_count[at]
    i0 = n - cap if n >= cap else 0
    p = pos
    for i in range(i0, n):
        ring_t_us[p] = t_us[i]
        for a in range(3):
            r = rate_rad_s[i, a]
            ring_rate_rad_s[p, a] = r if math.isfinite(r) else np.nan
        p += 1
        if p == cap:
            p = 0
    pos_count[at] = pos if n >= cap else p
    pos_count[at + 1] = min(pos_count[at + 1] + n, cap)


@njit(cache=True)
def line_push(buf: F64Array, v: F64Array, m: int, pos: int) -> int:
    """Append ``v[0..m-1]`` to the ring ``buf`` (length n_fft, the oldest sample at ``pos``),
    a value that is not finite as 0.0; when ``m >= n_fft`` the buffer becomes the last n_fft
    values with the oldest at 0.  Returns the new position (``LineSearch.pos``)."""
    nfft = buf.shape[0]
    if m >= nfft:
        for i in range(nfft):
            x = v[m - nfft + i]
            buf[i] = x if math.isfinite(x) else 0.0
        return 0
    p = pos
    for i in range(m):  # over the oldest samples
        x = v[i]
        buf[p] = x if math.isfinite(x) else 0.0
        p += 1
        if p == nfft:
            p = 0
    return p


def prepare() -> None:
    """Compile (or load) both writers for the types their Python callers pass (for the
    ahead-of-time build and the daemon's warm-up)."""
    pc = np.zeros(2, np.int64)
    ring_extend(np.zeros(4, np.int64), np.zeros((4, 3)), np.arange(2, dtype=np.int64), np.zeros((2, 3)), 2, pc, 0)
    line_push(np.zeros(4), np.zeros(2), 2, 0)
