"""Hardware in the loop over real loopback UDP: ``gyrod emulate --mavlink`` (a flight
controller sending RAW_IMU) -> ``gyrod --mavlink`` -> HIGHRES_IMU -> a pymavlink ground station."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from e2e_util import Receiver, finish, free_udp_port, gyrod

from gyrod.lab.simulate import simulate_adxrs300
from gyrod.replay.csvlog import load_csv_log, write_csv_log
from gyrod.replay.tlog import TlogReader
from gyrod.samples import SampleBlock, SampleFlag

MAV_STATE_BOOT, MAV_STATE_ACTIVE = 1, 4
N = 3000  # 30 s at 100 Hz


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("e2e") / "sim.csv"
    write_csv_log(path, simulate_adxrs300(N / 100.0, 100.0, seed=21))
    return path


def test_flight_controller_to_ground_station(log: Path, tmp_path: Path) -> None:
    p_in, p_out = free_udp_port(), free_udp_port()
    out_csv = tmp_path / "out.csv"
    rec = tmp_path / "rec.tlog"
    rx = Receiver(p_out)
    rx.start()
    daemon = gyrod("--mavlink", f"udpin:127.0.0.1:{p_in}", "--out", f"udpout:127.0.0.1:{p_out}",
                   "--out", f"csv:{out_csv}", "--warmup-s", "5", "--method", "ms-fakf", "--summary-json",
                   "--status", "off", "--record", str(rec))
    try:
        assert rx.wait_for(lambda g: len(g.heartbeats) >= 1, 30), "daemon sent no heartbeat"
        emu = gyrod("emulate", str(log), "--mavlink", f"udpout:127.0.0.1:{p_in}", "--speed", "5")
        _, emu_err = finish(emu, timeout_s=60) if emu.wait(timeout=60) is not None else ("", "")
        assert emu.returncode == 0, emu_err
        assert rx.wait_for(lambda g: len(g.highres) >= N, 20)
    finally:
        out, err = finish(daemon)
        rx.stop()
    summary = json.loads(out.strip().splitlines()[-1])
    p = summary["pipeline"]
    assert p["samples_in"] == N, err
    assert p["warmup_samples"] == 500
    # every sample arrived (the 500 of the warm-up unmodelled, the rest filtered), with the CSV
    # sink's values (HIGHRES_IMU carries float32)
    rows = np.genfromtxt(out_csv, delimiter=",", names=True)
    got = np.array(rx.got.highres, dtype=np.float64)
    assert got.shape[0] == rows.shape[0] == N
    unmodelled = (rows["flags"].astype(np.int64) & int(SampleFlag.UNMODELLED)) != 0
    assert unmodelled[:500].all() and not unmodelled[500:].any()
    np.testing.assert_array_equal(got[:, 0].astype(np.int64), rows["t_us"].astype(np.int64))
    for k, axis in enumerate("xyz", start=1):
        np.testing.assert_allclose(got[:, k], rows[f"{axis}_rad_s"], rtol=1e-6, atol=1e-9)
    assert (got[:, 4].astype(int) & 0x38 == 0x38).all()
    # the input was RAW_IMU in mrad/s: raw values are the log's rates quantised to 1 mrad/s
    src = load_csv_log(log).samples.rate_rad_s
    np.testing.assert_allclose(rows["raw_x_rad_s"], np.round(src[:, 0] * 1e3) / 1e3, atol=1e-12)
    hb = rx.got.heartbeats
    assert MAV_STATE_BOOT in hb and MAV_STATE_ACTIVE in hb
    assert hb.index(MAV_STATE_BOOT) < hb.index(MAV_STATE_ACTIVE)
    assert {"alpha_x", "bias_z", "in_errors"} <= set(rx.got.named)
    # MAVLink input is recorded as a tlog of the messages themselves: every RAW_IMU received
    recorded = SampleBlock.concat(list(TlogReader(rec)))
    assert len(recorded) == p["samples_in"] == N
    np.testing.assert_allclose(recorded.rate_rad_s, np.round(load_csv_log(log).samples.rate_rad_s * 1e3) / 1e3,
                               atol=1e-12)
