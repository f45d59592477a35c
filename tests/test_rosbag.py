"""ROS bags read like every other log (:mod:`gyrod.replay.rosbag`).

Fixtures: the first minutes of the ADIS16405 recording (``/work/shared/data``) written at test
time, in ``tmp_path``, as a CSV and as ROS 1 ``.bag``, ROS 2 ``.db3`` and ``.mcap`` bags by
``rosbags``' own writers (:mod:`bagfiles`); the bag rates are the CSV reader's rates, so every
figure must agree exactly.  A real ROS 1 bag recorded on a robot (robot_localization's
``test/test1.bag``, a Clearpath Husky, BSD-3-Clause) is read from outside the repository:
``GYROD_ROS1_BAG`` or ``<shared data>/ros/robot_localization_test1.bag``, skipped when absent.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bagfiles import IMU, imu_message, storage_file, write_bag
from conftest import SHARED_DATA, shared_file

from gyrod.analysis.allan import allan_deviation, fit_noise_terms
from gyrod.cli import main
from gyrod.errors import InputError
from gyrod.replay import BagTime, LogKind, LogSelect, load_log, load_noise_dps, open_blocks, sniff
from gyrod.replay.rosbag import INSTALL_HINT, decode_imu_cdr, decode_imu_ros1, read_bag

pytest.importorskip("rosbags", reason="the ros extra is not installed (pip install 'gyrod[ros]')")

N_SAMPLES = 30_000  # 5 min at 100 Hz: every Allan term has a range to be fitted or bounded on


@pytest.fixture(scope="module")
def recording() -> tuple[np.ndarray, np.ndarray]:
    log = load_log(shared_file("adis16405/imu1_gyro_first60min_100hz.csv"))
    return log.samples.t_us[:N_SAMPLES].copy(), log.samples.rate_rad_s[:N_SAMPLES].copy()


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory, recording: tuple[np.ndarray, np.ndarray]) -> dict[str, Path]:
    """The same samples as CSV, ROS 1 bag, ROS 2 bag directories (db3, mcap) and their bare
    storage files."""
    d = tmp_path_factory.mktemp("bags")
    t, r = recording
    # the recording's CSV has no accelerometer: a seeded level accelerometer for the Kalibr keys
    acc = np.random.default_rng(3).normal(0.0, 0.01, (t.shape[0], 3)) + [0.0, 0.0, 9.80665]
    csv = d / "run.csv"
    with open(csv, "w") as f:
        f.write("t_us,gx_rad_s,gy_rad_s,gz_rad_s,ax_m_s2,ay_m_s2,az_m_s2\n")
        for i in range(t.shape[0]):
            f.write(f"{t[i]}," + ",".join(repr(float(v)) for v in (*r[i], *acc[i])) + "\n")
    out = {"csv": csv, "ros1": write_bag(d / "run.bag", "ros1", t, r, acc)}
    for k in ("db3", "mcap"):
        out[k] = write_bag(d / f"run_{k}", k, t, r, acc)
        out[f"{k}_file"] = storage_file(out[k])
    return out


def _cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    got = capsys.readouterr()
    return code, got.out, got.err


# ---------------------------------------------------------------------------- recognised, read


@pytest.mark.parametrize(("key", "kind"), [("ros1", LogKind.ROS1), ("db3", LogKind.ROS2), ("mcap", LogKind.ROS2),
                                          ("db3_file", LogKind.ROS2), ("mcap_file", LogKind.MCAP)])
def test_bags_are_recognised_by_content(logs: dict[str, Path], key: str, kind: LogKind, tmp_path: Path) -> None:
    assert sniff(logs[key]) is kind
    if logs[key].is_file():  # the name does not matter
        renamed = tmp_path / "recording.log"
        shutil.copyfile(logs[key], renamed)
        assert sniff(renamed) is kind
        assert np.array_equal(load_log(renamed).samples.rate_rad_s, load_log(logs[key]).samples.rate_rad_s)


@pytest.mark.parametrize("key", ["ros1", "db3", "mcap", "db3_file", "mcap_file"])
def test_bag_samples_equal_the_csv(logs: dict[str, Path], recording: tuple[np.ndarray, np.ndarray], key: str) -> None:
    t, r = recording
    g = load_log(logs[key])
    assert g.stream == "/imu/data (header.stamp)" and g.topic == "/imu/data"
    assert g.counters["imu_messages"] == N_SAMPLES
    assert g.counters["messages"] == N_SAMPLES + N_SAMPLES // 100  # and the /chatter strings
    assert np.array_equal(g.samples.t_us, t)
    assert np.array_equal(g.samples.rate_rad_s, r)
    assert g.axes == ("x", "y", "z") and g.notes == ()
    noise_dps, rate_hz, _ = load_noise_dps(logs[key])  # what evaluate --noise reads
    assert rate_hz == 100.0 and np.array_equal(noise_dps, np.degrees(r))


def test_analyze_gives_every_term_the_same_from_csv_and_bags(logs: dict[str, Path],
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    docs = {}
    for key in ("csv", "ros1", "db3", "mcap", "db3_file", "mcap_file"):
        code, out, _ = _cli(capsys, "analyze", str(logs[key]), "--json")
        assert code == 0
        docs[key] = json.loads(out)
    ref = docs.pop("csv")["axes"]
    assert set(ref) == {"x", "y", "z"}
    for a in ref.values():
        assert set(a["fit"]["terms"]) == {"Q", "N", "B", "K", "R"}
        assert a["fit"]["terms"]["N"]["constrained"] and a["fit"]["terms"]["N"]["value"] > 0
    for key, doc in docs.items():
        assert doc["axes"] == ref, key  # every term, its marking, bound and the ADEV curve


def test_replay_gives_the_same_rows_from_csv_and_bags(logs: dict[str, Path], tmp_path: Path) -> None:
    outs = {}
    for key in ("csv", "db3", "mcap_file", "ros1"):
        path = tmp_path / f"{key}.csv"
        r = subprocess.run([sys.executable, "-m", "gyrod", "--replay", str(logs[key]), "--speed", "max",
                            "--out", f"csv:{path}", "--status", "off"], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        outs[key] = path.read_bytes()
    assert outs["csv"].count(b"\n") > 20_000  # the warm-up is 6000 samples
    for key in ("db3", "mcap_file", "ros1"):
        assert outs[key] == outs["csv"], key


def test_kalibr_from_a_bag_in_one_command(logs: dict[str, Path], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    yaml = pytest.importorskip("yaml")
    y_bag, y_csv = tmp_path / "bag.yaml", tmp_path / "csv.yaml"
    assert _cli(capsys, "analyze", str(logs["ros1"]), "--kalibr", str(y_bag))[0] == 0
    assert _cli(capsys, "analyze", str(logs["csv"]), "--kalibr", str(y_csv))[0] == 0
    bag, csv = yaml.safe_load(y_bag.read_text()), yaml.safe_load(y_csv.read_text())
    assert bag["rostopic"] == "/imu/data" and csv["rostopic"] == "/imu0"
    for k in ("gyroscope_noise_density", "gyroscope_random_walk", "accelerometer_noise_density",
              "accelerometer_random_walk", "update_rate"):
        assert bag[k] == csv[k] and bag[k] > 0, k
    # the accelerometer's white noise: 0.01 m/s^2 at 100 Hz is 0.001 m/s^2/sqrt(Hz)
    assert bag["accelerometer_noise_density"] == pytest.approx(0.001, rel=0.1)


def test_kalibr_and_allan_variance_ros_method_on_white_noise_and_on_the_adis(
        logs: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The white-noise figure two ways: gyrod's five-term fit of the overlapping ADEV, and
    allan_variance_ros's slope -1/2 line on its non-overlapping ADEV (:mod:`avr_method`).  On
    seeded white noise of known density both find it; on the ADIS16405, whose ADEV flattens
    towards bias instability before 10 s, the fixed-slope line over 0.1-10 s reads higher on
    every axis (docs/logs.md gives the figures)."""
    yaml = pytest.importorskip("yaml")
    import allantools
    from avr_method import adev_nonoverlapping, avr_axis

    rate_hz, sigma = 100.0, 0.002  # rad/s per sample: density sigma / sqrt(rate)
    rng = np.random.default_rng(11)
    n = 60_000
    t = np.arange(n, dtype=np.int64) * 10_000
    white = write_bag(tmp_path / "white.bag", "ros1", t, rng.normal(0.0, sigma, (n, 3)),
                      rng.normal(0.0, 0.02, (n, 3)) + [0, 0, 9.8])
    y = tmp_path / "imu.yaml"
    assert _cli(capsys, "analyze", str(white), "--kalibr", str(y))[0] == 0
    k = yaml.safe_load(y.read_text())
    g = load_log(white)
    truth = sigma / np.sqrt(rate_hz)
    avr = max(avr_axis(g.axis_rad_s(a), g.rate_hz).white for a in range(3))
    assert k["gyroscope_noise_density"] == pytest.approx(truth, rel=0.05)
    assert avr == pytest.approx(truth, rel=0.05)
    # the re-implementation's ADEV is the non-overlapping ADEV (allantools), where both use the same bins
    tau, ad = adev_nonoverlapping(g.axis_rad_s(0), g.rate_hz)
    pick = [0, 9, 99]  # 0.1, 1, 10 s: n / m is not a whole number of bins plus one there
    _, ref, _, _ = allantools.adev(g.axis_rad_s(0), rate=rate_hz, data_type="freq", taus=tau[pick])
    np.testing.assert_allclose(ad[pick], ref, rtol=0.02)
    adis = load_log(logs["ros1"])
    for a in range(3):
        fit_n = fit_noise_terms(allan_deviation(adis.axis_dps(a), adis.rate_hz)).term("N").value
        assert avr_axis(adis.axis_dps(a), adis.rate_hz).white > fit_n


