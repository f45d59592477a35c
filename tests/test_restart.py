"""``AxisMethod.restart``: forget the dynamic state, keep the model and the bias; and
``from_state``: a method rebuilt from a saved state continues bit-exactly."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from gyrod.estimators import paper as paper_module
from gyrod.estimators.baselines import LowPassMethod, make_bias_removal, make_butterworth, make_pt1
from gyrod.estimators.filtering import AxisOutput
from gyrod.estimators.identify import stationary_p
from gyrod.estimators.methods import PAPER_METHODS, make_method, method_from_state, method_names
from gyrod.estimators.ratekf import RateFilter

RATE_HZ = 100.0


def window(seed: int, n: int = 3000, bias: float = 0.007) -> np.ndarray:
    return bias + np.random.default_rng(seed).normal(0.0, 0.006, n)


@pytest.mark.parametrize("name", ["ar-skf", "ms-fakf"])
def test_kalman_restart_is_a_fresh_filter_on_the_same_model(name: str) -> None:
    w = window(1)
    m = make_method(name, w, RATE_HZ)
    fresh = make_method(name, w, RATE_HZ)
    ones = np.ones(500, np.bool_)
    m.process(window(2, 500) + 0.05, ones)  # some motion: x, P, the innovation window move
    model = m.model
    m.restart()
    assert m.model is model
    assert not m.x.any()
    np.testing.assert_array_equal(m.p, stationary_p(model))
    z = window(3, 500)
    np.testing.assert_array_equal(m.process(z, ones).rate_rad_s, fresh.process(z, ones).rate_rad_s)


@pytest.mark.parametrize("factory", [make_pt1, make_butterworth])
def test_a_low_pass_restarted_in_motion_passes_the_rate_at_once(factory: object) -> None:
    w = window(4)
    m = factory(w, RATE_HZ, corner_hz=5.0)  # type: ignore[operator]
    bias = float(np.mean(w))
    m.process(np.full(200, bias), np.ones(200, np.bool_))  # at rest: the filter holds 0
    m.restart()
    out = m.process(np.full(50, bias + 0.1), np.ones(50, np.bool_))  # 0.1 rad/s from the first sample
    np.testing.assert_allclose(out.rate_rad_s, 0.1, rtol=1e-12)
    np.testing.assert_allclose(out.bias_rad_s, bias)
    # without the restart the same input ramps up from 0 (the filter's memory)
    m2 = factory(w, RATE_HZ, corner_hz=5.0)  # type: ignore[operator]
    m2.process(np.full(200, bias), np.ones(200, np.bool_))
    assert m2.process(np.full(50, bias + 0.1), np.ones(50, np.bool_)).rate_rad_s[0] < 0.05


def test_a_restart_keeps_a_pending_bias_slew_as_its_target() -> None:
    m = make_pt1(window(5), RATE_HZ, corner_hz=5.0)
    m.swap(0.02)
    m.restart()
    out = m.process(np.full(10, 0.02), np.ones(10, np.bool_))
    np.testing.assert_allclose(out.bias_rad_s, 0.02)
    np.testing.assert_allclose(out.rate_rad_s, 0.0, atol=1e-15)


def test_pt1_corner_is_checked_against_the_rate() -> None:
    with pytest.raises(ValueError, match="below the Nyquist rate of 10 Hz"):
        make_pt1(window(6), 10.0, corner_hz=5.0)


def test_bias_removal_and_ms_rate_restart_keep_the_bias() -> None:
    w = window(7)
    for name in ("none", "ms-rate"):
        m = make_method(name, w, RATE_HZ)
        m.process(window(8, 1000), np.ones(1000, np.bool_))
        before = m.process(np.full(1, 0.007), np.ones(1, np.bool_)).bias_rad_s[-1]
        m.restart()
        after = m.process(np.full(1, 0.007), np.ones(1, np.bool_)).bias_rad_s[-1]
        assert after == pytest.approx(before, abs=1e-6)


def test_axis_output_vib_hz_defaults_to_zeros_and_concatenates() -> None:
    e = np.ones(3)
    a = AxisOutput(e, e, e, e, e, np.zeros(3, np.bool_))
    assert a.vib_hz is not None and a.vib_hz.tolist() == [0.0, 0.0, 0.0]
    b = AxisOutput(e, e, e, e, e, np.zeros(3, np.bool_), np.full(3, 12.5))
    assert AxisOutput.concat([a, b]).vib_hz_array.tolist() == [0, 0, 0, 12.5, 12.5, 12.5]


def _same(a: AxisOutput, b: AxisOutput) -> None:
    for f in AxisOutput.__slots__:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


@pytest.mark.parametrize("name", method_names())
def test_a_method_from_its_saved_state_continues_bit_exactly(name: str) -> None:
    m = make_method(name, window(11), RATE_HZ)
    m.process(window(12, 500), np.ones(500, np.bool_))
    state = json.loads(json.dumps(m.get_state()))  # what a state file holds
    again = method_from_state(name, state)
    assert type(again) is type(m) and again.get_state() == state
    z, ok = window(13, 700), np.ones(700, np.bool_)
    ok[100:110] = False
    _same(m.process(z, ok), again.process(z, ok))


@pytest.mark.parametrize("factory", [make_bias_removal, make_pt1, make_butterworth])
def test_a_baseline_from_its_saved_state_continues_bit_exactly(factory: Any) -> None:
    m = factory(window(14), RATE_HZ)
    m.process(window(15, 500), np.ones(500, np.bool_))
    m.swap(0.01)  # a bias slew under way is state too
    again = LowPassMethod.from_state(json.loads(json.dumps(m.get_state())))
    z, ok = window(16, 700), np.ones(700, np.bool_)
    _same(m.process(z, ok), again.process(z, ok))


def test_from_state_identifies_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    names = ("none", *PAPER_METHODS)
    states = {n: make_method(n, window(17), RATE_HZ).get_state() for n in names}

    def refuse(*args: object, **kw: object) -> None:
        raise AssertionError("identified a model")

    monkeypatch.setattr(paper_module, "identify", refuse)
    monkeypatch.setattr(paper_module, "identify_single", refuse)
    for n in names:
        assert method_from_state(n, states[n]).get_state() == states[n]
    rate_state = make_method("ms-rate", window(17), RATE_HZ).get_state()
    monkeypatch.setattr(RateFilter, "_identify", refuse)
    assert method_from_state("ms-rate", rate_state).get_state() == rate_state


def test_from_state_refuses_another_methods_state() -> None:
    state = make_method("ms-skf", window(18), RATE_HZ).get_state()
    with pytest.raises(ValueError, match="cannot load into 'ms-fakf'"):
        method_from_state("ms-fakf", state)


def test_a_vib_hz_left_out_is_read_only_so_no_reader_can_change_a_shared_array() -> None:
    e = np.ones(4)
    a = AxisOutput(e, e, e, e, e, np.zeros(4, np.bool_))
    with pytest.raises(ValueError, match="read-only"):
        a.vib_hz_array[0] = 5.0
    assert AxisOutput(e, e, e, e, e, np.zeros(4, np.bool_)).vib_hz_array.tolist() == [0.0] * 4
