"""Fusion on a replayed tlog: three IMU instances (RAW_IMU, SCALED_IMU2, SCALED_IMU3) written
with pymavlink from three real ADIS16405 runs, as an autopilot sends them, replayed with
``--imus all`` and compared with single-instance replays of the same log."""

from __future__ import annotations

import csv
import json
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file

from gyrod.cli import main
from gyrod.mavlink import dialect as mav
from gyrod.samples import RAD_PER_DEG, SampleFlag

RUNS = ("adis16405/imu1_100hz.csv.gz", "adis16405/imu2_100hz.csv.gz", "adis16405/imu3_100hz.csv.gz")
SECONDS = 75.0
BOOT_US = 5_000_000  # the autopilot's clock at the first sample


def write_three_imu_tlog(path: Path, seconds: float = SECONDS) -> list[np.ndarray]:
    """RAW_IMU (instance 0, 100 Hz, time_usec), SCALED_IMU2 (1, 100 Hz, 3 ms later, time_boot_ms)
    and SCALED_IMU3 (2, 50 Hz, time_boot_ms), gyro in mrad/s as ArduPilot sends them, from the
    three ADIS16405 runs; returns each instance's rates as sent (rad/s, (n, 3))."""
    from gyrod.replay import load_noise_dps

    n = int(seconds * 100)
    rates = []
    for rel in RUNS:
        r, _, _ = load_noise_dps(shared_file(rel))
        rates.append(np.round(r[:n] * RAD_PER_DEG * 1000.0).astype(np.int64))  # mrad/s, int16 fields
    enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=1)
    records: list[tuple[int, bytes]] = []
    for k in range(n):
        t0 = BOOT_US + k * 10_000
        g = rates[0][k]
        records.append((t0, enc.raw_imu_encode(t0, 0, 0, 0, int(g[0]), int(g[1]), int(g[2]), 0, 0, 0).pack(enc)))
        t1 = t0 + 3_000
        g = rates[1][k]
        records.append((t1, enc.scaled_imu2_encode(t1 // 1000, 0, 0, 0, int(g[0]), int(g[1]), int(g[2]),
                                                   0, 0, 0).pack(enc)))
        if k % 2 == 0:
            t2 = t0 + 6_000
            g = rates[2][k]
            records.append((t2, enc.scaled_imu3_encode(t2 // 1000, 0, 0, 0, int(g[0]), int(g[1]), int(g[2]),
                                                       0, 0, 0).pack(enc)))
    records.sort(key=lambda r: r[0])
    with open(path, "wb") as f:
        for t, buf in records:
            f.write(struct.pack(">Q", 1_700_000_000_000_000 + t) + buf)
    return [r * 1e-3 for r in rates]


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with open(path) as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    return {h: np.array([float(r[i]) if r[i] != "" else np.nan for r in body]) for i, h in enumerate(head)}


def first_fused(f: dict[str, np.ndarray]) -> int:
    """Index of the first fused row of a fused CSV (before it: one instance's unmodelled output)."""
    fused = (f["flags"].astype(np.int64) & int(SampleFlag.UNMODELLED)) == 0
    assert fused.any()
    return int(np.argmax(fused))


@pytest.fixture(scope="module")
def three_imu(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[np.ndarray]]:
    d = tmp_path_factory.mktemp("fusion_tlog")
    tlog = d / "three.tlog"
    sent = write_three_imu_tlog(tlog)
    return tlog, sent


