"""``--rerun serve`` in a real browser: headless Chromium renders the web viewer, driven over its
DevTools protocol on a pipe (``--remote-debugging-pipe``: JSON messages separated by NUL on fds
3 and 4, stdlib only).  The daemon runs the default method on a log with motion and rests
(:func:`moving_log`); after ``RENDER_MIN_S`` the daemon is paused (SIGSTOP, resumed before it
is stopped) so that the viewer, no longer receiving data, can render a frame to capture.  The
screenshot must not be blank inside the plot area, must show the x axis' compensated-rate
colour, and is kept under ``artifacts/`` (copied to ``docs/rerun-layout.png``, the README's
picture, when ``GYROD_UPDATE_SCREENSHOT=1``).  Skips with the reason when Chromium is absent
(``.ci/install-chromium.sh`` installs it)."""

from __future__ import annotations

import base64
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gyrod.lab.simulate import simulate_adxrs300
from gyrod.outputs.rerun_layout import COLOURS
from gyrod.replay.csvlog import write_csv_log
from gyrod.samples import SampleBlock

ROOT = Path(__file__).parent.parent
ARTIFACTS = ROOT / "artifacts"
CHROME_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--no-first-run", "--hide-scrollbars", "--window-size=1600,1000"]
RENDER_MIN_S = 12.0  # the web viewer needs ~6 s before plots show; the first Allan refresh comes later
RENDER_MAX_S = 420.0  # seconds of trying: on a loaded machine the viewer can take minutes to catch up
SHOT_TIMEOUT_S = 60.0  # a software-rendered screenshot can take over 30 s on a loaded 2-core machine
STILL_S = 8.0  # moving_log: still at first (the daemon's --warmup-s 5 completes in it)
PERIOD_S = 12.0  # moving_log: a bout and a rest every PERIOD_S
BOUT_S = 4.0


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _free_port_pair() -> int:
    """A port p with p and p + 1 free on 127.0.0.1 (web viewer, gRPC)."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            p = int(s.getsockname()[1])
        if p >= 65534:
            continue
        try:
            with socket.socket() as s2:
                s2.bind(("127.0.0.1", p + 1))
        except OSError:
            continue
        return p
    raise RuntimeError("no free port pair")


class Cdp:
    """A minimal Chrome DevTools Protocol client over ``--remote-debugging-pipe``."""

    def __init__(self, exe: str, user_dir: Path) -> None:
        to_chrome_r, self._w = os.pipe()
        self._r, from_chrome_w = os.pipe()
        # Chromium reads commands on fd 3 and writes replies on fd 4: bash moves the pipe ends there
        # (dash only redirects single-digit fds)
        redirect = f'exec "$0" "$@" 3<&{to_chrome_r} 4>&{from_chrome_w} {to_chrome_r}<&- {from_chrome_w}>&-'
        self.proc = subprocess.Popen(
            [shutil.which("bash") or "/bin/bash", "-c", redirect, exe, *CHROME_FLAGS, f"--user-data-dir={user_dir}",
             "--remote-debugging-pipe", "about:blank"],
            pass_fds=(to_chrome_r, from_chrome_w), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buf = b""
        self._id = 0

    def call(self, method: str, params: dict[str, Any] | None = None, session: str | None = None,
             timeout_s: float = 30.0) -> dict[str, Any]:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return dict(reply.get("result", {}))
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self._buf += chunk
        raise TimeoutError(method)

    def close(self) -> None:
        os.close(self._w)
        os.close(self._r)
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def moving_log(duration_s: float = 600.0, rate_hz: float = 50.0, seed: int = 21) -> SampleBlock:
    """Simulated ADXRS300 noise (:func:`simulate_adxrs300`) plus a true rate of motion and rests:
    still for the first ``STILL_S`` seconds (the warm-up), then every ``PERIOD_S`` seconds a
    ``BOUT_S`` bout of smooth turns (x up to 40 deg/s, y 25, z 15, in different shapes) and a
    rest.  Time in us, rates in rad/s."""
    block = simulate_adxrs300(duration_s=duration_s, rate_hz=rate_hz, seed=seed)
    t_s = block.t_us * 1e-6
    phase = np.mod(t_s - STILL_S, PERIOD_S)
    bout = (t_s >= STILL_S) & (phase < BOUT_S)
    envelope = np.where(bout, np.sin(np.pi * phase / BOUT_S) ** 2, 0.0)
    truth_dps = np.column_stack([40.0 * envelope * np.sin(2 * np.pi * 0.5 * phase),
                                 25.0 * envelope,
                                 15.0 * envelope * np.cos(2 * np.pi * 0.25 * phase)])
    rate = block.rate_rad_s + truth_dps * (np.pi / 180.0)
    return SampleBlock.build(block.t_us, rate, block.temp_c, axes=(0, 1, 2))


def _decode_png(data: bytes) -> np.ndarray:
    from PIL import Image  # Pillow comes with matplotlib, a gyrod dependency

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))


def _plot_area(img: np.ndarray) -> np.ndarray:
    """The first tab's raw-vs-compensated plot: upper left of the viewport (blueprint layout)."""
    h, w, _ = img.shape
    return img[int(0.12 * h):int(0.5 * h), int(0.02 * w):int(0.55 * w)]


