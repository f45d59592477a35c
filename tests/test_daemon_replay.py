"""The daemon end to end on recorded logs (``gyrod --replay``): counts exact, outputs equal
to the method run offline, the recorder keeps every input sample, bad config is one line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file

from gyrod.cli import main
from gyrod.estimators.methods import make_method
from gyrod.lab.simulate import simulate_adxrs300
from gyrod.replay.csvlog import load_csv_log, write_csv_log
from gyrod.samples import SampleFlag


def daemon_summary(capsys: pytest.CaptureFixture[str], *args: str) -> dict:
    code = main(["--speed", "max", "--summary-json", "--status", "off", *args])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    return json.loads(captured.out.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("logs") / "sim.csv"
    write_csv_log(path, simulate_adxrs300(120.0, 100.0, seed=5))
    return path


def test_replay_csv_output_equals_offline_method(sim_log: Path, tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    out_csv = tmp_path / "out.csv"
    rec = tmp_path / "rec.csv"
    s = daemon_summary(capsys, "--replay", str(sim_log), "--method", "ms-fakf", "--warmup-s", "30",
                       "--out", f"csv:{out_csv}", "--record", str(rec))
    p = s["pipeline"]
    assert p["samples_in"] == 12000
    # every sample goes out: the 30 s warm-up unmodelled (tests/test_never_dark.py), the rest filtered
    assert p["warmup_samples"] == p["unmodelled_out"] == 3000 and p["samples_out"] == 12000
    everything = np.genfromtxt(out_csv, delimiter=",", names=True)
    unmodelled = (everything["flags"].astype(np.int64) & int(SampleFlag.UNMODELLED)) != 0
    assert unmodelled[:3000].all() and not unmodelled[3000:].any()
    got = everything[3000:]
    log = load_csv_log(sim_log)
    z = log.samples.rate_rad_s[:, 2]
    ref = make_method("ms-fakf", z[:3000], 100.0).process(z[3000:], np.ones(9000, np.bool_))
    np.testing.assert_allclose(got["z_rad_s"], ref.rate_rad_s, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(got["t_us"].astype(np.int64), log.samples.t_us[3000:])
    # the recorder holds every input sample, and reads back as a log
    again = load_csv_log(rec)
    np.testing.assert_array_equal(again.samples.t_us, log.samples.t_us)
    np.testing.assert_allclose(again.samples.rate_rad_s, log.samples.rate_rad_s, rtol=1e-15)


@pytest.mark.parametrize("name, raw_imu", [("ardusub/small.tlog", 528), ("ardusub/corrupt_2023-04-18.tlog", 627)])
def test_replay_tlog_uses_every_raw_imu(name: str, raw_imu: int, capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    path = shared_file(name)
    s = daemon_summary(capsys, "--replay", str(path), "--warmup-s", "60", "--out", f"csv:{tmp_path / 'o.csv'}")
    p = s["pipeline"]
    assert p["samples_in"] == raw_imu
    assert p["samples_out"] + p["out_of_order"] + p["duplicates"] == raw_imu  # the warm-up's too, unmodelled
    assert p["unmodelled_out"] == p["warmup_samples"]
    assert p["out_of_order"] == 0


def test_replay_ulog(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from pyulog import ULog

    path = shared_file("px4_ulog/sample.ulg")
    n_ref = len(ULog(str(path), ["sensor_combined"]).get_dataset("sensor_combined").data["timestamp"])
    s = daemon_summary(capsys, "--replay", str(path), "--warmup-s", "20", "--out", f"csv:{tmp_path / 'o.csv'}")
    p = s["pipeline"]
    assert p["samples_in"] == n_ref
    assert p["gaps"] >= 1  # the log's real 65 ms dropout


def test_bad_config_is_one_line_exit_2(tmp_path: Path) -> None:
    cfg = tmp_path / "g.toml"
    cfg.write_text('[filter]\nwarmup_s = -1\n[input]\nreplay = "x.csv"\n')
    r = subprocess.run([sys.executable, "-m", "gyrod", "--config", str(cfg)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2
    assert "warmup_s" in r.stderr and "Traceback" not in r.stderr
    cfg.write_text('[filter]\nport = "/dev/x"\n')
    r = subprocess.run([sys.executable, "-m", "gyrod", "--config", str(cfg)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "filter.port" in r.stderr and "[input]" in r.stderr


def test_missing_log_is_one_line_exit_2() -> None:
    r = subprocess.run([sys.executable, "-m", "gyrod", "--replay", "/nonexistent.csv", "--speed", "max"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "/nonexistent.csv" in r.stderr and "Traceback" not in r.stderr


def test_print_config_round_trips(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--replay", "a.csv", "--method", "ms-skf", "--out", "csv:x.csv", "--print-config"]) == 0
    text = capsys.readouterr().out
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    assert main(["--config", str(cfg), "--print-config"]) == 0
    assert capsys.readouterr().out == text


def test_a_missing_log_opens_no_output_file(tmp_path: Path) -> None:
    """Exit 2 means nothing was opened: an existing csv output is left as it was."""
    out = tmp_path / "out.csv"
    out.write_text("precious\n")
    r = subprocess.run([sys.executable, "-m", "gyrod", "--replay", str(tmp_path / "missing.csv"),
                        "--out", f"csv:{out}", "--speed", "max"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "no such file" in r.stderr
    assert out.read_text() == "precious\n"


def test_request_hz_asks_the_autopilot_for_the_message(tmp_path: Path) -> None:
    """--request-hz sends MAV_CMD_SET_MESSAGE_INTERVAL for the selected message after opening."""
    import os
    import time

    os.environ.setdefault("MAVLINK20", "1")
    from e2e_util import finish, free_udp_port, gyrod
    from pymavlink import mavutil

    port = free_udp_port()
    daemon = gyrod("--mavlink", f"udpin:127.0.0.1:{port}", "--request-hz", "50", "--out",
                   f"csv:{tmp_path / 'o.csv'}", "--status", "off")
    fc = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    got = None
    try:
        end = time.monotonic() + 60
        while got is None and time.monotonic() < end:
            fc.mav.heartbeat_send(2, 3, 0, 0, 4)  # so the daemon learns our address
            m = fc.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.5)
            if m is not None:
                got = m
    finally:
        finish(daemon)
        fc.close()
    assert got is not None, "no COMMAND_LONG from the daemon"
    assert got.command == 511  # MAV_CMD_SET_MESSAGE_INTERVAL
    assert int(got.param1) == 27  # RAW_IMU
    assert got.param2 == pytest.approx(20_000)  # us between messages at 50 Hz


def test_replay_reads_the_message_and_instance_asked_for(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """--message / --imu-instance choose a tlog's stream in replay as they do live: SCALED_IMU2
    is not RAW_IMU, and a message the log lacks is refused, not replaced by another."""
    def load(p: Path) -> np.ndarray:
        return np.genfromtxt(p, delimiter=",", names=True)

    path = shared_file("ardusub/small.tlog")
    daemon_summary(capsys, "--replay", str(path), "--out", f"csv:{tmp_path / 'raw.csv'}")
    daemon_summary(capsys, "--replay", str(path), "--message", "SCALED_IMU", "--imu-instance", "1",
                   "--out", f"csv:{tmp_path / 'scaled2.csv'}")
    raw, scaled2 = load(tmp_path / "raw.csv"), load(tmp_path / "scaled2.csv")
    assert len(raw) == len(scaled2) == 528
    assert not np.array_equal(raw["raw_z_rad_s"], scaled2["raw_z_rad_s"])
    code = main(["--speed", "max", "--status", "off", "--replay", str(path), "--message", "HIGHRES_IMU",
                 "--out", f"csv:{tmp_path / 'h.csv'}"])
    err = capsys.readouterr().err
    assert code == 2
    assert "HIGHRES_IMU" in err and "RAW_IMU" in err  # says what the log has instead
