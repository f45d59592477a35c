"""Daemon configuration: one flat record, read from TOML (``--config``), overridden by
flags, validated before any device opens.  Every key has a TOML section and a flag.

``gyrod --print-config`` prints the effective configuration as TOML.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from gyrod.errors import ConfigError
from gyrod.estimators.methods import method_names
from gyrod.samples import parse_axes
from gyrod.warmup import SENSOR_PROFILES


def _f(section: str, help_text: str, default: Any = None, **kw: Any) -> Any:
    meta = {"section": section, "help": help_text}
    if "default_factory" in kw:
        return field(default_factory=kw["default_factory"], metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class DaemonConfig:
    # input: exactly one of port / mavlink / replay
    port: str | None = _f("input", "serial device of the ADXRS300 sampler board, e.g. /dev/ttyUSB0")
    mavlink: str | None = _f("input", "pymavlink connection string to read IMU from, e.g. udpin:127.0.0.1:14551")
    replay: str | None = _f("input", "recorded log to play: .csv(.gz), .tlog, .ulg, .BIN or a ROS bag "
                            "(.bag, ROS 2 directory, .db3, .mcap)")
    format: str = _f("input", "serial wire format: binary or ascii", "binary")
    baud: int = _f("input", "serial baud rate", 921600)
    adc_bits: int = _f("input", "ADC resolution of the sampler board, bits", 12)
    adc_vref_v: float = _f("input", "ADC reference, volts", 5.0)
    null_v: float = _f("input", "ADXRS300 null (zero-rate) output, volts", 2.5)
    sensitivity_v_per_dps: float = _f("input", "ADXRS300 sensitivity, volts per deg/s", 0.005)
    message: str = _f("input", "MAVLink IMU message: RAW_IMU, SCALED_IMU or HIGHRES_IMU", "RAW_IMU")
    raw_imu_units: str = _f("input", "RAW_IMU gyro units: mrad_s (ArduPilot) or counts", "mrad_s")
    raw_imu_counts_to_rad_s: float = _f("input", "rad/s per count when raw_imu_units = counts", 0.0)
    imu_instance: int = _f("input", "IMU instance (SCALED_IMU2 = 1, SCALED_IMU3 = 2; RAW_IMU id)", 0)
    imus: str | None = _f("input", "fuse several IMU instances: all, or a list such as 0,1,2 (MAVLink input: "
                          "RAW_IMU / SCALED_IMU2 / SCALED_IMU3 = 0 / 1 / 2, HIGHRES_IMU by id; see docs/fusion.md)")
    source_system: int = _f("input", "only read IMU messages from this system id (0 = any)", 0)
    source_component: int = _f("input", "only read IMU messages from this component id (0 = any)", 0)
    request_hz: float = _f("input", "ask the autopilot for the IMU message at this rate (0 = don't ask)", 0.0)
    axes: str = _f("input", "gyro axes to use, e.g. x or xz (default: every axis the input measures: a log's "
                   "gyro columns, the sampler board's fitted channels; xyz for MAVLink)", "")
    topic: str = _f("input", "ROS bag replay: the sensor_msgs/msg/Imu topic (default: the first)", "")
    bag_time: str = _f("input", "ROS bag replay: sample time from header (header.stamp) or receive (bag time)",
                       "header")
    speed: str = _f("input", "replay speed: a factor (1 = recorded pace) or max", "1")
    loop: bool = _f("input", "replay the log again and again", False)
    # filter
    method: str = _f("filter", f"compensation method: {', '.join(method_names())}", "ms-rate")
    alpha_mode: str = _f("filter", "ms-fakf only: nominal (R_k = alpha_k R0) or cumulative (R_k = alpha_k R_k-1)",
                         "nominal")
    warmup_s: float = _f("filter", "still time the drift model is identified from, s of sensor time; segments "
                         "that move are never taken as noise", 60.0)
    warmup_min_s: float = _f("filter", "shortest still stretch identified on when motion ends it before warmup_s, "
                             "s (at most warmup_s; the default is clamped to a shorter warmup_s)", 15.0)
    sensor: str = _f("filter", f"gyro profile for the warm-up's noise bound: {', '.join(SENSOR_PROFILES)} "
                     "(datasheet noise density and bias stability; generic is permissive)", "generic")
    state_file: str | None = _f("filter", "save the identified model and the tracked bias here (JSON, written "
                                "atomically after each identification or refit and at exit); a matching state "
                                "makes the next start ACTIVE from its first sample (the filter's dynamic state "
                                "restarts; the next verified still stretch replaces model and bias), e.g. "
                                "/var/lib/gyrod/state.json")
    refit_s: float = _f("filter", "re-identify from a still ring-buffer window every this many s", 600.0)
    ring_capacity: int = _f("filter", "ring buffer length per axis, samples", 65_536)
    long_gap_s: float = _f("filter", "a gap longer than this restarts the filters (the model stays in force), s",
                           5.0)
    # output
    out: tuple[str, ...] = _f("output", "outputs: pymavlink udpout:HOST:PORT, csv:PATH or mcap:PATH (repeatable)",
                              default_factory=lambda: ("udpout:127.0.0.1:14550",))
    system_id: int = _f("output", "our MAVLink system id", 1)
    component_id: int = _f("output", "our MAVLink component id (200 = MAV_COMP_ID_IMU)", 200)
    imu_id: int = _f("output", "HIGHRES_IMU id field", 0)
    record: str | None = _f("output", "record every raw input sample: a CSV (a tlog for MAVLink input)")
    # security
    signing_key: str | None = _f("security", "MAVLink 2 signing key file (32 raw bytes or a passphrase; mode 0600): "
                                 "sign what we send, reject unsigned/badly signed/replayed input")
    allow_unsigned: bool = _f("security", "with a signing key, still accept unsigned input (counted)", False)
    # diagnostics
    rerun: str = _f("diagnostics", "rerun logging: off, spawn, connect[:URL], save:FILE.rrd, serve[:PORT] (web "
                    "viewer on PORT, gRPC on PORT + 1, bound to rerun_bind)", "off")
    rerun_bind: str = _f("diagnostics", "address rerun serve listens on: 127.0.0.1 (loopback only) unless you "
                         "mean every interface (0.0.0.0; no authentication: anyone in reach sees the diagnostics)",
                         "127.0.0.1")
    status: str = _f("diagnostics", "live status line on stderr: auto (when a TTY), on, off", "auto")

    @property
    def input_kind(self) -> str:
        return "port" if self.port else "mavlink" if self.mavlink else "replay"

    @property
    def method_settings(self) -> dict[str, Any]:
        """Settings passed to the method's factory."""
        if self.method != "ms-fakf":
            return {}
        from gyrod.estimators.kalman import AlphaMode  # noqa: PLC0415

        return {"alpha_mode": AlphaMode[self.alpha_mode.upper()]}

    @property
    def speed_factor(self) -> float | None:
        """Replay speed factor, None for ``max``."""
        return None if self.speed == "max" else float(self.speed)

    def to_toml(self, commented: tuple[str, ...] = ()) -> str:
        """The configuration as TOML, each key with its help; keys in ``commented`` (a
        placeholder value) are written as comments."""
        lines: list[str] = []
        section = ""
        for f in fields(self):
            sec = f.metadata["section"]
            if sec != section:
                lines += ["" if lines else "", f"[{sec}]"] if lines else [f"[{sec}]"]
                section = sec
            v = getattr(self, f.name)
            if v is None:
                lines.append(f"# {f.name} =   # {f.metadata['help']}")
                continue
            lead = "# " if f.name in commented else ""
            lines.append(f"{lead}{f.name} = {_toml_value(v)}  # {f.metadata['help']}")
        return "\n".join(lines)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


