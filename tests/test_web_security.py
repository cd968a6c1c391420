"""Only the operator's browser can command the swarm through the web view (web/gate.py).

In process (fast): the view in front of a stand-in flight, attacked with raw websocket
clients (web/probe.py): foreign origins are refused before the upgrade, a client without
the token gets no control and its forged clicks (with the ids an authorised client was
sent) reach nothing, malformed messages from an authorised client are dropped and
counted without a traceback, and the drops are reported as the flight's safety events.
End to end (`swarmcap sitl` + `swarmcap fly`, whose take-off waits for the operator): the
attackers cannot start, land or kill it, the vehicles stay on the ground (their ground
truth), and in headless Chromium the printed address starts, holds, asks before a kill
and lands (test_web_browser.py kills, with its confirmation).
"""

from __future__ import annotations

import asyncio
import contextlib
import http.client
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import websockets

from web.messages import EDITABLE, ViewSetup
from web.probe import Probe
from web.view import COMMANDS, LiveView

SETUP = ViewSetup(("c1", "c2"), "target", (-10.0, -10.0, 0.0), (10.0, 10.0, 5.0), 1.5, 0.5,
                  0.03, {k: 1.0 for k in EDITABLE})
LABELS = [label for label, _ in COMMANDS] + ["kill all"]
SWARMCAP = Path(sys.executable).with_name("swarmcap")
CHROMIUM = os.environ.get("SWARMCAP_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class StandIn:
    """What the view commands (gcs.flight.lifecycle.Flight's operator interface)."""

    def __init__(self) -> None:
        self.calls: list = []
        self.events: list[tuple[str, str]] = []

    async def start(self) -> None:
        self.calls.append("start")

    async def hold_all(self) -> None:
        self.calls.append("hold_all")

    async def resume(self) -> None:
        self.calls.append("resume")

    async def land_all(self) -> None:
        self.calls.append("land_all")

    async def return_all(self) -> None:
        self.calls.append("return_all")

    async def kill_all(self, confirm: bool = False) -> None:
        self.calls.append(("kill_all", confirm))

    async def set_pipeline(self, name: str, value: float) -> str | None:
        self.calls.append((name, value))
        return None

    def event(self, kind: str, text: str, quiet: bool = False) -> None:
        self.events.append((kind, text))


async def refused(uri: str, **kw) -> int | None:
    """The HTTP status of a refused handshake; None when it was accepted."""
    try:
        async with Probe(uri, **kw):
            return None
    except websockets.exceptions.InvalidStatus as e:
        return e.response.status_code


def read_only(c: Probe) -> bool:
    return any("Read-only view" in str(m.get("props", {}).get("_markdown", ""))
               for m in c.messages)


def get(port: int, path: str, host: str | None = None) -> http.client.HTTPResponse:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    conn.putrequest("GET", path, skip_host=True)
    conn.putheader("Host", host or f"127.0.0.1:{port}")
    conn.endheaders()
    r = conn.getresponse()
    r.read()
    conn.close()
    return r


def test_only_the_token_holder_commands(capfd):
    flight = StandIn()

    async def go() -> None:
        view = LiveView(SETUP, control=flight, port=free_port())
        url = view.start()
        port = view.server.get_port()
        own, ws = f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}/"
        token = view.token
        try:
            assert url == f"{own}/?token={token}" and len(token) >= 32 and view.note == ""
            # the page: the token's GET sets the cookie and sends the browser to the page
            # without the token (off the address bar); a foreign Host (DNS rebinding) 403
            r = await asyncio.to_thread(get, port, f"/?token={token}")
            cookie = r.getheader("Set-Cookie")
            assert r.status == 303 and r.getheader("Location") == "/"
            assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
            assert r.getheader("Cache-Control") == "no-store"
            for path in ("//index.html?token=", "/\\?token="):  # no loop, no other host
                r2 = await asyncio.to_thread(get, port, path + token)
                assert r2.status == 303 and r2.getheader("Location") == "/", path
            r2 = await asyncio.to_thread(get, port, "/?token=not-the-token")  # read-only page
            assert r2.status == 200 and r2.getheader("Set-Cookie") is None
            assert cookie.startswith(f"swarmcap-view-{port}=") and token not in cookie
            assert (await asyncio.to_thread(get, port, "/")).getheader("Set-Cookie") is None
            assert (await asyncio.to_thread(get, port, f"/?token={token}",
                                            f"evil.example:{port}")).status == 403
            # foreign origins: refused before the upgrade, even with the token
            for origin, host in (("http://evil.example", None),
                                 (f"http://127.0.0.1:{port + 1}", None), ("null", None),
                                 (f"https://127.0.0.1:{port}", None),
                                 (f"http://evil.example:{port}", f"evil.example:{port}")):
                assert await refused(ws + f"?token={token}", origin=origin, host=host) == 403
            # the cookie alone authorises (the browser's websocket has no query string)
            async with Probe(ws, origin=own, cookie=cookie.split(";")[0]) as c:
                assert await c.wait_for(lambda: set(LABELS) <= set(c.gui()))
            async with Probe(ws + f"?token={token}", origin=own) as a:
                assert await a.wait_for(lambda: set(LABELS) <= set(a.gui()))
                await a.click(a.gui()["kill all"])  # a kill modal left open
                assert await a.wait_for(lambda: "KILL ALL: confirm" in a.gui())
                ga = a.gui()
                # without the token (same origin, no origin, a wrong cookie): the scene at
                # most; the ids the authorised client was sent reach nothing
                for kw in ({"origin": own}, {},
                           {"origin": own, "cookie": f"swarmcap-view-{port}=x"}):
                    async with Probe(ws, **kw) as b:
                        assert await b.wait_for(lambda b=b: read_only(b)), kw
                        assert not set(LABELS + list(EDITABLE)) & set(b.gui())
                        assert {"GridMessage", "MeshMessage", "LabelMessage"} <= b.types()
                        for label in LABELS + ["KILL ALL: confirm"]:
                            await b.click(ga[label])
                        await b.update(ga["k1"], value=2.0)
                        await b.update(ga["start"], nonexistent=1)
                        await b.send({"type": "ShareUrlRequest"})
                        await asyncio.sleep(0.3)
                        assert b.open
                await asyncio.sleep(0.3)
                assert flight.calls == []
                assert view.gate.dropped["unauthorised"] == 3 * 9
                assert view.gate.dropped["type ShareUrlRequest"] == 3
                # the authorised client's malformed and forged messages: dropped, counted
                d0 = view.gate.counts()[0]
                bad = [{"type": "GuiUpdateMessage", "uuid": ga["start"],
                        "updates": {"nonexistent": 1}},
                       {"type": "GuiUpdateMessage", "uuid": ga["k1"],
                        "updates": {"update_cb": 0}},
                       {"type": "GuiUpdateMessage", "uuid": ga["k1"],
                        "updates": {"value": 2.0, "removed": True}},
                       {"type": "GuiUpdateMessage", "uuid": ga["k1"], "updates": {"value": "x"}},
                       {"type": "GuiUpdateMessage", "uuid": ga["k1"],
                        "updates": {"value": float("nan")}},
                       {"type": "GuiUpdateMessage", "uuid": ga["start"], "updates": {"value": 0}},
                       {"type": "GuiUpdateMessage", "uuid": "nope", "updates": {"value": True}},
                       {"type": "GuiUpdateMessage", "uuid": ga["start"]},
                       {"type": "NoSuchMessage"}, {"type": "GuiFormDirtyMessage", "uuid": "x"},
                       {"type": "ViewerCameraMessage", "wxyz": "x"}, b"\xc1\xc1", "text"]
                for m in bad:
                    await a.send(m)
                assert await a.wait_for(lambda: view.gate.counts()[0] == d0 + len(bad))
                assert a.open and flight.calls == []
                # its real commands run, a double confirm kills once
                d1 = view.gate.counts()[0]
                await a.click(ga["hold all"])
                await a.update(ga["k1"], value=1.5)
                await a.click(ga["KILL ALL: confirm"])
                await a.click(ga["KILL ALL: confirm"])
                assert await a.wait_for(lambda: len(flight.calls) == 3)
                await asyncio.sleep(0.3)
                assert sorted(map(str, flight.calls)) == sorted(
                    map(str, ["hold_all", ("k1", 1.5), ("kill_all", True)]))
                assert view.gate.counts()[0] == d1 + 1  # the second confirm
            view._report_drops(final=True)
        finally:
            view.stop()
        # the drops are the flight's safety events
        safety = [text for kind, text in flight.events if kind == "safety"]
        assert safety and "dropped messages" in safety[-1]
        assert f"{sum(view.gate.dropped.values())} dropped" in safety[-1]
        assert "unauthorised" in " ".join(safety) and "refused requests" in " ".join(safety)
        assert view.stats()["view_dropped"] == sum(view.gate.dropped.values())

    asyncio.run(go())
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err and "Error" not in out + err, out + err


