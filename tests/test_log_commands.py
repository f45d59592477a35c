"""Every command on every log type in ``../shared/data`` (ULog, tlog, DataFlash .BIN), with the
sample counts checked against pyulog / pymavlink read independently here; a PNG, an empty
file, a cut ULog and real logs with a malformed record (crafted, and seeded random damage)
give exit 2 and one line, or a clean result, for every command; ``analyze --kalibr``."""

from __future__ import annotations

import inspect
import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import allantools
import numpy as np
import pytest
from conftest import shared_file
from e2e_util import free_udp_port
from logfiles import damage_dataflash, damage_ulog, df_fmt, df_message, df_offsets, ulog_message, ulog_offsets

from gyrod.cli import main
from gyrod.errors import EXIT_INPUT, InputError
from gyrod.mavlink import dialect as mav
from gyrod.replay import load_log
from gyrod.samples import DEG_PER_RAD

G0 = 9.80665
ADIS = "adis16405/imu1_gyro_first60min_100hz.csv"


def ulog_count() -> int:
    from pyulog import ULog

    path = shared_file("px4_ulog/sample.ulg")
    return len(ULog(str(path), ["sensor_combined"]).get_dataset("sensor_combined").data["timestamp"])


def dataflash_imu0(path: Path) -> np.ndarray:
    """(TimeUS, GyrX, GyrY, GyrZ) of the first IMU, by pymavlink's DFReader."""
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(path))
    rows = []
    while (m := r.recv_msg()) is not None:
        if m.get_type() == "IMU" and m.I == 0:
            rows.append((m.TimeUS, m.GyrX, m.GyrY, m.GyrZ))
    return np.array(rows, np.float64)


def tlog_raw_imu_count(path: Path) -> int:
    conn = mav.mavutil.mavlink_connection(str(path))
    n = 0
    while (m := conn.recv_msg()) is not None:
        n += m.get_type() == "RAW_IMU"
    conn.close()
    return n


@pytest.fixture(scope="module")
def real_logs() -> dict[str, tuple[Path, int]]:
    """log type -> (path, independent count of the samples gyrod should read)."""
    ulg, tlog, binf = (shared_file("px4_ulog/sample.ulg"), shared_file("ardusub/small.tlog"),
                       shared_file("ardusub/small.BIN"))
    return {"ulog": (ulg, ulog_count()), "tlog": (tlog, tlog_raw_imu_count(tlog)),
            "bin": (binf, dataflash_imu0(binf).shape[0])}


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    c = capsys.readouterr()
    return code, c.out, c.err


LOG_TYPES = ["ulog", "tlog", "bin"]


@pytest.mark.parametrize("kind", LOG_TYPES)
def test_analyze_reads_every_log_type(kind: str, real_logs: dict[str, tuple[Path, int]],
                                      capsys: pytest.CaptureFixture[str]) -> None:
    path, n = real_logs[kind]
    # --with-motion: every sample read (the PX4 sample moves; analyze would take its still part)
    code, out, err = run(capsys, "analyze", str(path), "--axis", "z", "--json", "--with-motion")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["n_samples"] == n
    assert doc["log_type"] == {"ulog": "PX4 ULog", "tlog": "MAVLink tlog", "bin": "ArduPilot DataFlash"}[kind]
    n_term = doc["fit"]["terms"]["N"]
    assert n_term["constrained"] or n_term["upper_bound"] > 0  # a short log may leave N a bound