# ---------------------------------------------------------------------------- decoding


def test_decoders_match_rosbags_deserialisers() -> None:
    from rosbags.typesys import Stores, get_typestore

    rng = np.random.default_rng(7)
    for store, ros1 in ((Stores.ROS1_NOETIC, True), (Stores.ROS2_HUMBLE, False)):
        ts = get_typestore(store)
        for frame in ("", "a", "imu_link", "x" * 13):
            w, a = rng.standard_normal(3), rng.standard_normal(3)
            stamp = int(rng.integers(0, 2**31)) * 1_000_000_000 + int(rng.integers(0, 10**9))
            msg = imu_message(ts, stamp, w, a, frame)
            encodings = [ts.serialize_ros1(msg, IMU)] if ros1 else [ts.serialize_cdr(msg, IMU),
                                                                    ts.serialize_cdr(msg, IMU, little_endian=False)]
            for raw in encodings:
                got = (decode_imu_ros1 if ros1 else decode_imu_cdr)(bytes(raw))
                assert got == (stamp, *w.tolist(), *a.tolist()), (frame, ros1)
                assert got[0] == stamp
                with pytest.raises(ValueError, match="too short"):
                    (decode_imu_ros1 if ros1 else decode_imu_cdr)(bytes(raw)[:-1])


