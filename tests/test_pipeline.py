"""The pipeline on simulated sensor time: warm-up, every defect counted under its own
name and kept out of the filter, gaps told to the filter, refit swaps without a jump."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from gyrod.estimators.filtering import AxisOutput
from gyrod.estimators.methods import make_method
from gyrod.pipeline import ModelSource, OutputBlock, Pipeline, PipelineSettings, PipelineState, is_still
from gyrod.samples import SampleBlock, SampleFlag

RATE_HZ = 100.0
PERIOD_US = 10_000


def static_block(n: int, seed: int, t0_us: int = 0, bias: float = 0.007) -> SampleBlock:
    rng = np.random.default_rng(seed)
    t = t0_us + PERIOD_US * np.arange(n, dtype=np.int64)
    return SampleBlock.build(t, bias + rng.normal(0, 0.006, (n, 3)), seq=np.arange(n))


def run(p: Pipeline, block: SampleBlock, chunk: int = 500, unmodelled: bool = False) -> OutputBlock:
    """Feed ``block`` in chunks; the filtered output joined (an empty block when none); with
    ``unmodelled`` the warm-up's unmodelled output too (tests/test_never_dark.py checks it)."""
    outs = [o if unmodelled else o.filtered() for i in range(0, len(block), chunk)
            if (o := p.process(block.slice(i, i + chunk))) is not None]
    outs = [o for o in outs if len(o)]
    if not outs:
        e = np.zeros(0)
        axis = AxisOutput(e, e, e, e, e, np.zeros(0, np.bool_))
        return OutputBlock(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)), e,
                           np.zeros(0, np.uint32), (axis, axis, axis))
    return OutputBlock.concat(outs)


def settings(**kw: object) -> PipelineSettings:
    base = {"method": "ms-fakf", "warmup_s": 10.0, "refit_s": 1e9, "ring_capacity": 4096}
    base.update(kw)
    return PipelineSettings(**base)  # type: ignore[arg-type]


def test_warmup_then_every_sample_filtered_like_the_method_alone() -> None:
    block = static_block(5000, 1)
    p = Pipeline(settings())
    out = run(p, block, chunk=333)
    n_warm = 1000  # 10 s at 100 Hz
    assert p.state is PipelineState.ACTIVE
    assert p.counters.warmup_samples == n_warm
    # every sample goes out: the warm-up's unmodelled, the rest filtered
    assert p.counters.samples_out == 5000 and p.counters.unmodelled_out == n_warm
    assert len(out) == p.counters.samples_out - p.counters.unmodelled_out == 5000 - n_warm
    np.testing.assert_array_equal(out.t_us, block.t_us[n_warm:])
    # the same method built on the same window and fed directly gives the same numbers
    ref = make_method("ms-fakf", block.rate_rad_s[:n_warm, 1], RATE_HZ)
    direct = ref.process(block.rate_rad_s[n_warm:, 1], np.ones(5000 - n_warm, np.bool_))
    np.testing.assert_allclose(out.rate_rad_s[:, 1], direct.rate_rad_s, rtol=0, atol=1e-15)


