"""``python -m gyrod.lab.guard_check``: the warm-up guard's false alarms on a still recording
and its detection of a slow nudge, on the real ADIS16405 run 2 (its first 20 minutes)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file

from gyrod.lab import guard_check
from gyrod.replay.csvlog import write_csv_log
from gyrod.samples import RAD_PER_DEG, SampleBlock


@pytest.fixture(scope="module")
def still_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gyrod.replay import load_noise_dps

    rate_dps, rate_hz, _ = load_noise_dps(shared_file("adis16405/imu2_100hz.csv.gz"))
    n = int(1200 * rate_hz)
    path = tmp_path_factory.mktemp("guard") / "still.csv"
    t_us = np.rint(np.arange(n) * 1e6 / rate_hz).astype(np.int64)
    write_csv_log(path, SampleBlock.build(t_us, rate_dps[:n] * RAD_PER_DEG))
    return path


def test_no_false_alarm_on_still_data_and_a_slow_nudge_seen(still_log: Path, capsys: pytest.CaptureFixture[str]
                                                             ) -> None:
    assert guard_check.main([str(still_log), "--json"]) == 0
    still = json.loads(capsys.readouterr().out)
    assert set(still) == {f"still.csv {p}" for p in ("adxrs300", "adis16405", "generic")}
    for r in still.values():
        assert r == {"motion_events": 0, "colour_events": 0, "stretches": 19}  # the 20th needs the sample after the end
    # a yaw turn from 30 s into the warm-up, going on
    assert guard_check.main([str(still_log), "--nudge", "0.2", "--json"]) == 0
    nudged = json.loads(capsys.readouterr().out)
    for key in ("still.csv generic", "still.csv adis16405"):  # bias allowance 0.05 / 0.035 deg/s
        assert nudged[key] == {"windows": 2, "seen": 2}, key
    assert guard_check.main([str(still_log), "--nudge", "0.3", "--json"]) == 0
    for key, r in json.loads(capsys.readouterr().out).items():  # adxrs300's allowance is 0.1 deg/s
        assert r == {"windows": 2, "seen": 2}, key
    assert guard_check.main([str(still_log), "--nudge", "0.05", "--json"]) == 0
    faint = json.loads(capsys.readouterr().out)
    assert all(r["seen"] == 0 for r in faint.values())  # below what the drift test sees: said in the docs