def test_acceleration_not_provided_is_nan() -> None:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    msg = imu_message(ts, 5, [1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    msg.linear_acceleration_covariance[0] = -1.0
    got = decode_imu_cdr(bytes(ts.serialize_cdr(msg, IMU)))
    assert got[:4] == (5, 1.0, 2.0, 3.0) and all(np.isnan(got[4:]))


def _real_ros1_bag() -> Path:
    env = os.environ.get("GYROD_ROS1_BAG")
    p = Path(env) if env else SHARED_DATA / "ros" / "robot_localization_test1.bag"
    if not p.is_file():
        pytest.skip(f"real ROS 1 bag {p} is absent (robot_localization test/test1.bag, BSD-3-Clause; "
                    "set GYROD_ROS1_BAG)")
    return p


def test_real_ros1_bag_from_a_robot_reads_every_imu_message() -> None:
    from rosbags.highlevel import AnyReader

    path = _real_ros1_bag()
    with AnyReader([path]) as r:  # the independent reference: rosbags' own ROS 1 reader
        conns = [c for c in r.connections if c.topic == "/imu/data"]
        ref = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conns)]
        counts = {c.topic: c.msgcount for c in r.connections}
    g = load_log(path)
    assert sniff(path) is LogKind.ROS1
    assert g.topic == "/imu/data" and len(g.samples) == len(ref) == 11865
    assert g.counters["messages"] == sum(counts.values())
    want_t = np.array([m.header.stamp.sec * 1_000_000 + m.header.stamp.nanosec // 1000 for m in ref])
    want_w = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for m in ref])
    assert np.array_equal(g.samples.t_us, want_t)
    assert np.array_equal(g.samples.rate_rad_s, want_w)
    assert 29 < g.rate_hz < 31


