"""The saved state on disk: atomic writes, corrupt or foreign files ignored with one line,
an unwritable location refused before anything opens."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
import pytest

from gyrod.cli import main
from gyrod.errors import ConfigError
from gyrod.lab.simulate import simulate_adxrs300
from gyrod.replay.csvlog import write_csv_log
from gyrod.state_file import check_writable, read_state, write_state


def test_write_is_atomic_and_a_failed_write_keeps_the_old_file(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "state.json"
    write_state(str(path), {"a": 1, "x": [0.5, 1e-300]})
    assert json.loads(path.read_text()) == {"a": 1, "x": [0.5, 1e-300]}

    def broken_replace(src: str, dst: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="No space"):
        write_state(str(path), {"a": 2})
    monkeypatch.undo()
    assert json.loads(path.read_text()) == {"a": 1, "x": [0.5, 1e-300]}  # untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]  # no temporary left behind
    write_state(str(path), {"a": 3})
    assert read_state(str(path)) == {"a": 3}


@pytest.mark.parametrize("content, why", [(b"{\"format\": \"gyrod-st", "not valid JSON"),
                                          (b"\xff\xfe\x00garbage", "not valid JSON"),
                                          (b"[1, 2, 3]", "not a JSON object")])
def test_a_corrupt_file_is_ignored_with_one_line(tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                                 content: bytes, why: str) -> None:
    path = tmp_path / "state.json"
    path.write_bytes(content)
    with caplog.at_level(logging.INFO, logger="gyrod.state"):
        assert read_state(str(path)) is None
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 1 and str(path) in msgs[0] and why in msgs[0] and "warming up fresh" in msgs[0]


def test_an_absent_file_is_a_first_start(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="gyrod.state"):
        assert read_state(str(tmp_path / "none.json")) is None
    assert [r.levelno for r in caplog.records] == [logging.INFO]


def test_an_unwritable_location_is_a_config_error_naming_the_key(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="state_file .* does not exist"):
        check_writable(str(tmp_path / "missing" / "state.json"))
    with pytest.raises(ConfigError, match="state_file .* is a directory"):
        check_writable(str(tmp_path))
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        with pytest.raises(ConfigError, match="not writable"):
            check_writable(str(ro / "state.json"))


def test_the_daemon_refuses_a_state_file_in_a_missing_directory(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "sim.csv"
    write_csv_log(log, simulate_adxrs300(5.0, 100.0, seed=2))
    code = main(["--replay", str(log), "--state-file", str(tmp_path / "nope" / "s.json"),
                 "--out", f"csv:{tmp_path / 'o.csv'}"])
    err = capsys.readouterr().err
    assert code == 2 and "state_file" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o.csv").exists()  # nothing opened


@pytest.mark.parametrize("foreign", ["corrupt", "other-method"])
def test_the_daemon_warms_up_fresh_past_a_bad_state_file_and_then_writes_a_good_one(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture, foreign: str) -> None:
    log = tmp_path / "sim.csv"
    write_csv_log(log, simulate_adxrs300(60.0, 100.0, seed=3))
    state = tmp_path / "state.json"
    if foreign == "corrupt":
        state.write_bytes(b"\x00" * 100)
    else:
        assert main(["--replay", str(log), "--speed", "max", "--status", "off", "--method", "ms-fakf",
                     "--warmup-s", "20", "--state-file", str(state), "--out", f"csv:{tmp_path / 'a.csv'}"]) == 0
        assert json.loads(state.read_text())["method"] == "ms-fakf"
    capsys.readouterr()
    with caplog.at_level(logging.INFO):
        code = main(["--replay", str(log), "--speed", "max", "--status", "off", "--summary-json",
                     "--warmup-s", "20", "--state-file", str(state), "--out", f"csv:{tmp_path / 'o.csv'}"])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0
    assert summary["warmup"]["source"] == "fresh" and summary["pipeline"]["warmup_samples"] == 2000
    ignored = [r.getMessage() for r in caplog.records if "ignored" in r.getMessage()]
    assert len(ignored) == 1 and ("not valid JSON" in ignored[0] or "'ms-fakf'" in ignored[0])
    saved = json.loads(state.read_text())
    assert saved["method"] == "ms-rate" and saved["sensor"] == "generic"
    assert abs(saved["rate_hz"] - 100.0) < 1e-6 and len(saved["axes"]) == 3
    assert summary["state_file"]["writes"] >= 1 and np.isfinite(saved["t_us"])


@pytest.mark.parametrize("flag, value, says", [
    ("--sensor", "mpu6000", "sensor must be one of adxrs300, adis16405, generic"),
    ("--warmup-min-s", "0", "warmup_min_s must be positive")])
def test_warmup_settings_are_validated_before_anything_opens(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                             flag: str, value: str, says: str) -> None:
    log = tmp_path / "sim.csv"
    write_csv_log(log, simulate_adxrs300(5.0, 100.0, seed=2))
    code = main(["--replay", str(log), flag, value, "--out", f"csv:{tmp_path / 'o.csv'}"])
    err = capsys.readouterr().err
    assert code == 2 and says in err
    assert not (tmp_path / "o.csv").exists()


def test_a_state_file_of_the_right_kind_but_malformed_axes_does_not_stop_the_daemon(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture) -> None:
    log = tmp_path / "sim.csv"
    write_csv_log(log, simulate_adxrs300(40.0, 100.0, seed=4))
    state = tmp_path / "state.json"
    args = ["--replay", str(log), "--speed", "max", "--status", "off", "--summary-json", "--warmup-s", "20",
            "--state-file", str(state), "--out", f"csv:{tmp_path / 'o.csv'}"]
    assert main(args) == 0
    good = json.loads(state.read_text())
    state.write_text(json.dumps({**good, "axes": [[1], [2], [3]]}))  # ms-rate, generic: only the axes are wrong
    capsys.readouterr()
    with caplog.at_level(logging.WARNING):
        code = main(args)
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert code == 0 and summary["warmup"]["source"] == "fresh"
    assert summary["pipeline"]["saved_state_rejected"] == 1
    ignored = [r.getMessage() for r in caplog.records if "saved state ignored" in r.getMessage()]
    assert len(ignored) == 1 and "axes" in ignored[0]