def _allan_area(img: np.ndarray) -> np.ndarray:
    """The first tab's Allan plot: upper right."""
    h, w, _ = img.shape
    return img[int(0.1 * h):int(0.45 * h), int(0.62 * w):int(0.98 * w)]


def _colour_pixels(area: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> int:
    d = np.abs(area.astype(np.int32) - np.array(rgb, np.int32)).max(axis=2)
    return int((d <= tol).sum())


@pytest.mark.skipif(_chromium() is None, reason="Chromium not found (run .ci/install-chromium.sh; apt may be absent)")
def test_serve_renders_in_headless_chromium(tmp_path: Path) -> None:
    exe = _chromium()
    assert exe is not None
    log = tmp_path / "log.csv"
    write_csv_log(log, moving_log())
    port = _free_port_pair()
    env = {**os.environ, "CI": "true"}
    daemon = subprocess.Popen(
        [sys.executable, "-m", "gyrod", "--replay", str(log), "--speed", "2", "--warmup-s", "5",
         "--rerun", f"serve={port}", "--out", f"csv:{tmp_path / 'out.csv'}", "--status", "off"],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    cdp: Cdp | None = None
    try:
        url = None
        t_end = time.monotonic() + 30.0
        assert daemon.stderr is not None
        while url is None and time.monotonic() < t_end:
            line = daemon.stderr.readline()
            if not line:
                break
            if "rerun web viewer: " in line:
                url = line.split("rerun web viewer: ", 1)[1].strip()
        assert url is not None, "the daemon did not print the web viewer URL"
        assert url.startswith(f"http://127.0.0.1:{port}/")
        cdp = Cdp(exe, tmp_path / "chrome")
        targets = cdp.call("Target.getTargets")["targetInfos"]
        page = next(t for t in targets if t["type"] == "page")
        session = cdp.call("Target.attachToTarget", {"targetId": page["targetId"], "flatten": True})["sessionId"]
        cdp.call("Page.enable", session=session)
        cdp.call("Emulation.setDeviceMetricsOverride",
                 {"width": 1600, "height": 1000, "deviceScaleFactor": 1, "mobile": False}, session=session)
        cdp.call("Page.navigate", {"url": url}, session=session)
        t0 = time.monotonic()
        best: tuple[float, bytes, np.ndarray] | None = None
        ARTIFACTS.mkdir(exist_ok=True)
        paused = False
        while time.monotonic() - t0 < RENDER_MAX_S:
            time.sleep(2.0)
            if time.monotonic() - t0 < RENDER_MIN_S:
                continue
            if not paused:
                # the data stops here (the daemon is paused): a viewer that keeps receiving data
                # keeps re-rendering, and a software-rendered frame on a loaded 2-core machine can
                # take longer than a screenshot waits
                daemon.send_signal(signal.SIGSTOP)
                paused = True
            try:
                png = base64.b64decode(cdp.call("Page.captureScreenshot", {"format": "png"}, session=session,
                                                timeout_s=SHOT_TIMEOUT_S)["data"])
            except TimeoutError:
                continue  # the viewer is still catching up; a late reply is skipped by its id
            img = _decode_png(png)
            area = _plot_area(img)
            score = float(area.astype(np.float64).std())
            best = (score, png, img) if best is None or score > best[0] else best
            if score > 8.0 and _colour_pixels(area, COLOURS["x"]) > 200 and \
                    _colour_pixels(_allan_area(img), COLOURS["x"]) > 50:
                best = (score, png, img)
                break
        assert best is not None
        score, png, img = best
        shot = ARTIFACTS / "rerun-serve.png"
        shot.write_bytes(png)
        area = _plot_area(img)
        assert img.shape[0] >= 900 and img.shape[1] >= 1500
        assert score > 8.0, f"plot area looks blank (pixel std {score:.2f}); see {shot}"
        assert _colour_pixels(area, COLOURS["x"]) > 200, f"no x-axis compensated trace in the plot; see {shot}"
        assert _colour_pixels(_allan_area(img), COLOURS["x"]) > 50, f"no compensated Allan curve; see {shot}"
        if os.environ.get("GYROD_UPDATE_SCREENSHOT") == "1":
            shutil.copyfile(shot, ROOT / "docs" / "rerun-layout.png")
    finally:
        if cdp is not None:
            cdp.close()
        daemon.send_signal(signal.SIGCONT)
        daemon.send_signal(signal.SIGTERM)
        try:
            daemon.wait(timeout=20)
        except subprocess.TimeoutExpired:
            daemon.kill()
            daemon.wait()
