"""Faults through the real daemon (a subprocess), each with the handling it needs:
serial unplug/replug on a real pty, bad samples on the wire, unreachable outputs, a
failing component under the supervisor, and recording through SIGTERM and kill -9.

The in-test sampler board writes frames encoded by :func:`gyrod.lab.emulate.encode_block`
(the reference encoder) on a :class:`gyrod.lab.emulate.PtyBoard`'s master; the ground
station is a pymavlink receiver on 127.0.0.1."""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from e2e_util import GroundStation, finish, free_udp_port, gyrod

from gyrod.drivers.adxrs300 import AdcModel, WireFormat, encode_binary_many
from gyrod.lab.emulate import PtyBoard, encode_block
from gyrod.samples import SampleBlock, SampleFlag

RATE_HZ = 500
PERIOD_US = 1_000_000 // RATE_HZ
MAV_STATE_CRITICAL = 5
ADC = AdcModel()
REPO = Path(__file__).resolve().parent.parent




def write_all(board: PtyBoard, data: bytes) -> None:
    """Write to the board's pty master, waiting (briefly) while the pty buffer is full."""
    view = memoryview(data)
    while view:
        try:
            view = view[os.write(board.master, view):]
        except BlockingIOError:
            time.sleep(0.002)


class LiveBoard(threading.Thread):
    """A sampler board at RATE_HZ in wall time on a stable ``link``; :meth:`replug` closes
    its pty and opens a new one on the same link.  Sample k has seq k and sensor time
    k * PERIOD_US + ``jump_us``; samples due while unplugged are never sent (a gap)."""

    def __init__(self, link: Path, seed: int = 6) -> None:
        super().__init__(daemon=True)
        self.link = str(link)
        self.board: PtyBoard | None = PtyBoard(WireFormat.BINARY, ADC, link=self.link)
        self.lock = threading.Lock()
        self.k = 0
        self.jump_us = 0
        self.t0 = time.monotonic()
        self.rng = np.random.default_rng(seed)
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.is_set():
            with self.lock:
                due = int((time.monotonic() - self.t0) * RATE_HZ)
                if self.board is not None and due > self.k:
                    n = due - self.k
                    rate = 0.002 + 0.001 * self.rng.standard_normal((n, 3))
                    block = SampleBlock.build((np.arange(self.k, due) * PERIOD_US + self.jump_us), rate,
                                              np.full(n, 25.0))
                    data = encode_block(block, self.k, WireFormat.BINARY, ADC)
                    try:
                        os.write(self.board.master, data)
                    except OSError:  # nobody reading yet (EIO) or pty full: lost, like a UART
                        pass
                    self.board.drain_echo()
                self.k = max(self.k, due)
            time.sleep(0.004)

    def unplug(self) -> None:
        with self.lock:
            assert self.board is not None
            self.board.close()
            self.board = None

    def plug(self) -> tuple[float, int]:
        """A new pty on the link; returns (wall time it was ready, sensor time of the next sample)."""
        with self.lock:
            self.board = PtyBoard(WireFormat.BINARY, ADC, link=self.link)
            return time.monotonic(), self.k * PERIOD_US + self.jump_us

    def stop(self) -> None:
        self._stop_event.set()
        self.join(timeout=5)
        with self.lock:
            if self.board is not None:
                self.board.close()