FIELDS = {f.name: f for f in fields(DaemonConfig)}


def load_toml(path: str) -> dict[str, Any]:
    """Read a config file into flat {key: value}, naming unknown sections and keys."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as e:
        raise ConfigError(f"cannot read config {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    flat: dict[str, Any] = {}
    for sec, table in data.items():
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: top-level key {sec!r} must be inside a [section]")
        for key, value in table.items():
            f = FIELDS.get(key)
            if f is None or f.metadata["section"] != sec:
                where = f" (it belongs in [{f.metadata['section']}])" if f else ""
                raise ConfigError(f"{path}: unknown key {sec}.{key}{where}")
            flat[key] = tuple(value) if isinstance(value, list) else value
    return flat


def _check_type(key: str, value: Any) -> Any:
    default = FIELDS[key].default
    if key == "out":
        if not isinstance(value, tuple) or not all(isinstance(v, str) for v in value):
            raise ConfigError("out must be a list of strings")
        return value
    if key == "speed":
        return str(value)
    if default is None or isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{key} must be a string, got {value!r}")
    elif isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{key} must be true or false, got {value!r}")
    elif isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} must be an integer, got {value!r}")
    elif isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ConfigError(f"{key} must be a finite number, got {value!r}")
        value = float(value)
    return value


def build_config(file_values: dict[str, Any], flag_values: dict[str, Any]) -> DaemonConfig:
    """Merge file values and flags (flags win), check types and ranges."""
    merged = {**file_values, **{k: v for k, v in flag_values.items() if v is not None}}
    checked = {k: _check_type(k, v) for k, v in merged.items()}
    cfg = replace(DaemonConfig(), **checked)
    validate(cfg)
    # the default warmup_min_s is clamped to a shorter warmup_s; one that was asked for is not
    if "warmup_min_s" in checked and cfg.warmup_min_s > cfg.warmup_s:
        raise ConfigError(f"warmup_min_s ({cfg.warmup_min_s:g} s) must be at most warmup_s ({cfg.warmup_s:g} s): "
                          "lower --warmup-min-s or raise --warmup-s")
    return cfg


def parse_imus(text: str) -> tuple[int, ...] | None:
    """``all`` -> None (every instance the input carries); ``0,1,2`` -> (0, 1, 2).
    ValueError naming what is wrong otherwise."""
    t = text.strip().lower()
    if t == "all":
        return None
    try:
        got = tuple(int(x) for x in t.split(",") if x.strip())
    except ValueError:
        raise ValueError(f"imus {text!r}: want all or a list of instance numbers such as 0,1,2") from None
    if not got or len(set(got)) != len(got) or min(got) < 0 or max(got) > 255:
        raise ValueError(f"imus {text!r}: want all or distinct instance numbers 0..255 such as 0,1,2")
    return got


def validate(cfg: DaemonConfig) -> None:
    """Raise ConfigError naming the key of the first invalid setting."""
    inputs = [k for k in ("port", "mavlink", "replay") if getattr(cfg, k)]
    if len(inputs) != 1:
        raise ConfigError("give exactly one input: port, mavlink or replay "
                          f"(got {', '.join(inputs) if inputs else 'none'}); try gyrod --replay LOG")
    if cfg.axes:
        try:
            parse_axes(cfg.axes)
        except ValueError as e:
            raise ConfigError(f"axes: {e}") from None
    if cfg.format not in ("binary", "ascii"):
        raise ConfigError(f"format must be binary or ascii, got {cfg.format!r}")
    if cfg.message not in ("RAW_IMU", "SCALED_IMU", "HIGHRES_IMU"):
        raise ConfigError(f"message must be RAW_IMU, SCALED_IMU or HIGHRES_IMU, got {cfg.message!r}")
    if cfg.raw_imu_units not in ("mrad_s", "counts"):
        raise ConfigError(f"raw_imu_units must be mrad_s or counts, got {cfg.raw_imu_units!r}")
    if cfg.method not in method_names():
        raise ConfigError(f"method must be one of {', '.join(method_names())}, got {cfg.method!r}")
    if cfg.alpha_mode not in ("nominal", "cumulative"):
        raise ConfigError(f"alpha_mode must be nominal or cumulative, got {cfg.alpha_mode!r}")
    if cfg.speed != "max":
        try:
            ok = float(cfg.speed) > 0
        except ValueError:
            ok = False
        if not ok:
            raise ConfigError(f"speed must be a positive number or max, got {cfg.speed!r}")
    if cfg.sensor not in SENSOR_PROFILES:
        raise ConfigError(f"sensor must be one of {', '.join(SENSOR_PROFILES)}, got {cfg.sensor!r}")
    if cfg.state_file is not None:
        if not cfg.state_file:
            raise ConfigError("state_file must be a file path (omit it for no saved state)")
        from gyrod.state_file import check_writable  # noqa: PLC0415

        check_writable(cfg.state_file, "state_file")
    positive = {"warmup_s": cfg.warmup_s, "warmup_min_s": cfg.warmup_min_s, "refit_s": cfg.refit_s,
                "long_gap_s": cfg.long_gap_s,
                "baud": cfg.baud, "adc_vref_v": cfg.adc_vref_v, "sensitivity_v_per_dps": cfg.sensitivity_v_per_dps}
    for key, v in positive.items():
        if v <= 0:
            raise ConfigError(f"{key} must be positive, got {v}")
    if not 64 <= cfg.ring_capacity <= 1 << 24:
        raise ConfigError(f"ring_capacity must be 64..16777216 samples, got {cfg.ring_capacity}")
    if not 4 <= cfg.adc_bits <= 16:
        raise ConfigError(f"adc_bits must be 4..16, got {cfg.adc_bits}")
    if not 1 <= cfg.system_id <= 255 or not 0 <= cfg.component_id <= 255 or not 0 <= cfg.imu_id <= 255:
        raise ConfigError("system_id must be 1..255, component_id and imu_id 0..255")
    for o in cfg.out:
        if not (o.startswith(("udpout:", "udp:", "csv:", "mcap:"))):
            raise ConfigError(f"out {o!r}: use udpout:HOST:PORT, csv:PATH or mcap:PATH")
    from gyrod.rerun_spec import parse_spec  # noqa: PLC0415

    parse_spec(cfg.rerun)  # ConfigError naming the value and the forms
    if not cfg.rerun_bind.strip():
        raise ConfigError("rerun_bind must be an address, e.g. 127.0.0.1")
    if cfg.signing_key:
        from gyrod.mavlink.signing import load_key  # noqa: PLC0415

        load_key(cfg.signing_key)  # ConfigError for a missing, empty or group/other-readable file
    if cfg.imus is not None:

        try:
            parse_imus(cfg.imus)
        except ValueError as e:
            raise ConfigError(str(e)) from None
    if cfg.status not in ("auto", "on", "off"):
        raise ConfigError(f"status must be auto, on or off, got {cfg.status!r}")
