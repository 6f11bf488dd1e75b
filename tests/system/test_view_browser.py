"""`cgvf view` as a real process behind a real router, opened in headless Chromium: robots appear.

A test session publishes Diagnostics of ROBOTS robots over Zenoh, as agents do; the viewer
subscribes through the router and serves Rerun's web viewer; Chromium (driven over the DevTools
protocol on a pipe, standard library only) loads the page, and screenshots are taken until the
robots' colours are there. The check is on content, not pixels: how many of the robots' own
hues (``lab.view.robot_colours``) cover a blob of pixels in the 3-D view.

Chromium renders WebGL in software here (SwiftShader), which is slow on a loaded machine, so
the test is ``slow`` and bounded by DEADLINE_S. Without Chromium or rerun-sdk it skips, saying
which is missing, except in CI (the env var CI set), where it fails: ``make venv`` installs both.
"""

from __future__ import annotations

import base64
import colorsys
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from support import wait_for

from lab.view import robot_colours
from swarm.messages import Diagnostics, TargetState, keys
from swarm.scenario import build_surface, loads_scenario
from swarm.zenoh_session import free_tcp_port, zenoh_config

BIN = Path(sys.executable).parent
ROBOTS = 8
DEADLINE_S = 240.0
SCENARIO = f"""
name = "view-test"
[swarm]
id = "viewtest"
[surface]
kind = "torus"
[robots]
count = {ROBOTS}
seed = 3
"""


def _need(what: str, present: bool) -> None:
    if present:
        return
    if os.environ.get("CI"):
        pytest.fail(f"{what} is missing in CI: `make venv` installs it")
    pytest.skip(f"{what} is not installed here (make venv installs it)")


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