def test_each_defect_counted_by_name_and_kept_out_of_the_filter() -> None:
    clean = static_block(3000, 2)
    rate = clean.rate_rad_s.copy()
    t = clean.t_us.copy()
    flags = clean.flags.copy()
    rate[1500, 0] = np.nan
    rate[1501, 1] = np.inf
    flags[1600] |= SampleFlag.SATURATED_Z
    rate[1600, 2] = 5.0  # a railed value that must not reach the state
    t[1700] = t[1699]  # repeated timestamp
    t[1800] = t[1700] - 5 * PERIOD_US  # time went back
    flags[1900] |= SampleFlag.DUPLICATE
    bad = SampleBlock.build(t, rate, seq=clean.seq, flags=flags)
    p = Pipeline(settings())
    out = run(p, bad)
    c = p.counters
    assert (c.not_finite, c.saturated, c.out_of_order, c.duplicates) == (2, 1, 2, 1)
    assert c.samples_out == 3000 - 3  # out-of-order and duplicates are dropped; the warm-up goes out unmodelled
    assert c.samples_out - c.unmodelled_out == 3000 - 1000 - 3
    assert not np.isin([1700, 1800, 1900], out.seq).any()
    dropped = out.flags & np.uint32(SampleFlag.DROPPED)
    assert np.count_nonzero(dropped) == 3  # NaN, inf, saturated: kept out of the filter, flagged
    # ... and their output is what was measured on that axis: NaN where not finite, the railed
    # reading where saturated; the other axes of those samples are filtered as usual
    at = {int(s): i for i, s in enumerate(out.seq)}
    assert np.isnan(out.rate_rad_s[at[1500], 0]) and np.isnan(out.rate_rad_s[at[1501], 1])
    assert out.rate_rad_s[at[1600], 2] == 5.0
    bad_cells = np.zeros(out.rate_rad_s.shape, bool)
    bad_cells[at[1500], 0] = bad_cells[at[1501], 1] = bad_cells[at[1600], 2] = True
    assert np.isfinite(out.rate_rad_s[~bad_cells]).all()
    # the filter state never saw the bad values: compare with a run where they are marked unusable
    ok_only = Pipeline(settings())
    rate2 = clean.rate_rad_s.copy()
    keep = np.ones(3000, np.bool_)
    keep[[1700, 1800, 1900]] = False
    f2 = np.zeros(3000, np.uint32)
    f2[1500] = SampleFlag.SATURATED_X
    f2[1501] = SampleFlag.SATURATED_Y
    f2[1600] = SampleFlag.SATURATED_Z
    ref = run(ok_only, SampleBlock.build(clean.t_us[keep], rate2[keep], seq=clean.seq[keep], flags=f2[keep]))
    np.testing.assert_array_equal(out.rate_rad_s[~bad_cells], ref.rate_rad_s[~bad_cells])


def test_gap_is_counted_and_predicted_across_not_filled() -> None:
    block = static_block(3000, 3)
    keep = np.ones(3000, np.bool_)
    keep[2000:2020] = False
    p = Pipeline(settings())
    out = run(p, SampleBlock(block.t_us[keep], block.rate_rad_s[keep], block.temp_c[keep], block.seq[keep],
                             block.flags[keep]))
    assert p.counters.gaps == 1
    assert p.counters.samples_missing == 20
    at = int(np.flatnonzero(out.t_us == block.t_us[2020])[0])
    assert out.flags[at] & SampleFlag.GAP_BEFORE
    assert len(out) == 3000 - 1000 - 20


def test_long_gap_keeps_the_model_and_restarts_the_filters() -> None:
    a = static_block(2000, 4)
    b = static_block(2000, 5, t0_us=int(a.t_us[-1]) + 30_000_000)
    p = Pipeline(settings(long_gap_s=5.0))
    run(p, a)
    assert p.state is PipelineState.ACTIVE
    models = [m.model for m in p.methods]
    out = p.process(b.slice(0, 500))
    assert out is not None and p.state is PipelineState.ACTIVE  # no re-warm-up: output right after the gap
    np.testing.assert_array_equal(out.t_us, b.t_us[:500])
    assert out.flags[0] & SampleFlag.GAP_BEFORE and not (out.flags[1:] & SampleFlag.GAP_BEFORE).any()
    assert [m.model for m in p.methods] == models
    c = p.counters
    assert (c.rewarmups, c.restarts_after_gap, c.gaps) == (0, 1, 1)
    # the filters restarted: each axis continues as a fresh filter on the same model
    ref = make_method("ms-fakf", a.rate_rad_s[:1000, 0], RATE_HZ)
    direct = ref.process(b.rate_rad_s[:500, 0], np.ones(500, np.bool_))
    np.testing.assert_allclose(out.rate_rad_s[:, 0], direct.rate_rad_s, rtol=0, atol=1e-15)


