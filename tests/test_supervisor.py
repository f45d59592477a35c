"""The supervisor (:meth:`gyrod.daemon.Daemon.run` guarding each component with
:meth:`~gyrod.daemon.Daemon._guard`): an unexpected error in one component is
logged with that component's name, counted in ``internal_errors``, and the loop carries on;
after ``MAX_CONSECUTIVE_ERRORS`` failures in a row it gives up with exit code 1.  Run
in-process on a seeded replay at ``--speed max`` (blocks of 4096 samples).

Also a source scan: the supervisor's ``except Exception`` is the only broad handler in
gyrod/, drivers/ and replay/."""

from __future__ import annotations

import ast
import logging
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gyrod import daemon as daemon_mod
from gyrod.config import build_config
from gyrod.daemon import MAX_CONSECUTIVE_ERRORS, Daemon
from gyrod.errors import EXIT_INTERNAL, EXIT_OK
from gyrod.pipeline import OutputBlock
from gyrod.replay.csvlog import write_csv_log
from gyrod.samples import SampleBlock

REPO = Path(__file__).resolve().parent.parent
RATE_HZ = 1000
BLOCK = 4096  # ReplaySource's block at --speed max
N_BLOCKS = 48
N = BLOCK * N_BLOCKS
WARMUP_S = 2.0


@pytest.fixture(scope="module")
def replay_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A still gyro: bias + white noise, 1 kHz, seeded."""
    rng = np.random.default_rng(41)
    t = np.arange(N, dtype=np.int64) * (1_000_000 // RATE_HZ)
    rate = np.array([0.01, -0.02, 0.005]) + 0.002 * rng.standard_normal((N, 3))
    path = tmp_path_factory.mktemp("sup") / "still.csv"
    write_csv_log(path, SampleBlock.build(t, rate, np.full(N, 25.0)))
    return path


@pytest.fixture(autouse=True)
def keep_signal_handlers() -> Iterator[None]:
    """Daemon.run installs SIGINT/SIGTERM handlers; give pytest its own back."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


class FlakySink:
    """A diagnostics sink (``write(OutputBlock, daemon)``) whose write raises on the
    output blocks whose 0-based index is in ``fail``; it records the blocks it took."""

    def __init__(self, fail: Any) -> None:
        self.fail = fail
        self.calls = 0
        self.taken: list[int] = []  # first t_us of every block taken

    def write(self, out: OutputBlock, daemon: Any) -> None:
        k = self.calls
        self.calls += 1
        if self.fail(k):
            raise RuntimeError(f"injected failure on output block {k}")
        self.taken.append(int(out.t_us[0]))

    def tick(self, daemon: Any) -> None:
        pass

    def log_notices(self, notices: list[Any]) -> None:
        pass

    def close(self) -> None:
        pass


def make_daemon(log: Path, tmp_path: Path, *names: str) -> Daemon:
    cfg = build_config({}, {"replay": str(log), "speed": "max", "warmup_s": WARMUP_S, "method": "ms-fakf",
                            "status": "off", "record": str(tmp_path / "rec.csv"),
                            "out": tuple(f"csv:{tmp_path / n}.csv" for n in names)})
    d = Daemon(cfg)
    d.open_endpoints()
    return d


def read_t(path: Path) -> np.ndarray:
    return np.atleast_1d(np.genfromtxt(path, delimiter=",", names=True)["t_us"]).astype(np.int64)


