"""Hardware in the loop through a real pseudo-terminal: ``gyrod emulate --pty`` (the
sampler board) -> ``gyrod --port`` -> HIGHRES_IMU over loopback UDP -> a ground station."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from e2e_util import Receiver, finish, free_udp_port, gyrod

from gyrod.drivers.adxrs300 import AdcModel
from gyrod.lab.simulate import simulate_adxrs300
from gyrod.replay.csvlog import load_csv_log, write_csv_log

MAV_STATE_BOOT, MAV_STATE_ACTIVE = 1, 4
N = 3000


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("e2e") / "sim.csv"
    write_csv_log(path, simulate_adxrs300(N / 100.0, 100.0, seed=22))
    return path


@pytest.mark.parametrize("fmt", ["binary", "ascii"])
def test_sampler_board_to_ground_station(log: Path, tmp_path: Path, fmt: str) -> None:
    link = tmp_path / "gyro0"
    p_out = free_udp_port()
    out_csv = tmp_path / "out.csv"
    rx = Receiver(p_out)
    rx.start()
    # the board starts first (as hardware would be powered), paused until the daemon opens the port
    emu = gyrod("emulate", str(log), "--pty", "--link", str(link), "--format", fmt, "--speed", "3", "--wait-reader")
    daemon = None
    try:
        assert emu.stdout is not None
        assert emu.stdout.readline().strip() == str(link)
        daemon = gyrod("--port", str(link), "--format", fmt, "--out", f"udpout:127.0.0.1:{p_out}",
                       "--out", f"csv:{out_csv}", "--warmup-s", "5", "--method", "ms-fakf", "--summary-json",
                       "--status", "off")
        assert emu.wait(timeout=60) == 0
        time.sleep(1.0)
    finally:
        d_out, d_err = finish(daemon) if daemon is not None else ("", "")
        finish(emu)
        rx.stop()
    summary = json.loads(d_out.strip().splitlines()[-1])
    p, src = summary["pipeline"], summary["input"]
    # the board plays once the daemon has opened the port (--wait-reader: the daemon may take
    # seconds to start on a loaded machine); from its first frame on, nothing may be lost
    assert p["samples_in"] >= N * 9 // 10, d_err
    assert src["crc_errors"] + src.get("checksum_errors", 0) == 0
    assert p["gaps"] == 0 and p["not_finite"] == 0
    rows = np.genfromtxt(out_csv, delimiter=",", names=True)
    got = np.array(rx.got.highres, dtype=np.float64)
    assert got.shape[0] == rows.shape[0] == p["samples_out"] > 0
    np.testing.assert_array_equal(got[:, 0].astype(np.int64), rows["t_us"].astype(np.int64))
    np.testing.assert_allclose(got[:, 1:4], np.column_stack([rows["x_rad_s"], rows["y_rad_s"], rows["z_rad_s"]]),
                               rtol=1e-6, atol=1e-9)
    # raw input = the log's rates through the ADC model and back (12-bit quantisation)
    adc = AdcModel()
    ref = load_csv_log(log).samples
    idx = np.searchsorted(ref.t_us, rows["t_us"].astype(np.int64))
    np.testing.assert_allclose(rows["raw_y_rad_s"], adc.counts_to_rate(adc.rate_to_counts(ref.rate_rad_s[idx, 1])),
                               atol=1e-12)
    hb = rx.got.heartbeats
    assert MAV_STATE_BOOT in hb and MAV_STATE_ACTIVE in hb
    assert hb.index(MAV_STATE_BOOT) < hb.index(MAV_STATE_ACTIVE)