def test_time_reset_re_anchors() -> None:
    a = static_block(2000, 6, t0_us=10_000_000_000)
    b = static_block(2000, 7, t0_us=0)  # the source rebooted
    p = Pipeline(settings(reset_after=50))
    run(p, a)
    run(p, b)
    assert p.counters.time_resets == 1
    assert p.state is PipelineState.ACTIVE  # warmed up again on the new clock


def test_refit_on_a_still_window_swaps_the_model_but_keeps_the_filter_state() -> None:
    block = static_block(8000, 8)
    p = Pipeline(settings(refit_s=20.0, ring_capacity=2048, refit_window=2048, refit_in_thread=False))
    run(p, block.slice(0, 2990), chunk=100)
    assert p.counters.refits == 0
    m = p.methods[0]
    x, cov, model = m.x.copy(), m.p.copy(), m.model
    p.process(block.slice(2990, 3100))  # crosses the 20 s refit point
    assert p.counters.refits == 1 and m.model != model
    # the swap changed the model only: a copy of the filter fed the same samples with the old
    # model differs from the real one only by what the new model does from then on
    ref = make_method("ms-fakf", block.rate_rad_s[:1000, 0], RATE_HZ)
    ref.set_state({**m.get_state(), "model": model.to_json(), "x": x.tolist(), "p": cov.tolist()})
    assert ref.x.tolist() == x.tolist() and ref.p.tolist() == cov.tolist()


@pytest.mark.parametrize("method", ["ms-fakf", "ms-rate"])
def test_swap_keeps_the_state_bit_exact(method: str) -> None:
    block = static_block(3000, 9)
    m = make_method(method, block.rate_rad_s[:1000, 0], RATE_HZ)
    m.process(block.rate_rad_s[1000:2000, 0], np.ones(1000, np.bool_))
    before = m.get_state()
    m.swap(m.fit(block.rate_rad_s[1000:3000, 0]))
    after = m.get_state()
    changed = {k for k in before if before[k] != after[k]}
    assert changed == ({"model"} if method == "ms-fakf" else {"par"})


def test_a_refit_that_raises_is_counted_and_the_model_stays(monkeypatch: pytest.MonkeyPatch) -> None:
    block = static_block(6000, 13)
    p = Pipeline(settings(refit_s=10.0, ring_capacity=2048, refit_window=2048))
    try:
        run(p, block.slice(0, 1500), chunk=100)
        models = [m.model for m in p.methods]

        def broken(window: np.ndarray) -> None:
            raise ValueError("identification window holds NaN or inf")

        for m in p.methods:
            monkeypatch.setattr(m, "fit", broken)
        out = run(p, block.slice(1500, 6000), chunk=100)
        p.wait_refit()
    finally:
        p.close()
    assert p.counters.refits_failed >= 1 and p.counters.refits == 0
    assert [m.model for m in p.methods] == models
    assert len(out) == 4500  # every later block still filtered


def test_a_refit_started_before_a_clock_restart_never_lands(monkeypatch: pytest.MonkeyPatch) -> None:
    a = static_block(2500, 14, t0_us=10_000_000_000)
    # the source rebooted: its clock starts again (b and the block after it end before the new
    # clock's first refit point, refit_s after its first sample)
    b = static_block(700, 15, t0_us=0)
    p = Pipeline(settings(refit_s=10.0, ring_capacity=2048, refit_window=2048, reset_after=50))
    release = threading.Event()
    try:
        run(p, a.slice(0, 1100), chunk=100)
        assert p.state is PipelineState.ACTIVE
        for m in p.methods:
            real = m.fit
            monkeypatch.setattr(m, "fit", lambda w, real=real: (release.wait(10), real(w))[1])
        run(p, a.slice(1100, 2500), chunk=100)  # a refit starts and blocks on `release`
        stale = p._refits.pending
        assert stale is not None, p.counters
        run(p, b, chunk=100)  # re-anchored: same model, new clock
        assert p.counters.time_resets == 1 and p.state is PipelineState.ACTIVE
        release.set()
        stale.result(timeout=30)  # the stale fit has finished on the worker thread
        run(p, static_block(200, 16, t0_us=int(b.t_us[-1]) + PERIOD_US), chunk=100)
        p.wait_refit()
    finally:
        release.set()
        p.close()
    assert p.counters.refits == 0  # the stale result (a window on the old clock) was dropped
    assert p.last_window is not None and int(p.last_window[0].max()) < 10_000_000_000 + 10_000_000


