"""The daemon with ``--imus``: every IMU instance through its own pipeline, one fused output.

Inputs: a tlog replay (``--replay LOG.tlog``: RAW_IMU / SCALED_IMU2 / SCALED_IMU3 as
instances 0 / 1 / 2, or HIGHRES_IMU by ``id``; :func:`gyrod.replay.tlog.imu_instances`), a
DataFlash (``IMU`` instances) or ULog (``sensor_gyro`` instances) replay
(:func:`gyrod.replay.logs.load_instances`, played in windows of 0.1 s of sensor time), and live
MAVLink (``--mavlink URL``: the same messages from one autopilot,
:class:`gyrod.drivers.mavlink_in.MultiMavlinkDriver`).  The per-instance pipelines and the
fusion are :class:`gyrod.fusion.MultiImu`; the rule is in :mod:`gyrod.fusion` and
``docs/fusion.md``.

Outputs: the fused rate as one HIGHRES_IMU stream (``--imu-id``) on every MAVLink output, with
the 1 Hz HEARTBEAT (BOOT until the first fused sample, ACTIVE after, CRITICAL when no sample
came for over a second) and every notice (each pipeline's, prefixed with its IMU, and the
fusion's votes) as STATUSTEXT; ``csv:PATH`` the fused rate in the single-sensor columns, and
beside it ``PATH.imus.csv``, per sample and instance: the instance's aligned compensated rate,
its weight per axis and its :class:`gyrod.fusion.Vote` bits; ``--rerun save:FILE.rrd`` each
instance and the fused rate (:class:`FusionRerun`).

The single-IMU daemon (:mod:`gyrod.daemon`) is not involved: without ``--imus`` nothing here runs.
"""

from __future__ import annotations

import logging
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from gyrod.config import DaemonConfig, parse_imus
from gyrod.daemon import FILE_SINKS, open_sink, signing_key
from gyrod.errors import EXIT_OK, ConfigError, DeviceError, InputError
from gyrod.fusion import FusedBlock, FusionSettings, MultiImu
from gyrod.pipeline import Notice, PipelineSettings
from gyrod.samples import ALL_AXES, SampleBlock, axes_name, parse_axes

log = logging.getLogger("gyrod.fusion")
READ_TIMEOUT_S = 0.05
HEARTBEAT_PERIOD_S = 1.0
STALL_S = 1.0
#: instances ``--imus all`` listens for on a live link (ArduPilot streams at most three)
LIVE_ALL = (0, 1, 2)


class MultiReplay:
    """A tlog's IMU instances, paced like :func:`gyrod.replay.paced` (``speed`` None: as fast
    as taken)."""

    def __init__(self, cfg: DaemonConfig, want: tuple[int, ...] | None) -> None:
        self.cfg, self.want = cfg, want
        self.finished = False
        self.instances: tuple[int, ...] = ()
        self.axes: tuple[int, ...] = parse_axes(cfg.axes) if cfg.axes else ALL_AXES
        self._it: Iterator[list[SampleBlock]] | None = None
        self._reader: Any = None
        self._wall0 = 0.0
        self._t0_us: int | None = None

    def check(self) -> None:
        """Open the log: InputError for a missing file, one that is no MAVLink tlog, DataFlash or
        ULog log, or lacks an instance asked for."""
        from gyrod.replay import LogKind, LogSelect, sniff  # noqa: PLC0415

        path = self.cfg.replay or ""
        if not Path(path).is_file():
            raise InputError(path, "no such file")
        kind = sniff(path)
        if kind is LogKind.TLOG:
            self._check_tlog(path)
            return
        if kind not in (LogKind.DATAFLASH, LogKind.ULOG):
            raise InputError(path, f"--imus reads MAVLink tlogs, DataFlash and ULog logs; this is a {kind.value} "
                                   "log (replay it without --imus)")
        from gyrod.replay.logs import instance_windows, load_instances  # noqa: PLC0415

        logs = load_instances(path, self.want, LogSelect(axes=parse_axes(self.cfg.axes) if self.cfg.axes else None))
        self.instances = tuple(i for i, _ in logs)
        if not self.cfg.axes:
            self.axes = logs[0][1].axis_indices
        blocks = [g.samples.with_axes(self.axes) for _, g in logs]
        self._reader = _Windows(blocks, instance_windows, {f"imu{i}_samples": len(g.samples) for i, g in logs})

    def _check_tlog(self, path: str) -> None:
        from gyrod.drivers.mavlink_in import RawImuUnits  # noqa: PLC0415
        from gyrod.replay.tlog import TlogMultiReader, imu_instances, scan_tlog  # noqa: PLC0415

        scan = scan_tlog(path)
        sources = imu_instances(scan, path, self.want, self.cfg.source_system or None,
                                self.cfg.source_component or None, RawImuUnits(self.cfg.raw_imu_units),
                                self.cfg.raw_imu_counts_to_rad_s or None)
        import dataclasses  # noqa: PLC0415

        self.instances = tuple(i for i, _ in sources)
        block = 4096 if self.cfg.speed_factor is None else 64
        self._reader = TlogMultiReader(path, [dataclasses.replace(s, axes=self.axes) for _, s in sources], block)

    def open(self) -> None:
        if self._reader is None:
            self.check()
        self._it = iter(self._reader)
        self._wall0 = time.monotonic()

    def read_blocks(self, timeout_s: float) -> list[SampleBlock]:
        del timeout_s
        assert self._it is not None
        try:
            blocks = next(self._it)
        except StopIteration:
            self.finished = True
            return [SampleBlock.empty() for _ in self.instances]
        speed = self.cfg.speed_factor
        tmax = max((int(b.t_us.max()) for b in blocks if len(b)), default=None)
        if speed is not None and tmax is not None:
            if self._t0_us is None:
                self._t0_us = tmax
            due = self._wall0 + (tmax - self._t0_us) * 1e-6 / speed
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        return blocks

    def close(self) -> None:
        self._it = None

    def counters_dict(self) -> dict[str, int]:
        return dict(vars(self._reader.counters)) if self._reader is not None else {}


