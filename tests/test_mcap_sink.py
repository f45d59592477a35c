"""``--out mcap:PATH`` (:mod:`gyrod.outputs.mcap_sink`): what gyrod writes, read back by the
independent readers: ``rosbags`` (its rosbag2 MCAP storage and CDR deserialiser) and Foxglove's
``mcap`` / ``mcap-ros2-support`` (which decode from the schema stored in the file).

The daemon replays a real recording (ADIS16405, ``/work/shared/data``) with a CSV sink beside
the MCAP one: every topic must hold one message per CSV row, with the CSV's values.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import shared_file

from gyrod.outputs.mcap_sink import DIAG_MSGDEF, DIAG_TOPIC, DIAG_TYPE, IMU_TOPIC, IMU_TYPE, RAW_TOPIC
from gyrod.replay import LogSelect, load_log
from gyrod.samples import SampleFlag

pytest.importorskip("mcap_ros2", reason="the ros extra is not installed (pip install 'gyrod[ros]')")

N_ROWS = 12_000  # 2 min at 100 Hz: a 60 s warm-up, then 60 s filtered


def _decoded(path: Path, topics: list[str] | None = None) -> list[tuple[str, int, int, object]]:
    """(topic, log time, publish time, message) of every message, decoded by Foxglove's ROS 2
    decoder from the schema in the file."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(c.topic, m.log_time, m.publish_time, msg)
                for _, c, m, msg in reader.iter_decoded_messages(topics=topics)]


def _csv_rows(path: Path) -> dict[str, np.ndarray]:
    import pyarrow.csv as pacsv

    t = pacsv.read_csv(path)
    return {name: t.column(name).to_numpy(zero_copy_only=False) for name in t.column_names}


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    """One replay of the first two minutes of the ADIS16405 run with ``--out mcap:`` and
    ``--out csv:``."""
    d = tmp_path_factory.mktemp("mcap")
    src = shared_file("adis16405/imu1_gyro_first60min_100hz.csv")
    log = d / "in.csv"
    with open(src) as f, open(log, "w") as g:
        for i, line in enumerate(f):
            if i > N_ROWS:
                break
            g.write(line)
    mcap, csv = d / "out.mcap", d / "out.csv"
    r = subprocess.run([sys.executable, "-m", "gyrod", "--replay", str(log), "--speed", "max", "--out", f"mcap:{mcap}",
                        "--out", f"csv:{csv}", "--status", "off"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return mcap, _csv_rows(csv)


def test_foxglove_format_checks(run: tuple[Path, dict[str, np.ndarray]]) -> None:
    from mcap.reader import make_reader

    mcap, rows = run
    with open(mcap, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert header.profile == "ros2"
    schemas = {s.id: s for s in summary.schemas.values()}
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == {IMU_TOPIC, RAW_TOPIC, DIAG_TOPIC}
    for topic, typ in ((IMU_TOPIC, IMU_TYPE), (RAW_TOPIC, IMU_TYPE), (DIAG_TOPIC, DIAG_TYPE)):
        c = channels[topic]
        assert c.message_encoding == "cdr"
        s = schemas[c.schema_id]
        assert (s.name, s.encoding) == (typ, "ros2msg")
        assert summary.statistics.channel_message_counts[c.id] == len(rows["t_us"])
    assert schemas[channels[DIAG_TOPIC].schema_id].data.decode() == DIAG_MSGDEF
    assert summary.statistics.chunk_count >= 1 and summary.chunk_indexes
    from mcap.records import Footer
    from mcap.stream_reader import StreamReader

    with open(mcap, "rb") as f:  # every chunk's CRC and the data section's CRC check out, up to the footer
        last = list(StreamReader(f, validate_crcs=True).records)[-1]
    assert isinstance(last, Footer)


def test_missing_extra_is_one_config_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from gyrod.errors import ConfigError
    from gyrod.outputs.mcap_sink import McapSink

    monkeypatch.setitem(sys.modules, "mcap.writer", None)
    with pytest.raises(ConfigError, match=r"out mcap:.*: writing MCAP needs: pip install 'gyrod\[ros\]'"):
        McapSink(str(tmp_path / "x.mcap"))
    assert not (tmp_path / "x.mcap").exists()


def test_mcap_ros2_reader_decodes_what_the_csv_holds(run: tuple[Path, dict[str, np.ndarray]]) -> None:
    mcap, rows = run
    got: dict[str, list[Any]] = {IMU_TOPIC: [], RAW_TOPIC: [], DIAG_TOPIC: []}
    for topic, log_ns, pub_ns, msg in _decoded(mcap):
        got[topic].append(msg)
        assert log_ns == pub_ns == msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    n = len(rows["t_us"])
    assert n > 5000 and all(len(v) == n for v in got.values())
    t_us = np.array([m.header.stamp.sec * 1_000_000 + m.header.stamp.nanosec // 1000 for m in got[IMU_TOPIC]])
    assert np.array_equal(t_us, rows["t_us"])
    filt = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for m in got[IMU_TOPIC]])
    raw = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z] for m in got[RAW_TOPIC]])
    np.testing.assert_array_equal(filt, np.column_stack([rows[f"{a}_rad_s"] for a in "xyz"]))
    np.testing.assert_array_equal(raw, np.column_stack([rows[f"raw_{a}_rad_s"] for a in "xyz"]))
    first = got[IMU_TOPIC][0]
    assert first.header.frame_id == "gyro" and first.orientation_covariance[0] == -1.0
    assert first.linear_acceleration_covariance[0] == -1.0
    flags = rows["flags"].astype(np.int64)
    still = np.array([list(m.still) for m in got[DIAG_TOPIC]], bool)
    for a in range(3):
        assert np.array_equal(still[:, a], (flags & int(SampleFlag.still(a))) != 0)
    assert still.any() and np.array_equal([m.flags for m in got[DIAG_TOPIC]], flags)
    bias = np.array([m.bias_rad_s for m in got[DIAG_TOPIC]])
    # the ADIS16405's mean bias: about +0.40, -0.42, -0.29 deg/s
    np.testing.assert_allclose(np.degrees(bias.mean(axis=0)), [0.40, -0.42, -0.29], atol=0.08)


