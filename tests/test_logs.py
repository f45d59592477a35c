"""The log-reading layer (``gyrod.replay``): type from the content, ULog and DataFlash framing,
tlog selection, accelerometer, truncation.  Every count and value is checked against an
independent reader run in the test: pyulog for ULog, pymavlink's DFReader for DataFlash,
a bare pymavlink loop for tlogs."""

from __future__ import annotations

import gzip
import io
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file
from logfiles import df_fmt, df_fmt_of_fmt, df_message, ulog_file

from gyrod.errors import InputError
from gyrod.mavlink import dialect as mav
from gyrod.replay import (
    LogKind,
    LogSelect,
    TruncationPolicy,
    load_log,
    load_noise_dps,
    open_log,
    sniff,
)
from gyrod.replay.binstream import ChunkReader, Truncated
from gyrod.replay.sniff import sniff_bytes
from gyrod.samples import DEG_PER_RAD, SampleBlock, SampleFlag

G0 = 9.80665


# ---------------------------------------------------------------------------- independent readers


def dfreader_rows(path: Path, name: str, fields: tuple[str, ...], instance: int | None = 0) -> np.ndarray:
    """Rows of one DataFlash message read by pymavlink's DFReader."""
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(path))
    rows = []
    while (m := r.recv_msg()) is not None:
        if m.get_type() == name and (instance is None or getattr(m, "I", 0) == instance):
            rows.append([getattr(m, f) for f in fields])
    return np.array(rows, np.float64).reshape(-1, len(fields))


def pymavlink_rows(path: Path, mtype: str, fields: tuple[str, ...]) -> np.ndarray:
    conn = mav.mavutil.mavlink_connection(str(path))
    rows = []
    while (m := conn.recv_msg()) is not None:
        if m.get_type() == mtype:
            rows.append([getattr(m, f) for f in fields])
    conn.close()
    return np.array(rows, np.float64).reshape(-1, len(fields))


def pyulog_data(path: Path, topic: str, instance: int = 0) -> dict[str, np.ndarray]:
    from pyulog import ULog

    u = ULog(str(path))
    return next(d for d in u.data_list if d.name == topic and d.multi_id == instance).data


# ---------------------------------------------------------------------------- sniff


@pytest.mark.parametrize(("head", "want"), [
    (b"", "an empty file"),
    (b"\x89PNG\r\n\x1a\n" + bytes(20), "a PNG image"),
    (b"%PDF-1.4\n", "a PDF document"),
    (b"ULog\x01\x12\x35\x01" + bytes(8), LogKind.ULOG),
    (b"ULog\x01", "a truncated ULog header"),
    (b"\xa3\x95\x80\x80\x59", LogKind.DATAFLASH),
    (struct.pack(">Q", 1_600_000_000_000_000) + b"\xfd\x09", LogKind.TLOG),
    (struct.pack(">Q", 5) + b"\xfd\x09", "binary data"),  # no plausible time stamp
    (b"t_s,gx_dps,gy_dps,gz_dps\n0,1,2,3\n", LogKind.CSV),
    (b"just some words\nmore\n", "text without comma-separated columns"),
    (bytes(range(256)), "binary data"),
])
def test_sniff_bytes(head: bytes, want: object) -> None:
    assert sniff_bytes(head) == want


def test_sniff_gzip_needs_csv_inside() -> None:
    assert sniff_bytes(b"\x1f\x8b\x08", b"t_us,gx_rad_s,gy_rad_s,gz_rad_s\n") is LogKind.CSV
    assert "PX4 ULog" in str(sniff_bytes(b"\x1f\x8b\x08", b"ULog\x01\x12\x35\x01" + bytes(8)))
    assert sniff_bytes(b"\x1f\x8b\x08", None) == "a gzip file that does not decompress"


def test_type_comes_from_content_not_name(tmp_path: Path) -> None:
    src = shared_file("ardusub/small.BIN")
    disguised = tmp_path / "flight.csv"
    disguised.write_bytes(src.read_bytes())
    assert sniff(disguised) is LogKind.DATAFLASH
    assert len(load_log(disguised).samples) == dfreader_rows(src, "IMU", ("TimeUS",)).shape[0]
    png = tmp_path / "plot.ulg"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(InputError, match=r"plot\.ulg: not a gyro log: a PNG image"):
        load_log(png)
    with pytest.raises(InputError, match="no such file"):
        sniff(tmp_path / "absent.BIN")


# ---------------------------------------------------------------------------- binstream


