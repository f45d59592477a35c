"""The rerun sink end to end: a replay into ``--rerun save=FILE`` read back with rerun's own
reader (``rerun.chunk.RrdReader``), compared with the csv sink of the same run; a viewer that is
not there (``connect`` to a closed port) does not slow the daemon; spec parsing."""

from __future__ import annotations

import socket
import time
import warnings
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

import gyrod.outputs.rerun_layout as layout
from gyrod.analysis.allan import allan_deviation
from gyrod.cli import main
from gyrod.errors import ConfigError
from gyrod.lab.simulate import simulate_adxrs300
from gyrod.outputs.rerun_analysis import ALLAN_SHORT_SAMPLES, cheap_allan, envelope
from gyrod.outputs.rerun_layout import HEALTH, HEALTH_NAMES, entity_paths
from gyrod.outputs.rerun_sink import FILTER_MAX_HZ, GYRO_MAX_HZ, parse_spec
from gyrod.replay.csvlog import write_csv_log
from gyrod.samples import SampleBlock, SampleFlag

RATE_HZ = 100.0
DURATION_S = 180.0
WARMUP_S = 30.0
DEG = 180.0 / np.pi


@pytest.fixture(scope="module")
def log_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rr") / "log.csv"
    write_csv_log(path, simulate_adxrs300(duration_s=DURATION_S, rate_hz=RATE_HZ, seed=11))
    return path


def _read_rrd(path: Path) -> dict[str, list[pa.RecordBatch]]:
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer" (written without one on purpose)
        store = RrdReader(path).stream().collect()
    batches: dict[str, list[pa.RecordBatch]] = {}
    for chunk in store.stream():
        if not chunk.is_static:
            batches.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    for p in store.schema().entity_paths():
        batches.setdefault(p, [])
    return batches


def _series(batches: list[pa.RecordBatch]) -> tuple[np.ndarray, np.ndarray]:
    """(sensor time in us, scalar) of an entity's Scalars rows, sorted by time."""
    t = np.concatenate([b.column("sensor_time").cast(pa.int64()).to_numpy() for b in batches]) // 1000
    v = np.concatenate([pa.compute.list_flatten(b.column("Scalars:scalars")).to_numpy() for b in batches])
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory: pytest.TempPathFactory, log_csv: Path) -> tuple[dict[str, list[pa.RecordBatch]],
                                                                              np.ndarray]:
    tmp = tmp_path_factory.mktemp("rrsave")
    rrd, out = tmp / "run.rrd", tmp / "out.csv"
    code = main(["--replay", str(log_csv), "--speed", "max", "--warmup-s", str(WARMUP_S), "--method", "ms-fakf",
                 "--rerun", f"save={rrd}", "--out", f"csv:{out}", "--status", "off"])
    assert code == 0
    csv = np.genfromtxt(out, delimiter=",", names=True)
    return _read_rrd(rrd), csv


Run = tuple[dict[str, list[pa.RecordBatch]], np.ndarray]


def test_every_documented_entity_path_is_recorded(saved_run: Run) -> None:
    batches, _ = saved_run
    recorded = set(batches)
    expected = {"/" + p for p in entity_paths(with_model=True, with_r=True)}
    assert sorted(expected - recorded) == []
    docs = (Path(__file__).parent.parent / "docs" / "rerun.md").read_text(encoding="utf-8")
    templates = [getattr(layout, n) for n in dir(layout) if n.isupper() and isinstance(getattr(layout, n), str)
                 and ("{axis}" in getattr(layout, n) or getattr(layout, n).startswith("health/"))]
    templates += [HEALTH.format(name=n) for n in HEALTH_NAMES]
    assert len(templates) > 20
    missing = [t for t in templates if f"`{t}`" not in docs]
    assert missing == [], f"not documented in docs/rerun.md: {missing}"