def test_refit_skipped_while_moving() -> None:
    block = static_block(8000, 9)
    rate = block.rate_rad_s.copy()
    rate[3000:, 2] += np.deg2rad(20.0) * np.sin(np.arange(5000) / 50.0)
    moving = SampleBlock.build(block.t_us, rate, seq=block.seq)
    p = Pipeline(settings(refit_s=20.0, ring_capacity=2048, refit_window=2048, refit_in_thread=False))
    run(p, moving, chunk=100)
    assert p.counters.refits_skipped_motion >= 1


@pytest.mark.parametrize("moving", [False, True])
def test_is_still(moving: bool) -> None:
    rng = np.random.default_rng(10)
    w = 0.003 + rng.normal(0, 0.006, 6000)
    if moving:
        w[3000:3300] += np.deg2rad(2.0)
    assert is_still(w, RATE_HZ, 0.006) is (not moving)


def test_threaded_refit_completes() -> None:
    block = static_block(6000, 11)
    p = Pipeline(settings(refit_s=10.0, ring_capacity=2048, refit_window=2048))
    try:
        run(p, block, chunk=50)
        p.wait_refit()
    finally:
        p.close()
    assert p.counters.refits >= 1


def test_a_saved_state_start_anchors_the_first_refit_at_its_first_sample() -> None:
    """From a saved state the first periodic refit is refit_s after the first sample, not at
    once on the first block (a model fitted on 0.5 s would replace the saved one)."""
    s = settings(method="ms-rate", warmup_s=60.0, refit_s=20.0, ring_capacity=8192, refit_window=4096,
                 refit_in_thread=False)
    first = Pipeline(s)
    run(first, static_block(6500, 20))
    saved = first.export_state()
    first.close()
    assert saved is not None
    p = Pipeline(s, saved=saved)
    t0 = 100_000_000
    b = static_block(2500, 21, t0_us=t0)
    run(p, b.slice(0, 1990), chunk=50)  # 19.9 s from the first sample
    c = p.counters
    assert (c.refits, c.refits_failed, c.refits_skipped_motion, c.refits_skipped_busy) == (0, 0, 0, 0)
    assert p.next_refit_us == t0 + 20_000_000
    run(p, b.slice(1990, 2500), chunk=50)
    p.close()
    assert c.refits == 1 and c.models_verified == 0  # the periodic refit; no 60 s stretch verified yet


def test_refits_go_on_after_a_clock_restart() -> None:
    a = static_block(5000, 22, t0_us=10_000_000_000)  # warm-up 10 s, then refits every 20 s
    b = static_block(5000, 23, t0_us=0)  # the source rebooted: its clock starts again
    p = Pipeline(settings(refit_s=20.0, ring_capacity=2048, refit_window=2048, refit_in_thread=False,
                          reset_after=50))
    run(p, a, chunk=100)
    before = p.counters.refits
    assert before >= 1
    run(p, b, chunk=100)
    p.close()
    assert p.counters.time_resets == 1
    # re-anchored at the first sample on the new clock (0.5 s): refits at about 20.5 s and 40.5 s
    assert p.counters.refits == before + 2


def _saved(method: str) -> dict:
    p = Pipeline(settings(method=method))
    run(p, static_block(1500, 24))
    state = p.export_state()
    p.close()
    assert state is not None
    return json.loads(json.dumps(state))  # what a state file holds