def fd_count(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def summary_of(stdout: str) -> dict[str, Any]:
    return dict(json.loads(stdout.strip().splitlines()[-1]))


def test_serial_unplug_replug_20_cycles(tmp_path: Path) -> None:
    link = tmp_path / "gyro0"
    p_out = free_udp_port()
    gs = GroundStation(p_out)
    gs.start()
    board = LiveBoard(link)
    board.start()
    daemon = gyrod("--port", str(link), "--out", f"udpout:127.0.0.1:{p_out}", "--warmup-s", "1",
                   "--long-gap-s", "5", "--method", "ms-fakf", "--summary-json", "--status", "off")
    rng = np.random.default_rng(20)
    resumes: list[float] = []
    try:
        assert gs.first_imu_at_or_after(0, 60) is not None, "no output"
        # HIGHRES_IMU flows from the first sample (unmodelled in the warm-up): wait for the model
        # (heartbeat ACTIVE, MAV_STATE_ACTIVE = 4) before the first unplug
        active = gs.wait(lambda: any(st == 4 for _, st in gs.heartbeats), 60)
        assert active, "no filtered output before the first unplug"
        time.sleep(0.5)
        fds_before = fd_count(daemon.pid)
        for _ in range(20):
            board.unplug()
            time.sleep(float(rng.uniform(0.05, 0.5)))
            ready, t_next = board.plug()
            arrived = gs.first_imu_at_or_after(t_next, 5.0)
            assert arrived is not None, "daemon did not resume after a replug"
            resumes.append(arrived - ready)
            time.sleep(0.2)
        # a long outage: heartbeat CRITICAL meanwhile; the backoff is capped at 1 s
        board.unplug()
        t_unplug = time.monotonic()
        time.sleep(2.5)
        ready, t_next = board.plug()
        long_resume = gs.first_imu_at_or_after(t_next, 5.0)
        assert long_resume is not None
        # a jump of sensor time beyond long_gap_s (board clock, no outage): the model stays, the
        # filters restart, output continues with the sample after the jump
        with board.lock:
            board.jump_us = 10_000_000
            t_after_jump = board.k * PERIOD_US + board.jump_us
        assert gs.first_imu_at_or_after(t_after_jump, 10.0) is not None, "no output after the long gap"
        fds_after = fd_count(daemon.pid)
        assert daemon.poll() is None, "daemon exited"
    finally:
        out, err = finish(daemon)
        board.stop()
        gs.stop()
    assert max(resumes) < 1.0, resumes
    assert long_resume - ready < 1.0 + 0.3  # one backoff step of at most 1 s, plus the loop
    assert fds_after == fds_before, (fds_before, fds_after)
    s = summary_of(out)
    assert s["reconnects"] == 21, err
    p = s["pipeline"]
    # only the 10 s jump restarted the filters (no warm-up again); every outage up to 2.5 s kept them
    assert p["restarts_after_gap"] == 1 and p["rewarmups"] == 0
    assert p["gaps"] >= 22 and p["time_resets"] == 0
    assert p["not_finite"] == p["duplicates"] == p["out_of_order"] == 0
    assert s["input"]["crc_errors"] == 0
    # said once per outage, not once per retry
    assert err.count("input lost") == 21 and err.count("input back") == 21, err
    critical = [t for t, st in gs.heartbeats if st == MAV_STATE_CRITICAL and t_unplug < t < ready + 0.05]
    assert critical, gs.heartbeats[-10:]


# ----------------------------------------------------------------------------- bad samples


def crafted_stream(rail: int, junk: int) -> tuple[bytes, dict[str, Any]]:
    """Binary frames with every kind of defect; ``rail`` / ``junk`` are the counts the bad
    samples carry (two runs with different values must filter the good samples alike)."""
    rng = np.random.default_rng(3)
    rows: list[tuple[int, int, list[int]]] = []  # seq, t_us, counts
    good = lambda: ADC.rate_to_counts(0.002 + 0.001 * rng.standard_normal(3)).tolist()  # noqa: E731
    seq, t = 0, 30_000_000
    sat_t: dict[int, int] = {}
    bad_t: list[int] = []
    for k in range(3000):
        c = good()
        if k in (1100, 1150, 1180):  # an ADC rail on one axis
            axis = (1100, 1150, 1180).index(k)
            c[axis] = rail
            sat_t[t] = axis
        if k == 1500:  # time jumps forward 0.3 s: a short gap
            t += 300_000
        if k == 1700:  # time jumps back 20 s (the board's clock restarted)
            back_at = t
            t -= 20_000_000
        rows.append((seq, t, c))
        if k in (1200, 1250, 1290):  # a repeated sequence number
            rows.append((seq, t + 1000, [junk] * 3))
            bad_t.append(t + 1000)
        if k == 1300:  # time backwards, sequence advancing
            seq += 1
            rows.append((seq, t - 700, [junk] * 3))
            bad_t.append(t - 700)
        if k == 1350:  # a repeated timestamp
            seq += 1
            rows.append((seq, t, [junk] * 3))
        seq += 1
        t += PERIOD_US
    s = np.array([r[0] for r in rows])
    tt = np.array([r[1] for r in rows])
    cc = np.array([r[2] for r in rows])
    temp = np.full(len(rows), 1500)
    return encode_binary_many(s, tt, cc, temp), {"sat_t": sat_t, "bad_t": bad_t, "back_at": back_at}


def run_crafted(tmp_path: Path, data: bytes, name: str) -> tuple[dict[str, Any], Any, list[str]]:
    link = tmp_path / f"{name}.tty"
    out_csv, rec = tmp_path / f"{name}.csv", tmp_path / f"{name}.rec.csv"
    p_out = free_udp_port()
    gs = GroundStation(p_out)
    gs.start()
    board = PtyBoard(WireFormat.BINARY, ADC, link=str(link))
    daemon = gyrod("--port", str(link), "--out", f"udpout:127.0.0.1:{p_out}", "--out", f"csv:{out_csv}",
                   "--record", str(rec), "--warmup-s", "1", "--long-gap-s", "5", "--method", "ms-fakf",
                   "--summary-json", "--status", "off")
    try:
        end = time.monotonic() + 60
        while not gs.heartbeats and time.monotonic() < end:  # a heartbeat: the port is open
            time.sleep(0.02)
        for i in range(0, len(data), 2000):
            write_all(board, data[i:i + 2000])
            board.drain_echo()
            time.sleep(0.003)
        time.sleep(1.5)
    finally:
        out, err = finish(daemon)
        board.close()
        gs.stop()
    rows = np.genfromtxt(out_csv, delimiter=",", names=True)
    return summary_of(out), rows, err.splitlines()


def test_bad_samples_through_the_daemon_are_counted_flagged_and_kept_from_the_filter(tmp_path: Path) -> None:
    data_a, info = crafted_stream(rail=0, junk=1500)
    data_b, _ = crafted_stream(rail=4095, junk=2600)
    sa, rows_a, err_a = run_crafted(tmp_path, data_a, "a")
    sb, rows_b, _ = run_crafted(tmp_path, data_b, "b")
    for s in (sa, sb):
        p, src = s["pipeline"], s["input"]
        # a frame torn at the moment of the clock restart is lost with the old decoder, counted
        assert src["truncated_at_eof"] <= 1
        assert p["samples_in"] + src["truncated_at_eof"] == 3000 + 5, err_a
        assert p["saturated"] == 3 and src["saturated"] == 3
        assert p["duplicates"] == 3 and src["duplicates"] == 3
        assert p["out_of_order"] >= 2 + 50  # the two crafted ones and the run before the clock restart
        assert p["time_resets"] == 1 and p["rewarmups"] == 0  # re-anchored, the model kept
        assert p["gaps"] == 1 and p["samples_missing"] == 300_000 // PERIOD_US  # 0.3 s added to one period
        assert p["not_finite"] == 0 and src["crc_errors"] == 0
    def before(r: Any) -> Any:  # the rows output before the clock restart
        back = np.flatnonzero(np.diff(r["t_us"]) < 0)
        return r[: back[0] + 1] if back.size else r

    a, b = before(rows_a), before(rows_b)
    t = a["t_us"].astype(np.int64)
    # nothing with a repeated sequence or a backwards / repeated time was output
    assert np.all(np.diff(t) > 0) and not set(info["bad_t"]) & set(t.tolist())
    # the bad values never reached the filter: both runs filter every good sample alike
    # (up to 0.5 s before the clock restart: the pipeline drops the block a time reset is
    # detected in, whose extent depends on how the reads fell)
    sa_, sb_ = a[a["t_us"] < info["back_at"] - 500_000], b[b["t_us"] < info["back_at"] - 500_000]
    # the 1 s warm-up goes out unmodelled (k = 0..499, tests/test_never_dark.py); the filtered rows follow
    unmodelled = int(SampleFlag.UNMODELLED)
    assert ((sa_["flags"].astype(np.int64)[:500] & unmodelled) != 0).all()
    sa_ = sa_[(sa_["flags"].astype(np.int64) & unmodelled) == 0]
    sb_ = sb_[(sb_["flags"].astype(np.int64) & unmodelled) == 0]
    np.testing.assert_array_equal(sa_["t_us"], sb_["t_us"])
    assert len(sa_) == 1000  # k = 500..1499: every good sample after the 1 s warm-up up to the 0.3 s jump
    n_railed = 0
    for axis, col in enumerate(("x_rad_s", "y_rad_s", "z_rad_s")):
        railed = np.isin(sa_["t_us"].astype(np.int64), [ts for ts, ax in info["sat_t"].items() if ax == axis])
        np.testing.assert_array_equal(sa_[col][~railed], sb_[col][~railed])
        # a saturated axis is output as the railed reading, not a prediction: one run's rail is
        # the ADC's 0, the other's its 4095
        np.testing.assert_array_equal(sa_[col][railed], sa_[f"raw_{col}"][railed])
        assert np.all(sa_[col][railed] < 0) and np.all(sb_[col][railed] > 0)
        n_railed += int(railed.sum())
    assert n_railed == len(info["sat_t"]) == 3
    # output flags name the dropped samples: the saturated axis and DROPPED
    flags = dict(zip(t.tolist(), a["flags"].astype(np.int64).tolist(), strict=True))
    for ts, axis in info["sat_t"].items():
        assert flags[ts] & int(SampleFlag.saturated(axis)) and flags[ts] & int(SampleFlag.DROPPED)
    assert sum(1 for f in flags.values() if f & int(SampleFlag.DROPPED)) == 3
    gap_rows = [ts for ts, f in flags.items() if f & int(SampleFlag.GAP_BEFORE)]
    assert len(gap_rows) == 1
    # output resumed after the clock restart (times below the old maximum)
    assert len(a) < len(rows_a) and (rows_a["t_us"][len(a):] < info["back_at"] - 10_000_000).all()


def test_nan_and_inf_through_a_replay_are_counted_and_kept_from_the_filter(tmp_path: Path) -> None:
    rng = np.random.default_rng(9)
    n = 1500
    rate = 0.002 + 0.001 * rng.standard_normal((n, 3))
    bad = [(700, 0), (800, 1), (900, 2), (950, 0)]
    outs = []
    for k, value in enumerate((np.nan, np.inf, -np.inf)):
        r = rate.copy()
        for i, axis in bad:
            r[i, axis] = value
        log = tmp_path / f"nf{k}.csv"
        lines = ["t_us,gx_rad_s,gy_rad_s,gz_rad_s"] + [f"{i * PERIOD_US},{x!r},{y!r},{z!r}"
                                                       for i, (x, y, z) in enumerate(r.tolist())]
        log.write_text("\n".join(lines).replace("nan", "nan") + "\n")
        out_csv = tmp_path / f"nf{k}.out.csv"
        proc = gyrod("--replay", str(log), "--speed", "max", "--out", f"csv:{out_csv}", "--warmup-s", "1",
                     "--method", "ms-fakf", "--summary-json", "--status", "off")
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 0, stderr
        p = summary_of(stdout)["pipeline"]
        assert p["not_finite"] == len(bad) and p["samples_in"] == n, stderr
        outs.append(np.genfromtxt(out_csv, delimiter=",", names=True))
    a = outs[0]
    flags = a["flags"].astype(np.int64)
    t = a["t_us"].astype(np.int64)
    flagged = t[(flags & int(SampleFlag.NOT_FINITE)) != 0]
    assert flagged.tolist() == [i * PERIOD_US for i, _ in bad]
    assert np.all(flags[(flags & int(SampleFlag.NOT_FINITE)) != 0] & int(SampleFlag.DROPPED))
    for other in outs[1:]:
        for col in ("x_rad_s", "y_rad_s", "z_rad_s"):
            np.testing.assert_array_equal(a[col], other[col])
    # the bad cells, and only they, are output empty (no measurement, no output), whatever the
    # value was; every other cell, the same samples' other axes included, is filtered
    out = np.column_stack([a["x_rad_s"], a["y_rad_s"], a["z_rad_s"]])
    row = {int(v): i for i, v in enumerate(t)}
    bad_cells = np.zeros(out.shape, bool)
    for i, axis in bad:
        bad_cells[row[i * PERIOD_US], axis] = True
    np.testing.assert_array_equal(~np.isfinite(out), bad_cells)