def _replay(args: list[str], capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    assert main([*args, "--speed", "max", "--status", "off", "--summary-json", "--warmup-s", "30"]) == 0
    out: dict[str, object] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    return out


def test_replay_all_imus_fuses_three_instances(three_imu: tuple[Path, list[np.ndarray]], tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    tlog, sent = three_imu
    fused_csv = tmp_path / "fused.csv"
    s = _replay(["--replay", str(tlog), "--imus", "all", "--method", "none", "--out", f"csv:{fused_csv}"], capsys)
    assert s["imus"] == [0, 1, 2]
    fz = s["fusion"]
    assert isinstance(fz, dict) and fz["votes_in"] == 3 and fz["votes_out"] == 0
    f = read_csv(fused_csv)
    per = read_csv(Path(str(fused_csv) + ".imus.csv"))
    t = f["t_us"].astype(np.int64)
    assert t.size > 4000 and np.all(np.diff(t) > 0)
    # the timeline is instance 0's (RAW_IMU time_usec)
    assert np.all((t - BOOT_US) % 10_000 == 0)
    assert np.array_equal(per["t_us"].astype(np.int64), t)
    # never dark: before any instance has a model the fused rate is instance 0's unmodelled
    # output (members: instance 0 alone), from the first sample on, in time order
    unmod = (f["flags"].astype(np.int64) & int(SampleFlag.UNMODELLED)) != 0
    assert t[0] == BOOT_US and unmod[0]
    k = int(np.argmin(unmod))  # the first fused sample
    assert k > 0 and not unmod[k:].any()
    assert np.all(per["members"][:k].astype(np.int64) == 1)
    assert np.array_equal(t[:k], BOOT_US + 10_000 * np.arange(k))  # every sample of instance 0
    full = per["members"].astype(np.int64) == 7
    assert full[k:].mean() > 0.99
    # fused = the weighted mean of the instances' aligned rates, weights summing to 1 (after the
    # joins' offsets have decayed: 1 s)
    full &= t > t[np.argmax(full)] + 1_000_000
    for a in "xyz":
        w = np.stack([per[f"imu{k}_w_{a}"] for k in range(3)])
        y = np.stack([per[f"imu{k}_{a}_rad_s"] for k in range(3)])
        np.testing.assert_allclose(w[:, full].sum(axis=0), 1.0, atol=1e-9)
        np.testing.assert_allclose(np.where(w > 0, w * y, 0.0)[:, full].sum(axis=0), f[f"{a}_rad_s"][full],
                                   atol=1e-9)
    # white noise: method none removes the bias only; fused std against each instance's
    std_f = np.nanstd(f["x_rad_s"][full])
    std_1 = [np.nanstd(per[f"imu{k}_x_rad_s"][full]) for k in range(3)]
    ratio = std_f / np.mean(std_1[:2])
    assert ratio < 0.62, (std_f, std_1)  # 1/sqrt(3) = 0.577 (instance 2 at 50 Hz, interpolated)
    assert ratio > 0.5


def test_each_fused_instance_is_the_single_instance_pipeline(three_imu: tuple[Path, list[np.ndarray]],
                                                            tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """Instance 0's column in the fusion's per-sensor file is exactly what the single-IMU
    daemon outputs for the log (RAW_IMU), and instance 1's what one pipeline outputs for the
    log's SCALED_IMU2 read alone, on instance 0's timeline (interpolated 3 ms across).
    Method none, so that the outputs are the sensors' own noise (ms-rate outputs 0 at rest)."""
    from gyrod.drivers.mavlink_in import ImuMessage, ImuSource
    from gyrod.pipeline import Pipeline, PipelineSettings
    from gyrod.replay.tlog import TlogReader
    from gyrod.samples import SampleBlock

    tlog, sent = three_imu
    fused_csv = tmp_path / "fused.csv"
    _replay(["--replay", str(tlog), "--imus", "0,1", "--method", "none", "--out", f"csv:{fused_csv}"], capsys)
    per = read_csv(Path(str(fused_csv) + ".imus.csv"))
    single0 = tmp_path / "single0.csv"
    _replay(["--replay", str(tlog), "--method", "none", "--out", f"csv:{single0}"], capsys)
    s0 = read_csv(single0)
    np.testing.assert_allclose(s0["raw_x_rad_s"][:10], sent[0][:10, 0], atol=1e-12)  # RAW_IMU: run 1
    p1 = Pipeline(PipelineSettings(method="none", warmup_s=30.0, refit_in_thread=False))
    o1 = p1.process(SampleBlock.concat(list(TlogReader(tlog, ImuSource(ImuMessage.SCALED_IMU, 1)))))
    assert o1 is not None
    np.testing.assert_allclose(o1.raw_rad_s[:10, 0], sent[1][:10, 0], atol=1e-12)  # SCALED_IMU2: run 2
    fused = per["members"].astype(np.int64) != 1  # after the unmodelled start (instance 0 alone)
    t = per["t_us"].astype(np.int64)
    idx = np.searchsorted(s0["t_us"].astype(np.int64), t)
    assert np.array_equal(s0["t_us"].astype(np.int64)[idx], t)
    for k, a in enumerate("xyz"):
        assert np.nanstd(per[f"imu0_{a}_rad_s"]) > 1e-3  # noise, not zeros
        np.testing.assert_allclose(per[f"imu0_{a}_rad_s"], s0[f"{a}_rad_s"][idx], rtol=0, atol=1e-12)
        ref = np.interp(t, o1.t_us, o1.rate_rad_s[:, k])
        ok = np.isfinite(per[f"imu1_{a}_rad_s"])
        assert ok[fused].mean() > 0.99 and not ok[~fused].any()
        np.testing.assert_allclose(per[f"imu1_{a}_rad_s"][ok], ref[ok], rtol=0, atol=1e-9)
        assert not np.allclose(per[f"imu1_{a}_rad_s"][ok], per[f"imu0_{a}_rad_s"][ok], atol=1e-4)


def test_missing_instance_is_a_clear_error(three_imu: tuple[Path, list[np.ndarray]],
                                           capsys: pytest.CaptureFixture[str]) -> None:
    tlog, _ = three_imu
    assert main(["--replay", str(tlog), "--imus", "0,5", "--speed", "max", "--status", "off"]) == 2
    e = capsys.readouterr().err
    assert "no IMU instance 5" in e and "0, 1, 2" in e and "Traceback" not in e


def test_bad_imus_value_is_a_config_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--replay", "x.tlog", "--imus", "zero"]) == 2
    assert "imus" in capsys.readouterr().err


def test_live_mavlink_fuses_what_gyrod_emulate_sends(three_imu: tuple[Path, list[np.ndarray]], tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """Live: ``gyrod emulate --imus all`` streams the tlog's three instances over real loopback
    UDP as an autopilot does; the daemon with ``--mavlink ... --imus all`` sends one fused
    HIGHRES_IMU stream, the same fused rates as the replay of the log (after the joins)."""
    from e2e_util import Receiver, finish, free_udp_port, gyrod

    tlog, _ = three_imu
    replay_csv = tmp_path / "replay.csv"
    _replay(["--replay", str(tlog), "--imus", "all", "--method", "none", "--out", f"csv:{replay_csv}"], capsys)
    ref = read_csv(replay_csv)
    p_in, p_out = free_udp_port(), free_udp_port()
    live_csv = tmp_path / "live.csv"
    rx = Receiver(p_out)
    rx.start()
    daemon = gyrod("--mavlink", f"udpin:127.0.0.1:{p_in}", "--imus", "all", "--out", f"udpout:127.0.0.1:{p_out}",
                   "--out", f"csv:{live_csv}", "--warmup-s", "30", "--method", "none", "--summary-json",
                   "--status", "off")
    try:
        assert rx.wait_for(lambda g: len(g.heartbeats) >= 1, 30), "daemon sent no heartbeat"
        emu = gyrod("emulate", str(tlog), "--mavlink", f"udpout:127.0.0.1:{p_in}", "--imus", "all", "--speed", "5")
        emu_out, emu_err = finish(emu, timeout_s=120) if emu.wait(timeout=120) is not None else ("", "")
        assert emu.returncode == 0, emu_err
        assert "instances 0, 1, 2" in emu_err
        n_ref = ref["t_us"].size
        assert rx.wait_for(lambda g: len(g.highres) >= n_ref - 100, 30), (len(rx.got.highres), n_ref)
    finally:
        out, err = finish(daemon)
        rx.stop()
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["imus"] == [0, 1, 2], err
    assert summary["fusion"]["votes_in"] == 3 and summary["fusion"]["votes_out"] == 0
    got = np.array(rx.got.highres, dtype=np.float64)
    live = read_csv(live_csv)
    np.testing.assert_array_equal(got[:, 0].astype(np.int64), live["t_us"].astype(np.int64))
    assert any("IMU 2 in" in text for _, text in rx.got.statustext)
    # the same fused rates as the replay, 2 s after the first fused sample
    t_ref = ref["t_us"].astype(np.int64)
    t_live = live["t_us"].astype(np.int64)
    common, i_ref, i_live = np.intersect1d(t_ref, t_live, return_indices=True)
    assert common.size >= 0.97 * t_ref.size
    late = common > max(int(t_ref[first_fused(ref)]), int(t_live[first_fused(live)])) + 2_000_000
    for a in "xyz":
        np.testing.assert_allclose(live[f"{a}_rad_s"][i_live][late], ref[f"{a}_rad_s"][i_ref][late], rtol=0,
                                   atol=1e-9)


def test_dataflash_imu_instances_replay_fused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A DataFlash log with IMU instances 0, 1, 2 (the three ADIS16405 runs, as ArduPilot logs
    them: rad/s, TimeUS per instance) replays with --imus all; instance 2's column is what one
    pipeline outputs for IMU[2] read alone (interpolated onto instance 0's times)."""
    from logfiles import df_fmt, df_fmt_of_fmt, df_message

    from gyrod.replay import load_noise_dps

    n = 7000
    codes = "QBffffffIIfBBHH"
    raw = df_fmt_of_fmt() + df_fmt(150, "IMU", codes, "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz")
    rates = [load_noise_dps(shared_file(rel))[0][:n] * RAD_PER_DEG for rel in RUNS]
    parts = [raw]
    for k in range(n):
        t = BOOT_US + 10_000 * k
        for inst in (0, 1, 2):
            parts.append(df_message(150, codes, t + 700 * inst, inst, *rates[inst][k].astype(np.float32),
                                    0.0, 0.0, -9.8, 0, 0, 30.0, 1, 1, 100, 100))
    path = tmp_path / "three.BIN"
    path.write_bytes(b"".join(parts))
    fused = tmp_path / "fused.csv"
    s = _replay(["--replay", str(path), "--imus", "all", "--method", "none", "--out", f"csv:{fused}"], capsys)
    assert s["imus"] == [0, 1, 2]
    per = read_csv(Path(str(fused) + ".imus.csv"))
    from gyrod.pipeline import Pipeline, PipelineSettings
    from gyrod.replay import LogSelect, load_log

    p = Pipeline(PipelineSettings(method="none", warmup_s=30.0, refit_in_thread=False))
    o2 = p.process(load_log(path, LogSelect(instance=2)).samples)
    assert o2 is not None
    t = per["t_us"].astype(np.int64)
    assert t.size > 3900 and np.all((t - BOOT_US) % 10_000 == 0)
    ref = np.interp(t, o2.t_us, o2.rate_rad_s[:, 0])
    f = read_csv(fused)
    k = first_fused(f)
    ok = np.isfinite(per["imu2_x_rad_s"])
    assert ok[k:].mean() > 0.99
    np.testing.assert_allclose(per["imu2_x_rad_s"][ok], ref[ok], rtol=0, atol=1e-9)
    ratio = np.nanstd(f["x_rad_s"][k + 100:]) / np.nanstd(per["imu0_x_rad_s"][k + 100:])
    assert 0.5 < ratio < 0.65


def test_rerun_recording_shows_each_sensor_and_the_fused_rate(three_imu: tuple[Path, list[np.ndarray]],
                                                              tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    """``--rerun save:`` with --imus: a real recording read back holds the fused rate and each
    instance's rate, weight and votes, the same values as the CSV outputs (deg/s)."""
    import warnings

    import pyarrow as pa
    import pyarrow.compute as pc
    from rerun.chunk import RrdReader

    tlog, _ = three_imu
    rrd, fused = tmp_path / "fusion.rrd", tmp_path / "fused.csv"
    _replay(["--replay", str(tlog), "--imus", "all", "--method", "none", "--rerun", f"save:{rrd}",
             "--out", f"csv:{fused}"], capsys)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        store = RrdReader(rrd).stream().collect()
    series: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for chunk in store.stream():
        if chunk.is_static:
            continue
        b = chunk.to_record_batch()
        t = b.column("sensor_time").cast(pa.int64()).to_numpy() // 1000
        v = pc.list_flatten(b.column("Scalars:scalars")).to_numpy()
        old = series.get(chunk.entity_path)
        series[chunk.entity_path] = (t, v) if old is None else (np.concatenate([old[0], t]),
                                                                np.concatenate([old[1], v]))
    for k in range(3):
        assert {f"/fusion/imu{k}/x", f"/fusion/imu{k}/weight_z", f"/fusion/imu{k}/votes"} <= set(series)
    f = read_csv(fused)
    per = read_csv(Path(str(fused) + ".imus.csv"))
    t, v = series["/fusion/fused/x"]
    order = np.argsort(t, kind="stable")
    np.testing.assert_array_equal(t[order], f["t_us"].astype(np.int64))
    np.testing.assert_allclose(v[order], f["x_rad_s"] * 180.0 / np.pi, rtol=1e-12, atol=1e-12)
    t1, v1 = series["/fusion/imu1/y"]
    o1 = np.argsort(t1, kind="stable")
    np.testing.assert_allclose(v1[o1], per["imu1_y_rad_s"] * 180.0 / np.pi, rtol=1e-12, atol=1e-12)


def test_ulog_sensor_gyro_instances_replay_fused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A ULog with sensor_gyro instances 0, 1, 2 (the ADIS16405 runs at 100 Hz, sample times
    1 ms apart per instance) replays with --imus all: three instances fused, the fused noise
    about 1/sqrt(3) of one instance's (method none)."""
    from logfiles import ulog_file

    from gyrod.replay import load_noise_dps

    n = 7000
    fmt = ("sensor_gyro:uint64_t timestamp;uint64_t timestamp_sample;uint32_t device_id;float x;"
           "float y;float z;float temperature;uint32_t error_count;uint8_t[4] _padding0;")
    rates = [load_noise_dps(shared_file(rel))[0][:n] * RAD_PER_DEG for rel in RUNS]
    data: list[tuple[int, bytes]] = []
    for k in range(n):
        t = BOOT_US + 10_000 * k
        for inst in range(3):
            data.append((inst, struct.pack("<QQIffffI", t + 200, t + 1000 * inst, 7 + inst,
                                           *rates[inst][k].astype(np.float32), 40.0, 0)))
    path = tmp_path / "three.ulg"
    path.write_bytes(ulog_file([fmt], [(i, i, "sensor_gyro") for i in range(3)], data, info={"sys_name": "PX4"}))
    fused = tmp_path / "fused.csv"
    s = _replay(["--replay", str(path), "--imus", "all", "--method", "none", "--out", f"csv:{fused}"], capsys)
    assert s["imus"] == [0, 1, 2]
    assert s["fusion"]["votes_in"] == 3  # type: ignore[index]
    f = read_csv(fused)
    per = read_csv(Path(str(fused) + ".imus.csv"))
    assert f["t_us"].size > 3900
    j = first_fused(f) + 100
    ratio = np.nanstd(f["y_rad_s"][j:]) / np.mean([np.nanstd(per[f"imu{k}_y_rad_s"][j:]) for k in range(3)])
    assert abs(ratio * np.sqrt(3) - 1.0) < 0.10, ratio


def test_highres_imu_instances_by_id(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A tlog of HIGHRES_IMU with ids 0 and 1 (rad/s, time_usec): --imus all fuses the two."""
    from gyrod.replay import load_noise_dps

    n = 6000
    rates = [load_noise_dps(shared_file(rel))[0][:n] * RAD_PER_DEG for rel in RUNS[:2]]
    enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=1)
    path = tmp_path / "highres.tlog"
    with open(path, "wb") as fh:
        for k in range(n):
            for i in range(2):
                t = BOOT_US + 10_000 * k + 2_000 * i
                g = rates[i][k]
                msg = enc.highres_imu_encode(t, 0, 0, 0, float(g[0]), float(g[1]), float(g[2]), 0, 0, 0, 0, 0, 0, 0,
                                             0x38, i)
                fh.write(struct.pack(">Q", 1_700_000_000_000_000 + t) + msg.pack(enc))
    fused = tmp_path / "fused.csv"
    s = _replay(["--replay", str(path), "--imus", "all", "--method", "none", "--out", f"csv:{fused}"], capsys)
    assert s["imus"] == [0, 1]
    f = read_csv(fused)
    per = read_csv(Path(str(fused) + ".imus.csv"))
    j = first_fused(f) + 100
    ratio = np.nanstd(f["x_rad_s"][j:]) / np.mean([np.nanstd(per[f"imu{k}_x_rad_s"][j:]) for k in range(2)])
    assert abs(ratio * np.sqrt(2) - 1.0) < 0.10, ratio


def test_fused_mcap_holds_every_fused_row(three_imu: tuple[Path, list[np.ndarray]], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """``--out mcap:`` with --imus: the fused rate as sensor_msgs/msg/Imu, one message per row of
    the CSV sink of the same run (unmodelled start included), read back by Foxglove's reader."""
    pytest.importorskip("mcap_ros2", reason="the ros extra (mcap-ros2-support) is not installed")
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    tlog, _ = three_imu
    csv_path, mcap_path = tmp_path / "fused.csv", tmp_path / "fused.mcap"
    _replay(["--replay", str(tlog), "--imus", "all", "--method", "none", "--out", f"csv:{csv_path}",
             "--out", f"mcap:{mcap_path}"], capsys)
    f = read_csv(csv_path)
    with open(mcap_path, "rb") as fh:
        got = [(m.log_time, d.angular_velocity.x) for _, _, m, d in
               make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/gyrod/imu"])]
    assert len(got) == f["t_us"].size > 4000
    np.testing.assert_array_equal(np.array([g[0] for g in got]), f["t_us"].astype(np.int64) * 1000)
    np.testing.assert_allclose(np.array([g[1] for g in got]), f["x_rad_s"], rtol=0, atol=1e-12)
