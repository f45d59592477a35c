"""Log replay: tlog and ULog readers against plain pymavlink / pyulog, open_log, pacing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file

from gyrod.drivers.mavlink_in import ImuSource, RawImuUnits
from gyrod.errors import InputError
from gyrod.mavlink import dialect as mav
from gyrod.replay import open_log, paced, split_by_span
from gyrod.replay.tlog import TlogReader
from gyrod.replay.ulog import load_ulog
from gyrod.samples import SampleBlock, SampleFlag


def _plain_pymavlink_raw_imu(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """Independent reference: a bare pymavlink loop over the file."""
    conn = mav.mavutil.mavlink_connection(str(path))
    t, g, bad = [], [], 0
    while (m := conn.recv_msg()) is not None:
        if m.get_type() == "RAW_IMU":
            t.append(m.time_usec)
            g.append((m.xgyro, m.ygyro, m.zgyro))
        elif m.get_type() == "BAD_DATA":
            bad += 1
    conn.close()
    return np.array(t, np.int64), np.array(g, np.float64), bad


@pytest.mark.parametrize(
    ("rel", "count", "bad"),
    [("ardusub/small.tlog", 528, 4), ("ardusub/corrupt_2023-04-18.tlog", 627, 1967)],
)
def test_tlog_counts_and_values(rel: str, count: int, bad: int) -> None:
    path = shared_file(rel)
    reader = TlogReader(path, block_size=100)
    got = SampleBlock.concat(list(reader))
    assert len(got) == count
    assert reader.counters.imu_samples == count
    assert reader.counters.bad_data == bad
    assert reader.counters.out_of_order == 0
    t_ref, g_ref, bad_ref = _plain_pymavlink_raw_imu(path)
    assert bad_ref == bad
    np.testing.assert_array_equal(got.t_us, t_ref)
    np.testing.assert_allclose(got.rate_rad_s, g_ref * 1e-3, rtol=0, atol=1e-15)  # mrad/s
    assert np.isfinite(got.temp_c).all()  # ArduSub logs an IMU temperature


def test_tlog_counts_scale_option() -> None:
    path = shared_file("ardusub/small.tlog")
    src = ImuSource(raw_units=RawImuUnits.COUNTS, counts_to_rad_s=2.0e-3)
    got = SampleBlock.concat(list(open_log(path, source=src)))
    _, g_ref, _ = _plain_pymavlink_raw_imu(path)
    np.testing.assert_allclose(got.rate_rad_s, g_ref * 2.0e-3)


def test_ulog_matches_pyulog() -> None:
    from pyulog import ULog

    path = shared_file("px4_ulog/sample.ulg")
    ref = next(d for d in ULog(str(path)).data_list if d.name == "sensor_combined").data
    got = SampleBlock.concat(list(open_log(path, block_size=1000)))
    assert len(got) == len(ref["timestamp"]) == 17070
    np.testing.assert_array_equal(got.t_us, ref["timestamp"].astype(np.int64))
    for ax in range(3):
        np.testing.assert_array_equal(got.rate_rad_s[:, ax], ref[f"gyro_rad[{ax}]"])
    dt = np.diff(got.t_us)
    assert dt.max() == 64_793  # the one 65 ms dropout, kept as recorded
    gap_at = int(np.argmax(dt)) + 1
    assert got.flags[gap_at] & SampleFlag.GAP_BEFORE
    whole = load_ulog(path).samples
    assert len(whole) == len(got)


def test_open_log_csv_and_errors(tmp_path: Path) -> None:
    p = tmp_path / "g.csv"
    t = np.arange(100) * 10_000
    rows = "\n".join(f"{ti},{i * 0.1},0,0" for i, ti in enumerate(t))
    p.write_text("t_us,gx_dps,gy_dps,gz_dps\n" + rows + "\n")
    blocks = list(open_log(p, block_size=30))
    assert [len(b) for b in blocks] == [30, 30, 30, 10]
    got = SampleBlock.concat(blocks)
    np.testing.assert_array_equal(got.t_us, t)
    np.testing.assert_allclose(got.rate_rad_s[:, 0], np.arange(100) * 0.1 * np.pi / 180)
    with pytest.raises(InputError):
        open_log(tmp_path / "x.bin")
    with pytest.raises(InputError):
        list(open_log(tmp_path / "missing.tlog"))


class SimClock:
    def __init__(self) -> None:
        self.now = 1000.0
        self.sleeps: list[float] = []

    def clock(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        assert s >= 0
        self.sleeps.append(s)
        self.now += s


def _log(n: int = 1000, dt_us: int = 1000) -> list[SampleBlock]:
    t = 5_000_000 + dt_us * np.arange(n, dtype=np.int64)
    rng = np.random.default_rng(5)
    b = SampleBlock.build(t, rng.normal(size=(n, 3)))
    return [b.slice(i, i + 250) for i in range(0, n, 250)]


@pytest.mark.parametrize("speed", [1.0, 10.0])
def test_paced_follows_recorded_time(speed: float) -> None:
    sim = SimClock()
    start = sim.now
    log = _log()
    out = []
    for piece in paced(log, speed, clock=sim.clock, sleep=sim.sleep):
        assert piece.t_us[-1] - piece.t_us[0] <= 10_000
        # delivered no earlier than its last sample's (scaled) wall time
        due = start + (piece.t_us[-1] - log[0].t_us[0]) / 1e6 / speed
        assert sim.now == pytest.approx(due, abs=1e-9)
        out.append(piece)
    got = SampleBlock.concat(out)
    np.testing.assert_array_equal(got.t_us, SampleBlock.concat(log).t_us)
    assert sim.now - start == pytest.approx(0.999 / speed, abs=1e-9)
    assert len(out) >= 1000 // 11  # 11 samples at 1 ms span 10 ms


def test_paced_max_speed_does_not_sleep() -> None:
    sim = SimClock()
    log = _log()
    out = list(paced(log, None, clock=sim.clock, sleep=sim.sleep))
    assert sim.sleeps == []
    assert [len(b) for b in out] == [250] * 4


def test_paced_loop_time_is_monotonic() -> None:
    sim = SimClock()
    log = _log(n=100)
    stream = paced(lambda: iter(log), 4.0, clock=sim.clock, sleep=sim.sleep, loop=True)
    pieces = [next(stream) for _ in range(40)]
    t = SampleBlock.concat(pieces).t_us
    assert len(t) > 300  # more than three passes
    assert (np.diff(t) == 1000).all()  # continues at the recorded interval across passes


def test_split_by_span() -> None:
    b = SampleBlock.build(np.array([0, 4000, 10_000, 10_001, 30_000]), np.zeros((5, 3)))
    assert [len(p) for p in split_by_span(b, 10_000)] == [3, 1, 1]