def test_the_page_obeys_only_its_own_address_and_big_frames_are_not_decoded():
    """viser's page connects to whatever ?websocket= names (and runs the script that server
    sends) and loads ?playbackPath=: a link to the view's own address with either, from a
    hostile page, must not load it. The page forbids framing and foreign connections."""
    import numpy as np

    from gcs.flight.tick import VehicleSample

    flight = StandIn()

    async def go() -> None:
        view = LiveView(SETUP, control=flight, port=free_port())
        view.start()
        port = view.server.get_port()
        own, ws, token = f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}/", view.token
        try:
            assert (await asyncio.to_thread(get, port, f"/?token={token}")).status == 303
            r = await asyncio.to_thread(get, port, "/")
            assert r.status == 200
            csp = r.getheader("Content-Security-Policy")
            assert "frame-ancestors 'none'" in csp
            assert f"connect-src 'self' ws://127.0.0.1:{port} " in csp
            assert r.getheader("X-Frame-Options") == "DENY"
            assert r.getheader("Referrer-Policy") == "no-referrer"
            for q in (f"?websocket=ws://evil.example:9000&token={token}",
                      f"?token={token}&playbackPath=http://evil.example/x.viser",
                      f"?token={token}&darkMode", "?websocket=ws://evil.example:9000"):
                assert (await asyncio.to_thread(get, port, "/" + q)).status == 403, q
            assert await refused(ws + f"?token={token}&websocket=x", origin=own) == 403
            assert view.gate.refused["query"] == 5
            async with Probe(ws + f"?token={token}", origin=own) as a:
                assert await a.wait_for(lambda: set(LABELS) <= set(a.gui()))
                await a.send(b"\x80" * (20 << 10))  # over MAX_FRAME: dropped undecoded
                assert await a.wait_for(lambda: view.gate.dropped["too long"] == 1)
                assert a.open
                with contextlib.suppress(websockets.exceptions.ConnectionClosed):
                    await a.send(b"\x80" * (100 << 10))  # over the limit: closed
                    await asyncio.sleep(0.5)
                    await a.send(b"\x80")
                assert await a.wait_for(lambda: not a.open)
            async with Probe(ws + f"?token={token}", origin=own) as b:  # it still serves
                assert await b.wait_for(lambda: set(LABELS) <= set(b.gui()))
            assert flight.calls == []
            # what a vehicle or a recording names is shown as text, not run as HTML
            hostile = '<img src=x onerror="alert(1)">'
            nan = np.full(3, np.nan)
            view.on_status(hostile, [VehicleSample(
                "c1", np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), nan, nan,
                np.zeros(3), False, hostile, 1.0, True, 0.1, True, False)])
            view._update_panel()
            shown = view._vehicles_h.content + view._mission_h.content
            assert "<img" not in shown and "&lt;img src=x onerror=&quot;alert(1)&quot;&gt;" \
                in shown
        finally:
            view.stop()

    asyncio.run(go())