class _Windows:
    """Whole instance records replayed as windows of sensor time (DataFlash, ULog)."""

    def __init__(self, blocks: list[SampleBlock], windows: Any, counts: dict[str, int]) -> None:
        self.blocks, self._windows = blocks, windows
        self.counters = _Counts(counts)

    def __iter__(self) -> Iterator[list[SampleBlock]]:
        return iter(self._windows(self.blocks))


class _Counts:
    def __init__(self, counts: dict[str, int]) -> None:
        self.__dict__.update(counts)


class MultiLive:
    """Live MAVLink, several IMU instances (``want``; None: 0, 1, 2)."""

    def __init__(self, cfg: DaemonConfig, want: tuple[int, ...] | None, key: bytes | None) -> None:
        from gyrod.drivers.mavlink_in import ImuMessage, ImuSource, MultiMavlinkDriver, RawImuUnits  # noqa: PLC0415

        self.finished = False
        self.instances = want if want is not None else LIVE_ALL
        self.axes = parse_axes(cfg.axes) if cfg.axes else ALL_AXES
        msg = ImuMessage(cfg.message)
        common: dict[str, Any] = {"system_id": cfg.source_system or None, "component_id": cfg.source_component or None,
                                  "raw_units": RawImuUnits(cfg.raw_imu_units),
                                  "counts_to_rad_s": cfg.raw_imu_counts_to_rad_s or None, "axes": self.axes}
        sources = []
        for i in self.instances:
            if msg is ImuMessage.HIGHRES_IMU:
                sources.append(ImuSource(ImuMessage.HIGHRES_IMU, i, **common))
            elif i == 0 and msg is ImuMessage.RAW_IMU:
                sources.append(ImuSource(ImuMessage.RAW_IMU, 0, **common))
            elif i <= 2:
                sources.append(ImuSource(ImuMessage.SCALED_IMU, i, **common))
            else:
                raise ConfigError(f"imus: instance {i} needs --message HIGHRES_IMU (RAW_IMU and SCALED_IMU2/3 "
                                  "carry instances 0-2)")
        self.driver = MultiMavlinkDriver(cfg.mavlink or "", sources, system_id=cfg.system_id,
                                         component_id=cfg.component_id, signing_key=key,
                                         allow_unsigned=cfg.allow_unsigned)

    def check(self) -> None:
        return None

    def open(self) -> None:
        self.driver.open()

    def read_blocks(self, timeout_s: float) -> list[SampleBlock]:
        return self.driver.read_blocks(timeout_s)

    def close(self) -> None:
        self.driver.close()

    def counters_dict(self) -> dict[str, int]:
        return dict(vars(self.driver.counters))


class ImusCsv:
    """``PATH.imus.csv``: per fused sample, per instance k: ``imuK_x_rad_s..`` (its aligned
    compensated rate), ``imuK_w_x..`` (its weight), ``imuK_votes`` (:class:`Vote` bits)."""

    def __init__(self, path: str, instances: tuple[int, ...]) -> None:
        import pyarrow as pa  # noqa: PLC0415

        from gyrod.outputs.files import _CsvWriter  # noqa: PLC0415 (the file sinks' writer thread)

        cols = ["t_us", "members"]
        types = [pa.int64(), pa.uint32()]
        for k in instances:
            cols += [f"imu{k}_{a}_rad_s" for a in "xyz"] + [f"imu{k}_w_{a}" for a in "xyz"] + [f"imu{k}_votes"]
            types += [pa.float64()] * 6 + [pa.uint32()]
        self.path = path
        self._w = _CsvWriter(path, tuple(cols), types)

    def write(self, fb: FusedBlock) -> None:
        arrays: list[Any] = [fb.t_us, fb.members]
        for i in range(fb.votes.shape[1]):
            arrays += [fb.sensor_rate_rad_s[:, i, a] for a in range(3)]
            arrays += [fb.weights[:, i, a] for a in range(3)]
            arrays.append(fb.votes[:, i])
        self._w.write(arrays)

    def flush_if_due(self) -> None:
        self._w.flush_if_due()

    def close(self) -> None:
        self._w.close()