def test_a_failing_sink_is_named_counted_and_the_others_keep_getting_blocks(
        replay_log: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    fail_at = {3, 5, 6, 20}
    d = make_daemon(replay_log, tmp_path, "out")
    flaky = FlakySink(lambda k: k in fail_at)
    d.diagnostics.append(flaky)
    with caplog.at_level(logging.ERROR, logger="gyrod"):
        try:
            code = d.run()
        finally:
            d.close()
    assert code == EXIT_OK
    assert d.internal_errors == len(fail_at)
    assert d.summary()["internal_errors"] == len(fail_at)
    # each failure logged once, naming the component, with the traceback
    msgs = [r for r in caplog.records if "unexpected error" in r.getMessage()]
    assert len(msgs) == len(fail_at)
    assert all("diagnostics FlakySink" in r.getMessage() for r in msgs), [r.getMessage() for r in msgs]
    assert all(r.exc_info and "injected failure" in str(r.exc_info[1]) for r in msgs)
    # the run carried on to the end of the log: every block reached the csv sink (written
    # before the diagnostics) and the recorder, and the flaky sink took every block it did not fail on
    c = d.pipeline.counters
    assert c.samples_in == N
    out_t = read_t(tmp_path / "out.csv")
    assert out_t.size == c.samples_out == N and c.unmodelled_out == c.warmup_samples  # the warm-up's unmodelled
    assert read_t(tmp_path / "rec.csv").size == N
    assert flaky.calls > max(fail_at) + 5
    assert len(flaky.taken) == flaky.calls - len(fail_at)


def test_a_failing_csv_sink_is_named_and_costs_the_next_sink_nothing(
        replay_log: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture,
        monkeypatch: pytest.MonkeyPatch) -> None:
    d = make_daemon(replay_log, tmp_path, "bad", "good")
    bad, good = d.csv_sinks
    real = bad.write
    calls = [0]

    def write(out: OutputBlock) -> None:
        calls[0] += 1
        if calls[0] in (2, 4):
            raise OSError(28, "No space left on device (injected)")
        real(out)

    monkeypatch.setattr(bad, "write", write)
    with caplog.at_level(logging.ERROR, logger="gyrod"):
        try:
            code = d.run()
        finally:
            d.close()
    assert code == EXIT_OK and d.internal_errors == 2
    msgs = [r.getMessage() for r in caplog.records if "unexpected error" in r.getMessage()]
    assert len(msgs) == 2 and all(f"output csv:{tmp_path / 'bad.csv'}" in m for m in msgs), msgs
    c = d.pipeline.counters
    bad_t, good_t = read_t(tmp_path / "bad.csv"), read_t(tmp_path / "good.csv")
    # each sink is guarded on its own: the one after the failing one gets every block, the
    # failing one misses exactly the two blocks it failed on
    assert good_t.size == c.samples_out
    assert np.isin(bad_t, good_t).all() and 0 < good_t.size - bad_t.size < c.samples_out
    assert calls[0] > 6
    assert np.all(np.diff(good_t) > 0)
    # the recorder is guarded on its own too: every raw sample is still on disk
    assert read_t(tmp_path / "rec.csv").size == c.samples_in == N


def test_after_max_consecutive_errors_the_run_ends_with_exit_code_1(
        replay_log: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    d = make_daemon(replay_log, tmp_path, "out")
    flaky = FlakySink(lambda k: k >= 2)  # the third output block on, every one fails
    d.diagnostics.append(flaky)
    with caplog.at_level(logging.ERROR, logger="gyrod"):
        try:
            code = d.run()
        finally:
            d.close()
    assert code == EXIT_INTERNAL == 1
    assert d.internal_errors == MAX_CONSECUTIVE_ERRORS
    assert flaky.calls == 2 + MAX_CONSECUTIVE_ERRORS
    assert d.pipeline.counters.samples_in < N  # it stopped before the end of the log
    assert any(f"giving up after {MAX_CONSECUTIVE_ERRORS} iterations in a row" in r.getMessage()
               for r in caplog.records)


def test_failures_that_are_not_consecutive_never_end_the_run(replay_log: Path, tmp_path: Path) -> None:
    d = make_daemon(replay_log, tmp_path, "out")
    # fail MAX_CONSECUTIVE_ERRORS - 1 blocks in a row, then one good block, again and again
    flaky = FlakySink(lambda k: k % MAX_CONSECUTIVE_ERRORS != MAX_CONSECUTIVE_ERRORS - 1)
    d.diagnostics.append(flaky)
    try:
        code = d.run()
    finally:
        d.close()
    assert code == EXIT_OK
    assert d.internal_errors > MAX_CONSECUTIVE_ERRORS  # more errors in total than the limit
    assert d.internal_errors == flaky.calls - len(flaky.taken) and len(flaky.taken) >= 1
    assert d.pipeline.counters.samples_in == N


# ------------------------------------------------------------------------------ source scan

BROAD = {"Exception", "BaseException"}


def broad_handlers(source: str, filename: str) -> list[str]:
    """``file:Class.function:line`` of every bare ``except:``, ``except Exception`` or
    ``except BaseException`` (also inside a tuple) in ``source``."""
    found: list[str] = []

    def names(node: ast.expr | None) -> list[str]:
        if node is None:
            return ["<bare>"]
        if isinstance(node, ast.Tuple):
            return [n for e in node.elts for n in names(e)]
        if isinstance(node, ast.Name):
            return [node.id]
        if isinstance(node, ast.Attribute):
            return [node.attr]
        return []

    def visit(node: ast.AST, scope: list[str]) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
                visit(child, [*scope, child.name])
                continue
            if isinstance(child, ast.ExceptHandler) and (set(names(child.type)) & (BROAD | {"<bare>"})):
                found.append(f"{filename}:{'.'.join(scope) or '<module>'}:{child.lineno}")
            visit(child, scope)

    visit(ast.parse(source, filename), [])
    return found


def test_the_scan_finds_broad_handlers() -> None:
    """The scanner itself can fail: it sees each kind of broad handler, and where it is."""
    src = ("class A:\n    def f(self):\n        try:\n            pass\n        except (ValueError, Exception):\n"
           "            pass\n"
           "def g():\n    try:\n        pass\n    except:\n        pass\n"
           "try:\n    pass\nexcept BaseException:\n    pass\n"
           "try:\n    pass\nexcept OSError:\n    pass\n")
    assert broad_handlers(src, "x.py") == ["x.py:A.f:5", "x.py:g:10", "x.py:<module>:14"]


def test_the_only_broad_except_is_the_daemon_supervisor() -> None:
    found: list[str] = []
    files = [p for d in ("gyrod", "drivers", "replay") for p in sorted((REPO / d).rglob("*.py"))]
    assert len(files) > 20
    for p in files:
        found += broad_handlers(p.read_text(encoding="utf-8"), str(p.relative_to(REPO)))
    assert [f.rsplit(":", 1)[0] for f in found] == ["gyrod/daemon.py:Daemon._guard"], found
    assert Path(daemon_mod.__file__).resolve() == REPO / "gyrod" / "daemon.py"
