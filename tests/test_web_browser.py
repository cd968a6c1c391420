"""The live view in a real browser: `swarmcap sim` (not headless) and headless Chromium.

Skipped when Chromium (/usr/bin/chromium, or $SWARMCAP_CHROMIUM) or Playwright is
missing; .ci/run installs Chromium.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest_sitl import free_base_port

CHROMIUM = os.environ.get("SWARMCAP_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
if not Path(CHROMIUM).exists():
    # .ci/run installs Chromium, so in CI its absence is a failure, not a skip.
    if os.environ.get("CI"):
        raise RuntimeError(f"no Chromium at {CHROMIUM}: .ci/run should have installed it")
    pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium)", allow_module_level=True)
from playwright import sync_api as playwright  # noqa: E402 (after the Chromium check)

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SWARMCAP = Path(sys.executable).with_name("swarmcap")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Sim:
    """`swarmcap sim` in a subprocess; `url` once it printed the web view's address."""

    def __init__(self, tmp: Path, *args: str) -> None:
        self.log = tmp / "sim.log"
        self.proc = subprocess.Popen(
            [str(SWARMCAP), "sim", "--duration", "300", "--port", str(free_port()),
             "--base-port", str(free_base_port(5)), *args],
            stdout=self.log.open("w"), stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            cwd=tmp)  # its recording goes to tmp/recordings/
        deadline = time.monotonic() + 120  # numba compiles first when mission/ changed
        while time.monotonic() < deadline:
            m = re.search(r"web view: open (http://\S+)", self.log.read_text())
            if m:
                self.url = m.group(1)
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.2)
        self.close()
        pytest.fail(f"no web view address from swarmcap sim:\n{self.log.read_text()}")

    def close(self, timeout: float = 40.0) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)  # lands every vehicle, then exits
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def browser():
    with playwright.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield b
        b.close()