class FusionRerun:
    """``--rerun save:FILE.rrd`` with ``--imus``: on the sensor-time and wall timelines, deg/s,
    ``fusion/fused/{x,y,z}`` (the fused rate), ``fusion/sigma/{x,y,z}`` (sigma_f), and per
    instance K ``fusion/imuK/{x,y,z}`` (its aligned compensated rate), ``fusion/imuK/weight_{x,y,z}``
    and ``fusion/imuK/votes`` (:class:`gyrod.fusion.Vote` bits)."""

    def __init__(self, path: str, instances: tuple[int, ...], axes: tuple[int, ...]) -> None:
        import uuid  # noqa: PLC0415

        import rerun as rr  # noqa: PLC0415

        try:
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            with open(path, "wb"):
                pass
        except OSError as e:
            raise ConfigError(f"cannot write rerun recording {path}: {e.strerror}") from None
        self.rec = rr.RecordingStream("gyrod", recording_id=str(uuid.uuid4()))
        self.rec.save(path, write_footer=False)
        self.instances, self.axes = instances, axes
        self.rows = 0

    def write(self, fb: FusedBlock) -> None:
        from gyrod.outputs.rerun_layout import send_scalars, time_columns  # noqa: PLC0415
        from gyrod.samples import AXES, DEG_PER_RAD  # noqa: PLC0415

        wall = time.time() - (fb.t_us[-1] - fb.t_us) * 1e-6
        times = time_columns(fb.t_us, wall)
        for a in self.axes:
            send_scalars(self.rec, f"fusion/fused/{AXES[a]}", times, fb.rate_rad_s[:, a] * DEG_PER_RAD)
            send_scalars(self.rec, f"fusion/sigma/{AXES[a]}", times, fb.sigma_rad_s[:, a] * DEG_PER_RAD)
            for i, k in enumerate(self.instances):
                send_scalars(self.rec, f"fusion/imu{k}/{AXES[a]}", times, fb.sensor_rate_rad_s[:, i, a] * DEG_PER_RAD)
                send_scalars(self.rec, f"fusion/imu{k}/weight_{AXES[a]}", times, fb.weights[:, i, a])
        for i, k in enumerate(self.instances):
            send_scalars(self.rec, f"fusion/imu{k}/votes", times, fb.votes[:, i].astype(np.float64))
        self.rows += len(fb)

    def flush_if_due(self) -> None:
        return None

    def close(self) -> None:
        self.rec.flush(timeout_sec=2.0)
        self.rec.disconnect()


