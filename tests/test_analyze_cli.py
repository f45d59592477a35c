"""``gyrod analyze`` and ``gyrod simulate`` end to end in a subprocess: output, JSON,
plot, and one-line errors with exit code 2 (no traceback)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gyrod.errors import EXIT_INPUT

ADIS = "adis16405/imu1_gyro_first60min_100hz.csv"


def gyrod(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gyrod", *args], capture_output=True,
                          text=True, timeout=300, check=False)


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sim") / "sim.csv"
    r = gyrod("simulate", "--duration", "1200", "--rate", "10", "--seed", "3", "-o", str(path))
    assert r.returncode == 0, r.stderr
    assert path.read_text().splitlines()[0] == "t_us,gx_dps,gy_dps,gz_dps,temp_c"
    return path


def test_simulate_is_deterministic(sim_log: Path, tmp_path: Path) -> None:
    again = tmp_path / "again.csv"
    r = gyrod("simulate", "--duration", "1200", "--rate", "10", "--seed", "3", "-o", str(again))
    assert r.returncode == 0, r.stderr
    assert again.read_bytes() == sim_log.read_bytes()


def test_analyze_json_all_axes(sim_log: Path) -> None:
    r = gyrod("analyze", str(sim_log), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert set(doc["axes"]) == {"x", "y", "z"}
    for rep in doc["axes"].values():
        n = rep["fit"]["terms"]["N"]
        assert n["constrained"] and n["unit"] == "deg/s/sqrt(Hz)"
        assert n["value"] == pytest.approx(0.1025, rel=0.10)
        assert n["conventional"] == pytest.approx(60 * n["value"])
        assert rep["fit"]["tau_min_s"] == pytest.approx(0.1)
        assert len(rep["adev"]["tau_s"]) == len(rep["adev"]["adev_dps"])
    assert r.stderr == ""  # no progress bar when --json (and not a TTY)


@pytest.mark.parametrize("axes", ["1", "z"])  # 1: the older spelling of z
def test_analyze_single_axis_simulation(tmp_path: Path, axes: str) -> None:
    path = tmp_path / "z.csv"
    assert gyrod("simulate", "--duration", "600", "--axes", axes, "-o", str(path)).returncode == 0
    assert path.read_text().splitlines()[0] == "t_us,gz_dps,temp_c"  # only the gyro it has
    r = gyrod("analyze", str(path), "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert set(doc["axes"]) == {"z"} and doc["skipped_axes"] == ["x", "y"]
    assert "has gyro axes z only: x, y skipped" in r.stderr
    r = gyrod("analyze", str(path), "--axis", "x")
    assert r.returncode == EXIT_INPUT
    assert "no x gyro (the log's gyro axes: z)" in r.stderr


def test_analyze_table_and_plot(sim_log: Path, tmp_path: Path) -> None:
    png = tmp_path / "adev.png"
    r = gyrod("analyze", str(sim_log), "--axis", "z", "--plot", str(png))
    assert r.returncode == 0, r.stderr
    assert "axis z" in r.stdout and "deg/sqrt(h)" in r.stdout and "fit over tau" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_analyze_adis_x(shared_data: Path) -> None:
    path = shared_data / ADIS
    if not path.is_file():
        pytest.skip(f"recorded data file {path} is absent")
    r = gyrod("analyze", str(path), "--axis", "x", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["axis"] == "x"
    assert doc["slope_readings"]["N_deg_rt_h"] == pytest.approx(2.45, rel=0.03)
    assert doc["fit"]["terms"]["R"]["constrained"] is False
    assert doc["fit"]["terms"]["R"]["value"] is None


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def rows(n: int, value: str = "0.1") -> str:
    return "".join(f"{i * 10000},{value},0.2,0.3\n" for i in range(n))


@pytest.mark.parametrize(
    ("name", "text", "needle"),
    [
        ("missing.csv", None, "no such file"),
        ("empty.csv", "", "empty file"),
        ("short.csv", "t_us,gx_dps,gy_dps,gz_dps\n" + rows(10), "at least 64"),
        ("nan.csv", "t_us,gx_dps,gy_dps,gz_dps\n" + rows(70) + "700000,nan,0.2,0.3\n",
         "not finite"),
        ("unitless.csv", "t_us,gx,gy,gz\n" + rows(70), "names no unit"),
        ("text.csv", "t_us,gx_dps,gy_dps,gz_dps\n" + rows(70) + "1,abc,2,3\n", "not a number"),
    ],
)
def test_bad_input_is_one_line_exit_2(tmp_path: Path, name: str, text: str | None,
                                      needle: str) -> None:
    path = tmp_path / name
    if text is not None:
        write(path, text)
    r = gyrod("analyze", str(path))
    assert r.returncode == EXIT_INPUT
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("gyrod: error: ") and needle in lines[0]
    assert r.stdout == ""


def test_simulate_bad_arguments_exit_2(tmp_path: Path) -> None:
    r = gyrod("simulate", "--duration", "1", "-o", str(tmp_path / "x.csv"))
    assert r.returncode == EXIT_INPUT
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = gyrod("simulate", "-o", str(tmp_path / "no" / "dir" / "x.csv"), "--duration", "10")
    assert r.returncode == EXIT_INPUT and "cannot write" in r.stderr