def test_compensated_samples_equal_the_csv_sink(saved_run: Run) -> None:
    batches, csv = saved_run
    n_out = int(DURATION_S * RATE_HZ)  # every sample: the warm-up's unmodelled, then filtered
    n_warm = int(WARMUP_S * RATE_HZ)
    assert csv.shape[0] == n_out
    assert ((csv["flags"].astype(np.int64)[:n_warm] & int(SampleFlag.UNMODELLED)) != 0).all()
    assert RATE_HZ <= GYRO_MAX_HZ and RATE_HZ <= FILTER_MAX_HZ  # so no decimation at this rate
    for axis in "xyz":
        t, comp = _series(batches[f"/gyro/{axis}/compensated"])
        assert t.shape[0] == n_out
        np.testing.assert_array_equal(t, csv["t_us"].astype(np.int64))
        np.testing.assert_allclose(comp, csv[f"{axis}_rad_s"] * DEG, rtol=1e-12, atol=0)
        t_raw, raw = _series(batches[f"/gyro/{axis}/raw"])
        np.testing.assert_array_equal(t_raw, t)
        np.testing.assert_allclose(raw, csv[f"raw_{axis}_rad_s"] * DEG, rtol=1e-12, atol=0)
        # both timelines on every gyro row
        assert all("wall_time" in b.schema.names for b in batches[f"/gyro/{axis}/compensated"])
        # filter internals: every sample at 100 Hz, bounds symmetric and positive
        t_in, innov = _series(batches[f"/filter/{axis}/innovation"])
        assert t_in.shape[0] == n_out
        assert np.isnan(innov[:n_warm]).all()  # no filter in the warm-up: no innovation
        _, hi = _series(batches[f"/filter/{axis}/innovation/plus_3sigma"])
        _, lo = _series(batches[f"/filter/{axis}/innovation/minus_3sigma"])
        np.testing.assert_array_equal(hi, -lo)
        assert (hi[np.isfinite(hi)] > 0).all()


def test_bands_and_models_are_logged(saved_run: Run) -> None:
    batches, _ = saved_run
    for axis in "xyz":
        for band in ("A4", "D4", "D3", "D2", "D1"):
            t, v = _series(batches[f"/bands/{axis}/{band}"])
            assert t.shape[0] > 0 and np.isfinite(v).all()
            assert t.max() < WARMUP_S * 1e6  # the warm-up window
        _, a1 = _series(batches[f"/model/{axis}/D1/a1"])
        assert a1.shape[0] >= 1 and np.isfinite(a1).all()
        _, q = _series(batches[f"/model/{axis}/A4/q"])
        assert (q > 0).all()


def test_envelope_keeps_extremes_in_time_order() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=10_000)
    t = np.arange(10_000, dtype=np.int64)
    tt, xx = envelope(t, x, 100)
    assert tt.shape[0] == 200 and (np.diff(tt) > 0).all()
    assert xx.max() == x.max() and xx.min() == x.min()
    np.testing.assert_array_equal(xx, x[tt])


def test_cheap_allan_matches_the_full_estimator() -> None:
    rng = np.random.default_rng(5)
    n = 65_536
    x = rng.normal(0, 0.05, n) + np.cumsum(rng.normal(0, 1e-4, n))
    full = allan_deviation(x, 1000.0)
    fast = cheap_allan(x, 1000.0)
    assert n > 2 * ALLAN_SHORT_SAMPLES
    np.testing.assert_allclose(fast.tau_s, full.tau_s[: fast.tau_s.shape[0]], rtol=1e-9)
    rel = fast.adev_dps / full.adev_dps[: fast.tau_s.shape[0]] - 1.0
    # short taus come from 4,096 samples only: their scatter is ~1/sqrt(2 K)
    assert np.abs(rel[:4]).max() < 0.06
    assert np.abs(rel[4:]).max() < 0.02


def test_spec_parsing() -> None:
    assert parse_spec("serve").web_port == 9090 and parse_spec("serve").grpc_port == 9876
    s = parse_spec("serve=9300")
    assert (s.web_port, s.grpc_port) == (9300, 9301)
    assert parse_spec("connect=127.0.0.1:9999").url == "rerun+http://127.0.0.1:9999/proxy"
    assert parse_spec("save=a.rrd").path == "a.rrd"
    for bad in ("save", "serve=abc", "serve=0", "bogus"):
        with pytest.raises(ConfigError):
            parse_spec(bad)


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def long_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """1 kHz, 5 minutes: long enough at --speed max for a throughput figure (~1 s of processing)."""
    path = tmp_path_factory.mktemp("rrlong") / "long.csv"
    write_csv_log(path, simulate_adxrs300(duration_s=300.0, rate_hz=1000.0, seed=12))
    return path


def _timed_run(log: Path, tmp: Path, extra: list[str]) -> tuple[float, int]:
    """Wall time of one replay at --speed max and the samples it filtered."""
    out = tmp / "o.csv"
    t0 = time.perf_counter()
    code = main(["--replay", str(log), "--speed", "max", "--warmup-s", str(WARMUP_S),
                 "--out", f"csv:{out}", "--status", "off", *extra])
    wall = time.perf_counter() - t0
    assert code == 0
    with open(out, encoding="utf-8") as f:
        rows = sum(1 for _ in f) - 1
    return wall, rows