def test_a_flood_of_frames_or_connections_is_cut_off():
    from web.gate import RATE_CLOSE

    flight = StandIn()

    async def go() -> None:
        view = LiveView(SETUP, control=flight, port=free_port())
        view.start()
        view.gate.max_connections = 3
        port = view.server.get_port()
        own, ws, token = f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}/", view.token
        try:
            async with Probe(ws + f"?token={token}", origin=own) as a:
                assert await a.wait_for(lambda: set(LABELS) <= set(a.gui()))
                with contextlib.suppress(websockets.exceptions.ConnectionClosed):
                    for _ in range(RATE_CLOSE + 600):
                        await a.send({"type": "NoSuchMessage"})
                    await asyncio.sleep(1.0)
                    await a.send({"type": "NoSuchMessage"})
                assert await a.wait_for(lambda: not a.open)
                assert view.gate.dropped["rate"] >= RATE_CLOSE

            async def closed(below: int) -> None:  # the server sees a close a moment later
                deadline = time.monotonic() + 5.0
                while view.gate._open >= below and time.monotonic() < deadline:
                    await asyncio.sleep(0.05)

            await closed(1)
            async with Probe(ws) as b, Probe(ws) as c, Probe(ws) as d:
                for p in (b, c, d):
                    assert await p.wait_for(lambda p=p: read_only(p))
                assert await refused(ws) == 503  # a fourth at once
            await closed(3)
            async with Probe(ws + f"?token={token}", origin=own) as e:  # closed: room
                assert await e.wait_for(lambda: set(LABELS) <= set(e.gui()))
            assert flight.calls == []
        finally:
            view.stop()

    asyncio.run(go())


