"""A board with fewer gyros, end to end through a real pseudo-terminal and real UDP:
``gyrod emulate --pty`` (a sampler board carrying one or two ADXRS300s, the other channels marked
not fitted) -> ``gyrod --port`` (which learns the axes from the frames, no flag) -> HIGHRES_IMU
over 127.0.0.1 -> a pymavlink ground station.  Only the fitted axes may be reported: their
``fields_updated`` bits alone, the others 0 with the bit clear, no diagnostics for them, and the
CSV output leaves their columns empty."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from e2e_util import Receiver, finish, free_udp_port, gyrod

from gyrod.drivers.adxrs300 import AdcModel
from gyrod.lab.simulate import simulate_adxrs300
from gyrod.mavlink import dialect as mav
from gyrod.replay.csvlog import load_csv_log, write_csv_log

N = 3000
MAV_STATE_ACTIVE = 4
GYRO_BITS = {"x": int(mav.HighresImuUpdated.XGYRO), "y": int(mav.HighresImuUpdated.YGYRO),
             "z": int(mav.HighresImuUpdated.ZGYRO)}
TEMP_BIT = int(mav.HighresImuUpdated.TEMPERATURE)


@pytest.mark.parametrize(("fmt", "axes", "via"), [
    ("binary", "x", "log"),     # a one-gyro log (t_us,gx_dps,temp_c): the board fits x only
    ("ascii", "x", "log"),
    ("binary", "xz", "flag"),   # a three-axis log played by a board fitted with x and z (emulate --axes xz)
])
def test_board_with_fewer_gyros_to_ground_station(tmp_path: Path, fmt: str, axes: str, via: str) -> None:
    log = tmp_path / "sim.csv"
    if via == "log":
        write_csv_log(log, simulate_adxrs300(N / 100.0, 100.0, seed=23, axes=axes))
        assert log.read_text().splitlines()[0] == "t_us," + ",".join(f"g{a}_dps" for a in axes) + ",temp_c"
        emu_axes: tuple[str, ...] = ()
    else:
        write_csv_log(log, simulate_adxrs300(N / 100.0, 100.0, seed=23))
        emu_axes = ("--axes", axes)
    link = tmp_path / "gyro0"
    p_out = free_udp_port()
    out_csv = tmp_path / "out.csv"
    rx = Receiver(p_out)
    rx.start()
    # the board plays once the daemon has opened the port: it may take seconds to start on a loaded machine
    emu = gyrod("emulate", str(log), "--pty", "--link", str(link), "--format", fmt, "--speed", "3",
                "--wait-reader", *emu_axes)
    daemon = None
    try:
        assert emu.stdout is not None
        assert emu.stdout.readline().strip() == str(link)
        daemon = gyrod("--port", str(link), "--format", fmt, "--out", f"udpout:127.0.0.1:{p_out}",
                       "--out", f"csv:{out_csv}", "--warmup-s", "5", "--summary-json", "--status", "off")
        assert emu.wait(timeout=60) == 0
        time.sleep(1.0)
    finally:
        d_out, d_err = finish(daemon) if daemon is not None else ("", "")
        finish(emu)
        rx.stop()
    summary = json.loads(d_out.strip().splitlines()[-1])
    p, src = summary["pipeline"], summary["input"]
    assert summary["axes"] == axes, d_err
    assert p["samples_in"] >= N * 9 // 10, d_err
    # an absent channel is no defect: nothing counted anywhere
    assert p["not_finite"] == p["saturated"] == p["gaps"] == 0
    assert src["crc_errors"] + src["checksum_errors"] + src["axes_mismatch"] + src["bad_header"] == 0
    got = rx.got.highres
    assert len(got) == p["samples_out"] > 0
    want_bits = sum(GYRO_BITS[a] for a in axes)
    fu = np.array([g[4] for g in got])
    assert ((fu & sum(GYRO_BITS.values())) == want_bits).all()  # only the fitted axes' bits
    assert (fu & TEMP_BIT).all()  # the board's TEMP pin is still measured
    rates = np.array([g[1:4] for g in got], dtype=np.float64)
    for k, a in enumerate("xyz"):
        if a in axes:
            assert np.isfinite(rates[:, k]).all()  # (ms-rate's rest decision outputs 0 on a still gyro)
        else:
            assert (rates[:, k] == 0.0).all()  # sent as 0, its bit clear
    assert rx.got.heartbeats and MAV_STATE_ACTIVE in rx.got.heartbeats
    for a in "xyz":  # diagnostics only for the axes measured
        assert (f"bias_{a}" in rx.got.named) == (a in axes), sorted(rx.got.named)
    # the CSV sink: absent axes empty; present ones the log through the ADC model and back
    header = out_csv.read_text().splitlines()[:2]
    cells = dict(zip(header[0].split(","), header[1].split(","), strict=True))
    for a in "xyz":
        assert (cells[f"raw_{a}_rad_s"] == "") == (a not in axes)
        assert (cells[f"{a}_rad_s"] == "") == (a not in axes)
    rows = np.genfromtxt(out_csv, delimiter=",", names=True)
    assert rows.shape[0] == len(got)
    np.testing.assert_array_equal(np.array([g[0] for g in got], np.int64), rows["t_us"].astype(np.int64))
    adc = AdcModel()
    ref = load_csv_log(log).samples
    idx = np.searchsorted(ref.t_us, rows["t_us"].astype(np.int64))
    for k, a in enumerate("xyz"):
        if a in axes:
            np.testing.assert_allclose(rows[f"raw_{a}_rad_s"],
                                       adc.counts_to_rate(adc.rate_to_counts(ref.rate_rad_s[idx, k])), atol=1e-12)
            np.testing.assert_allclose(rates[:, k], rows[f"{a}_rad_s"], rtol=1e-6, atol=1e-9)