@pytest.mark.parametrize("chunk", [1, 3, 7, 1 << 20])
def test_chunk_reader_tells_clean_end_from_truncation(chunk: int) -> None:
    data = bytes(range(20))
    r = ChunkReader(io.BytesIO(data), chunk_bytes=chunk)
    assert r.take(5) == data[:5] and r.offset == 5
    assert r.peek(3) == data[5:8] and r.offset == 5
    r.skip(2)
    assert r.take(13) == data[7:20]
    assert r.take(1) is None  # clean end between records
    r = ChunkReader(io.BytesIO(data), chunk_bytes=chunk)
    r.take(18)
    with pytest.raises(Truncated) as e:
        r.take(4)
    assert (e.value.offset, e.value.want, e.value.got) == (18, 4, 2)


@pytest.mark.parametrize("chunk", [1, 2, 5, 64])
def test_chunk_reader_find_across_chunks(chunk: int) -> None:
    data = b"xxxxxxxxx\xa3zz\xa3\x95rest"
    r = ChunkReader(io.BytesIO(data), chunk_bytes=chunk)
    assert r.find(b"\xa3\x95") == 12
    assert r.take(2) == b"\xa3\x95"
    assert r.find(b"\xa3\x95") == 4  # not found: everything skipped
    assert r.take(1) is None


# ---------------------------------------------------------------------------- ULog


def test_ulog_sample_matches_pyulog_gyro_and_accel() -> None:
    path = shared_file("px4_ulog/sample.ulg")
    ref = pyulog_data(path, "sensor_combined")
    log = load_log(path, with_accel=True)
    assert log.kind is LogKind.ULOG and log.stream == "sensor_combined[0]"
    assert len(log.samples) == len(ref["timestamp"])
    np.testing.assert_array_equal(log.samples.t_us, ref["timestamp"].astype(np.int64))
    for i in range(3):
        np.testing.assert_array_equal(log.samples.rate_rad_s[:, i], ref[f"gyro_rad[{i}]"])
    assert log.accel is not None
    t_acc = ref["timestamp"].astype(np.int64) + ref["accelerometer_timestamp_relative"].astype(np.int64)
    np.testing.assert_array_equal(log.accel.t_us, t_acc)
    np.testing.assert_array_equal(log.accel.accel_m_s2[:, 2], ref["accelerometer_m_s2[2]"])
    assert log.rate_hz == pytest.approx(250.0, rel=1e-3)
    assert log.axes == ("x", "y", "z")


def _synthetic_ulog(tmp_path: Path, n: int = 200) -> tuple[Path, dict[str, np.ndarray]]:
    """Two sensor_gyro instances (trailing padding not written, as PX4 does), sensor_accel,
    and a sensor_combined that must lose to sensor_gyro."""
    rng = np.random.default_rng(11)
    gyro_fmt = ("sensor_gyro:uint64_t timestamp;uint64_t timestamp_sample;uint32_t device_id;float x;"
                "float y;float z;float temperature;uint32_t error_count;uint8_t[4] _padding0;")
    accel_fmt = "sensor_accel:uint64_t timestamp;uint64_t timestamp_sample;float x;float y;float z;"
    comb_fmt = ("sensor_combined:uint64_t timestamp;float[3] gyro_rad;int32_t accelerometer_timestamp_relative;"
                "float[3] accelerometer_m_s2;")
    g = rng.normal(0, 0.01, (2, n, 3)).astype(np.float32)
    a = rng.normal(0, 0.1, (n, 3)).astype(np.float32)
    temp = (40 + rng.normal(0, 0.1, (2, n))).astype(np.float32)
    data: list[tuple[int, bytes]] = []
    for k in range(n):
        t = 1_000_000 + 4000 * k
        for inst in (0, 1):
            data.append((inst, struct.pack("<QQIffffI", t + 50, t - 100 * (inst + 1), 7, *g[inst, k],
                                           temp[inst, k], 0)))
        data.append((2, struct.pack("<QQfff", t + 60, t - 30, *a[k])))
        data.append((3, struct.pack("<Qfffifff", t, 9.0, 9.0, 9.0, 0, 0.0, 0.0, 9.81)))
    raw = ulog_file([gyro_fmt, accel_fmt, comb_fmt],
                    [(0, 0, "sensor_gyro"), (1, 1, "sensor_gyro"), (0, 2, "sensor_accel"), (0, 3, "sensor_combined")],
                    data, info={"sys_name": "PX4"})
    path = tmp_path / "synth.ulg"
    path.write_bytes(raw)
    return path, {"g": g, "a": a, "temp": temp}