def test_drops_are_reported_at_most_every_two_seconds():
    flight = StandIn()
    view = LiveView(SETUP, control=flight)
    for _ in range(5):
        view.gate.dropped["unauthorised"] += 1
        view._report_drops()
    assert len(flight.events) == 1 and "dropped messages: 1 (unauthorised 1)" \
        in flight.events[0][1]
    view._report_drops(final=True)
    assert len(flight.events) == 2 and "dropped messages: 4 (unauthorised 4)" \
        in flight.events[1][1] and "5 dropped and 0 refused so far" in flight.events[1][1]
    view._report_drops(final=True)
    assert len(flight.events) == 2  # nothing new


@pytest.mark.parametrize("allow", [False, True])
def test_remote_bind(allow):
    """On 0.0.0.0 the controls are disabled unless --allow-remote-control, and even then
    only for the token's holder; any Host name, but the Origin must be the page's."""
    flight = StandIn()

    async def go() -> None:
        view = LiveView(SETUP, control=flight, host="0.0.0.0", port=free_port(),
                        allow_remote_control=allow)
        url = view.start()
        port = view.server.get_port()
        host = f"lab-pc:{port}"  # a name of this machine on the lab network
        ws = f"ws://127.0.0.1:{port}/"
        try:
            assert url.startswith(f"http://127.0.0.1:{port}/?token=")
            assert ("token" in view.note) if allow else ("disabled" in view.note)
            assert view.controls_enabled == allow
            assert await refused(ws + f"?token={view.token}", origin="http://evil.example",
                                 host=host) == 403
            async with Probe(ws, origin=f"http://{host}", host=host) as b:
                assert await b.wait_for(lambda: read_only(b))
                assert not set(LABELS) & set(b.gui())
            async with Probe(ws + f"?token={view.token}", origin=f"http://{host}",
                             host=host) as a:
                assert await a.wait_for(lambda: set(LABELS) <= set(a.gui()))
                disabled = {m["props"]["label"]: m["props"].get("disabled")
                            for m in a.messages if m["type"] == "GuiButtonMessage"}
                assert all(disabled[x] == (not allow) for x in LABELS)
                await a.click(a.gui()["hold all"])
                await asyncio.sleep(0.5)
                assert flight.calls == (["hold_all"] if allow else [])
                assert view.gate.dropped["disabled"] == (0 if allow else 1)
        finally:
            view.stop()

    asyncio.run(go())


# -- end to end: a flight that waits for the operator's start --------------------------------


def _wait(predicate, timeout: float, what: str, log: Path | None = None, procs=()):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        if any(p is not None and p.poll() is not None for p in procs):
            break
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}"
                         + (f"\n{log.read_text()[-3000:]}" if log else ""))


def _states(path: Path) -> list[dict]:
    """The vehicles' ground truth, one line each 0.5 s (swarmcap sitl --states)."""
    lines = path.read_text().splitlines() if path.exists() else []
    out = []
    for line in lines:
        with contextlib.suppress(ValueError):
            out.append(json.loads(line))
    return out


