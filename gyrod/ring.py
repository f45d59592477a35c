"""A fixed-capacity ring buffer of recent samples (three axes), allocated once."""

from __future__ import annotations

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
        self._pos = 0
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def clear(self) -> None:
        self._pos = 0
        self._count = 0

    def extend(self, t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64]) -> None:
        """Append a block (oldest samples fall out when the buffer is full)."""
        n = t_us.shape[0]
        if n >= self.capacity:
            t_us, rate_rad_s, n = t_us[-self.capacity:], rate_rad_s[-self.capacity:], self.capacity
        first = min(n, self.capacity - self._pos)
        self.t_us[self._pos:self._pos + first] = t_us[:first]
        self.rate_rad_s[self._pos:self._pos + first] = rate_rad_s[:first]
        rest = n - first
        if rest:
            self.t_us[:rest] = t_us[first:]
            self.rate_rad_s[:rest] = rate_rad_s[first:]
        self._pos = (self._pos + n) % self.capacity
        self._count = min(self._count + n, self.capacity)

    def position(self) -> tuple[int, int]:
        """(write position, samples held): the state a compiled writer of :attr:`t_us` and
        :attr:`rate_rad_s` (:mod:`gyrod.hotpath.active_kernel`) starts from."""
        return self._pos, self._count

    def set_position(self, pos: int, count: int) -> None:
        """Take over the state a compiled writer left (see :meth:`position`)."""
        if not (0 <= pos < self.capacity and 0 <= count <= self.capacity):
            raise ValueError(f"ring position {pos} / count {count} out of range for capacity {self.capacity}")
        self._pos = pos
        self._count = count

    def latest(self, n: int | None = None) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
        """Copies of the newest ``n`` samples (all held when None), oldest first."""
        n = self._count if n is None else min(n, self._count)
        idx = (np.arange(self._pos - n, self._pos)) % self.capacity
        return self.t_us[idx], self.rate_rad_s[idx]
