"""One, two or three gyros, piece by piece: the axes record (``gyrod.samples``), the pipeline
and the warm-up per present axis (same numbers as the three-axis run on those axes, nothing
built or counted for an absent one), saved states that name their axes, the CSV reader and
writer, the serial driver learning a board's fitted channels, MAVLink ``axes``, the recorder,
rerun and the daemon's status line and summary.  The end-to-end runs are in
``test_e2e_axes.py`` (pty and UDP) and ``test_axes_subset.py`` (the real ADIS log)."""

from __future__ import annotations

import io
import logging
import signal
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gyrod.config import build_config
from gyrod.daemon import Daemon
from gyrod.drivers.adxrs300 import StreamDecoder, WireFormat, encode_binary_many
from gyrod.drivers.mavlink_in import ImuMessage, ImuSource, MavlinkCounters, MessageSorter
from gyrod.drivers.serial_port import SerialDriver
from gyrod.errors import ConfigError, DeviceError, InputError
from gyrod.lab.simulate import simulate_adxrs300
from gyrod.mavlink import dialect as mav
from gyrod.outputs.files import Recorder
from gyrod.pipeline import OutputBlock, Pipeline, PipelineSettings, PipelineState
from gyrod.replay import LogSelect, load_log, open_blocks
from gyrod.replay.csvlog import load_csv_log, write_csv_log
from gyrod.samples import SampleBlock, SampleFlag, axes_name, check_axes, parse_axes
from gyrod.warmup import SENSOR_PROFILES, WarmupGuard

RATE_HZ = 100.0
PERIOD_US = 10_000
NF = np.uint32(SampleFlag.NOT_FINITE)
DROPPED = np.uint32(SampleFlag.DROPPED)


