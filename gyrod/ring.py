"""A fixed-capacity ring buffer of recent samples (three axes), allocated once.

The append is :func:`gyrod.estimators.ring_kernel.ring_extend`, the compiled writer the pipeline's
steady state uses too; it is imported on the first append, so importing this module loads no
compiler (``tests/test_layout.py``: the daemon's start-up import closure).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt


class RingBuffer:
    """The last ``capacity`` samples: time (us) and rate per axis (rad/s, NaN where the
    sample was unusable on that axis).  Memory is fixed at construction."""

    def __init__(self, capacity: int) -> None:
        if capacity < 64:
            raise ValueError("ring buffer capacity must be at least 64 samples")
        self.capacity = capacity
        self.t_us = np.zeros(capacity, np.int64)
        self.rate_rad_s = np.full((capacity, 3), np.nan)
        self._pc = np.zeros(2, np.int64)  # write position, samples held (ring_extend's state)
        self._extend: Callable[..., Any] | None = None

    def __len__(self) -> int:
        return int(self._pc[1])

    @property
    def _pos(self) -> int:
        return int(self._pc[0])

    @property
    def _count(self) -> int:
        return int(self._pc[1])

    def clear(self) -> None:
        self._pc[:] = 0

    def extend(self, t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64]) -> None:
        """Append a block: ``t_us`` int64[n], ``rate_rad_s`` float64[n, 3] (oldest samples fall
        out when the buffer is full; a rate that is not finite is held as NaN)."""
        if self._extend is None:
            from gyrod.estimators.ring_kernel import ring_extend  # noqa: PLC0415 (the compiler: on first use)

            self._extend = ring_extend
        t = np.require(t_us, np.int64, ("C", "W"))
        r = np.require(rate_rad_s, np.float64, ("C", "W"))
        self._extend(self.t_us, self.rate_rad_s, t, r, t.shape[0], self._pc, 0)

    def position(self) -> tuple[int, int]:
        """(write position, samples held): the state a compiled writer of :attr:`t_us` and
        :attr:`rate_rad_s` (:mod:`gyrod.hotpath.active_kernel`) starts from."""
        return self._pos, self._count

    def set_position(self, pos: int, count: int) -> None:
        """Take over the state a compiled writer left (see :meth:`position`)."""
        if not (0 <= pos < self.capacity and 0 <= count <= self.capacity):
            raise ValueError(f"ring position {pos} / count {count} out of range for capacity {self.capacity}")
        self._pc[0] = pos
        self._pc[1] = count

    def latest(self, n: int | None = None) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
        """Copies of the newest ``n`` samples (all held when None), oldest first."""
        n = self._count if n is None else min(n, self._count)
        idx = (np.arange(self._pos - n, self._pos)) % self.capacity
        return self.t_us[idx], self.rate_rad_s[idx]
