"""``gyrod bench --e2e``'s parts, kept short: the machine description, the two references
(bare pymavlink forwarder, MAVProxy) over a 1 s window at 250 Hz, the verdicts and the table.

The daemon's own run (``bench_daemon``) is the benchmark itself, not repeated here."""

from __future__ import annotations

import json
from typing import Any

import pytest

from gyrod.lab import e2e_bench

RATE_HZ = 250
WINDOW_S = 1.0


def test_machine_names_the_cpu_and_its_cores() -> None:
    m = e2e_bench.machine()
    assert m["cpu_model"].strip()
    assert m["logical_cores"] >= 1
    assert 1 <= m["usable_cores"] <= m["logical_cores"]
    assert m["python"].count(".") == 2
    assert len(m["load_avg_start"]) == 3 and all(v >= 0 for v in m["load_avg_start"])


PI_CPUINFO = """processor\t: 0
model name\t: ARMv7 Processor rev 4 (v7l)
BogoMIPS\t: 38.40

processor\t: 1
model name\t: ARMv7 Processor rev 4 (v7l)

Hardware\t: BCM2835
Model\t\t: Raspberry Pi Zero 2 W Rev 1.0
"""


def test_machine_reads_an_arm_board() -> None:
    m = e2e_bench.machine(PI_CPUINFO)
    assert m["cpu_model"] == "ARMv7 Processor rev 4 (v7l)"
    assert m["board"] == "Raspberry Pi Zero 2 W Rev 1.0"
    assert m["cpu_mhz"] is None and m["virtual_machine"] is False
    assert e2e_bench.machine("")["cpu_model"]  # never empty, even with nothing to read


def _check_reference(r: dict[str, float]) -> None:
    sent = int(RATE_HZ * WINDOW_S)
    assert r["sent"] == sent
    assert 0.9 * sent <= r["received"] <= sent  # loopback at 250 Hz: nearly every message, none twice
    assert r["cpu_us_per_message"] > 0


def test_forwarder_reference_routes_the_stream_and_costs_cpu() -> None:
    _check_reference(e2e_bench.bench_forwarder(RATE_HZ, measure_s=WINDOW_S))


def test_floor_relay_carries_every_frame_time_and_costs_cpu() -> None:
    """The floor (a bare Python relay in the daemon's place) through the same pty and UDP
    path as the daemon: every frame's time arrives (the bench matches arrivals by it)."""
    r = e2e_bench.bench_floor(RATE_HZ, measure_s=WINDOW_S)
    assert r["received"] == r["sent"] == RATE_HZ * WINDOW_S
    assert r["cpu_us_per_sample"] > 0 and r["latency_p99_us"] < 50_000


def test_mavproxy_reference_routes_the_stream_and_costs_cpu() -> None:
    if e2e_bench.mavproxy_launcher() is None:
        pytest.skip("MAVProxy not installed (pip install 'gyrod[bench]')")
    r = e2e_bench.bench_mavproxy(RATE_HZ, measure_s=WINDOW_S)
    assert r is not None
    _check_reference(r)


def _row(rate_hz: int, gyrod_us: float, fwd_us: float, mavproxy_us: float | None, p99_us: float) -> dict[str, Any]:
    return {"rate_hz": float(rate_hz), "cpu_us_per_sample": gyrod_us, "latency_p50_us": p99_us / 2,
            "latency_p99_us": p99_us, "received": 100.0, "sent": 100.0, "forwarder_cpu_us_per_message": fwd_us,
            "forwarder_received": 100.0, "mavproxy_cpu_us_per_message": mavproxy_us,
            "mavproxy_received": None if mavproxy_us is None else 100.0}


