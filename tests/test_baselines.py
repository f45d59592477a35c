"""Baselines: against scipy.signal.lfilter, causality, block-split invariance, state round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import signal

from gyrod.estimators.baselines import make_bias_removal, make_butterworth, make_pt1

FS = 100.0


def _input(n: int = 3000, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    still = 0.007 + 0.006 * rng.standard_normal(500)
    z = 0.007 + 0.006 * rng.standard_normal(n) + 0.2 * np.sin(np.arange(n) / 30.0)
    return still, z


FACTORIES = [
    ("bias", lambda w: make_bias_removal(w, FS)),
    ("pt1-5", lambda w: make_pt1(w, FS, corner_hz=5.0)),
    ("bw2-20", lambda w: make_butterworth(w, FS, corner_hz=20.0)),
]


@pytest.mark.parametrize("name,fac", FACTORIES)
def test_matches_scipy_lfilter(name: str, fac) -> None:  # type: ignore[no-untyped-def]
    still, z = _input()
    m = fac(still)
    out = m.process(z, np.ones(z.size, bool)).rate_rad_s
    x = z - still.mean()
    if name == "bias":
        ref = x
    elif name == "pt1-5":
        a = 1 - np.exp(-2 * np.pi * 5 / FS)
        ref = signal.lfilter([a], [1, -(1 - a)], x)
    else:
        b, a = signal.butter(2, 20.0, fs=FS)
        ref = signal.lfilter(b, a, x)
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-15)


@pytest.mark.parametrize("name,fac", FACTORIES)
def test_causal_and_block_split_invariant(name: str, fac) -> None:  # type: ignore[no-untyped-def]
    still, z = _input()
    u = np.ones(z.size, bool)
    u[700:710] = False
    whole = fac(still).process(z, u).rate_rad_s
    m = fac(still)
    parts = [m.process(z[a:b], u[a:b]).rate_rad_s for a, b in ((0, 1), (1, 999), (999, 1000), (1000, z.size))]
    assert np.array_equal(np.concatenate(parts), whole)
    k = 1500
    z2 = z.copy()
    z2[k:] += 1.0
    pert = fac(still).process(z2, u).rate_rad_s
    assert np.array_equal(pert[:k], whole[:k])
    assert not np.array_equal(pert[k:], whole[k:])


def test_unusable_samples_hold_and_state_round_trip() -> None:
    still, z = _input()
    u = np.ones(z.size, bool)
    u[100:120] = False
    z = z.copy()
    z[100:120] = np.nan
    m = make_pt1(still, FS, corner_hz=1.0)
    out = m.process(z[:1000], u[:1000]).rate_rad_s
    assert np.all(np.isfinite(out))
    assert np.all(out[100:120] == out[99])
    st = json.loads(json.dumps(m.get_state()))
    m2 = make_pt1(still, FS, corner_hz=1.0)
    m2.set_state(st)
    assert np.array_equal(m.process(z[1000:], u[1000:]).rate_rad_s,
                          m2.process(z[1000:], u[1000:]).rate_rad_s)


def test_refit_slews_without_jump() -> None:
    still, z = _input()
    m = make_bias_removal(still, FS)
    m.process(z[:500], np.ones(500, bool))
    m.refit(still + 0.01)  # a 0.01 rad/s bias change
    out = m.process(np.full(200, still.mean()), np.ones(200, bool)).rate_rad_s
    assert np.max(np.abs(np.diff(out))) < 0.01 / 50
    assert out[-1] == pytest.approx(-0.01, abs=1e-12)