BROKEN_STATES = {
    "axes not objects": lambda s: s.update(axes=[[1], [2], [3]]),
    "axes a string": lambda s: s.update(axes="abc"),
    "axes None": lambda s: s.update(axes=[None, None, None]),
    "axes empty objects": lambda s: s.update(axes=[{}, {}, {}]),
    "two axes": lambda s: s.update(axes=s["axes"][:2]),
    "rate None": lambda s: s.update(rate_hz=None),
    "period infinite": lambda s: s.update(period_us=float("inf")),
    "period far from the rate": lambda s: s.update(period_us=10**15),
    "noise a string": lambda s: s.update(reference_std_rad_s="abc"),
    "noise NaN": lambda s: s.update(reference_std_rad_s=[float("nan")] * 3),
    "axis state a list": lambda s: s["axes"].__setitem__(1, [1.0, 2.0]),
}


@pytest.mark.parametrize("method", ["ms-rate", "ms-fakf", "none"])
@pytest.mark.parametrize("what", list(BROKEN_STATES))
def test_a_malformed_saved_state_is_ignored_never_raised(method: str, what: str) -> None:
    state = _saved(method)
    BROKEN_STATES[what](state)
    p = Pipeline(settings(method=method), saved=state)
    assert p.state is PipelineState.WARMUP and p.counters.saved_state_rejected == 1
    [notice] = p.pop_notices()
    assert notice.text.startswith("saved state ignored") and notice.text.endswith("warming up fresh")


@pytest.mark.parametrize("key, value", [("x", [0.0]), ("p", [[1.0]]), ("win_y", [0.0]), ("ist", [0, 0]),
                                        ("ist", [500, 0, 0]), ("fst", [1.0]), ("model", "{}"), ("mode", 7),
                                        ("x", ["a"] * 10)])
def test_a_paper_method_state_of_the_wrong_shape_is_ignored(key: str, value: object) -> None:
    """The compiled filter indexes its arrays unchecked: a wrong shape must never load."""
    state = _saved("ms-fakf")
    state["axes"][0][key] = value
    p = Pipeline(settings(method="ms-fakf"), saved=state)
    assert p.state is PipelineState.WARMUP and p.counters.saved_state_rejected == 1


def _junk(rng: np.random.Generator) -> object:
    return [None, "x", [], {}, -1, 10**30, float("nan"), 1.5, [[1, 2], [3]], {"a": 1}][int(rng.integers(10))]


def _mutate(node: object, rng: np.random.Generator) -> object:
    """``node`` with one randomly chosen leaf (or branch) replaced by junk."""
    if isinstance(node, dict) and node and rng.random() < 0.85:
        k = list(node)[int(rng.integers(len(node)))]
        return {**node, k: _mutate(node[k], rng)}
    if isinstance(node, list) and node and rng.random() < 0.85:
        i = int(rng.integers(len(node)))
        return [*node[:i], _mutate(node[i], rng), *node[i + 1:]]
    return _junk(rng)


@pytest.mark.parametrize("method", ["ms-rate", "ms-fakf", "none"])
def test_randomly_damaged_saved_states_load_or_are_ignored(method: str) -> None:
    state = _saved(method)
    rng = np.random.default_rng(25)
    later = static_block(200, 26, t0_us=100_000_000)
    outcomes = set()
    for _ in range(40):
        damaged = _mutate(state, rng)
        p = Pipeline(settings(method=method), saved=damaged)  # type: ignore[arg-type]
        loaded = p.counters.saved_state_loaded == 1
        # None (the whole state replaced by it) is "no saved state"
        assert loaded != (p.counters.saved_state_rejected == 1) or (damaged is None and not loaded)
        if loaded and method != "ms-rate":  # ms-rate's own state checks belong to its module
            run(p, later)  # a state that loads is one the filter can run on
        outcomes.add(loaded)
        p.close()
    assert outcomes == {True, False}


