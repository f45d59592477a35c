"""No silent surprises: each input that used to run quietly wrong (or fail with a Python
message) gets a clear one-line refusal or notice, checked here on real files, a real
pseudo-terminal, real loopback sockets and the real recordings of the shared data."""

from __future__ import annotations

import io
import json
import logging
import os
import socket
import tempfile
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import shared_file

from gyrod.analysis.allan import overlapping_adev
from gyrod.analysis.motion import find_motion
from gyrod.cli import main
from gyrod.config import DaemonConfig, build_config, load_toml
from gyrod.console import StatusLine
from gyrod.errors import ConfigError, InputError
from gyrod.replay import LogSelect, load_log
from gyrod.replay.csvlog import load_csv_log
from gyrod.replay.sniff import LogKind, sniff
from gyrod.rerun_spec import parse_spec

PX4 = "px4_ulog/sample.ulg"


def _write_csv(path: Path, header: str, n: int = 3000, comments: tuple[str, ...] = (), seed: int = 1) -> np.ndarray:
    """A 100 Hz three-column gyro CSV (deg/s) with ``header``; returns the rates written."""
    rng = np.random.default_rng(seed)
    rates = np.round(rng.normal(0.0, 0.5, (n, 3)), 4)
    with open(path, "w", encoding="utf-8") as f:
        for c in comments:
            f.write(c + "\n")
        f.write(header + "\n")
        for i in range(n):
            f.write(f"{i * 10_000},{rates[i, 0]},{rates[i, 1]},{rates[i, 2]}\n")
    return rates


# -- CSV columns ------------------------------------------------------------------------------
def test_misspelled_gyro_column_is_refused_with_the_columns_found(tmp_path: Path) -> None:
    p = tmp_path / "log.csv"
    _write_csv(p, "t_us,gx_dps,gy_dsp,gz_dps")
    with pytest.raises(InputError) as e:
        load_log(p)
    msg = str(e.value)
    assert "'gy_dsp'" in msg and "gy_dps" in msg and "t_us, gx_dps, gy_dsp, gz_dps" in msg and "--axes" in msg
    assert "\n" not in msg


def test_misspelled_column_is_left_out_when_the_axes_are_named(tmp_path: Path) -> None:
    p = tmp_path / "log.csv"
    rates = _write_csv(p, "t_us,gx_dps,gy_dsp,gz_dps")
    log = load_log(p, LogSelect(axes=(0, 2)))
    assert log.axes == ("x", "z")
    np.testing.assert_allclose(log.axis_dps(2), rates[:, 2], atol=1e-9)