@pytest.fixture(autouse=True)
def keep_signal_handlers() -> Iterator[None]:
    """Daemon.run installs SIGINT/SIGTERM handlers; give pytest its own back."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, h in saved.items():
        signal.signal(s, h)


def static_block(n: int, seed: int, t0_us: int = 0) -> SampleBlock:
    rng = np.random.default_rng(seed)
    t = t0_us + PERIOD_US * np.arange(n, dtype=np.int64)
    return SampleBlock.build(t, np.array([0.007, -0.004, 0.002]) + rng.normal(0, 0.006, (n, 3)), seq=np.arange(n))


def settings(**kw: object) -> PipelineSettings:
    base: dict[str, object] = {"method": "ms-fakf", "warmup_s": 10.0, "refit_s": 1e9, "ring_capacity": 4096,
                               "refit_in_thread": False}
    base.update(kw)
    return PipelineSettings(**base)  # type: ignore[arg-type]


def run(p: Pipeline, block: SampleBlock, chunk: int = 250) -> OutputBlock:
    outs = [o for i in range(0, len(block), chunk) if (o := p.process(block.slice(i, i + chunk))) is not None]
    return OutputBlock.concat(outs)


# ----------------------------------------------------------------------------- the record


def test_axes_strings_and_indices() -> None:
    assert parse_axes("x") == (0,) and parse_axes("ZX") == (0, 2) and parse_axes(" xyz ") == (0, 1, 2)
    assert axes_name((0, 2)) == "xz" and axes_name(parse_axes("yz")) == "yz"
    for bad, why in (("", "no axes"), ("xw", "not an axis"), ("xx", "twice")):
        with pytest.raises(ValueError, match=why):
            parse_axes(bad)
    assert check_axes((2, 0)) == (0, 2)
    for bad_idx in ((), (3,), (0, 0), (-1,)):
        with pytest.raises(ValueError):
            check_axes(bad_idx)


def test_not_finite_means_a_present_axis() -> None:
    rate = np.array([[1.0, 2.0, 3.0], [1.0, np.nan, 3.0], [np.nan, 2.0, 3.0]])
    full = SampleBlock.build([1, 2, 3], rate)
    assert (full.flags & NF).tolist() == [0, NF, NF]
    xz = SampleBlock.build([1, 2, 3], rate, axes=(0, 2))
    assert np.isnan(xz.rate_rad_s[:, 1]).all()  # the absent column is NaN whatever was given
    assert (xz.flags & NF).tolist() == [0, 0, NF]  # y is not measured: its NaN is no defect
    assert (full.with_axes((0, 2)).flags == xz.flags).all()
    assert np.array_equal(full.with_axes((0, 2)).rate_rad_s, xz.rate_rad_s, equal_nan=True)
    assert full.with_axes((0, 1, 2)) is full


# ----------------------------------------------------------------------------- pipeline


@pytest.mark.parametrize("axes", [(0,), (2,), (0, 2), (1, 2)])
def test_pipeline_on_a_subset_is_the_three_axis_pipeline_on_those_axes(axes: tuple[int, ...]) -> None:
    block = static_block(6000, 11)
    full = Pipeline(settings())
    out_full = run(full, block)
    part = Pipeline(settings(axes=axes))
    out_part = run(part, block.with_axes(axes))
    assert len(part.methods) == len(axes) and len(full.methods) == 3  # methods only for present axes
    assert part.counters.as_dict() == full.counters.as_dict()
    assert out_part.present == axes
    np.testing.assert_array_equal(out_part.t_us, out_full.t_us)
    for a in range(3):
        if a in axes:
            np.testing.assert_array_equal(out_part.rate_rad_s[:, a], out_full.rate_rad_s[:, a])
            ax_p, ax_f = out_part.axes[a], out_full.axes[a]
            assert ax_p is not None and ax_f is not None
            np.testing.assert_array_equal(ax_p.bias_rad_s, ax_f.bias_rad_s)
        else:
            assert out_part.axes[a] is None
            assert np.isnan(out_part.rate_rad_s[:, a]).all() and np.isnan(out_part.raw_rad_s[:, a]).all()
    assert not (out_part.flags & (DROPPED | NF)).any()  # an absent axis drops nothing
    st = part.last_stretch
    assert st is not None and [st.n_usable[a] > 0 for a in range(3)] == [a in axes for a in range(3)]
    assert part.reference_std[[a for a in range(3) if a not in axes]].tolist() == [0.0] * (3 - len(axes))


def test_a_defect_on_a_present_axis_is_counted_and_dropped_there_only() -> None:
    block = static_block(3000, 12).with_axes((0,))
    rate = block.rate_rad_s.copy()
    rate[2000, 0] = np.nan
    p = Pipeline(settings(axes=(0,)))
    out = run(p, SampleBlock.build(block.t_us, rate, seq=block.seq, axes=(0,)))
    assert p.counters.not_finite == 1
    k = int(np.flatnonzero(out.t_us == block.t_us[2000])[0])
    assert out.flags[k] & DROPPED and out.flags[k] & NF
    assert int(np.count_nonzero(out.flags & DROPPED)) == 1


def test_axes_told_later_and_only_once() -> None:
    p = Pipeline(settings(axes=None))
    assert p.axes is None
    with pytest.raises(ValueError, match="set_axes"):
        p.process(static_block(10, 1))
    p.set_axes((2, 0))
    assert p.axes == (0, 2)
    p.set_axes((0, 2))  # the same again: fine
    with pytest.raises(ValueError, match="cannot change"):
        p.set_axes((0,))
    out = run(p, static_block(3000, 13).with_axes((0, 2)))
    assert out.present == (0, 2) and p.state is PipelineState.ACTIVE


def test_a_saved_state_names_its_axes_and_loads_only_where_they_match(caplog: pytest.LogCaptureFixture) -> None:
    block = static_block(3000, 14).with_axes((0,))
    p = Pipeline(settings(axes=(0,)))
    run(p, block)
    state = p.export_state()
    assert state is not None and state["gyro_axes"] == "x" and len(state["axes"]) == 1
    again = Pipeline(settings(axes=(0,)), saved=state)
    assert again.state is PipelineState.ACTIVE and again.counters.saved_state_loaded == 1
    later = Pipeline(settings(axes=None), saved=state)  # a board that tells its axes with its first frame
    assert later.state is PipelineState.WARMUP
    later.set_axes((0,))
    assert later.state is PipelineState.ACTIVE
    with caplog.at_level(logging.WARNING, logger="gyrod.pipeline"):
        other = Pipeline(settings(), saved=state)
    assert other.state is PipelineState.WARMUP and other.counters.saved_state_rejected == 1
    assert "it is for gyro axes x, this input measures xyz" in caplog.text
    # a state written before states had the key is a three-axis state
    p3 = Pipeline(settings())
    run(p3, static_block(3000, 15))
    old = p3.export_state()
    assert old is not None
    del old["gyro_axes"]
    assert Pipeline(settings(), saved=old).state is PipelineState.ACTIVE
    assert Pipeline(settings(axes=(0,)), saved=old).counters.saved_state_rejected == 1


def test_the_guard_watches_present_axes_only() -> None:
    block = static_block(2500, 16)
    prof = SENSOR_PROFILES["generic"]
    full = WarmupGuard(prof, 10.0, 5.0, 64)
    one = WarmupGuard(prof, 10.0, 5.0, 64, axes=(1,))
    clean = block.with_axes((1,)).rate_rad_s
    ev_full, ev_one = full.scan(block.t_us, block.rate_rad_s), one.scan(block.t_us, clean)
    assert ev_full is not None and ev_one is not None
    assert ev_one[0] == ev_full[0] and ev_one[1].t1_us == ev_full[1].t1_us
    assert ev_one[1].n_usable == (0, ev_full[1].n_usable[1], 0)
    # an all-NaN x column does not stop a y-only guard from completing (it would a three-axis one)
    blank = WarmupGuard(prof, 10.0, 5.0, 64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # its x and z statistics: all NaN
        assert blank.scan(block.t_us, clean) is None


# ----------------------------------------------------------------------------- CSV


def test_csv_with_any_subset_of_gyro_columns(tmp_path: Path) -> None:
    n = 200
    t = np.arange(n) * 0.01
    path = tmp_path / "z.csv"
    path.write_text("t_s,gz_rad_s,temp_c\n" + "\n".join(f"{ti:.2f},{0.001 * k},30.0" for k, ti in enumerate(t)))
    c = load_csv_log(path)
    assert c.axes == (2,) and c.rate_columns == ("", "", "gz_rad_s")
    np.testing.assert_allclose(c.samples.rate_rad_s[:, 2], 0.001 * np.arange(n))
    assert np.isnan(c.samples.rate_rad_s[:, :2]).all() and not (c.samples.flags & NF).any()
    log = load_log(path)
    assert log.axes == ("z",) and log.stream == "gz_rad_s"
    with pytest.raises(InputError, match="no x gyro"):
        log.axis_rad_s(0)
    blocks = open_blocks(path, block_size=64)
    assert blocks.axes == (2,) and sum(len(b) for b in blocks) == n
    with pytest.raises(InputError, match=r"no y gyro data in .*\(it has z\)"):
        open_blocks(path, LogSelect(axes=(1, 2)))
    for header, why in (("t_s,temp_c", "no gyro column"), ("t_s,gx,gz_dps", "names no unit")):
        bad = tmp_path / "bad.csv"
        bad.write_text(header + "\n" + "\n".join("0.0,1.0,2.0" if "," in header[4:] else "0.0,1.0"
                                                for _ in range(100)))
        with pytest.raises(InputError, match=why):
            load_csv_log(bad)


def test_written_and_recorded_csvs_keep_the_axes(tmp_path: Path) -> None:
    block = simulate_adxrs300(20.0, 10.0, seed=4, axes="xz")
    path = tmp_path / "xz.csv"
    write_csv_log(path, block)
    assert path.read_text().splitlines()[0] == "t_us,gx_dps,gz_dps,temp_c"
    assert load_csv_log(path).axes == (0, 2)
    rec_path = tmp_path / "rec.csv"
    rec = Recorder(str(rec_path))
    rec.axes = (0, 2)
    rec.write(block)
    rec.close()
    second = rec_path.read_text().splitlines()[1].split(",")
    assert second[3] == "" and second[2] != "" and second[4] != ""  # gy empty, not nan
    back = load_csv_log(rec_path)
    assert back.axes == (0, 2)
    np.testing.assert_allclose(back.samples.rate_rad_s[:, [0, 2]], block.rate_rad_s[:, [0, 2]], rtol=1e-12)


# ----------------------------------------------------------------------------- serial driver


class Bytes:
    """An already-open byte source handing out everything at once."""

    def __init__(self, data: bytes) -> None:
        self.data = data

    @property
    def in_waiting(self) -> int:
        return len(self.data)

    def read(self, n: int) -> bytes:
        out, self.data = self.data[:n], self.data[n:]
        return out


def _board(n: int, axes: tuple[int, ...], start: int = 0) -> bytes:
    seq = np.arange(start, start + n)
    return encode_binary_many(seq, seq * 10_000, np.full((n, 3), 2100), np.full(n, 2048), axes)


def test_the_driver_learns_the_board_and_uses_what_is_asked(caplog: pytest.LogCaptureFixture) -> None:
    drv = SerialDriver("b0", source=Bytes(_board(50, (0, 2))))
    assert drv.axes is None
    block = drv.read_block(0.0)
    assert drv.axes == (0, 2) and np.isnan(block.rate_rad_s[:, 1]).all() and not (block.flags & NF).any()
    sub = SerialDriver("b1", source=Bytes(_board(50, (0, 1, 2))), axes=(2,))
    block = sub.read_block(0.0)
    assert sub.axes == (2,) and np.isnan(block.rate_rad_s[:, :2]).all() and not (block.flags & NF).any()
    with caplog.at_level(logging.WARNING, logger="gyrod.serial"):
        part = SerialDriver("b2", source=Bytes(_board(50, (0,))), axes=(0, 1))
        part.read_block(0.0)
    assert part.axes == (0,) and "the board has no gyro for y (fitted: x): using x" in caplog.text
    none = SerialDriver("b3", source=Bytes(_board(50, (0,))), axes=(1,))
    with pytest.raises(DeviceError, match="no gyro for axes y"):
        none.read_block(0.0)


def test_a_replugged_board_lacking_an_axis_is_counted_not_finite(caplog: pytest.LogCaptureFixture) -> None:
    src = Bytes(_board(20, (0, 2)))
    drv = SerialDriver("b4", source=src)
    drv.read_block(0.0)
    drv._decoder = StreamDecoder(WireFormat.BINARY)  # what a reopen does: a fresh decoder
    src.data = _board(20, (0,), start=20)
    with caplog.at_level(logging.WARNING, logger="gyrod.serial"):
        block = drv.read_block(0.0)
    assert drv.axes == (0, 2)
    assert (block.flags & NF).all() and np.isnan(block.rate_rad_s[:, 2]).all()
    assert "the board now fits x, the stream has xz: z counted as not finite" in caplog.text
    # and a board with more gyros than the stream: the extra ones are said to be ignored
    drv2 = SerialDriver("b5", source=Bytes(_board(20, (0,))))
    drv2.read_block(0.0)
    drv2._decoder = StreamDecoder(WireFormat.BINARY)
    drv2._injected = Bytes(_board(20, (0, 1, 2), start=20))
    with caplog.at_level(logging.WARNING, logger="gyrod.serial"):
        block = drv2.read_block(0.0)
    assert drv2.axes == (0,) and np.isnan(block.rate_rad_s[:, 1:]).all() and not (block.flags & NF).any()
    assert "the board now fits xyz, the stream has x: yz ignored" in caplog.text


# ----------------------------------------------------------------------------- MAVLink


def test_mavlink_axes_leave_the_others_out() -> None:
    enc = mav.common.MAVLink(None, srcSystem=1, srcComponent=1)
    bits = int(mav.HighresImuUpdated.XGYRO | mav.HighresImuUpdated.YGYRO)  # no z bit
    sorter = MessageSorter(ImuSource(ImuMessage.HIGHRES_IMU, axes=(0, 1)), MavlinkCounters())
    for k in range(3):
        msg = enc.highres_imu_encode(1000 * (k + 1), 0, 0, 0, 0.1, 0.2, 0.3, 0, 0, 0, 0, 0, 0, 0, bits, 0)
        msg.pack(enc)
        sorter.add(msg)
    block = sorter.take_block()
    np.testing.assert_allclose(block.rate_rad_s[:, :2], [[0.1, 0.2]] * 3, rtol=1e-6)
    assert np.isnan(block.rate_rad_s[:, 2]).all() and not (block.flags & NF).any()
    with pytest.raises(ConfigError):
        ImuSource(axes=())


# ----------------------------------------------------------------------------- daemon


def test_config_axes_are_checked() -> None:
    assert build_config({}, {"replay": "a.csv", "axes": "zx"}).axes == "zx"
    with pytest.raises(ConfigError, match="axes: .*'w' is not an axis"):
        build_config({}, {"replay": "a.csv", "axes": "w"})


def test_daemon_status_line_summary_and_diagnostics_name_the_axes(tmp_path: Path) -> None:
    log = tmp_path / "z.csv"
    write_csv_log(log, simulate_adxrs300(60.0, 100.0, seed=6, axes="z"))
    rrd = tmp_path / "run.rrd"
    cfg = build_config({}, {"replay": str(log), "speed": "max", "warmup_s": 10.0, "status": "on",
                            "out": (f"csv:{tmp_path / 'out.csv'}",), "rerun": f"save={rrd}",
                            "record": str(tmp_path / "rec.csv")})
    status = io.StringIO()
    d = Daemon(cfg, status_stream=status)
    d.open_endpoints()
    try:
        assert d.run() == 0
    finally:
        d.close()
    assert "axes z " in status.getvalue()
    s = d.summary()
    assert s["axes"] == "z" and s["pipeline"]["not_finite"] == 0 and s["pipeline"]["samples_out"] > 0
    assert load_csv_log(tmp_path / "rec.csv").axes == (2,)  # the recording replays with the same axes
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # written without a footer on purpose
        store = RrdReader(rrd).stream().collect()
    # data logged (the static series styling, names and colours, is set up for x, y, z at start)
    paths = {c.entity_path for c in store.stream() if not c.is_static}
    assert {"/gyro/z/raw", "/gyro/z/compensated", "/filter/z/alpha", "/allan/z/raw"} <= paths, sorted(paths)
    assert not [p for p in paths if p.split("/")[2:3] in (["x"], ["y"])], sorted(paths)