@pytest.mark.parametrize("instance", [0, 1])
def test_ulog_prefers_sensor_gyro_and_picks_the_instance(tmp_path: Path, instance: int) -> None:
    path, truth = _synthetic_ulog(tmp_path)
    ref = pyulog_data(path, "sensor_gyro", instance)
    log = load_log(path, LogSelect(instance=instance), with_accel=True)
    assert log.stream == f"sensor_gyro[{instance}]"
    assert len(log.samples) == len(ref["timestamp"]) == 200
    np.testing.assert_array_equal(log.samples.t_us, ref["timestamp_sample"].astype(np.int64))
    np.testing.assert_array_equal(log.samples.rate_rad_s, truth["g"][instance].astype(np.float64))
    np.testing.assert_array_equal(log.samples.temp_c, ref["temperature"])
    assert (log.samples.flags & SampleFlag.TEMP_VALID).all()
    if instance == 0:
        assert log.accel is not None and log.accel.stream == "sensor_accel"
        np.testing.assert_array_equal(log.accel.accel_m_s2, truth["a"].astype(np.float64))
    else:
        assert log.accel is None and "no accelerometer" in log.accel_note
    combined = load_log(path, LogSelect(message="sensor_combined"))
    assert combined.stream == "sensor_combined[0]"
    assert (combined.samples.rate_rad_s == np.float32(9.0)).all()
    with pytest.raises(InputError, match=r"no gyro data in sensor_gyro\[2\] or sensor_combined\[2\]; "
                                         r"the log has sensor_combined\[0\], sensor_gyro\[0\], sensor_gyro\[1\]"):
        load_log(path, LogSelect(instance=2))


def test_ulog_without_gyro_names_what_it_holds(tmp_path: Path) -> None:
    raw = ulog_file(["vehicle_status:uint64_t timestamp;uint8_t arming_state;"], [(0, 0, "vehicle_status")],
                    [(0, struct.pack("<QB", 1000 * k, 1)) for k in range(100)])
    path = tmp_path / "status.ulg"
    path.write_bytes(raw)
    with pytest.raises(InputError, match=r"status\.ulg: no gyro data: no sensor_gyro\[0\] or "
                                         r"sensor_combined\[0\] samples; found topics vehicle_status\[0\] 100"):
        load_log(path)