def _wait_for(page, predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        page.wait_for_timeout(200)
    raise AssertionError(f"timed out waiting for {what}")


def _modes(page) -> dict[str, str]:
    rows = page.locator("tr[data-vehicle]")
    return {rows.nth(i).get_attribute("data-vehicle"): rows.nth(i).locator(".mode").inner_text()
            for i in range(rows.count())}


def test_live_view_in_browser(tmp_path, browser):
    sim = Sim(tmp_path)
    try:
        # the printed address carries the view's secret (web/gate.py)
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/\?token=[\w-]{32,}", sim.url), sim.url
        page = browser.new_page(viewport={"width": 1400, "height": 850})
        page.set_default_timeout(60_000)  # software WebGL on a loaded machine is slow
        page.goto(sim.url)
        assert "token" not in page.url  # redirected: the secret is off the address bar
        page.locator("canvas").first.wait_for(state="visible", timeout=20_000)
        # every vehicle has its row
        _wait_for(page, lambda: page.locator("tr[data-vehicle]").count() == 5, 20, "rows")
        assert set(_modes(page)) == {"c1", "c2", "c3", "c4", "target"}
        # the mission flies: wait until the ring is in view (approach or later)
        _wait_for(page, lambda: re.search(r"approach|pipeline|captured",
                                          page.locator(".mission").inner_text() or "") is not None,
                  40, "the capture phase")
        page.wait_for_timeout(1500)
        shot = tmp_path / "live_view.png"
        page.screenshot(path=str(shot))
        canvas = page.locator("canvas").first.screenshot()
        from io import BytesIO

        from PIL import Image

        px = np.asarray(Image.open(BytesIO(canvas)).convert("RGB"), float)
        assert px.std() > 5.0, "the 3D canvas looks blank"
        assert len(np.unique(px.reshape(-1, 3), axis=0)) > 50
        # hold all: every vehicle reports PX4's Hold mode
        page.get_by_role("button", name="hold all").click()
        _wait_for(page, lambda: set(_modes(page).values()) == {"HOLD"}, 15,
                  f"every vehicle in HOLD, have {_modes(page)}")
        assert "holding" in page.locator(".flight-mode").inner_text()
        page.screenshot(path=str(tmp_path / "live_view_hold.png"))
        # a refused parameter shows the validation error
        box = page.get_by_label("r_x", exact=True)
        box.fill("9")
        box.press("Enter")
        _wait_for(page, lambda: page.locator(".param-error").count() > 0, 10, "param error")
        assert "r_x" in page.locator(".param-error").inner_text()
        # a valid one is applied
        box = page.get_by_label("k1", exact=True)
        box.fill("1.25")
        box.press("Enter")
        _wait_for(page, lambda: page.locator(".param-ok").count() > 0, 10, "param applied")
        assert "k1 = 1.25" in page.locator(".param-ok").inner_text()
        # a reload without the token keeps the controls (the cookie); another browser
        # on the bare address gets the scene and the panels, read-only
        page.goto(sim.url.split("?")[0])
        page.get_by_role("button", name="hold all").wait_for(timeout=20_000)
        other = browser.new_context().new_page()
        other.goto(sim.url.split("?")[0])
        other.get_by_text("Read-only view").wait_for(timeout=20_000)
        _wait_for(other, lambda: other.locator("tr[data-vehicle]").count() == 5, 20, "rows")
        assert other.get_by_role("button", name="hold all").count() == 0
        assert other.get_by_label("k1", exact=True).count() == 0
        # kill all, behind its confirmation
        page.get_by_role("button", name="kill all").click()
        page.get_by_role("button", name="KILL ALL: confirm").click()
        _wait_for(page, lambda: "operator: KILL ALL" in sim.log.read_text(), 20, "KILL ALL")
        assert sim.proc.wait(40) is not None and "Traceback" not in sim.log.read_text()
        out = os.environ.get("SWARMCAP_SCREENSHOT_DIR")
        if out:
            shutil.copy(shot, Path(out) / shot.name)
    finally:
        sim.close()


def test_remote_bind_disables_controls(tmp_path, browser):
    sim = Sim(tmp_path, "--host", "0.0.0.0", "--pursuers", "1")
    try:
        assert sim.url.startswith("http://127.0.0.1:") and "?token=" in sim.url
        assert "controls disabled" in sim.log.read_text()
        page = browser.new_page()
        page.goto(sim.url)
        page.locator("canvas").first.wait_for(state="visible", timeout=20_000)
        _wait_for(page, lambda: page.locator("tr[data-vehicle]").count() == 2, 20, "rows")
        for name in ("hold all", "resume", "land all", "return all", "kill all"):
            button = page.get_by_role("button", name=name)
            assert button.is_disabled(), name
        assert page.get_by_label("v_e", exact=True).is_disabled()
        assert "Controls disabled" in page.content()
    finally:
        sim.close()


def test_replay_in_browser(tmp_path, browser, recorded_flight):
    """`swarmcap replay`: the live view's scene and panel with a timeline."""
    log = tmp_path / "replay.log"
    proc = subprocess.Popen([str(SWARMCAP), "replay", str(recorded_flight[0]), "--port",
                             str(free_port()), "--duration", "120", "--speed", "0.5"],
                            stdout=log.open("w"),
                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        url = None
        while url is None and time.monotonic() < deadline and proc.poll() is None:
            m = re.search(r"replay: open (http://\S+)", log.read_text())
            url = m.group(1) if m else None
            time.sleep(0.2)
        assert url, log.read_text()
        assert "?token=" in url
        page = browser.new_page(viewport={"width": 1400, "height": 850})
        page.set_default_timeout(60_000)
        page.goto(url)
        page.locator("canvas").first.wait_for(state="visible", timeout=20_000)
        _wait_for(page, lambda: page.locator("tr[data-vehicle]").count() == 4, 20, "rows")
        assert page.get_by_role("button", name="hold all").count() == 0  # no controls
        _wait_for(page, lambda: "playing" in page.locator(".replay-time").inner_text(), 10,
                  "playing")
        # it plays: mission time advances, then pause stops it
        _wait_for(page, lambda: float(re.search(r"t = ([\d.]+)", page.locator(
            ".replay-time").inner_text()).group(1)) > 3.0, 20, "the replay to advance")
        assert "OFFBOARD" in set(_modes(page).values()) | {"TAKEOFF"}
        page.get_by_role("button", name="pause").click()
        _wait_for(page, lambda: "paused" in page.locator(".replay-time").inner_text(), 10,
                  "paused")
        t1 = page.locator(".replay-time").inner_text()
        page.wait_for_timeout(1000)
        assert page.locator(".replay-time").inner_text() == t1
        page.screenshot(path=str(tmp_path / "replay.png"))
        out = os.environ.get("SWARMCAP_SCREENSHOT_DIR")
        if out:
            shutil.copy(tmp_path / "replay.png", Path(out) / "replay.png")
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