@pytest.mark.parametrize("kind", LOG_TYPES)
def test_compare_reads_every_log_type(kind: str, real_logs: dict[str, tuple[Path, int]],
                                      capsys: pytest.CaptureFixture[str]) -> None:
    path, n = real_logs[kind]
    code, out, err = run(capsys, "compare", str(path), "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["samples"] == n
    assert set(doc["methods"]) >= {"raw", "ar-skf", "ms-fakf"}


@pytest.mark.parametrize("kind", LOG_TYPES)
def test_replay_reads_every_log_type(kind: str, real_logs: dict[str, tuple[Path, int]], tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    path, n = real_logs[kind]
    code, out, err = run(capsys, "--replay", str(path), "--speed", "max", "--summary-json", "--status", "off",
                         "--warmup-s", "10", "--out", f"csv:{tmp_path / 'o.csv'}")
    assert code == 0, err
    p = json.loads(out.strip().splitlines()[-1])["pipeline"]
    assert p["samples_in"] == n


def test_replay_bin_writes_one_row_per_first_imu_sample(tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]) -> None:
    path = shared_file("ardusub/small.BIN")
    ref = dataflash_imu0(path)
    out_csv = tmp_path / "out.csv"
    code, out, err = run(capsys, "--replay", str(path), "--speed", "max", "--summary-json", "--status", "off",
                         "--warmup-s", "10", "--out", f"csv:{out_csv}")
    assert code == 0, err
    p = json.loads(out.strip().splitlines()[-1])["pipeline"]
    assert p["samples_in"] == ref.shape[0]
    rows = np.genfromtxt(out_csv, delimiter=",", names=True)
    assert p["samples_out"] > 0
    # every sample goes out (the warm-up's unmodelled): the first IMU's samples, in order, with their raw rates
    assert rows.shape[0] == p["samples_out"] == ref.shape[0] and p["unmodelled_out"] == p["warmup_samples"]
    np.testing.assert_array_equal(rows["t_us"].astype(np.int64), ref[:, 0].astype(np.int64))
    np.testing.assert_allclose(rows["raw_z_rad_s"], ref[:, 3], rtol=1e-6, atol=1e-9)


def test_emulate_plays_a_bin_as_raw_imu(tmp_path: Path) -> None:
    path = shared_file("ardusub/small.BIN")
    ref = dataflash_imu0(path)
    port = free_udp_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        rx.bind(("127.0.0.1", port))
        r = subprocess.run([sys.executable, "-m", "gyrod", "emulate", str(path), "--mavlink",
                            f"udpout:127.0.0.1:{port}", "--speed", "max"],
                           capture_output=True, text=True, timeout=120, check=False)
        assert r.returncode == 0, r.stderr
        rx.settimeout(0.5)
        parser = mav.common.MAVLink(None)
        parser.robust_parsing = True
        got = []
        while True:
            try:
                data = rx.recv(65536)
            except TimeoutError:
                break
            for m in parser.parse_buffer(data) or []:
                if m.get_type() == "RAW_IMU":
                    got.append((m.time_usec, m.xgyro, m.ygyro, m.zgyro))
    assert f"{ref.shape[0]} samples sent" in r.stderr
    g = np.array(got, np.float64)
    assert g.shape[0] == ref.shape[0]
    np.testing.assert_array_equal(g[:, 0].astype(np.int64), ref[:, 0].astype(np.int64))
    np.testing.assert_array_equal(g[:, 1:], np.rint(ref[:, 1:] * 1e3))  # mrad/s, as ArduPilot sends


# ---------------------------------------------------------------------------- bad files


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    d = tmp_path_factory.mktemp("bad")
    png = d / "plot.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(200))
    empty = d / "empty.ulg"
    empty.write_bytes(b"")
    cut = d / "cut.ulg"
    src = shared_file("px4_ulog/sample.ulg").read_bytes()
    cut.write_bytes(src[: len(src) // 3])
    return {"png": (png, "not a gyro log: a PNG image"), "empty": (empty, "not a gyro log: an empty file"),
            "cut": (cut, "truncated ULog: ends inside a record at byte")}


def _load_noise_uses_the_layer() -> bool:
    from gyrod.lab import evaluate as ev

    return "load_noise_dps" in inspect.getsource(ev.load_noise)


COMMANDS = {
    "analyze": lambda p: ["analyze", p, "--with-motion"],  # small.BIN has bumps: its records are the point here
    "compare": lambda p: ["compare", p],
    "evaluate": lambda p: ["evaluate", "--noise", p],
    "emulate": lambda p: ["emulate", p, "--mavlink", "udpout:127.0.0.1:9", "--speed", "max"],
    "replay": lambda p: ["--replay", p, "--speed", "max", "--status", "off", "--out", "udpout:127.0.0.1:9"],
}


@pytest.mark.parametrize("bad", ["png", "empty", "cut"])
@pytest.mark.parametrize("command", list(COMMANDS))
def test_bad_file_is_exit_2_and_one_line_for_every_command(command: str, bad: str,
                                                          bad_files: dict[str, tuple[Path, str]],
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    if command == "evaluate" and not _load_noise_uses_the_layer():
        pytest.skip("gyrod.lab.evaluate.load_noise does not read through gyrod.replay.load_noise_dps yet "
                    "(issue 11: the one-line change is its owner's)")
    path, what = bad_files[bad]
    code, out, err = run(capsys, *COMMANDS[command](str(path)))
    assert code == EXIT_INPUT
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"gyrod: error: {path}: {what}")
    assert "Traceback" not in err and out == ""


def test_evaluate_noise_is_the_layers_reading() -> None:
    if not _load_noise_uses_the_layer():
        pytest.skip("gyrod.lab.evaluate.load_noise does not read through gyrod.replay.load_noise_dps yet")
    from gyrod.lab import evaluate as ev
    from gyrod.replay import load_noise_dps

    for rel in ("px4_ulog/sample.ulg", "ardusub/small.tlog", "ardusub/small.BIN"):
        got = ev.load_noise(shared_file(rel))
        want = load_noise_dps(shared_file(rel))
        np.testing.assert_array_equal(got[0], want[0])
        assert got[1:] == want[1:]


# ---------------------------------------------------------------------------- Kalibr


def _yaml(path: Path) -> dict:
    yaml = pytest.importorskip("yaml")
    doc = yaml.safe_load(path.read_text())
    assert isinstance(doc, dict)
    return doc


def _adev_at_1s(x: np.ndarray, rate_hz: float) -> float:
    """Independent reading of N: allantools' overlapping ADEV at tau = 1 s (= N on the -1/2 line)."""
    taus, dev, _, _ = allantools.oadev(x, rate=rate_hz, data_type="freq", taus=[1.0])
    assert taus[0] == pytest.approx(1.0)
    return float(dev[0])


def test_kalibr_gyro_from_the_adis_record(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = shared_file(ADIS)
    out_yaml = tmp_path / "imu.yaml"
    code, out, err = run(capsys, "analyze", str(path), "--axis", "x", "--kalibr", str(out_yaml), "--json",
                         "--rostopic", "/gyro/imu")
    assert code == 0, err
    rep = json.loads(out)
    doc = _yaml(out_yaml)
    n_dps = rep["fit"]["terms"]["N"]["value"]  # the N analyze prints, deg/s/sqrt(Hz)
    assert rep["fit"]["terms"]["N"]["constrained"]
    assert doc["gyroscope_noise_density"] == pytest.approx(n_dps / DEG_PER_RAD, rel=0.02)
    assert doc["gyroscope_noise_density"] == pytest.approx(rep["kalibr"]["gyroscope_noise_density"], rel=1e-6)
    x_dps = np.loadtxt(path, delimiter=",", skiprows=1, usecols=1)
    assert doc["gyroscope_noise_density"] == pytest.approx(_adev_at_1s(x_dps, 100.0) / DEG_PER_RAD, rel=0.10)
    k = rep["fit"]["terms"]["K"]
    assert not k["constrained"]  # an hour does not constrain K: the bound, marked as such
    assert doc["gyroscope_random_walk"] == pytest.approx(k["upper_bound"] / DEG_PER_RAD, rel=1e-6)
    text = out_yaml.read_text()
    assert "UPPER BOUND" in text.split("gyroscope_random_walk:")[1].splitlines()[0]
    assert "rad/s/sqrt(Hz)" in text and "rad/s^2/sqrt(Hz)" in text
    assert doc["update_rate"] == pytest.approx(100.0)
    assert doc["rostopic"] == "/gyro/imu"
    assert "accelerometer_noise_density" not in doc
    assert "# accelerometer_noise_density, accelerometer_random_walk: left out" in text


def test_kalibr_accelerometer_where_the_log_has_one(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = shared_file("adis16405/imu1_100hz.csv.gz")
    out_yaml = tmp_path / "imu.yaml"
    code, out, err = run(capsys, "analyze", str(path), "--axis", "x", "--kalibr", str(out_yaml))
    assert code == 0, err
    doc = _yaml(out_yaml)
    ax = np.loadtxt(path, delimiter=",", skiprows=1, usecols=4) * G0
    # this accelerometer's ADEV has a bump at 0.3-1 s (not white noise there): read N, as
    # ADEV * sqrt(tau), on the clean -1/2 stretch below it, with allantools
    taus, dev, _, _ = allantools.oadev(ax, rate=100.0, data_type="freq", taus=[0.04, 0.08, 0.16])
    n_ref = float(np.median(dev * np.sqrt(taus)))
    assert doc["accelerometer_noise_density"] == pytest.approx(n_ref, rel=0.15)
    assert doc["accelerometer_random_walk"] > 0
    assert math.isfinite(doc["gyroscope_random_walk"])


def test_kalibr_from_a_short_bin_bounds_what_it_cannot_measure(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    path = shared_file("ardusub/small.BIN")
    out_yaml = tmp_path / "imu.yaml"
    code, out, err = run(capsys, "analyze", str(path), "--kalibr", str(out_yaml), "--json", "--with-motion")
    assert code == 0, err
    rep = json.loads(out)
    doc = _yaml(out_yaml)
    assert set(doc) == {"accelerometer_noise_density", "accelerometer_random_walk", "gyroscope_noise_density",
                        "gyroscope_random_walk", "rostopic", "update_rate"}
    assert doc["update_rate"] == pytest.approx(25.0, rel=1e-3)
    bounds = [rep["axes"][a]["fit"]["terms"]["K"]["upper_bound"] for a in "xyz"
              if not rep["axes"][a]["fit"]["terms"]["K"]["constrained"]]
    assert bounds  # 24 s constrain no rate random walk
    assert doc["gyroscope_random_walk"] >= max(bounds) / DEG_PER_RAD * (1 - 1e-6)


# ---------------------------------------------------------------------------- corrupt records


def _in_ulog(raw: bytes, message: bytes, before: str = "flag bits") -> tuple[bytes, int]:
    """``message`` inserted after the flag-bits message, or before the first subscription."""
    msgs = ulog_offsets(raw)
    if before == "flag bits":
        off, size, _ = msgs[0]
        at = off + 3 + size
    else:
        at = next(off for off, _, kind in msgs if kind == ord("A"))
    return raw[:at] + message + raw[at:], at


@pytest.fixture(scope="module")
def corrupt_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    """Real logs with one malformed record each: name -> (file, the start of the one-line
    error after the path; "" for a file that reads cleanly, the bad record skipped)."""
    d = tmp_path_factory.mktemp("corrupt")
    ulg = shared_file("px4_ulog/sample.ulg").read_bytes()
    out: dict[str, tuple[Path, str]] = {}
    for name, msg in (("short_d", ulog_message("D", b"\x01")), ("short_a", ulog_message("A", b"\x00\x01")),
                      ("empty_i", ulog_message("I", b""))):
        raw, at = _in_ulog(ulg, msg)
        (d / f"{name}.ulg").write_bytes(raw)
        out[name] = (d / f"{name}.ulg", f"corrupt ULog: the record at byte {at} does not decode")
    nested = ulog_message("F", b"sensor_combined:uint64_t timestamp;mystery_t m;float[3] gyro_rad;")
    raw, at = _in_ulog(ulg, nested, before="subscriptions")
    (d / "nested.ulg").write_bytes(raw)
    out["nested"] = (d / "nested.ulg", f"corrupt ULog: sensor_combined does not decode with its format "
                                       f"(the F message at byte {at}): unknown ULog type 'mystery_t'")
    bin_raw = shared_file("ardusub/small.BIN").read_bytes()
    first_fmt = df_offsets(bin_raw)[0][1]
    bad_fmt = df_fmt(200, "BAD", "Q", "TimeUS,I") + df_message(200, "Q", 5)  # two columns, one code
    (d / "fmt.BIN").write_bytes(bin_raw[:first_fmt] + bad_fmt + bin_raw[first_fmt:])
    out["fmt"] = (d / "fmt.BIN", "")
    return out


def _clean_or_one_line(code: int, out: str, err: str, line_start: str | None,
                       caplog: pytest.LogCaptureFixture) -> None:
    """A clean result (exit 0) when ``line_start`` is None, else exit 2 and one line on
    stderr starting with it; never a traceback (printed, or logged by the daemon's
    supervisor, which carries on after an unexpected error)."""
    assert "Traceback" not in err
    logged = [r.getMessage() for r in caplog.records if r.exc_info]
    caplog.clear()
    assert not logged, logged
    if line_start is None:
        assert code == 0, err
        return
    assert code == EXIT_INPUT, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and out == "", err
    assert lines[0].startswith(line_start), lines[0]


@pytest.mark.parametrize("bad", ["short_d", "short_a", "empty_i", "nested", "fmt"])
@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_corrupt_record_is_exit_2_and_one_line_for_every_command(command: str, bad: str,
                                                                 corrupt_files: dict[str, tuple[Path, str]],
                                                                 capsys: pytest.CaptureFixture[str],
                                                                 caplog: pytest.LogCaptureFixture) -> None:
    path, what = corrupt_files[bad]
    if command == "evaluate" and not _load_noise_uses_the_layer():
        pytest.skip("gyrod.lab.evaluate.load_noise does not read through gyrod.replay.load_noise_dps yet")
    line_start = f"gyrod: error: {path}: {what}" if what else None
    if command == "evaluate" and not what:
        line_start = "gyrod: error: noise: needs"  # read cleanly, but far too short for 900 s trials
    code, out, err = run(capsys, *COMMANDS[command](str(path)))
    _clean_or_one_line(code, out, err, line_start, caplog)


def test_a_fmt_with_more_columns_than_codes_is_skipped_not_raised(corrupt_files: dict[str, tuple[Path, str]]) -> None:
    path, _ = corrupt_files["fmt"]
    log = load_log(path)
    ref = load_log(shared_file("ardusub/small.BIN"))
    np.testing.assert_array_equal(log.samples.t_us, ref.samples.t_us)
    assert any("corrupt bytes skipped" in n for n in log.notes)


DAMAGED = {"px4_ulog/sample.ulg": damage_ulog, "ardusub/small.BIN": damage_dataflash}


@pytest.mark.parametrize("name", list(DAMAGED))
def test_seeded_random_damage_to_a_real_log_is_read_or_refused_in_one_line(
        name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture) -> None:
    raw = shared_file(name).read_bytes()
    rng = np.random.default_rng(41)
    outcomes: dict[str, int] = {"read": 0, "refused": 0}
    paths = []
    for i in range(50):
        p = tmp_path / f"damaged{i}{Path(name).suffix}"
        p.write_bytes(DAMAGED[name](raw, rng))
        try:
            load_log(p)
            outcomes["read"] += 1
        except InputError as e:
            assert str(e).startswith(f"{p}: ")
            outcomes["refused"] += 1
        paths.append(p)
    assert outcomes["read"] > 0
    # every command path on a few of them: a clean result or exit 2 with one line
    for p in paths[:4]:
        for command in ("analyze", "replay", "emulate"):
            code, out, err = run(capsys, *COMMANDS[command](str(p)))
            _clean_or_one_line(code, out, err, None if code == 0 else f"gyrod: error: {p}: ", caplog)
