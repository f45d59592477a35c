"""ms-rate: causality, block-split invariance, state round trip, gaps, refit, and the accuracy
targets of issue 5 on the real ADIS16405 noise (held-out half of the record, x/y/z axes).

Accuracy tests score shorter records than ``gyrod evaluate`` (240-480 s instead of 840 s) to
keep the suite fast; the margins below leave room for that."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import shared_file

from gyrod.estimators.ratekf import RateFilterSettings, make_rate_filter
from gyrod.lab import evaluate as ev

FS = 100.0
D2R = np.pi / 180.0


def _synthetic(n: int = 20000, seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """White noise (0.35 deg/s) + 0.4 deg/s bias; motion bouts and a slow turn."""
    rng = np.random.default_rng(seed)
    still = (0.4 + 0.35 * rng.standard_normal(6000)) * D2R
    t = np.arange(n) / FS
    truth = np.where((t > 20) & (t < 40), 10 * np.sin(2 * np.pi * 0.5 * t), 0.0)
    truth[(t > 80) & (t < 120)] = 30.0
    truth[t > 150] = 0.3
    z = (0.4 + truth + 0.35 * rng.standard_normal(n)) * D2R
    return still, z


def test_block_split_invariant_with_gaps_and_unusable() -> None:
    still, z = _synthetic()
    u = np.ones(z.size, bool)
    u[5000:5050] = False
    z = z.copy()
    z[5000:5050] = np.nan
    whole = make_rate_filter(still, FS).process(z, u)
    m = make_rate_filter(still, FS)
    cuts = [0, 1, 2, 777, 5025, 9000, 9001, 15000, z.size]
    parts = [m.process(z[a:b], u[a:b]) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    for f in ("rate_rad_s", "bias_rad_s", "alpha", "moving"):
        got = np.concatenate([getattr(p, f) for p in parts])
        assert np.array_equal(got, getattr(whole, f), equal_nan=True), f
    assert np.all(np.isfinite(whole.rate_rad_s))
    assert whole.moving.any() and not whole.moving.all()


def test_band_model_block_split_invariant_and_causal() -> None:
    still, z = _synthetic()
    u = np.ones(z.size, bool)
    whole = make_rate_filter(still, FS, model="band").process(z, u)
    m = make_rate_filter(still, FS, model="band")
    cuts = [0, 1, 777, 2500, 9001, z.size]
    got = np.concatenate([m.process(z[a:b], u[a:b]).rate_rad_s
                          for a, b in zip(cuts[:-1], cuts[1:], strict=True)])
    assert np.array_equal(got, whole.rate_rad_s)
    assert np.all(np.isfinite(whole.rate_rad_s)) and whole.moving.any()
    z2 = z.copy()
    z2[9000:] += 0.1
    out = make_rate_filter(still, FS, model="band").process(z2, u).rate_rad_s
    assert np.array_equal(out[:9000], whole.rate_rad_s[:9000])
    with pytest.raises(ValueError):
        make_rate_filter(still, FS, model="band", band_order=9)
    with pytest.raises(ValueError):
        make_rate_filter(still, FS, model="band", band_order=6, level_order=3)


def test_causal() -> None:
    still, z = _synthetic()
    u = np.ones(z.size, bool)
    ref = make_rate_filter(still, FS).process(z, u).rate_rad_s
    for k in (3000, 9000, 16000):
        z2 = z.copy()
        z2[k:] += 0.1
        out = make_rate_filter(still, FS).process(z2, u).rate_rad_s
        assert np.array_equal(out[:k], ref[:k])
        assert not np.array_equal(out[k:], ref[k:])


def test_state_json_round_trip_bit_exact() -> None:
    still, z = _synthetic()
    u = np.ones(z.size, bool)
    m = make_rate_filter(still, FS)
    m.process(z[:8500], u[:8500])  # mid-motion
    st = json.loads(json.dumps(m.get_state()))
    m2 = make_rate_filter(still[:100], FS, bias_tau_s=10.0)
    m2.set_state(st)
    a = m.process(z[8500:], u[8500:]).rate_rad_s
    b = m2.process(z[8500:], u[8500:]).rate_rad_s
    assert np.array_equal(a, b)


def test_skip_equals_unusable_samples() -> None:
    still, z = _synthetic()
    u = np.ones(z.size, bool)
    m1 = make_rate_filter(still, FS)
    m1.process(z[:8500], u[:8500])
    m1.skip(40)
    m2 = make_rate_filter(still, FS)
    m2.process(z[:8500], u[:8500])
    m2.process(np.zeros(40), np.zeros(40, bool))
    assert np.array_equal(m1.process(z[8540:], u[8540:]).rate_rad_s,
                          m2.process(z[8540:], u[8540:]).rate_rad_s)


def test_refit_no_jump() -> None:
    still, z = _synthetic()
    u = np.ones(z.size, bool)
    m = make_rate_filter(still, FS)
    a = m.process(z[:9000], u[:9000]).rate_rad_s
    m.refit(still * 1.5)
    b = m.process(z[9000:9001], u[9000:9001]).rate_rad_s
    ref = make_rate_filter(still, FS)
    ref.process(z[:9000], u[:9000])
    c = ref.process(z[9000:9001], u[9000:9001]).rate_rad_s
    assert abs(b[0] - c[0]) < 0.02 * D2R
    assert abs(b[0] - a[-1]) < 2.0 * D2R


def test_settings_validated() -> None:
    still, _ = _synthetic()
    with pytest.raises(ValueError):
        make_rate_filter(still, FS, order=4)
    with pytest.raises(TypeError):
        make_rate_filter(still, FS, no_such_setting=1.0)
    assert RateFilterSettings().order == 3


# ---- accuracy on the real ADIS16405 noise (held-out half) ---------------------------------

#: (scenario, scored seconds, RMS limit deg/s on x) -- target with a margin for shorter records
TARGETS = [
    ("static", 480.0, 0.015),
    ("steps", 480.0, 0.19),
    ("rot0.5", 240.0, 0.08),
    ("sin0.2", 240.0, 0.25),
    ("sin2", 240.0, 0.30),  # target 0.30: held-out x/y/z pooled 0.285 (840 s); x over 240 s 0.274
    ("vehicle", 480.0, 0.185),  # target 0.175: held-out pooled 0.172 (840 s); x over 480 s 0.180
]


@pytest.fixture(scope="module")
def heldout_noise() -> np.ndarray:
    noise, fs, _ = ev.load_noise(shared_file(ev.DEFAULT_NOISE))
    assert fs == pytest.approx(FS)
    return ev.split_noise(noise, "heldout")


@pytest.mark.parametrize("scenario,scored_s,limit", TARGETS)
def test_accuracy_heldout_x(heldout_noise: np.ndarray, scenario: str, scored_s: float,
                            limit: float) -> None:
    tr = ev.make_trials(heldout_noise, FS, ["x"], [scenario], scored_s=scored_s)[0]
    s = slice(tr.n_still, None)
    res = {}
    for name, fac in (("bias", ev.baseline_methods()["bias"]), ("ms-rate", make_rate_filter)):
        out, _ = ev.run_method(fac, tr)
        res[name] = ev.score(out[s], tr.truth_dps[s], FS)
    assert res["ms-rate"]["rms"] <= limit
    assert res["ms-rate"]["rms"] < res["bias"]["rms"]
    if scenario in ("steps", "sin0.2", "sin2", "vehicle"):
        assert abs(res["ms-rate"]["gain"] - 1.0) <= 0.01
        assert abs(res["ms-rate"]["delay_ms"]) <= 5.0


@pytest.mark.parametrize("axis", ["y", "z"])
def test_never_worse_than_bias_removal_other_axes(heldout_noise: np.ndarray, axis: str) -> None:
    trials = ev.make_trials(heldout_noise, FS, [axis], ["static", "sin2", "vehicle"], scored_s=300.0)
    for tr in trials:
        s = slice(tr.n_still, None)
        got = {}
        for name, fac in (("bias", ev.baseline_methods()["bias"]), ("ms-rate", make_rate_filter)):
            out, _ = ev.run_method(fac, tr)
            got[name] = ev.score(out[s], tr.truth_dps[s], FS)["rms"]
        assert got["ms-rate"] < got["bias"], tr.scenario


def test_slow_turn_floor(heldout_noise: np.ndarray) -> None:
    """0.1 deg/s is kept at gain >= 0.9 from 60 s after onset on every axis; 0.02 deg/s is not seen."""
    res = ev.slow_turn_floor(heldout_noise, FS, ["x", "y", "z"], rates_dps=(0.02, 0.1))
    assert min(res["0.1"]["gain_after_settle"]) >= 0.9
    assert max(res["0.1"]["first_motion_s"]) < 30.0
    assert max(res["0.02"]["gain_after_settle"]) < 0.5
