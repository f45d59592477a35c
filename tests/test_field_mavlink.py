"""What the output is, over real loopback UDP: ``gyrod --replay`` -> a pymavlink ground
station receiving the zero-rate decision and the model source as NAMED_VALUE_FLOAT and the
warm-up's notices as STATUSTEXT (issue 9, item 8)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from e2e_util import Receiver, finish, free_udp_port, gyrod

from gyrod.replay.csvlog import write_csv_log
from gyrod.samples import SampleBlock, SampleFlag

MAV_STATE_BOOT, MAV_STATE_ACTIVE = 1, 4
MAV_SEVERITY_NOTICE = 5


def test_flags_and_named_values_reach_a_ground_station(tmp_path: Path) -> None:
    rng = np.random.default_rng(31)
    n = 6000  # 60 s at 100 Hz
    t_s = np.arange(n) / 100.0
    rate_dps = np.array([0.4, -0.4, -0.3]) + rng.normal(0.0, 0.35, (n, 3))
    rate_dps[(t_s >= 8) & (t_s < 10), 0] += 15.0  # motion after 8 s: shorter than warmup_min_s
    rate_dps[(t_s >= 40) & (t_s < 50), 2] += 10.0  # a turn while filtering
    log = tmp_path / "field.csv"
    write_csv_log(log, SampleBlock.build(np.rint(t_s * 1e6).astype(np.int64), np.deg2rad(rate_dps)))
    port = free_udp_port()
    out_csv = tmp_path / "out.csv"
    rx = Receiver(port)
    rx.start()
    daemon = gyrod("--replay", str(log), "--speed", "4", "--warmup-s", "20", "--out", f"udpout:127.0.0.1:{port}",
                   "--out", f"csv:{out_csv}", "--summary-json", "--status", "off")
    try:
        daemon.wait(timeout=120)
        assert rx.wait_for(lambda g: len(g.named_all.get("still_z", [])) >= 10, 10)
    finally:
        out, err = finish(daemon)
        rx.stop()
    assert daemon.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["warmup"]["source"] == "fresh" and summary["pipeline"]["warmup_motion"] >= 1
    got = rx.got
    # the warm-up's notice, as STATUSTEXT
    texts = [(sev, text) for sev, text in got.statustext if text.startswith("motion during warm-up")]
    assert texts and texts[0][0] == MAV_SEVERITY_NOTICE
    # the zero-rate decision: judged still (1) before and after the turn, moving (0) in it
    assert {0.0, 1.0} <= set(got.named_all["still_z"])
    assert set(got.named_all["still_x"]) <= {0.0, 1.0} and 1.0 in got.named_all["still_x"]
    assert set(got.named_all["model_src"]) == {0.0}  # fresh, no saved state
    modes = got.named_all["out_mode"]  # 2 unmodelled (warm-up), then 0 filtered
    assert set(modes) == {0.0, 2.0} and modes.index(2.0) < modes.index(0.0) and modes[-1] == 0.0
    assert {"vib_hz_x", "vib_hz_y", "vib_hz_z"} <= set(got.named_all)
    assert all(np.isfinite(v) and v >= 0 for v in got.named_all["vib_hz_z"])
    hb = got.heartbeats
    assert MAV_STATE_BOOT in hb and MAV_STATE_ACTIVE in hb and hb.index(MAV_STATE_BOOT) < hb.index(MAV_STATE_ACTIVE)
    # the same decision in the CSV: STILL_Z set where z is exactly 0, clear inside the turn
    everything = np.genfromtxt(out_csv, delimiter=",", names=True)
    unmodelled = (everything["flags"].astype(np.int64) & int(SampleFlag.UNMODELLED)) != 0
    assert len(everything) == n and unmodelled[0]  # every sample; the warm-up's unmodelled (no STILL decision)
    rows = everything[~unmodelled]
    flags = rows["flags"].astype(np.int64)
    still_z = (flags & int(SampleFlag.STILL_Z)) != 0
    assert (rows["z_rad_s"][still_z] == 0.0).all()
    in_turn = (rows["t_us"] >= 40.5e6) & (rows["t_us"] < 50e6)
    assert in_turn.any() and not still_z[in_turn].any()
    assert still_z[rows["t_us"] < 40e6].mean() > 0.9