def test_misspelled_column_exits_2_from_the_daemon(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "log.csv"
    _write_csv(p, "t_us,gx_dps,gy_dsp,gz_dps")
    code = main(["--replay", str(p), "--speed", "max", "--out", f"csv:{tmp_path / 'out.csv'}"])
    err = capsys.readouterr().err
    assert code == 2
    assert "gy_dsp" in err and not (tmp_path / "out.csv").exists()


def test_leading_comment_lines_are_skipped(tmp_path: Path) -> None:
    plain, commented = tmp_path / "plain.csv", tmp_path / "commented.csv"
    a = _write_csv(plain, "t_us,gx_dps,gy_dps,gz_dps")
    b = _write_csv(commented, "t_us,gx_dps,gy_dps,gz_dps",
                   comments=("# exported by a logger v1.2", "# rate 100 Hz, no commas here"))
    np.testing.assert_array_equal(a, b)
    assert sniff(commented) is LogKind.CSV
    x, y = load_csv_log(plain), load_csv_log(commented)
    np.testing.assert_array_equal(x.samples.t_us, y.samples.t_us)
    np.testing.assert_array_equal(x.samples.rate_rad_s, y.samples.rate_rad_s)


def test_a_bad_row_after_comments_names_its_real_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.csv"
    _write_csv(p, "t_us,gx_dps,gy_dps,gz_dps", comments=("# one", "# two"))
    lines = p.read_text(encoding="utf-8").splitlines()
    lines[9] = "90000,0.1,oops,0.2"  # file line 10
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(InputError) as e:
        load_csv_log(p)
    assert e.value.line == 10 and "oops" in str(e.value)


# -- analyze on a log that moves ----------------------------------------------------------------
def test_find_motion_locates_an_inserted_rotation() -> None:
    rng = np.random.default_rng(7)
    rate_hz = 200.0
    r = rng.normal(0.0, 0.3, (int(120 * rate_hz), 3))
    a, b = int(40 * rate_hz), int(47 * rate_hz)
    r[a:b, 2] += 30.0 * np.sin(np.linspace(0, 3 * np.pi, b - a))  # a 7 s turn back and forth on z
    m = find_motion(r, rate_hz)
    assert len(m.moving_s) == 1
    t0, t1 = m.moving_s[0]
    assert 39.0 <= t0 <= 40.0 and 47.0 <= t1 <= 48.0
    s0, s1 = m.still_s
    assert s0 == pytest.approx(t1) and s1 == pytest.approx(120.0)


def test_find_motion_leaves_a_long_still_record_alone(shared_data: Path) -> None:
    log = load_csv_log(shared_file("adis16405/imu1_gyro_first60min_100hz.csv"))
    m = find_motion(np.degrees(log.samples.rate_rad_s), log.rate_hz)
    assert not m.moves and m.still == (0, len(log.samples))


def test_analyze_px4_sample_fits_the_still_part(capsys: pytest.CaptureFixture[str]) -> None:
    path = shared_file(PX4)
    assert main(["analyze", str(path), "--json"]) == 0
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert "moves at" in cap.err and "longest still stretch" in cap.err
    spans = doc["motion"]["moving_s"]
    assert spans and 1.0 <= spans[0][0] <= 2.5 and 6.0 <= spans[0][1] <= 8.0
    t0, _ = doc["motion"]["analysed_s"]
    assert t0 >= spans[-1][1]
    # whole record: B inflated by the motion; still part: tens of deg/h
    assert main(["analyze", str(path), "--json", "--with-motion"]) == 0
    whole = json.loads(capsys.readouterr().out)
    for axis in "xyz":
        b_still = doc["axes"][axis]["slope_readings"]["B_deg_h"]
        b_whole = whole["axes"][axis]["slope_readings"]["B_deg_h"]
        assert b_still < 100.0 and b_whole > 4 * b_still


def test_analyze_refuses_a_log_with_too_short_a_still_stretch(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    rng = np.random.default_rng(3)
    n = 6000  # 60 s at 100 Hz, moving every 8 s
    r = rng.normal(0.0, 0.2, (n, 3))
    for start in range(300, n, 800):
        r[start:start + 100, 0] += 40.0
    p = tmp_path / "moving.csv"
    with open(p, "w", encoding="utf-8") as f:
        f.write("t_us,gx_dps,gy_dps,gz_dps\n")
        for i in range(n):
            f.write(f"{i * 10_000},{r[i, 0]:.4f},{r[i, 1]:.4f},{r[i, 2]:.4f}\n")
    assert main(["analyze", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "still stretch" in err[0] and "--with-motion" in err[0]


# -- compare's cached default -------------------------------------------------------------------
def test_compare_regenerates_a_truncated_cached_default(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    from gyrod.commands.compare import DEFAULT_SIM, _default_log

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    first = _default_log()
    n_expected = int(DEFAULT_SIM["duration_s"] * DEFAULT_SIM["rate_hz"])
    assert len(load_csv_log(first).samples) == n_expected
    whole = first.read_bytes()
    first.write_bytes(whole[: len(whole) // 30])  # a run killed while writing it
    again = _default_log()
    assert "writing it again" in capsys.readouterr().err
    assert again.read_bytes() == whole
    mtime = again.stat().st_mtime_ns
    _default_log()  # a good cache is reused as it is
    assert again.stat().st_mtime_ns == mtime and capsys.readouterr().err == ""


# -- --print-config -----------------------------------------------------------------------------
def test_print_config_without_input_leaves_the_input_commented(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--print-config"]) == 0
    cap = capsys.readouterr()
    assert 'replay = "LOG.csv"' in cap.out
    assert not any(line.startswith("replay") for line in cap.out.splitlines())
    assert "no input given" in cap.err
    text = cap.out.replace("[input]\n", '[input]\nport = "/dev/ttyUSB0"\n', 1)
    f = tmp_path / "gyrod.toml"
    f.write_text(text, encoding="utf-8")
    cfg = build_config(load_toml(str(f)), {})
    assert cfg.port == "/dev/ttyUSB0" and cfg.replay is None
    tomllib.loads(text)  # still valid TOML


# -- --port on something that is no serial device -----------------------------------------------
def test_port_on_a_regular_file_is_refused_before_any_open(tmp_path: Path) -> None:
    from gyrod.drivers.serial_port import SerialDriver, check_serial_path

    f = tmp_path / "log.csv"
    f.write_text("t_us,gx_dps\n", encoding="utf-8")
    with pytest.raises(ConfigError) as e:
        SerialDriver(str(f)).open()
    msg = str(e.value)
    assert "regular file, not a serial device" in msg and "--replay" in msg and "lost" not in msg
    with pytest.raises(ConfigError, match="directory"):
        check_serial_path(str(tmp_path))
    master, slave = os.openpty()
    try:
        check_serial_path(os.ttyname(slave))  # a real terminal device passes
    finally:
        os.close(master)
        os.close(slave)


def test_port_on_a_regular_file_exits_2_from_the_daemon(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "log.csv"
    f.write_text("t_us,gx_dps\n", encoding="utf-8")
    assert main(["--port", str(f), "--status", "off"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a serial device" in err[0] and "Inappropriate ioctl" not in err[0]


def test_port_that_never_opened_does_not_say_lost(tmp_path: Path) -> None:
    from gyrod.drivers.serial_port import DeviceLost, SerialDriver

    with pytest.raises(DeviceLost) as e:
        SerialDriver(str(tmp_path / "ttyUSB9")).open()
    assert "device lost" not in str(e.value) and "cannot open" in str(e.value)


# -- MAVLink connection strings -----------------------------------------------------------------
@pytest.mark.parametrize(("url", "words"), [
    ("garbage:foo", "unknown kind 'garbage'"),
    ("udpin:127.0.0.1:abc", "port 0..65535"),
    ("udpout::14550", "HOST:PORT"),
    ("tcp:127.0.0.1:70000", "port 1..65535"),
    ("udpout:127.0.0.1:0", "port 1..65535"),
])
def test_bad_mavlink_strings_get_one_line_with_the_forms(url: str, words: str,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--mavlink", url]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0] and "invalid literal" not in err[0] and "udpin:" in err[0]


def test_good_mavlink_strings_pass_the_check() -> None:
    from gyrod.mavlink.dialect import check_connection_string

    for url in ("udpin:127.0.0.1:14551", "udpin::14550", "udpin:127.0.0.1:0", "udpout:localhost:14550",
                "tcp:127.0.0.1:5760", "/dev/ttyACM0", "./flight.tlog", "mcast:"):
        check_connection_string(url)


# -- one sink syntax ------------------------------------------------------------------------------
def test_rerun_takes_kind_colon_target_and_the_old_spelling_with_a_notice() -> None:
    assert parse_spec("save:a.rrd").path == "a.rrd" and parse_spec("save:a.rrd").notice == ""
    old = parse_spec("save=a.rrd")
    assert old.path == "a.rrd" and "save:a.rrd" in old.notice
    assert parse_spec("connect:127.0.0.1:9999").url == "rerun+http://127.0.0.1:9999/proxy"
    assert parse_spec("connect:rerun+http://10.0.0.2:9876/proxy").url == "rerun+http://10.0.0.2:9876/proxy"
    s = parse_spec("serve:9300")
    assert (s.mode, s.web_port, s.grpc_port) == ("serve", 9300, 9301)
    for bad in ("save", "save:", "serve:abc", "serve:0", "bogus", "spawn:x"):
        with pytest.raises(ConfigError):
            parse_spec(bad)
    base = {"replay": "x.csv"}
    assert build_config({}, {**base, "rerun": "save:a.rrd"}).rerun == "save:a.rrd"
    with pytest.raises(ConfigError, match="save:FILE.rrd"):
        build_config({}, {**base, "rerun": "save"})


def test_rerun_old_spelling_notice_is_logged(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    pytest.importorskip("rerun")
    from gyrod.outputs.rerun_sink import RerunSink

    with caplog.at_level(logging.WARNING, logger="gyrod.rerun"):
        sink = RerunSink.from_spec(f"save={tmp_path / 'a.rrd'}")
        sink.close()
    assert any("old" in r.getMessage() and "save:" in r.getMessage() for r in caplog.records)
    assert (tmp_path / "a.rrd").stat().st_size > 0


# -- warm-up settings ---------------------------------------------------------------------------
def test_warmup_min_longer_than_warmup_is_refused() -> None:
    with pytest.raises(ConfigError) as e:
        build_config({}, {"replay": "x.csv", "warmup_s": 10.0, "warmup_min_s": 20.0})
    assert "warmup_min_s" in str(e.value) and "warmup_s" in str(e.value)
    assert build_config({}, {"replay": "x.csv", "warmup_s": 20.0, "warmup_min_s": 20.0}).warmup_min_s == 20.0
    assert build_config({}, {"replay": "x.csv", "warmup_s": 5.0}).warmup_s == 5.0  # the default 15 s is clamped
    assert build_config({"warmup_min_s": 30.0}, {"replay": "x.csv"}).warmup_min_s == 30.0  # default warmup_s 60
    with pytest.raises(ConfigError, match="warmup_min_s"):
        build_config({"warmup_min_s": 30.0}, {"replay": "x.csv", "warmup_s": 20.0})  # file and flag disagree


# -- status line and signals --------------------------------------------------------------------
def test_a_log_line_never_lands_on_the_status_line() -> None:
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    handler.setFormatter(logging.Formatter("gyrod: %(levelname)s: %(message)s"))
    root = logging.getLogger()
    root.addHandler(handler)
    status = StatusLine(stream)
    status.attach()
    try:
        status.show("gyrod WARMUP 40% axes xyz")
        logging.getLogger("gyrod.test").warning("gyro axes: xz")
        status.show("gyrod ACTIVE axes xyz")
        status.finish()
    finally:
        status.detach()
        root.removeHandler(handler)
    lines = stream.getvalue().split("\n")
    assert "gyrod: WARNING: gyro axes: xz" in lines
    assert lines[0] == "\rgyrod WARMUP 40% axes xyz"


def test_a_second_stop_signal_is_said_differently(caplog: pytest.LogCaptureFixture) -> None:
    import signal

    from gyrod.daemon import Daemon

    fake = SimpleNamespace(stop_requested=False)
    with caplog.at_level(logging.INFO, logger="gyrod"):
        Daemon.request_stop(fake, signal.SIGINT, None)  # type: ignore[arg-type]
        Daemon.request_stop(fake, signal.SIGINT, None)  # type: ignore[arg-type]
    msgs = [r.getMessage() for r in caplog.records]
    assert msgs == ["SIGINT: stopping", "SIGINT again: still stopping (finishing the refit and flushing the outputs)"]
    assert fake.stop_requested


# -- rerun serve stays on loopback --------------------------------------------------------------
def _free_port_pair() -> int:
    for _ in range(50):
        with socket.socket() as a:
            a.bind(("127.0.0.1", 0))
            port = int(a.getsockname()[1])
        if port < 65000:
            with socket.socket() as b:
                try:
                    b.bind(("127.0.0.1", port + 1))
                except OSError:
                    continue
            return port
    raise RuntimeError("no free port pair")


def _listening(port: int) -> list[str]:
    """Local addresses listening on ``port`` (IPv4 and IPv6), from /proc/net/tcp*."""
    found = []
    for name in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = Path(name).read_text(encoding="ascii").splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            local, state = row.split()[1], row.split()[3]
            addr, p = local.rsplit(":", 1)
            if state == "0A" and int(p, 16) == port:
                found.append(addr)
    return found


def test_rerun_serve_listens_on_loopback_only(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("rerun")
    from gyrod.outputs.rerun_sink import RerunSink

    web = _free_port_pair()
    cfg = DaemonConfig(replay="x.csv", rerun=f"serve:{web}")
    sink = RerunSink.from_spec(cfg.rerun, cfg)
    try:
        for port in (web, web + 1):
            addrs = _listening(port)
            assert addrs, f"nothing listens on {port}"
            assert set(addrs) == {"0100007F"}, f"port {port} listens on {addrs}, not only 127.0.0.1"
        assert f"http://127.0.0.1:{web}/" in capsys.readouterr().err
    finally:
        sink.close()
    assert not _listening(web) and not _listening(web + 1)


def test_serve_on_every_interface_takes_the_explicit_bind() -> None:
    pytest.importorskip("rerun")
    from gyrod.outputs.rerun_sink import server_command

    default = server_command(parse_spec("serve"), DaemonConfig().rerun_bind)
    assert default[default.index("--bind") + 1] == "127.0.0.1"
    public = server_command(parse_spec("serve"), "0.0.0.0")
    assert public[public.index("--bind") + 1] == "0.0.0.0"


# -- gyrod's own Allan deviation against allantools ---------------------------------------------
def test_overlapping_adev_matches_allantools() -> None:
    allantools = pytest.importorskip("allantools")
    rng = np.random.default_rng(11)
    y = rng.normal(0.0, 0.3, 20_000) + np.cumsum(rng.normal(0.0, 2e-3, 20_000)) + 5.0
    for taus in ("octave", np.array([0.01, 0.05, 0.3, 1.0, 7.7, 40.0, 99.0])):
        t_ref, d_ref, _, n_ref = allantools.oadev(y, rate=100.0, data_type="freq", taus=taus)
        t, d, n = overlapping_adev(y, 100.0, taus)
        np.testing.assert_allclose(t, t_ref, rtol=1e-12)
        np.testing.assert_allclose(d, d_ref, rtol=1e-9)
        np.testing.assert_array_equal(n, np.asarray(n_ref).astype(np.int64))
