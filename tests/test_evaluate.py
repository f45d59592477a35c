"""The evaluation harness: scenarios, metrics against closed forms, causality of every method,
and the command's output and errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from gyrod.lab import evaluate as ev

FS = 100.0
N = int((ev.STILL_S + ev.SCORED_S) * FS)


def test_scenarios_deterministic_and_as_specified() -> None:
    for sc in ev.SCENARIOS:
        a = ev.make_truth(sc, N, FS, seed=0)
        assert np.array_equal(a, ev.make_truth(sc, N, FS, seed=0))
        assert np.all(a[: int(ev.STILL_S * FS)] == 0.0)
    steps = ev.make_truth("steps", N, FS)
    assert sorted(set(np.round(steps, 6))) == [-50, -20, -5, 0, 5, 20, 50]
    assert np.sum(steps == 50.0) == 30 * FS
    veh = ev.make_truth("vehicle", N, FS)
    moving = np.abs(veh) > 0
    assert 0.15 < moving.mean() < 0.6
    rms = np.sqrt(np.mean(veh[moving] ** 2))
    assert 10.0 < rms < 16.0
    spec = np.abs(np.fft.rfft(veh)) ** 2
    f = np.fft.rfftfreq(veh.size, 1 / FS)
    assert spec[f > 5].sum() < 1e-3 * spec.sum()
    assert np.all(ev.make_truth("rot0.1", N, FS)[int(ev.STILL_S * FS):] == 0.1)
    assert not np.array_equal(veh, ev.make_truth("vehicle", N, FS, seed=1))


def test_metrics_closed_forms() -> None:
    rng = np.random.default_rng(11)
    n = 60000
    t = np.arange(n) / FS
    truth = 10 * np.sin(2 * np.pi * 0.5 * t)
    delay_s = 0.0137
    out = 0.8 * 10 * np.sin(2 * np.pi * 0.5 * (t - delay_s))
    m = ev.score(out, truth, FS)
    assert m["gain"] == pytest.approx(0.8 * np.cos(2 * np.pi * 0.5 * delay_s), rel=1e-3)
    assert m["delay_ms"] == pytest.approx(13.7, abs=0.3)
    # a line repeats within the lag search: the delay is the one within half a period, not
    # the next period's peak (5 Hz: 200 ms; 20 Hz: 50 ms).  The output here, like a line
    # tracker's, holds the line only from 10 s on: every period's peak is then as high
    for f_hz, late in ((5.0, 1), (5.0, 0), (20.0, 1), (20.0, 0), (45.0, 0)):
        line = np.sin(2 * np.pi * f_hz * t)
        for _ in range(3):
            out = np.roll(line, late) + rng.standard_normal(n) * 0.3
            out[: int(10 * FS)] = 0.0
            m = ev.score(out, line, FS)
            assert m["delay_ms"] == pytest.approx(1e3 * late / FS, abs=1.0), (f_hz, late, m["delay_ms"])
    w = rng.standard_normal(n) * 0.3
    m = ev.score(w, np.zeros(n), FS)
    assert m["rms"] == pytest.approx(0.3, rel=0.02)
    # white noise: ADEV(tau) = sigma / sqrt(fs tau)
    assert m["adev_1s"] == pytest.approx(0.3 / np.sqrt(FS), rel=0.1)
    assert m["adev_10s"] == pytest.approx(0.3 / np.sqrt(10 * FS), rel=0.25)
    assert np.isnan(m["gain"]) and np.isnan(m["delay_ms"])
    m = ev.score(np.full(n, 0.55), np.full(n, 0.5), FS)
    assert m["gain"] == pytest.approx(1.1)
    assert m["mean_last10"] == pytest.approx(0.05)


def _all_factories() -> dict[str, ev.Factory]:
    meths, _ = ev.all_methods(include_paper=True)
    return meths


@pytest.mark.parametrize("name", list(_all_factories()))
def test_every_method_causal_and_block_split_invariant(name: str) -> None:
    fac = _all_factories()[name]
    rng = np.random.default_rng(5)
    n_still = 4096
    n = 6000
    truth = np.zeros(n)
    truth[2000:3500] = 20.0 * np.sin(np.arange(1500) / 40.0)
    z = (0.4 + truth + 0.35 * rng.standard_normal(n)) * np.pi / 180
    still = (0.4 + 0.35 * rng.standard_normal(n_still)) * np.pi / 180
    u = np.ones(n, bool)
    ref = fac(still, FS).process(z, u).rate_rad_s
    for k in (1000, 2500, 4000):
        z2 = z.copy()
        z2[k:] += 0.05
        out = fac(still, FS).process(z2, u).rate_rad_s
        assert np.array_equal(out[:k], ref[:k], equal_nan=True), f"{name} not causal at {k}"
    m = fac(still, FS)
    parts = [m.process(z[a:b], u[a:b]).rate_rad_s for a, b in ((0, 7), (7, 2501), (2501, n))]
    assert np.array_equal(np.concatenate(parts), ref, equal_nan=True)


def test_ms_rate_beats_every_baseline_on_a_short_synthetic_run() -> None:
    rng = np.random.default_rng(2)
    noise = 0.4 + 0.35 * rng.standard_normal((int(360 * FS), 3))
    trials = ev.make_trials(noise, FS, ["x"], ["steps"], scored_s=300.0)
    res = ev.evaluate(trials, {**ev.baseline_methods(), "ms-rate": ev.all_methods(False)[0]["ms-rate"]})
    s = ev.summarize(res)
    best = min(v["steps"]["rms"] for k, v in s.items() if k != "ms-rate")
    assert s["ms-rate"]["steps"]["rms"] < best
    assert "ms-rate" in "\n".join(ev.format_table(s, ["steps"]))


def _gyrod(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gyrod", "evaluate", *args], capture_output=True,
                          text=True, env={**os.environ, **(env or {})}, timeout=300)


def test_command_json_on_real_noise(shared_data, tmp_path) -> None:  # type: ignore[no-untyped-def]
    p = _gyrod("--json", "--no-paper", "--scored-s", "120", "--scenario", "static",
               "--scenario", "sin2", "--plot", str(tmp_path))
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert set(doc["summary"]["ms-rate"]) == {"static", "sin2"}
    assert doc["summary"]["ms-rate"]["sin2"]["rms"] < doc["summary"]["bias"]["sin2"]["rms"]
    assert len(doc["plots"]) == 2 and all(os.path.isfile(f) for f in doc["plots"])


def test_command_errors_without_data(tmp_path) -> None:  # type: ignore[no-untyped-def]
    p = _gyrod("--no-paper", env={"GYROD_SHARED_DATA": str(tmp_path / "absent")})
    assert p.returncode == 2
    assert "GYROD_SHARED_DATA" in p.stderr and "Traceback" not in p.stderr
    p = _gyrod("--noise", str(tmp_path / "nope.csv"))
    assert p.returncode == 2 and "no such file" in p.stderr
