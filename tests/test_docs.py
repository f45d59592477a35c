"""The README and docs/ as a reader meets them: every relative link resolves (file and heading
anchor), every ``gyrod`` option the README shows exists in that command's ``--help``, the docs
carry no development history (it lives in CHANGELOG.md), and the README's picture comes from
its generator as described."""

from __future__ import annotations

import re
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file

ROOT = Path(__file__).parent.parent
README = ROOT / "README.md"
PAGES = [README, ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]
COMMANDS = ("analyze", "compare", "evaluate", "simulate", "emulate", "bench", "kernels")
HISTORY = re.compile(r"session [0-9]|this round|before this round|issue [0-9]", re.IGNORECASE)
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
OPTION = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def _slug(heading: str) -> str:
    """GitHub's anchor of a markdown heading: lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r"[`*_]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    out = set()
    in_code = False
    for line in page.read_text().splitlines():
        if line.startswith("```"):
            in_code = not in_code
        elif not in_code and line.startswith("#"):
            out.add(_slug(line.lstrip("#")))
    return out


def _without_code_blocks(text: str) -> str:
    return re.sub(r"```.*?```", "", text, flags=re.DOTALL)


def test_slug_matches_github() -> None:
    assert _slug("Kalibr's imu.yaml") == "kalibrs-imuyaml"
    assert _slug("Other runs (leave-one-run-out)") == "other-runs-leave-one-run-out"
    assert _slug("Install as a service") == "install-as-a-service"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page: Path) -> None:
    broken = []
    for target in LINK.findall(_without_code_blocks(page.read_text())):
        if re.match(r"[a-z]+:", target):  # http:, https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target}: no file {dest}")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            broken.append(f"{target}: no heading #{anchor} in {dest.name}")
    assert not broken, f"{page.name}: " + "; ".join(broken)


@pytest.mark.parametrize("page", [p for p in PAGES if p.name != "CHANGELOG.md"], ids=lambda p: p.name)
def test_no_development_history_in_the_docs(page: Path) -> None:
    hits = [line for line in page.read_text().splitlines() if HISTORY.search(line)]
    assert not hits, f"{page.name} speaks of sessions, rounds or issues (history goes to CHANGELOG.md): {hits}"


@cache
def _help(command: str) -> str:
    argv = [sys.executable, "-m", "gyrod", *([command] if command else []), "--help"]
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return r.stdout


def _options_in(help_text: str) -> set[str]:
    return set(OPTION.findall(help_text))


def _readme_invocations() -> list[tuple[str, str]]:
    """(command, text) of every ``gyrod ...`` invocation in the README: lines of its code
    blocks and its inline code spans that start with ``gyrod``; command "" is the daemon."""
    text = README.read_text()
    found = []
    spans = [m.group(1) for m in re.finditer(r"```sh\n(.*?)```", text, flags=re.DOTALL)]
    lines = [ln for block in spans for ln in block.splitlines()]
    lines += re.findall(r"`(gyrod [^`]+)`", _without_code_blocks(text))
    for ln in lines:
        ln = ln.split("#", 1)[0].strip()
        words = ln.split()
        if not words or words[0] != "gyrod":
            continue
        cmd = words[1] if len(words) > 1 and words[1] in COMMANDS else ""
        found.append((cmd, ln))
    return found


def test_the_readme_shows_commands_for_each_input_early() -> None:
    lines = README.read_text().splitlines()
    first = "\n".join(lines[:60])
    for flag in ("--port", "--mavlink", "--replay"):
        assert re.search(rf"^gyrod {flag} ", first, flags=re.MULTILINE), f"no `gyrod {flag}` in the first 60 lines"
    assert "gyrod" in "\n".join(lines[:10]) and "MAVLink" in "\n".join(lines[:12])
    assert lines[2] == "```sh" and lines[5] == "```", "the README opens with its two commands"
    assert lines[4] == "python3 -m venv .venv && . .venv/bin/activate && pip install -e '.[test]' && pytest"
    ci = (ROOT / ".ci" / "run").read_text()
    assert lines[4] in ci, ".ci/run must run the README's test command verbatim"
    assert len(lines) <= 260


def test_every_option_the_readme_shows_exists_in_its_help() -> None:
    invocations = _readme_invocations()
    assert len(invocations) >= 15, invocations  # the parser found the README's commands
    missing = []
    for cmd, line in invocations:
        known = _options_in(_help(cmd))
        missing += [f"{opt} ({line})" for opt in OPTION.findall(line) if opt not in known]
    # options named in the prose (not inside a gyrod invocation) must exist in some command
    prose = _without_code_blocks(README.read_text())
    prose = re.sub(r"`gyrod [^`]+`", "", prose)
    every = set().union(*(_options_in(_help(c)) for c in ("", *COMMANDS)))
    missing += [f"{opt} (prose)" for opt in set(OPTION.findall(prose)) if opt not in every]
    assert not missing, "README options not in --help: " + "; ".join(sorted(missing))


def test_the_option_check_can_fail() -> None:
    assert "--no-such-option" not in _options_in(_help(""))
    assert "--wait-reader" in _options_in(_help("emulate")) and "--wait-reader" not in _options_in(_help(""))


def test_readme_figure_on_the_px4_log(tmp_path: Path) -> None:
    """The picture's claims, on its data: in motion ms-rate is the measurement (gain 1), at rest
    exactly 0; bias removal is the raw rate less the still window's mean."""
    from gyrod.lab import readme_figure as rf
    from gyrod.replay import load_noise_dps

    log = shared_file("px4_ulog/sample.ulg")
    z, rate_hz, _ = load_noise_dps(log)
    out = rf.run_methods(z, rate_hz, 0)
    raw, none, ms = out["raw"], out["none"], out["ms-rate"]
    n_id = int(round(rf.ID_S * rate_hz))
    np.testing.assert_allclose(none, raw - raw[-n_id:].mean(), atol=1e-9)
    t = np.arange(raw.size) / rate_hz
    moving = np.abs(raw) > 5.0
    assert moving.sum() > 200
    gain = float(np.dot(ms[moving], raw[moving]) / np.dot(raw[moving], raw[moving]))
    assert abs(gain - 1.0) < 0.01, gain
    rest = (t >= 15.0) & (t < rf.SHOWN_S)
    assert np.all(ms[rest] == 0.0), "ms-rate should have decided rest 10 s after the motion"
    assert np.std(none[rest]) > 0.02  # bias removal passes the noise
    png = tmp_path / "fig.png"
    assert rf.main(["--log", str(log), "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size < 150_000


def test_readme_figure_missing_log_is_one_line_exit_2(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "gyrod.lab.readme_figure", "--log", str(tmp_path / "absent.ulg"),
                        "-o", str(tmp_path / "f.png")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "absent.ulg" in r.stderr
    assert not (tmp_path / "f.png").exists()