def test_verdicts_follow_the_issue_targets() -> None:
    met = e2e_bench.judge(_row(250, 90.0, 100.0, 200.0, 1999.0), 250)
    assert met["forwarder_ratio"] == pytest.approx(0.9)
    assert met["mavproxy_ratio"] == pytest.approx(0.45)
    assert (met["forwarder_ratio_verdict"], met["mavproxy_ratio_verdict"], met["p99_verdict"]) == ("met",) * 3
    missed = e2e_bench.judge(_row(1000, 110.0, 100.0, 200.0, 2000.0), 1000)
    assert (missed["forwarder_ratio_verdict"], missed["mavproxy_ratio_verdict"], missed["p99_verdict"]) == (
        "MISSED",) * 3
    # 4 kHz: the CPU ratios are shown without a target; p99 is still judged
    fast = e2e_bench.judge(_row(4000, 300.0, 100.0, 100.0, 2500.0), 4000)
    assert (fast["forwarder_ratio_verdict"], fast["mavproxy_ratio_verdict"], fast["p99_verdict"]) == (
        "n/a", "n/a", "MISSED")
    skipped = e2e_bench.judge(_row(250, 90.0, 100.0, None, 1000.0), 250)
    assert skipped["mavproxy_ratio"] is None and skipped["mavproxy_ratio_verdict"] == "n/a"


def test_table_names_the_machine_and_says_why_mavproxy_is_missing() -> None:
    res: dict[str, Any] = {"machine": e2e_bench.machine(), "mavproxy": e2e_bench.MAVPROXY_SKIPPED,
           "250hz": e2e_bench.judge(_row(250, 120.0, 100.0, None, 800.0), 250)}
    lines = e2e_bench.report_lines(res)
    text = "\n".join(lines)
    assert res["machine"]["cpu_model"] in lines[0] and f"{res['machine']['logical_cores']} logical cores" in lines[0]
    assert "skipped: MAVProxy not installed (pip install 'gyrod[bench]')" in text
    rate_line = next(line for line in lines if line.split()[0] == "250")
    assert rate_line.split()[1:5] == ["120", "100", "1.20", "MISSED"]
    assert "0.80" in rate_line.split() and "met" in rate_line.split()
    assert json.loads(json.dumps(res)) == res  # --json prints the same object


def test_the_mavlink_input_bench_compares_the_two_parsers(monkeypatch: pytest.MonkeyPatch) -> None:
    """Its reference daemon really reads with pymavlink's chain, and both daemons deliver."""
    from gyrod.drivers import mavlink_in
    from gyrod.lab import mavlink_in_bench

    monkeypatch.setattr(mavlink_in.MavlinkDriver, "__init__", mavlink_in.MavlinkDriver.__init__)  # restored after
    assert mavlink_in.MavlinkDriver("udpin:127.0.0.1:0", heartbeat_hz=0).compiled
    mavlink_in_bench.use_pymavlink_chain()
    assert not mavlink_in.MavlinkDriver("udpin:127.0.0.1:0", heartbeat_hz=0).compiled
    for python_parser in (False, True):
        got = mavlink_in_bench.bench_mavlink(200, 1.0, python_parser, telemetry=1)
        assert got["received"] >= 150 and got["cpu_us_per_sample"] > 0


def test_the_mavlink_input_row_is_judged_against_half_the_forwarder() -> None:
    """MAVLink in's rows (``mavlink_<rate>hz``): CPU per sample <= 0.5 x the forwarder's per
    message, labelled ``mav`` in the table; MAVProxy not part of its target."""
    met = e2e_bench.judge(_row(250, 49.0, 100.0, None, 900.0), 250, e2e_bench.TARGET_MAVLINK_FORWARDER_RATIO)
    missed = e2e_bench.judge(_row(1000, 51.0, 100.0, None, 900.0), 1000, e2e_bench.TARGET_MAVLINK_FORWARDER_RATIO)
    assert met["forwarder_ratio_verdict"] == "met" and missed["forwarder_ratio_verdict"] == "MISSED"
    assert met["mavproxy_ratio_verdict"] == "n/a"
    res: dict[str, Any] = {"machine": e2e_bench.machine(), "mavproxy": e2e_bench.MAVPROXY_SKIPPED,
                           "mavlink_250hz": met, "mavlink_1000hz": missed}
    lines = e2e_bench.report_lines(res)
    rows = [line.split() for line in lines if line.split()[:1] == ["mav"]]
    assert [r[1] for r in rows] == ["250", "1000"]
    assert rows[0][2:6] == ["49", "100", "0.49", "met"] and rows[1][2:6] == ["51", "100", "0.51", "MISSED"]