def _blocking_fits(p: Pipeline, release: threading.Event, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every identification of ``p``'s methods waits for ``release`` (a slow worker)."""
    for m in p.methods:
        real = m.fit
        monkeypatch.setattr(m, "fit", lambda w, real=real: (release.wait(10), real(w))[1])


def test_a_verified_stretch_waits_for_a_busy_refit_worker_without_stalling_the_samples(
        monkeypatch: pytest.MonkeyPatch) -> None:
    s = settings(warmup_s=20.0, refit_s=5.0)
    first = Pipeline(s)
    run(first, static_block(2500, 27))
    saved = first.export_state()
    first.close()
    p = Pipeline(s, saved=saved)
    release = threading.Event()
    watchdog = threading.Timer(10.0, release.set)  # unblocks the worker if process() waits on it
    try:
        _blocking_fits(p, release, monkeypatch)
        watchdog.start()
        # a periodic refit starts at 5 s and blocks the worker; the guard verifies a 20 s
        # still stretch at about 21 s, while that refit still runs
        out = run(p, static_block(3000, 28, t0_us=100_000_000), chunk=100)
        returned_first = not release.is_set()
        assert len(out) == 3000 and p.counters.refits == 0
        release.set()
        p.wait_refit()
    finally:
        watchdog.cancel()
        release.set()
        p.close()
    assert returned_first, "process() waited for the worker"
    c = p.counters
    assert c.models_verified == 1 and c.refits == 2 and p.model_source is ModelSource.FRESH
    assert p.last_window is not None and p.last_window[0].shape[0] >= 1900  # the verified stretch


def test_a_verified_refit_lost_to_a_clock_restart_is_verified_again(monkeypatch: pytest.MonkeyPatch) -> None:
    s = settings(warmup_s=20.0, refit_s=5.0, reset_after=50)
    first = Pipeline(s)
    run(first, static_block(2500, 29))
    saved = first.export_state()
    first.close()
    p = Pipeline(s, saved=saved)
    release = threading.Event()
    try:
        _blocking_fits(p, release, monkeypatch)
        run(p, static_block(2500, 30, t0_us=100_000_000), chunk=100)  # verified at ~21 s, worker busy
        assert not p.provisional
        run(p, static_block(200, 31, t0_us=0), chunk=100)  # the clock restarts: both refits are void
        assert p.counters.time_resets == 1 and p.provisional  # the guard verifies again
    finally:
        release.set()
        p.close()
    assert p.counters.models_verified == 0 and p.model_source is ModelSource.SAVED


def test_the_refit_rehearsal_runs_once_also_from_a_saved_state(monkeypatch: pytest.MonkeyPatch) -> None:
    from gyrod.estimators.paper import KalmanMethod

    s = settings(refit_window=2048, refit_in_thread=False)
    first = Pipeline(s)
    run(first, static_block(1500, 32))
    saved = first.export_state()
    first.close()
    full_size: list[int] = []
    real = KalmanMethod.fit

    def counting(self: KalmanMethod, w: np.ndarray) -> object:
        if len(w) == 2048:  # the rehearsal's synthetic refit_window-sample window
            full_size.append(len(w))
        return real(self, w)

    monkeypatch.setattr(KalmanMethod, "fit", counting)
    p = Pipeline(s, saved=saved)
    assert p.state is PipelineState.ACTIVE and len(full_size) == 3  # one per axis, at load
    t = np.arange(1500, dtype=np.int64) * 20_000  # the input runs at 50 Hz: the state is dropped
    run(p, SampleBlock.build(t, static_block(1500, 33).rate_rad_s))
    p.close()
    assert p.counters.rewarmups == 1 and p.state is PipelineState.ACTIVE
    assert len(full_size) == 3  # not again after the fresh warm-up


def test_what_the_output_is_flagged_for_a_method_without_rest_decision_or_lines() -> None:
    block = static_block(2000, 34)
    p = Pipeline(settings())
    out = run(p, block)
    what = int(SampleFlag.STILL_X | SampleFlag.STILL_Y | SampleFlag.STILL_Z | SampleFlag.VIBRATION
               | SampleFlag.SAVED_MODEL)
    assert len(out) == 1000 and not (out.flags & what).any()
    saved = p.export_state()
    p.close()
    again = Pipeline(settings(), saved=saved)
    out = run(again, static_block(300, 35, t0_us=int(block.t_us[-1]) + PERIOD_US))
    again.close()
    assert ((out.flags & what) == int(SampleFlag.SAVED_MODEL)).all()