@pytest.mark.parametrize("fraction", [0.13, 0.5, 0.77])
def test_cut_ulog_is_an_error_or_what_pyulog_reads_before_the_cut(tmp_path: Path, fraction: float,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    src = shared_file("px4_ulog/sample.ulg")
    raw = src.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(raw[: int(len(raw) * fraction) + 3])
    with pytest.raises(InputError, match=r"cut\.ulg: truncated ULog: ends inside a record at byte \d+"):
        load_log(cut)
    with pytest.raises(InputError, match="truncated ULog"):
        open_log(cut)
    kept = load_log(cut, LogSelect(truncated=TruncationPolicy.KEEP))
    ref = pyulog_data(cut, "sensor_combined")  # pyulog reads a cut file without saying so
    capsys.readouterr()
    assert len(kept.samples) == len(ref["timestamp"]) > 0
    np.testing.assert_array_equal(kept.samples.t_us, ref["timestamp"].astype(np.int64))
    assert any("cut short" in n for n in kept.notes)


def test_ulog_header_alone_and_unknown_types(tmp_path: Path) -> None:
    path = tmp_path / "h.ulg"
    path.write_bytes(b"ULog\x01\x12\x35\x01" + bytes(4))
    with pytest.raises(InputError, match="truncated ULog"):
        load_log(path, LogSelect(truncated=TruncationPolicy.KEEP))
    good, truth = _synthetic_ulog(tmp_path)
    raw = good.read_bytes()
    # a message of a type the spec does not name, before the first subscription: skipped, counted
    first_sub = struct.pack("<HB", 3 + len("sensor_gyro"), ord("A")) + struct.pack("<BH", 0, 0) + b"sensor_gyro"
    i = raw.index(first_sub)
    odd = struct.pack("<HB", 3, ord("z")) + b"abc"
    mixed = tmp_path / "odd.ulg"
    mixed.write_bytes(raw[:i] + odd + raw[i:])
    log = load_log(mixed)
    assert len(log.samples) == 200
    assert log.counters["unknown_types"] == 1


# ---------------------------------------------------------------------------- DataFlash


def test_dataflash_small_bin_matches_dfreader() -> None:
    path = shared_file("ardusub/small.BIN")
    ref = dfreader_rows(path, "IMU", ("TimeUS", "GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ", "T"))
    log = load_log(path, with_accel=True)
    assert log.kind is LogKind.DATAFLASH and log.stream == "IMU[0]"
    assert len(log.samples) == ref.shape[0] > 500
    np.testing.assert_array_equal(log.samples.t_us, ref[:, 0].astype(np.int64))
    np.testing.assert_array_equal(log.samples.rate_rad_s, ref[:, 1:4])
    np.testing.assert_array_equal(log.samples.temp_c, ref[:, 7])
    assert log.accel is not None
    np.testing.assert_array_equal(log.accel.accel_m_s2, ref[:, 4:7])
    assert log.rate_hz == pytest.approx(25.0, rel=1e-3)
    assert abs(np.median(log.accel.accel_m_s2[:, 2]) + G0) < 0.3  # z down: -1 g at rest


def _synthetic_bin(tmp_path: Path, junk: bool = False) -> tuple[Path, dict[str, np.ndarray]]:
    rng = np.random.default_rng(21)
    n = 300
    imu_codes, gyr_codes = "QBffffffIIfBBHH", "QBQfff"
    out = df_fmt_of_fmt()
    out += df_fmt(150, "IMU", imu_codes, "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz")
    out += df_fmt(151, "GYR", gyr_codes, "TimeUS,I,SampleUS,GyrX,GyrY,GyrZ")
    out += df_fmt(152, "ACC", gyr_codes, "TimeUS,I,SampleUS,AccX,AccY,AccZ")
    g = rng.normal(0, 0.01, (2, n, 3)).astype(np.float32)
    fast = rng.normal(0, 0.02, (4 * n, 3)).astype(np.float32)
    for k in range(n):
        t = 10_000_000 + 40_000 * k
        for inst in (0, 1):
            out += df_message(150, imu_codes, t + inst, inst, *g[inst, k], 0.0, 0.0, -9.8, 0, 0,
                              30.0 + inst, 1, 1, 1000, 1000)
        for j in range(4):
            s = 4 * k + j
            out += df_message(151, gyr_codes, t, 0, t - 40_000 + 10_000 * j, *fast[s])
            out += df_message(152, gyr_codes, t, 0, t - 40_000 + 10_000 * j, 0.1, 0.2, -9.7)
        if junk and k % 50 == 7:
            out += b"\x00\xa3\x11junk"  # bytes that are no message: skipped to the next header
    path = tmp_path / ("junk.BIN" if junk else "synth.BIN")
    path.write_bytes(out)
    return path, {"g": g, "fast": fast}


@pytest.mark.parametrize("junk", [False, True])
def test_dataflash_instances_and_gyr_against_dfreader(tmp_path: Path, junk: bool) -> None:
    path, truth = _synthetic_bin(tmp_path, junk)
    for inst in (0, 1):
        ref = dfreader_rows(path, "IMU", ("TimeUS", "GyrX", "GyrY", "GyrZ", "T"), inst)
        log = load_log(path, LogSelect(instance=inst))
        assert len(log.samples) == ref.shape[0] == 300
        np.testing.assert_array_equal(log.samples.rate_rad_s, ref[:, 1:4])
        np.testing.assert_array_equal(log.samples.temp_c, ref[:, 4])
        np.testing.assert_array_equal(log.samples.rate_rad_s, truth["g"][inst].astype(np.float64))
    ref = dfreader_rows(path, "GYR", ("SampleUS", "GyrX", "GyrY", "GyrZ"), 0)
    gyr = load_log(path, LogSelect(message="GYR"), with_accel=True)
    assert gyr.stream == "GYR[0]" and len(gyr.samples) == ref.shape[0] == 1200
    np.testing.assert_array_equal(gyr.samples.t_us, ref[:, 0].astype(np.int64))  # sample time, not log time
    np.testing.assert_array_equal(gyr.samples.rate_rad_s, ref[:, 1:4])
    assert gyr.rate_hz == pytest.approx(100.0)
    assert not np.isfinite(gyr.samples.temp_c).any()
    assert gyr.accel is not None and gyr.accel.stream == "ACC"
    np.testing.assert_allclose(gyr.accel.accel_m_s2[:, 2], -9.7, rtol=1e-6)
    if junk:
        assert gyr.counters["bad_bytes"] > 0
    with pytest.raises(InputError, match=r"no gyro data in IMU\[3\] or GYR\[3\]; the log has GYR\[0\], "
                                         r"IMU\[0\], IMU\[1\]"):
        load_log(path, LogSelect(instance=3))


@pytest.mark.parametrize("cut_at", [1_000, 150_000, 222_222, 294_000])
def test_cut_bin_is_an_error_or_what_dfreader_reads_before_the_cut(tmp_path: Path, cut_at: int) -> None:
    src = shared_file("ardusub/small.BIN")
    cut = tmp_path / "cut.BIN"
    cut.write_bytes(src.read_bytes()[:cut_at])
    ref = dfreader_rows(cut, "IMU", ("TimeUS",))
    with pytest.raises(InputError, match=r"cut\.BIN: truncated DataFlash log: ends inside a record"):
        load_log(cut)
    if ref.shape[0] < 64:
        with pytest.raises(InputError, match="no gyro data|only"):
            load_log(cut, LogSelect(truncated=TruncationPolicy.KEEP))
        return
    kept = load_log(cut, LogSelect(truncated=TruncationPolicy.KEEP))
    np.testing.assert_array_equal(kept.samples.t_us, ref[:, 0].astype(np.int64))


def test_bin_without_gyro_names_what_it_holds(tmp_path: Path) -> None:
    raw = df_fmt_of_fmt() + df_fmt(140, "BARO", "Qf", "TimeUS,Alt")
    raw += b"".join(df_message(140, "Qf", 1000 * k, 1.5) for k in range(80))
    path = tmp_path / "baro.BIN"
    path.write_bytes(raw)
    with pytest.raises(InputError, match=r"baro\.BIN: no gyro data: no IMU\[0\] or GYR\[0\] messages; "
                                         r"found messages BARO 80"):
        load_log(path)


# ---------------------------------------------------------------------------- tlog


def test_tlog_default_is_raw_imu_with_accel_in_m_s2() -> None:
    path = shared_file("ardusub/small.tlog")
    ref = pymavlink_rows(path, "RAW_IMU", ("time_usec", "xgyro", "ygyro", "zgyro", "xacc", "yacc", "zacc"))
    log = load_log(path, with_accel=True)
    assert log.stream == "RAW_IMU id 0 (mrad/s)"
    assert len(log.samples) == ref.shape[0] > 500
    np.testing.assert_array_equal(log.samples.t_us, ref[:, 0].astype(np.int64))
    np.testing.assert_allclose(log.samples.rate_rad_s, ref[:, 1:4] * 1e-3, rtol=0, atol=1e-15)
    assert log.accel is not None
    np.testing.assert_allclose(log.accel.accel_m_s2, ref[:, 4:7] * G0 * 1e-3, rtol=1e-12)
    assert log.counters["bad_data"] > 0 and any("corrupt" in n for n in log.notes)


def test_tlog_scaled_imu2_and_sender_selection() -> None:
    path = shared_file("ardusub/small.tlog")
    ref = pymavlink_rows(path, "SCALED_IMU2", ("time_boot_ms", "xgyro", "ygyro", "zgyro"))
    log = load_log(path, LogSelect(message="SCALED_IMU", instance=1))
    assert log.stream == "SCALED_IMU2 (mrad/s)"
    assert len(log.samples) == ref.shape[0] > 500
    np.testing.assert_array_equal(log.samples.t_us, ref[:, 0].astype(np.int64) * 1000)
    np.testing.assert_allclose(log.samples.rate_rad_s, ref[:, 1:4] * 1e-3, rtol=0, atol=1e-15)
    # auto choice for instance 1: no RAW_IMU id 1 in this log, so SCALED_IMU2
    assert load_log(path, LogSelect(instance=1)).stream == "SCALED_IMU2 (mrad/s)"
    with pytest.raises(InputError, match=r"no gyro data in RAW_IMU instance 0 from system 7 / component any; "
                                         r"the log has RAW_IMU id 0 from 1/1, SCALED_IMU2 from 1/1"):
        load_log(path, LogSelect(message="RAW_IMU", system_id=7))
    with pytest.raises(InputError, match="MAVLink tlog logs have no gyro message 'IMU'"):
        load_log(path, LogSelect(message="IMU"))


def test_tlog_without_imu_names_what_it_holds(tmp_path: Path) -> None:
    m = mav.common.MAVLink(None, srcSystem=1, srcComponent=1)
    out = b""
    for k in range(70):
        hb = m.heartbeat_encode(2, 3, 0, 0, 4).pack(m)
        out += struct.pack(">Q", 1_700_000_000_000_000 + k * 1_000_000) + hb
    path = tmp_path / "hb.tlog"
    path.write_bytes(out)
    assert sniff(path) is LogKind.TLOG
    with pytest.raises(InputError, match=r"hb\.tlog: no gyro data: no RAW_IMU, SCALED_IMU or HIGHRES_IMU "
                                         r"message; found messages HEARTBEAT 70"):
        load_log(path)
    with pytest.raises(InputError, match="no gyro data"):
        open_log(path)


# ---------------------------------------------------------------------------- CSV, the layer


def test_csv_gzip_with_accelerometer_columns(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    n = 500
    g = rng.normal(0, 0.3, (n, 3))
    a = rng.normal(0, 0.01, (n, 3)) + [0, 0, -1]
    rows = "\n".join(f"{k / 100},{g[k, 0]},{g[k, 1]},{g[k, 2]},{a[k, 0]},{a[k, 1]},{a[k, 2]}" for k in range(n))
    path = tmp_path / "imu.csv.gz"
    with gzip.open(path, "wt") as f:
        f.write("t_s,gx_dps,gy_dps,gz_dps,ax_g,ay_g,az_g\n" + rows + "\n")
    log = load_log(path, with_accel=True)
    assert log.kind is LogKind.CSV and len(log.samples) == n
    np.testing.assert_allclose(log.samples.rate_rad_s, g / DEG_PER_RAD, rtol=1e-12)
    assert log.accel is not None
    np.testing.assert_allclose(log.accel.accel_m_s2, a * G0, rtol=1e-12)
    with pytest.raises(InputError, match="a CSV log holds one gyro stream"):
        load_log(path, LogSelect(instance=1))


def test_axes_present_and_nan_refused_per_axis(tmp_path: Path) -> None:
    n = 100
    rows = "\n".join(f"{k * 10_000},nan,nan,{0.01 * k}" for k in range(n))
    path = tmp_path / "z.csv"
    path.write_text("t_us,gx_dps,gy_dps,gz_dps\n" + rows + "\n")
    log = load_log(path)
    assert log.axes == ("z",)  # a column NaN throughout is an axis that is not there
    np.testing.assert_allclose(log.axis_dps(2), 0.01 * np.arange(n), atol=1e-12)
    with pytest.raises(InputError, match=r"z\.csv: no x gyro \(the log's gyro axes: z\)"):
        log.axis_dps(0)
    # a NaN on an axis that is there is refused, naming its line
    rows = "\n".join(f"{k * 10_000},{'nan' if k == 7 else 0.1},nan,{0.01 * k}" for k in range(n))
    path.write_text("t_us,gx_dps,gy_dps,gz_dps\n" + rows + "\n")
    log = load_log(path)
    assert log.axes == ("x", "z")
    with pytest.raises(InputError, match=r"z\.csv:9: gx_dps is not finite"):
        log.axis_dps(0)


def test_load_noise_dps_on_every_log_type() -> None:
    for rel, n_ref in (("px4_ulog/sample.ulg", len(pyulog_data(shared_file("px4_ulog/sample.ulg"),
                                                                "sensor_combined")["timestamp"])),
                       ("ardusub/small.BIN", dfreader_rows(shared_file("ardusub/small.BIN"), "IMU",
                                                           ("TimeUS",)).shape[0]),
                       ("ardusub/small.tlog", pymavlink_rows(shared_file("ardusub/small.tlog"), "RAW_IMU",
                                                             ("time_usec",)).shape[0])):
        noise, rate_hz, source = load_noise_dps(shared_file(rel))
        assert noise.shape == (n_ref, 3)
        assert source.endswith(rel)
        assert math.isfinite(rate_hz) and rate_hz > 1
        ref = load_log(shared_file(rel)).samples.rate_rad_s * DEG_PER_RAD
        np.testing.assert_array_equal(noise, ref)


def test_out_of_order_samples_are_removed_for_analysis_kept_for_replay(tmp_path: Path) -> None:
    t = np.arange(100) * 10_000
    t[50] = t[20]  # a repeated, older time
    rows = "\n".join(f"{ti},0.1,0.2,0.3" for ti in t)
    path = tmp_path / "o.csv"
    path.write_text("t_us,gx_dps,gy_dps,gz_dps\n" + rows + "\n")
    log = load_log(path)
    assert len(log.samples) == 99 and any("did not advance" in n for n in log.notes)
    assert len(SampleBlock.concat(list(open_log(path)))) == 100  # the daemon counts and drops it
