"""ms-rate, eq. 8b': a knock on a bias excursion ends its bout once the data after it are
quiet, on synthetic white noise (no recorded data needed)."""

from __future__ import annotations

import numpy as np
import pytest

from gyrod.estimators.ratekf import make_rate_filter

FS = 100.0
D2R = np.pi / 180.0
N0 = 6000  # 60 s still window
KNOCK_DPS = 15.0 * np.sin(np.pi * (np.arange(5) + 0.5) / 5)  # 5 samples, like gyrod evaluate's knock


def _bout_after_knock_s(seed: int, excursion_dps: float) -> float:
    """Length (s) of the motion bout a knock starts when it lands 20 s into a bias step of
    ``excursion_dps`` (below what the detector calls motion on its own)."""
    rng = np.random.default_rng(seed)
    n = N0 + 6000
    bias = np.zeros(n)
    bias[N0 + 1000 :] = excursion_dps
    k = N0 + 3000
    truth = np.zeros(n)
    truth[k : k + 5] = KNOCK_DPS
    z = (0.4 + bias + truth + 0.4 * rng.standard_normal(n)) * D2R
    m = make_rate_filter(z[:N0], FS)
    o = m.process(z, np.ones(n, bool))
    assert not o.moving[N0 : k].any()  # the excursion alone is rest
    assert o.moving[k + 4]
    ends = np.flatnonzero(~o.moving[k:])
    return float(ends[0] / FS) if ends.size else float("inf")


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_knock_on_bias_excursion_ends_within_1_8_s(seed: int) -> None:
    """A 0.04 deg/s bias excursion puts scale 4 (2.56 s) at ~2 sigma before the knock; the
    knock's samples enter the quiet test clipped to k_on sigma_0, so they add ~2 sigma there
    instead of ~9.  Measured bouts, seeds 1-3: 1.28 / 1.55 / 1.29 s (before eq. 8b': 2.88 /
    2.17 / 3.33 s; without the excursion 1.23 / 1.55 / 1.28 s, before 1.92 / 1.65 / 1.70 s)."""
    assert _bout_after_knock_s(seed, 0.04) <= 1.8