# ---------------------------------------------------------------------------- topics and times


def test_several_imu_topics_default_first_and_topic_chooses(tmp_path: Path,
                                                            recording: tuple[np.ndarray, np.ndarray]) -> None:
    t, r = recording[0][:2000], recording[1][:2000]
    bag = write_bag(tmp_path / "two", "mcap", t, r, topic="/imu0", extra_topics={"/imu1": -r})
    g = load_log(bag)
    assert g.topic == "/imu0" and np.array_equal(g.samples.rate_rad_s, r)
    assert any("2 Imu topics (/imu0, /imu1): read /imu0 (choose one with --topic)" in n for n in g.notes)
    g1 = load_log(bag, LogSelect(topic="/imu1"))
    assert np.array_equal(g1.samples.rate_rad_s, -r) and not any("Imu topics" in n for n in g1.notes)
    contents = read_bag(storage_file(bag), "mcap")  # one pass, one stream per topic
    assert contents.imu_topics == ("/imu0", "/imu1")
    assert np.array_equal(contents.stream("/imu1").rate_rad_s, -r)
    with pytest.raises(InputError, match=r"no topic '/imu2' in the bag; Imu topics: /imu0, /imu1"):
        load_log(bag, LogSelect(topic="/imu2"))
    with pytest.raises(InputError, match=r"topic /chatter is std_msgs/msg/String, not sensor_msgs/msg/Imu"):
        load_log(bag, LogSelect(topic="/chatter"))