def test_absent_viewer_does_not_slow_the_daemon(long_log: Path, tmp_path: Path,
                                                caplog: pytest.LogCaptureFixture) -> None:
    _timed_run(long_log, tmp_path, [])  # warm caches (numba, imports)
    base_s, base_n = min(_timed_run(long_log, tmp_path, []) for _ in range(2))
    port = _closed_port()
    with caplog.at_level("WARNING", logger="gyrod.rerun"):
        dead_s, dead_n = _timed_run(long_log, tmp_path, ["--rerun", f"connect=127.0.0.1:{port}"])
    assert dead_n == base_n > 0
    base_rate, dead_rate = base_n / base_s, dead_n / dead_s
    # generous margins: throughput within 2x, and never the SDK's ~5 s connect stall
    assert dead_rate > 0.5 * base_rate, (dead_rate, base_rate)
    assert dead_s < base_s + 5.0
    said = [r for r in caplog.records if r.getMessage().startswith("rerun: no viewer at")]
    assert len(said) == 1, [r.getMessage() for r in caplog.records]


def test_the_pipelines_notices_reach_the_event_log(tmp_path: Path) -> None:
    """Motion inside the warm-up is a notice: STATUSTEXT, and a rerun health event at the
    sensor time the motion was seen."""
    rng = np.random.default_rng(31)
    n = 4000
    t_s = np.arange(n) / RATE_HZ
    rate_dps = np.array([0.4, -0.4, -0.3]) + rng.normal(0.0, 0.35, (n, 3))
    rate_dps[(t_s >= 8) & (t_s < 10), 0] += 15.0  # motion 8 s into the warm-up
    log = tmp_path / "moving.csv"
    write_csv_log(log, SampleBlock.build(np.rint(t_s * 1e6).astype(np.int64), np.deg2rad(rate_dps)))
    rrd = tmp_path / "run.rrd"
    assert main(["--replay", str(log), "--speed", "max", "--warmup-s", "20", "--rerun", f"save={rrd}",
                 "--out", f"csv:{tmp_path / 'o.csv'}", "--status", "off"]) == 0
    events = _read_rrd(rrd)["/" + layout.HEALTH_EVENTS]
    rows = [(int(tm) // 1000, text, level) for b in events
            for tm, text, level in zip(b.column("sensor_time").cast(pa.int64()).to_pylist(),
                                       pa.compute.list_flatten(b.column("TextLog:text")).to_pylist(),
                                       pa.compute.list_flatten(b.column("TextLog:level")).to_pylist(), strict=True)]
    motion = [r for r in rows if r[1].startswith("motion during warm-up at 8.0 s")]
    assert motion == [(8_000_000, motion[0][1], "INFO")], rows


def test_allan_grid_labels_never_meet_the_curves_or_each_other() -> None:
    """Decade labels lie outside the grid (tau below it, adev left of it) and the curves'
    legend right of it, in the curves' colours; a curve lies inside x0..x1, -y1..-y0."""
    from gyrod.outputs.rerun_analysis import FIT_YELLOW, _grid
    from gyrod.outputs.rerun_layout import COLOURS, RAW_GREY

    x0, x1, y0, y1 = -2, 1, -2, 1
    strips, pos, labels, colours = _grid(x0, x1, y0, y1, COLOURS["x"])
    assert len(strips) == (x1 - x0 + 1) + (y1 - y0 + 1)
    assert len(labels) == pos.shape[0] == colours.shape[0]
    for (px, py), label in zip(pos, labels, strict=True):
        if label.startswith("tau"):
            assert py > -y0, label  # below the grid (the 2D view's y points down)
        elif label.endswith("deg/s"):
            assert px < x0 - 0.5, label  # left of the grid, clear of the tau labels
        else:
            assert px > x1 + 0.5 and -y1 <= py <= -y0, label  # the legend: right of the grid
    legend = {lab: tuple(int(c) for c in col) for lab, col in zip(labels, colours, strict=True)
              if not lab.startswith("tau") and not lab.endswith("deg/s")}
    assert legend == {"raw": RAW_GREY, "compensated": COLOURS["x"], "fit (compensated)": FIT_YELLOW}