class DevTools:
    """Chromium's DevTools protocol over --remote-debugging-pipe: JSON messages ending in NUL, fds 3 and 4."""

    def __init__(self, browser: str, url: str, log: Path) -> None:
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()
        argv = [
            browser, "--headless", "--no-sandbox", "--remote-debugging-pipe", "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader", "--no-first-run", "--window-size=960,640",
            f"--user-data-dir={log.parent / 'chromium-profile'}", url,
        ]  # fmt: skip
        with log.open("wb") as out:
            # the protocol wants exactly fds 3 (commands in) and 4 (replies out): bash moves them there
            self.proc = subprocess.Popen(
                ["bash", "-c", f'exec "$@" 3<&{to_browser_r} 4>&{from_browser_w}', "bash", *argv],
                pass_fds=(to_browser_r, from_browser_w), stdout=out, stderr=subprocess.STDOUT,
                start_new_session=True,
            )  # fmt: skip
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buffer = b""
        self._id = 0

    def call(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        self._id += 1
        message = {"id": self._id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        while True:
            while b"\0" not in self._buffer:
                chunk = os.read(self._from_browser, 1 << 16)
                if not chunk:
                    raise RuntimeError(f"chromium closed the DevTools pipe during {method}")
                self._buffer += chunk
            raw, self._buffer = self._buffer.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def page_session(self) -> str:
        page = next(t for t in self.call("Target.getTargets")["targetInfos"] if t["type"] == "page")
        return self.call("Target.attachToTarget", {"targetId": page["targetId"], "flatten": True})[
            "sessionId"
        ]

    def close(self) -> None:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(10)
        os.close(self._to_browser)
        os.close(self._from_browser)


def robot_hues_seen(png: bytes, count: int, min_pixels: int = 12) -> int:
    """How many of the ``count`` robot hues cover at least ``min_pixels`` saturated, bright pixels.

    Only the 3-D view is looked at (the left three quarters below the top bar): the UI around it
    has colours of its own. The surface, grid and links are grey, so they never count.
    """
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float) / 255.0
    height, width = rgb.shape[:2]
    view = rgb[int(0.1 * height) : int(0.9 * height), : int(0.7 * width)].reshape(-1, 3)
    high, low = view.max(axis=1), view.min(axis=1)
    vivid = (high > 0.45) & (high - low > 0.45 * high)
    hsv = np.array([colorsys.rgb_to_hsv(*p) for p in view[vivid]]) if vivid.any() else np.zeros((0, 3))
    seen = 0
    for colour in robot_colours(count):
        hue = colorsys.rgb_to_hsv(*(colour / 255.0))[0]
        distance = np.abs((hsv[:, 0] - hue + 0.5) % 1.0 - 0.5)
        seen += int(np.sum(distance < 0.25 / count) >= min_pixels)
    return seen


def _start(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:
        return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(15.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10.0)


def _publish(session: zenoh.Session, surface: object, stop: threading.Event) -> None:
    """Agents' Diagnostics at 20 Hz: robots spread around the torus, drifting along it."""
    publishers = {i: session.declare_publisher(keys.diag("viewtest", i)) for i in range(ROBOTS)}
    target = session.declare_publisher(keys.target("viewtest"))
    seq, started = 0, time.monotonic()
    while not stop.is_set():
        t = time.monotonic() - started
        omega = np.array([[0.4 * np.sin(i), 2 * np.pi * i / ROBOTS + 0.05 * t] for i in range(ROBOTS)])
        x = surface.evaluate(omega).f  # type: ignore[attr-defined]
        for i, pub in publishers.items():
            pub.put(
                Diagnostics(
                    robot_id=i, seq=seq, t_s=t, x=tuple(x[i]), omega=tuple(omega[i]), omega_hat=(0.0, 0.0),
                    omega_rate=(0.0, 0.05), phi=(0.0, 0.0, 0.0), eta=(0.0, 0.0), u=(0.0, 0.0, 0.0),
                    min_neighbour_distance=float("inf"), neighbour_ids=(),
                ).to_bytes()
            )  # fmt: skip
        target.put(TargetState(seq, t, (0.0, 0.05 * t), (0.0, 0.05)).to_bytes())
        seq += 1
        stop.wait(0.05)


@pytest.mark.slow
def test_live_view_shows_the_robots_in_chromium(tmp_path: Path) -> None:
    browser = _chromium()
    _need("chromium (apt-get install chromium)", browser is not None)
    try:
        import rerun  # noqa: F401
    except ImportError:
        _need("rerun-sdk (pip install -e '.[view]')", False)
    scenario_file = tmp_path / "scenario.toml"
    scenario_file.write_text(SCENARIO)
    surface = build_surface(loads_scenario(SCENARIO))
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = _start([str(BIN / "cgvf"), "router", "--listen", endpoint], tmp_path / "router.log")
    view_log = tmp_path / "view.log"
    view = _start(
        [str(BIN / "cgvf"), "view", endpoint, "--scenario", str(scenario_file), "--rate-hz", "10"], view_log
    )
    stop = threading.Event()
    devtools = None
    try:
        assert wait_for(lambda: "cgvf view: open " in view_log.read_text(), 60.0, 0.1), view_log.read_text()
        url = next(line for line in view_log.read_text().splitlines() if "cgvf view: open " in line).split()[
            -1
        ]
        session = zenoh.open(zenoh_config(mode="client", connect=[endpoint], connect_timeout_s=20.0))
        publisher = threading.Thread(target=_publish, args=(session, surface, stop), daemon=True)
        publisher.start()
        devtools = DevTools(browser, url, tmp_path / "chromium.log")  # type: ignore[arg-type]
        page = devtools.page_session()
        deadline = time.monotonic() + DEADLINE_S
        seen, shots = 0, 0
        while time.monotonic() < deadline and seen < ROBOTS - 2:
            time.sleep(3.0)
            png = base64.b64decode(devtools.call("Page.captureScreenshot", {"format": "png"}, page)["data"])
            (tmp_path / f"shot{shots}.png").write_bytes(png)
            seen, shots = robot_hues_seen(png, ROBOTS), shots + 1
        assert view.poll() is None, view_log.read_text()
        # all but two: a robot may hide behind the torus from the default camera
        assert seen >= ROBOTS - 2, f"{seen} of {ROBOTS} robot colours in {shots} screenshots ({tmp_path})"
    finally:
        stop.set()
        if devtools is not None:
            devtools.close()
        _stop(view)
        _stop(router)
    assert "frames drawn" in view_log.read_text()  # it stopped cleanly on SIGINT and said what it did


def test_hue_count_sees_no_robots_in_a_grey_picture() -> None:
    """The check can fail: a picture of grey wireframe and UI chrome counts no robots."""
    from PIL import Image, ImageDraw

    image = Image.new("RGB", (960, 640), (250, 250, 250))
    draw = ImageDraw.Draw(image)
    for k in range(0, 640, 20):
        draw.line([(0, k), (960, 640 - k)], fill=(60, 60, 60), width=2)
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    assert robot_hues_seen(buf.getvalue(), ROBOTS) == 0
    for k, colour in enumerate(robot_colours(ROBOTS)):
        draw.ellipse([(60 + 70 * k, 300), (80 + 70 * k, 320)], fill=tuple(int(c) for c in colour))
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    assert robot_hues_seen(buf.getvalue(), ROBOTS) == ROBOTS