def test_daemon_replay_takes_topic_and_bag_time(tmp_path: Path, recording: tuple[np.ndarray, np.ndarray]) -> None:
    t, r = recording[0][:3000], recording[1][:3000]
    bag = write_bag(tmp_path / "two.bag", "ros1", t, r, topic="/imu0", extra_topics={"/imu1": -r},
                    recv_offset_ns=3_000_000)
    out = tmp_path / "o.csv"
    cmd = [sys.executable, "-m", "gyrod", "--replay", str(bag), "--speed", "max", "--warmup-s", "15",
           "--out", f"csv:{out}", "--status", "off"]
    res = subprocess.run([*cmd, "--topic", "/imu1", "--bag-time", "receive"], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    import pyarrow.csv as pacsv

    rows = pacsv.read_csv(out)
    t_out = rows.column("t_us").to_numpy()
    assert t_out.shape[0] > 1000
    i = np.searchsorted(t + 3000, t_out)  # receive time = stamp + 3 ms
    assert np.array_equal(t[i] + 3000, t_out)
    assert np.array_equal(rows.column("raw_x_rad_s").to_numpy(), -r[i, 0])
    bad = subprocess.run([*cmd, "--topic", "/nothing"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "no topic '/nothing' in the bag; Imu topics: /imu0, /imu1" in bad.stderr
    bad = subprocess.run([*cmd, "--bag-time", "wall"], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "must be header or receive, not 'wall'" in bad.stderr


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_compressed_ros1_chunks(tmp_path: Path, recording: tuple[np.ndarray, np.ndarray], compression: str) -> None:
    t, r = recording[0][:5000], recording[1][:5000]
    bag = write_bag(tmp_path / "c.bag", "ros1", t, r, compression=compression)
    assert f"compression={compression}".encode() in bag.read_bytes()
    g = load_log(bag)
    assert np.array_equal(g.samples.t_us, t) and np.array_equal(g.samples.rate_rad_s, r)


def test_receive_time_option(tmp_path: Path, recording: tuple[np.ndarray, np.ndarray]) -> None:
    t, r = recording[0][:500], recording[1][:500]
    bag = write_bag(tmp_path / "b.bag", "ros1", t, r, recv_offset_ns=2_345_000)
    g = load_log(bag, LogSelect(bag_time=BagTime.RECEIVE))
    assert np.array_equal(g.samples.t_us, t + 2345) and g.stream == "/imu/data (receive time)"


def test_stamps_going_backwards_or_repeating_are_counted(tmp_path: Path,
                                                         recording: tuple[np.ndarray, np.ndarray],
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    t, r = recording[0][:8000].copy(), recording[1][:8000]
    t[100] = t[99]  # repeats
    t[200] = t[150]  # goes back
    bag = write_bag(tmp_path / "b", "db3", t, r)
    g = load_log(bag)
    assert g.counters["stamps_not_advancing"] == 2
    assert len(g.samples) == 8000 - 2
    assert "2 samples whose time did not advance removed" in g.notes
    blocks = list(open_blocks(bag))  # the replay keeps them, in bag order, for the daemon to count
    assert sum(len(b) for b in blocks) == 8000
    out = tmp_path / "o.csv"
    r2 = subprocess.run([sys.executable, "-m", "gyrod", "--replay", str(bag), "--speed", "max", "--warmup-s", "20",
                         "--out", f"csv:{out}", "--status", "off"], capture_output=True, text=True, timeout=300)
    assert r2.returncode == 0, r2.stderr
    assert "2 out of order" in r2.stderr


# ---------------------------------------------------------------------------- bad input


def _error_line(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    code, _, err = _cli(capsys, *argv)
    assert code == 2
    lines = [x for x in err.splitlines() if x.startswith("gyrod: error:")]
    assert len(lines) == 1, err
    return lines[0]


def test_bag_without_imu_topic(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    bag = tmp_path / "noimu"
    with Writer(bag, version=9) as w:
        c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=ts)
        for i in range(3):
            w.write(c, i, ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="x"), "std_msgs/msg/String"))
    line = _error_line(capsys, "analyze", str(bag))
    assert "no sensor_msgs/msg/Imu topic in the bag; found /chatter (std_msgs/msg/String, 3)" in line


def test_unknown_message_type_on_the_chosen_topic(logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    line = _error_line(capsys, "analyze", str(logs["ros1"]), "--topic", "/chatter")
    assert "topic /chatter is std_msgs/msg/String, not sensor_msgs/msg/Imu" in line


def test_imu_of_another_definition_is_not_decoded_as_imu(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                         logs: dict[str, Path]) -> None:
    data = bytearray(logs["ros1"].read_bytes())
    md5 = b"md5sum=6a62c6daae103f4ff57a132d6f95cec2"
    assert md5 in data
    data = data.replace(md5, b"md5sum=00000000000000000000000000000000")
    bag = tmp_path / "other.bag"
    bag.write_bytes(bytes(data))
    line = _error_line(capsys, "analyze", str(bag))
    assert "no sensor_msgs/msg/Imu topic" in line and "another definition, md5 0000" in line


@pytest.mark.parametrize("key", ["ros1", "mcap_file"])
def test_truncated_bag_reads_what_is_before_the_cut(logs: dict[str, Path], tmp_path: Path, key: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    data = logs[key].read_bytes()
    cut = tmp_path / "cut"
    cut.write_bytes(data[: len(data) // 2])
    g = load_log(cut)
    assert 0.3 * N_SAMPLES < len(g.samples) < 0.6 * N_SAMPLES
    full = load_log(logs[key])
    assert np.array_equal(g.samples.rate_rad_s, full.samples.rate_rad_s[: len(g.samples)])
    (note,) = [n for n in g.notes if n.startswith("the bag stopped at")]
    assert f"read the {len(g.samples)} /imu/data messages before it" in note
    assert "byte" in note
    code, _, err = _cli(capsys, "analyze", str(cut))
    assert code == 0 and "the bag stopped at" in err


def test_truncated_ros2_mcap_directory_reads_to_the_cut(logs: dict[str, Path], tmp_path: Path) -> None:
    d = tmp_path / "cut_dir"
    shutil.copytree(logs["mcap"], d)
    f = storage_file(d)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    g = load_log(d)
    assert 0.3 * N_SAMPLES < len(g.samples) < 0.6 * N_SAMPLES
    assert any(n.startswith("the bag stopped at byte") for n in g.notes)


def test_truncated_db3_is_one_clear_line(logs: dict[str, Path], tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    data = storage_file(logs["db3"]).read_bytes()
    cut = tmp_path / "cut.db3"
    cut.write_bytes(data[: len(data) // 2])
    line = _error_line(capsys, "analyze", str(cut))
    assert "an SQLite database that does not open (cut short or corrupt" in line


def test_corrupt_db3_page_reads_the_rows_before_it(logs: dict[str, Path], tmp_path: Path) -> None:
    data = bytearray(storage_file(logs["db3"]).read_bytes())
    page = 4096  # rosbag2's SQLite page size
    mid = len(data) // page // 2
    data[mid * page:(mid + 1) * page] = b"\xa5" * page  # a page of messages in the middle overwritten
    bad = tmp_path / "corrupt.db3"
    bad.write_bytes(bytes(data))
    g = load_log(bad)
    assert 0.3 * N_SAMPLES < len(g.samples) < 0.7 * N_SAMPLES
    full = load_log(logs["db3"])
    assert np.array_equal(g.samples.rate_rad_s, full.samples.rate_rad_s[: len(g.samples)])
    assert any(n.startswith("the bag stopped at message") and "malformed" in n for n in g.notes)


def test_corrupt_ros1_chunk_stops_there(logs: dict[str, Path], tmp_path: Path) -> None:
    data = bytearray(logs["ros1"].read_bytes())
    i = data.index(b"op=\x05", len(data) // 2)  # a chunk header past the middle
    data[i - 4:i] = b"\xff\xff\xff\x7f"  # its first header field claims 2 GB
    bad = tmp_path / "corrupt.bag"
    bad.write_bytes(bytes(data))
    g = load_log(bad)
    assert 0 < len(g.samples) < N_SAMPLES
    assert any("the bag stopped at a corrupt record header at byte" in n for n in g.notes)


def test_bag_directory_without_storage(logs: dict[str, Path], tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "nostorage"
    d.mkdir()
    shutil.copyfile(logs["db3"] / "metadata.yaml", d / "metadata.yaml")
    line = _error_line(capsys, "analyze", str(d))
    assert "a ROS 2 bag directory without its storage" in line and "run_db3.db3 missing" in line
    e = tmp_path / "nometa"
    e.mkdir()
    shutil.copyfile(storage_file(logs["db3"]), e / "x.db3")
    line = _error_line(capsys, "analyze", str(e))
    assert "a directory without metadata.yaml is no ROS 2 bag; it has x.db3" in line
    line = _error_line(capsys, "analyze", str(tmp_path / "nometa" / ".."))  # a directory of anything else
    assert "a directory that is no ROS 2 bag" in line


def test_sqlite_database_that_is_no_bag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import sqlite3

    p = tmp_path / "other.db3"
    con = sqlite3.connect(p)
    con.execute("CREATE TABLE things (a INTEGER)")
    con.commit()
    con.close()
    assert "an SQLite database that is no ROS 2 bag" in _error_line(capsys, "analyze", str(p))


def test_choices_that_do_not_apply(logs: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert "--topic is for ROS bags" in _error_line(capsys, "analyze", str(logs["csv"]), "--topic", "/imu")
    assert "choose a topic with --topic" in _error_line(capsys, "analyze", str(logs["ros1"]), "--message", "IMU")


def test_missing_extra_says_how_to_install(logs: dict[str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "rosbags.rosbag2", None)
    monkeypatch.setitem(sys.modules, "mcap.stream_reader", None)
    for key in ("db3", "mcap_file"):
        with pytest.raises(InputError, match=r"reading ROS bags needs: pip install 'gyrod\[ros\]'"):
            load_log(logs[key])
    assert "gyrod[ros]" in INSTALL_HINT