def test_rosbags_reads_it_back(run: tuple[Path, dict[str, np.ndarray]]) -> None:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    mcap, rows = run
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(mcap) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        types = {c.topic: c.msgtype for c in r.connections}
        imu = [c for c in r.connections if c.topic == IMU_TOPIC]
        msgs = [ts.deserialize_cdr(raw, IMU_TYPE) for _, _, raw in r.messages(connections=imu)]
    n = len(rows["t_us"])
    assert counts == {IMU_TOPIC: n, RAW_TOPIC: n, DIAG_TOPIC: n}
    assert types == {IMU_TOPIC: IMU_TYPE, RAW_TOPIC: IMU_TYPE, DIAG_TOPIC: DIAG_TYPE}
    assert np.array_equal([m.angular_velocity.z for m in msgs], rows["z_rad_s"])


def test_gyrod_reads_its_own_mcap(run: tuple[Path, dict[str, np.ndarray]]) -> None:
    mcap, rows = run
    g = load_log(mcap)
    assert g.topic == IMU_TOPIC
    assert any(f"2 Imu topics ({IMU_TOPIC}, {RAW_TOPIC})" in n for n in g.notes)
    assert np.array_equal(g.samples.rate_rad_s[:, 0], rows["x_rad_s"])
    raw = load_log(mcap, LogSelect(topic=RAW_TOPIC))
    assert np.array_equal(raw.samples.rate_rad_s[:, 1], rows["raw_y_rad_s"])
    assert g.accel is None


def test_axis_not_measured_is_nan(tmp_path: Path) -> None:
    src = shared_file("adis16405/imu1_gyro_first60min_100hz.csv")
    log = tmp_path / "in.csv"
    with open(src) as f, open(log, "w") as g:
        for i, line in enumerate(f):
            if i > 7000:
                break
            g.write(line)
    out = tmp_path / "x.mcap"
    r = subprocess.run([sys.executable, "-m", "gyrod", "--replay", str(log), "--speed", "max", "--axes", "x",
                        "--out", f"mcap:{out}", "--status", "off"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    msgs = _decoded(out, [IMU_TOPIC, DIAG_TOPIC])
    imu = [m for topic, _, _, m in msgs if topic == IMU_TOPIC]
    diag: list[Any] = [m for topic, _, _, m in msgs if topic == DIAG_TOPIC]
    assert len(imu) == len(diag) == 7000  # every sample: the 60 s warm-up's 6000 unmodelled
    unmodelled = [bool(m.flags & int(SampleFlag.UNMODELLED)) for m in diag]
    assert all(unmodelled[:6000]) and not any(unmodelled[6000:])
    assert all(np.isfinite(m.angular_velocity.x) and np.isnan(m.angular_velocity.y) and np.isnan(m.angular_velocity.z)
               for m in imu)
    assert all(np.isnan(m.bias_rad_s[1]) and not m.still[1] and np.isfinite(m.bias_rad_s[0]) for m in diag)


def test_kill_9_leaves_a_file_readable_to_its_last_chunk(tmp_path: Path) -> None:
    """Paced replay (20x), killed while filtering: the file has no summary, and both gyrod's
    reader and Foxglove's stream reader read it to its last complete chunk, which is at most
    about a second (20 s of sensor time) behind the CSV sink's last flushed row."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    speed = 20
    src = shared_file("adis16405/imu1_gyro_first60min_100hz.csv")
    out, csv = tmp_path / "k.mcap", tmp_path / "k.csv"
    p = subprocess.Popen([sys.executable, "-m", "gyrod", "--replay", str(src), "--speed", str(speed),
                          "--out", f"mcap:{out}", "--out", f"csv:{csv}", "--status", "off"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # filtering: the CSV has rows (60 s warm-up = 3 s here)
            if csv.is_file() and csv.stat().st_size > 200_000:
                break
            assert p.poll() is None, p.stderr.read() if p.stderr else ""
            time.sleep(0.2)
        time.sleep(2.5)
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert p.returncode == -signal.SIGKILL
    lines = csv.read_text().splitlines()[1:]
    csv_last_t = max(int(x.split(",")[0]) for x in lines if x.count(",") == 9)
    stream_t: list[int] = []
    imu_id = None
    with open(out, "rb") as f:
        with pytest.raises(McapError):  # no footer: the stream ends after the last chunk written
            for rec in StreamReader(f).records:
                if isinstance(rec, Channel) and rec.topic == IMU_TOPIC:
                    imu_id = rec.id
                if isinstance(rec, Message) and rec.channel_id == imu_id:
                    stream_t.append(rec.log_time // 1000)
    g = load_log(out)
    assert any(n.startswith("the bag stopped at byte") for n in g.notes)
    assert len(g.samples) == len(stream_t) > 0
    assert np.array_equal(g.samples.t_us, stream_t)
    assert np.all(np.diff(g.samples.t_us) == 10_000)  # contiguous from the first filtered sample
    assert g.samples.t_us[-1] >= csv_last_t - 1.5 * speed * 1_000_000