class FusionDaemon:
    """One run over a validated config with ``imus`` set (see the module docstring)."""

    def __init__(self, cfg: DaemonConfig) -> None:
        self.cfg = cfg
        want = parse_imus(cfg.imus or "all")
        if cfg.state_file:
            raise ConfigError("state_file is not supported with --imus yet (each instance would need its own)")
        if cfg.record:
            raise ConfigError("record is not supported with --imus yet (record the log without --imus)")
        from gyrod.rerun_spec import parse_spec  # noqa: PLC0415

        self.rerun = parse_spec(cfg.rerun)
        if self.rerun.mode not in ("off", "save"):
            raise ConfigError("with --imus, rerun takes save:FILE.rrd only so far (open the file in the viewer); "
                              "the per-sensor diagnostics are also in the csv output's PATH.imus.csv")
        if cfg.replay:
            self.source: MultiReplay | MultiLive = MultiReplay(cfg, want)
        elif cfg.mavlink:
            self.source = MultiLive(cfg, want, signing_key(cfg))
        else:
            raise ConfigError("--imus needs a MAVLink input: --replay LOG.tlog or --mavlink URL")
        self.multi: MultiImu | None = None
        self.mav_sinks: list[Any] = []
        self.csv_sinks: list[Any] = []
        self.stop_requested = False
        self.started = time.monotonic()
        self.last_sample_wall = self.started
        self._next_heartbeat = 0.0
        self.fused_out = 0

    def open_endpoints(self) -> None:
        """Input checked, the method's kernels compiled, sinks opened, then the input opened
        (as the single-IMU daemon does: nothing arrives before the loop can take it)."""
        from gyrod.estimators.methods import prepare  # noqa: PLC0415

        self.source.check()
        prepare(self.cfg.method, **self.cfg.method_settings)
        mavlink_out = any(not url.startswith(FILE_SINKS) for url in self.cfg.out)
        if mavlink_out or self.cfg.method == "ms-rate":
            from gyrod.compiled_path.warm import prepare_run  # noqa: PLC0415

            prepare_run(serial=False, mavlink_out=mavlink_out, ms_rate=self.cfg.method == "ms-rate")
        n = len(self.source.instances)
        axes = self.source.axes
        ps = PipelineSettings(method=self.cfg.method, method_settings=self.cfg.method_settings,
                              warmup_s=self.cfg.warmup_s, refit_s=self.cfg.refit_s,
                              ring_capacity=self.cfg.ring_capacity, refit_window=self.cfg.ring_capacity,
                              long_gap_s=self.cfg.long_gap_s, sensor=self.cfg.sensor,
                              warmup_min_s=self.cfg.warmup_min_s, axes=axes)
        self.multi = MultiImu(ps, FusionSettings(n))
        log.info("fusing IMU instances %s, gyro axes %s", ", ".join(map(str, self.source.instances)),
                 axes_name(axes))
        for url in self.cfg.out:
            sink = open_sink(self.cfg, url)
            (self.csv_sinks if url.startswith(FILE_SINKS) else self.mav_sinks).append(sink)
            if url.startswith("csv:"):  # each instance's rate, weight and votes beside the fused rate
                self.csv_sinks.append(ImusCsv(url[4:] + ".imus.csv", self.source.instances))
        if self.rerun.mode == "save":
            self.csv_sinks.append(FusionRerun(self.rerun.path, self.source.instances, axes))
        self.source.open()

    def request_stop(self, signum: int, frame: FrameType | None) -> None:
        del frame
        log.info("signal %d: stopping", signum)
        self.stop_requested = True

    def _write(self, fb: FusedBlock | None) -> None:
        assert self.multi is not None
        if fb is None or not len(fb):
            return
        out = self.multi.output_block(fb)
        self.fused_out += len(out)
        for m in self.mav_sinks:
            m.send_samples(out.t_us, out.rate_rad_s, out.temp_c, out.flags)
        for c in self.csv_sinks:
            c.write(fb if isinstance(c, ImusCsv | FusionRerun) else out)

    def _notices(self) -> None:
        assert self.multi is not None
        notices: list[Notice] = self.multi.pop_notices()
        for n in notices:
            log.log(logging.WARNING if n.severity <= 4 else logging.INFO, "%s", n.text)
            for m in self.mav_sinks:
                m.send_statustext(int(n.severity), n.text)

    def _tick(self, now: float) -> None:
        if now >= self._next_heartbeat and self.mav_sinks:
            from gyrod.outputs.mavout import SinkState  # noqa: PLC0415

            self._next_heartbeat = now + HEARTBEAT_PERIOD_S
            state = SinkState.CRITICAL if now - self.last_sample_wall > STALL_S else (
                SinkState.ACTIVE if self.multi is not None and self.multi.has_model else SinkState.BOOT)
            for m in self.mav_sinks:
                m.send_heartbeat(state)
        for c in self.csv_sinks:
            c.flush_if_due()

    def run(self) -> int:
        """The loop: read every instance, run the pipelines and the fusion, write, tick."""
        assert self.multi is not None
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self.request_stop)
        while not self.stop_requested and not self.source.finished:
            try:
                blocks = self.source.read_blocks(READ_TIMEOUT_S)
            except (DeviceError, OSError) as e:
                log.warning("input lost: %s", e)
                time.sleep(0.1)
                continue
            if any(len(b) for b in blocks):
                self.last_sample_wall = time.monotonic()
            self._write(self.multi.process(blocks))
            self._notices()
            self._tick(time.monotonic())
        self._write(self.multi.finish())
        self._notices()
        return EXIT_OK

    def close(self) -> None:
        for c in [*self.csv_sinks, *self.mav_sinks]:
            c.close()
        self.source.close()
        if self.multi is not None:
            self.multi.close()

    def summary(self) -> dict[str, Any]:
        m = self.multi
        return {
            "imus": list(self.source.instances),
            "axes": axes_name(self.source.axes),
            "fusion": m.fusion.counters.as_dict() if m is not None else {},
            "pipelines": [p.counters.as_dict() for p in m.pipelines] if m is not None else [],
            "fused_out": self.fused_out,
            "input": self.source.counters_dict(),
            "wall_s": time.monotonic() - self.started,
            "members_last": int(np.uint32(m.fusion.state.members)) if m is not None else 0,
        }