def _stop(proc: subprocess.Popen, timeout: float = 30.0) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"no Chromium at {CHROMIUM}")
def test_waiting_flight_obeys_only_the_printed_address(tmp_path):
    from playwright import sync_api as playwright

    states = tmp_path / "states.jsonl"
    sitl_log, fly_log = tmp_path / "sitl.log", tmp_path / "fly.log"
    base = 20000 + free_port() % 20000
    sitl = subprocess.Popen(
        [str(SWARMCAP), "sitl", "--vehicles", "3", "--base-port", str(base), "--config-out",
         "swarm.toml", "--states", str(states)], stdout=sitl_log.open("w"),
        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tmp_path)
    fly = None
    try:
        _wait(lambda: (tmp_path / "swarm.toml").exists() and "running" in sitl_log.read_text(),
              20, "swarmcap sitl", sitl_log, [sitl])
        fly = subprocess.Popen(
            [str(SWARMCAP), "fly", "swarm.toml", "--set-params", "--port", str(free_port()),
             "--no-record"], stdout=fly_log.open("w"), stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL, cwd=tmp_path)
        url = _wait(lambda: (m := re.search(r"web view: open (http://\S+)",
                                            fly_log.read_text())) and m.group(1),
                    120, "the web view's address", fly_log, [sitl, fly])
        port = int(re.search(r":(\d+)/", url).group(1))
        token = url.split("token=")[1]
        own, ws = f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}/"
        _wait(lambda: "pre-flight passed" in fly_log.read_text(), 40, "pre-flight", fly_log,
              [sitl, fly])

        async def attack() -> None:
            async with Probe(ws + f"?token={token}", origin=own) as a:  # the ids, leaked
                assert await a.wait_for(lambda: set(LABELS) <= set(a.gui()), 10)
                await a.click(a.gui()["kill all"])
                assert await a.wait_for(lambda: "KILL ALL: confirm" in a.gui())
                ga = a.gui()
                assert await refused(ws + f"?token={token}", origin="http://evil.example") == 403
                for kw in ({"origin": own}, {"origin": "http://evil.example"}):
                    with contextlib.suppress(websockets.exceptions.InvalidStatus):
                        async with Probe(ws, **kw) as b:
                            for label in LABELS + ["KILL ALL: confirm"]:
                                await b.click(ga[label])
                            await b.update(ga["r_l"], value=2.5)
                            await b.update(ga["start"], nonexistent=1)
                            await asyncio.sleep(0.5)
                # the token holder's own forgery: a property that does not exist
                await a.update(ga["start"], nonexistent=1)
                await a.click(a.gui()["cancel"])
                await asyncio.sleep(0.5)

        asyncio.run(asyncio.wait_for(attack(), 30))
        time.sleep(1.5)  # three more lines of ground truth
        deadline = time.monotonic() + 10.0  # and at least 5 s of it in all (2 lines a second)
        while len(_states(states)) <= 10 and time.monotonic() < deadline:
            time.sleep(0.25)
        truth = _states(states)
        assert len(truth) > 10 and all(len(s["vehicles"]) == 3 for s in truth)
        assert not any(v["armed"] or v["position_enu"][2] > 0.2 for s in truth
                       for v in s["vehicles"]), truth[-1]
        log = fly_log.read_text()
        assert fly.poll() is None, log  # still waiting for its start
        assert "operator: start" not in log and "land all" not in log and "KILL" not in log
        assert "pipeline.r_l" not in log and "mode: preflight ->" not in log
        assert "safety: web view: dropped messages" in log
        n_ticks = len(truth)

        # the printed address, in a browser: the scene, and the controls work
        with playwright.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
            page = browser.new_page(viewport={"width": 1200, "height": 800})
            # software WebGL compiles the vehicles' shaders once, for many seconds on a
            # loaded machine, with the page frozen meanwhile
            page.set_default_timeout(60_000)
            page.goto(url)
            page.locator("canvas").first.wait_for(state="visible")
            _wait(lambda: page.locator("tr[data-vehicle]").count() == 3, 60, "rows", fly_log)
            page.get_by_role("button", name="start").click()

            def vehicles() -> list[dict]:
                return _states(states)[-1]["vehicles"]
            _wait(lambda: all(v["armed"] and v["position_enu"][2] > 1.0 for v in vehicles()),
                  60, "every vehicle armed and airborne", fly_log)
            _wait(lambda: {v["mode"] for v in vehicles()} == {"OFFBOARD"}, 30, "offboard",
                  fly_log)
            page.get_by_role("button", name="hold all").click()
            _wait(lambda: {v["mode"] for v in vehicles()} == {"HOLD"}, 30,
                  "every vehicle in Hold", fly_log)
            # kill asks first; cancel keeps them flying
            page.get_by_role("button", name="kill all").click()
            page.get_by_role("button", name="cancel").click()
            page.get_by_role("button", name="cancel").wait_for(state="detached")
            page.get_by_role("button", name="land all").click()
            _wait(lambda: {v["mode"] for v in vehicles()} == {"LAND"}, 30,
                  "every vehicle landing", fly_log)
            browser.close()
        fly.wait(60)
        log = fly_log.read_text()
        assert "operator: start" in log and "operator: hold all" in log
        assert "operator: land all" in log and "KILL" not in log
        assert all(not v["armed"] and v["position_enu"][2] < 0.2 for v in vehicles())
        assert "'view_dropped': 0" not in log  # the view's statistics at the end
        assert len(_states(states)) > n_ticks
        assert "Traceback" not in log, log[-3000:]
    finally:
        if fly is not None:
            _stop(fly, 60)
        _stop(sitl)
