"""One or two gyros, as a new user has them: the x column (and the x and z columns) of the real
ADIS16405 log, alone in a CSV.  ``gyrod compare``, ``analyze``, ``evaluate --noise`` and
``--replay`` must run on them and give, on each axis they hold, the same figures as the
three-axis log does on that axis (the axes are independent: nothing of an absent axis may
enter, and nothing is computed for it).  Also ``--axes`` on the logs whose messages always
carry three axes (ULog here), and the errors for an axis that is not there."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gyrod.errors import EXIT_INPUT

ADIS = "adis16405/imu1_gyro_first60min_100hz.csv"
ROWS = 60_000  # the first 10 minutes (100 Hz): still, and enough for every command
SUBSETS = {"one": ("x",), "two": ("x", "z"), "three": ("x", "y", "z")}


def gyrod(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "gyrod", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def logs(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """one.csv (t_s,gx_dps), two.csv (t_s,gx_dps,gz_dps), three.csv: the same rows, columns cut."""
    src = shared_data / ADIS
    if not src.is_file():
        pytest.skip(f"recorded data file {src} is absent")
    folder = tmp_path_factory.mktemp("axes")
    with open(src, newline="") as f:
        rows = [r for _, r in zip(range(ROWS + 1), csv.reader(f), strict=False)]
    assert rows[0] == ["t_s", "gx_dps", "gy_dps", "gz_dps"]
    out = {}
    for name, axes in SUBSETS.items():
        cols = [0, *(1 + "xyz".index(a) for a in axes)]
        path = folder / f"{name}.csv"
        with open(path, "w", newline="") as f:
            csv.writer(f).writerows([r[c] for c in cols] for r in rows)
        out[name] = path
    assert out["one"].read_text().splitlines()[:2] == ["t_s,gx_dps", "0.00,-0.05"]
    return out


def json_of(*args: str) -> Any:
    r = gyrod(*args)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_analyze_per_axis_figures_equal_the_three_axis_run(logs: dict[str, Path]) -> None:
    full = json_of("analyze", str(logs["three"]), "--json")
    for name in ("one", "two"):
        doc = json_of("analyze", str(logs[name]), "--json")
        assert sorted(doc["axes"]) == list(SUBSETS[name])
        assert doc["skipped_axes"] == [a for a in "xyz" if a not in SUBSETS[name]]
        for a in SUBSETS[name]:
            assert doc["axes"][a] == full["axes"][a], (name, a)


def test_compare_per_axis_figures_equal_the_three_axis_run(logs: dict[str, Path]) -> None:
    full = json_of("compare", str(logs["three"]), "--axis", "all", "--json")["axes"]
    one = json_of("compare", str(logs["one"]), "--json")  # default axis: x
    assert one["axis"] == "x"
    two = json_of("compare", str(logs["two"]), "--axis", "all", "--json")["axes"]
    assert sorted(two) == ["x", "z"]
    for got, a in ((one, "x"), (two["x"], "x"), (two["z"], "z")):
        assert {k: v for k, v in got.items() if k != "log"} == {k: v for k, v in full[a].items() if k != "log"}, a


def test_evaluate_noise_per_axis_figures_equal_the_three_axis_run(logs: dict[str, Path]) -> None:
    quick = ("--part", "all", "--scenario", "static", "--scenario", "steps", "--scenario", "vehicle",
             "--no-paper", "--scored-s", "120", "--json")

    def run(name: str, axis: str) -> Any:
        doc = json_of("evaluate", "--noise", str(logs[name]), "--axis", axis, *quick)
        assert doc["noise"] == str(logs[name]) and doc["axes"] == [axis]
        doc.pop("noise")
        return doc

    for a in ("x", "z"):
        full = run("three", a)
        assert run("two", a) == full, a
        if a == "x":
            assert run("one", a) == full


def replay(path: Path, out_csv: Path, *extra: str) -> dict[str, Any]:
    r = gyrod("--replay", str(path), "--speed", "max", "--out", f"csv:{out_csv}", "--summary-json",
              "--status", "off", *extra)
    assert r.returncode == 0, r.stderr
    summary: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    return summary


def test_replay_per_axis_output_equals_the_three_axis_run(logs: dict[str, Path], tmp_path: Path) -> None:
    full_s = replay(logs["three"], tmp_path / "three.out.csv")
    full = np.genfromtxt(tmp_path / "three.out.csv", delimiter=",", names=True)
    assert full_s["axes"] == "xyz"
    for name in ("one", "two"):
        out_csv = tmp_path / f"{name}.out.csv"
        s = replay(logs[name], out_csv)
        axes = SUBSETS[name]
        assert s["axes"] == "".join(axes)
        # the same samples in, warm-up and out; nothing counted for an absent axis
        assert s["pipeline"] == full_s["pipeline"], name
        got = np.genfromtxt(out_csv, delimiter=",", names=True)
        np.testing.assert_array_equal(got["t_us"], full["t_us"])
        for a in "xyz":
            for col in (f"raw_{a}_rad_s", f"{a}_rad_s"):
                if a in axes:
                    np.testing.assert_array_equal(got[col], full[col], err_msg=f"{name} {col}")
                else:
                    assert np.isnan(got[col]).all()
        # absent axes are empty cells, not nan; the flags agree where they concern the present axes
        first = out_csv.read_text().splitlines()[1].split(",")
        assert [first[2 + i] == "" for i in range(3)] == [a not in axes for a in "xyz"]
        still_bits = sum(1 << (10 + "xyz".index(a)) for a in axes)
        np.testing.assert_array_equal(got["flags"].astype(np.int64) & still_bits,
                                      full["flags"].astype(np.int64) & still_bits)


def test_replay_with_axes_on_a_three_axis_log_equals_the_cut_csv(logs: dict[str, Path], tmp_path: Path) -> None:
    s_flag = replay(logs["three"], tmp_path / "flag.csv", "--axes", "zx")
    s_cut = replay(logs["two"], tmp_path / "cut.csv")
    assert s_flag["axes"] == s_cut["axes"] == "xz"
    assert s_flag["pipeline"] == s_cut["pipeline"]
    assert (tmp_path / "flag.csv").read_text() == (tmp_path / "cut.csv").read_text()


def test_an_axis_the_log_lacks_is_a_clear_error(logs: dict[str, Path], tmp_path: Path) -> None:
    for args in (("compare", str(logs["one"]), "--axis", "y"), ("analyze", str(logs["one"]), "--axis", "z"),
                 ("analyze", str(logs["two"]), "--axes", "y")):
        r = gyrod(*args)
        assert r.returncode == EXIT_INPUT, (args, r.stderr)
        assert "Traceback" not in r.stderr
        assert "gyro" in r.stderr and str(logs["one" if "one" in args[1] else "two"]) in r.stderr
    out = tmp_path / "never.csv"
    r = gyrod("--replay", str(logs["one"]), "--axes", "xy", "--out", f"csv:{out}", "--status", "off")
    assert r.returncode == EXIT_INPUT
    assert "no y gyro data" in r.stderr and "it has x" in r.stderr
    assert not out.exists()  # refused before any output was opened
    r = gyrod("--replay", str(logs["one"]), "--axes", "xw")
    assert r.returncode == EXIT_INPUT and "not an axis" in r.stderr


def test_ulog_axes_selection_gives_the_same_per_axis_figures(shared_data: Path) -> None:
    path = shared_data / "px4_ulog" / "sample.ulg"
    if not path.is_file():
        pytest.skip(f"recorded data file {path} is absent")
    full = json_of("analyze", str(path), "--json")
    part = json_of("analyze", str(path), "--axes", "xz", "--json")
    assert sorted(part["axes"]) == ["x", "z"] and part["skipped_axes"] == ["y"]
    for a in ("x", "z"):
        assert part["axes"][a] == full["axes"][a]
