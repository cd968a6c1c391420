"""The live 3D web view and operator panel of a flight (viser).

`LiveView(setup, control=flight).start()` serves the page. The view is an observer of the
flight: `on_tick(record)` keeps the latest tick record, `on_status(mode, vehicles)` the
vehicles' state outside the control loop (pre-flight, take-off, landing), `on_event(e)`
the events (web.messages says what they carry). An asyncio task of its own, in the
flight's event loop but outside the 33 Hz tick, redraws the page at `rate` Hz from them,
each redraw inside one `server.atomic()` block so a client applies it as one frame. Only
what changed is sent (vehicle poses, trails, the ring's centre and points; the panel when
its text changed; the plot at 2 Hz). With a `timeline` (gcs.log.replay.Replay) the
controls are replaced by play / pause, speed and a time slider.

Who may command (web.gate): the scene and the read-only panels (mission, vehicles,
status, plot) are shared, in `server.gui`; the controls, the parameters, the kill
confirmation and the replay's timeline are built per client, in `client.gui`, and only for
a browser that opened the printed address (its token); every message a client sends is
checked by the gate, and what it drops is counted and reported, at most every
DROP_REPORT_PERIOD s, to `on_drop(text)` (default: the flight's `event("safety", text)`).
Bound to anything but the loopback address the controls are disabled unless
`allow_remote_control` (and then still only for the token's holder).

viser runs the GUI callbacks on its own threads: operator commands go to the flight's
event loop with `asyncio.run_coroutine_threadsafe`.

Long because the scene, the panel and the controls are one page; each part is a method.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import html
import math
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from mission import scene
from mission.capture import PHASE_NAMES
from web import gate as vg
from web.messages import EDITABLE, ViewSetup

__all__ = ["DROP_REPORT_PERIOD", "LiveView", "SPEEDS"]

LOOPBACK = ("127.0.0.1", "localhost", "::1")
COMMANDS = (("start", "start"), ("hold all", "hold_all"), ("resume", "resume"),
            ("land all", "land_all"), ("return all", "return_all"))
SPEEDS = ("0.25", "0.5", "1", "2", "4", "8")
DROP_REPORT_PERIOD = 2.0  # s between two reports of dropped messages
OWN_COLOUR = (255, 140, 0)  # a replay's vehicle estimates from their own ULogs
# the panel's folders, top to bottom (per-client folders take their place by order)
ORDER = {"Mission": 1, "Vehicles": 2, "Controls": 3, "Timeline": 3, "Status": 4,
         "Parameters": 5, "Distance to target": 6}
READ_ONLY = ("**Read-only view**: open the address the ground station printed (it carries "
             "the view's token) to get the {what}.")


def _hex(c) -> str:
    return "#" + "".join(f"{int(x):02x}" for x in c)


@dataclasses.dataclass
class _ClientPanel:
    """The controls of one authorised client (client.gui handles)."""

    session: vg.Session
    client: Any
    buttons: list = dataclasses.field(default_factory=list)
    inputs: dict = dataclasses.field(default_factory=dict)  # EDITABLE name -> number input
    param_h: Any = None
    play_h: Any = None
    speed_h: Any = None
    slider_h: Any = None


class LiveView:
    def __init__(self, setup: ViewSetup, control=None, timeline=None,
                 host: str = "127.0.0.1", port: int = 8080,
                 allow_remote_control: bool = False, token: str | None = None,
                 rate: float = 10.0, trail_seconds: float = 5.0,
                 plot_seconds: float = 60.0,
                 on_drop: Callable[[str], None] | None = None) -> None:
        self.setup = setup
        self.control = control
        self.timeline = timeline
        self.host, self.port = host, port
        self.gate = vg.ViewGate(host, token)
        self.token = self.gate.token
        self.remote = host not in LOOPBACK
        self.controls_enabled = control is not None and (not self.remote
                                                         or allow_remote_control)
        if on_drop is None and callable(getattr(control, "event", None)):
            def on_drop(text: str) -> None:
                control.event("safety", text)
        self.on_drop = on_drop
        self.rate = rate
        self.server: viser.ViserServer | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task | None = None
        self.update_ms: list[float] = []  # duration of each redraw
        self._record = None  # the latest TickRecord
        self._status: tuple | None = None  # (mode, vehicles) outside the control loop
        self._events: collections.deque = collections.deque(maxlen=8)
        self._names = list(setup.names)
        n_trail = max(2, int(trail_seconds * rate))
        self._trails = {n: collections.deque(maxlen=n_trail) for n in self._names}
        n_plot = max(2, int(plot_seconds * 2))
        self._plot_t = collections.deque(maxlen=n_plot)
        self._plot_d = collections.deque(maxlen=n_plot)
        self._last_plot = -math.inf
        self._last_k = -1
        self._colours: dict[str, tuple] = {}
        self._labels: dict[str, str] = {}
        self._html: dict[str, str] = {}
        self._ring: tuple[float, float] | None = None
        self._note = ""
        self.trail_seconds, self.plot_seconds = trail_seconds, plot_seconds
        self._pipeline = dict(setup.pipeline)  # the values applied (the inputs' values)
        self._clients: dict[int, _ClientPanel] = {}  # client id -> its controls
        self._clients_lock = threading.Lock()
        self._reported = (collections.Counter(), collections.Counter())
        self._last_report = -math.inf

    # -- what the flight tells it ------------------------------------------------------------

    def on_tick(self, record) -> None:
        self._record = record
        self._status = None

    def on_status(self, mode: str, vehicles) -> None:
        self._status = (mode, tuple(vehicles))

    def on_event(self, event) -> None:
        self._events.append(event)

    # -- life cycle ------------------------------------------------------------------------

    @property
    def url(self) -> str:
        """The address to open (with the token)."""
        if self.gate.port is None:
            self.gate.port = self.port
        return self.gate.url()

    @property
    def note(self) -> str:
        """What the line that prints the address adds to it (who may command)."""
        if self.control is None:
            return ""
        if not self.controls_enabled:
            return " (controls disabled: --allow-remote-control)"
        if self.remote:
            return (f" (remote control allowed on {self.host}: only for a browser that "
                    "opened this address, with its token)")
        return ""

    def start(self) -> str:
        """Serve the page and start redrawing (call from inside the flight's event loop);
        returns the address to open, with the token."""
        self.loop = asyncio.get_running_loop()
        self.gate.on_client_connect(self._on_client)
        self.server = self.gate.start_server(port=self.port, label="swarmcap", verbose=False)
        self._build_scene()
        self._build_panel()
        self.server.on_client_disconnect(self._on_client_gone)
        self._task = self.loop.create_task(self._run(), name="swarmcap-view")
        return self.url

    async def _run(self) -> None:
        period = 1.0 / self.rate
        nxt = time.monotonic()
        while True:
            try:
                self.update()
            except Exception as e:  # noqa: BLE001 (the view must never stop the flight)
                self._note = f"view error: {e}"
            self._report_drops()
            nxt += period
            now = time.monotonic()
            if nxt < now:
                nxt = now
            await asyncio.sleep(self._after_tick(nxt) - now)

    def _after_tick(self, when: float) -> float:
        """`when`, moved to just after a control tick when a redraw starting then could
        still run into the next tick (so the tick is not delayed by it)."""
        r = self._record
        if r is None or self.timeline is not None:
            return when
        period = self.setup.dt
        budget = 2.0 * (float(np.median(self.update_ms[-50:])) if self.update_ms else 3.0) / 1e3
        phase = (when - r.mono) % period  # s since the tick before `when`
        if phase + budget > period:  # would overlap the next tick: start right after it
            return when + (period - phase) + 0.001
        return when

    def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None
        if self.server is not None:
            self.gate.stop_server(self.server)
            self.server = None
        self._report_drops(final=True)

    def stats(self) -> dict[str, float]:
        u = np.array(self.update_ms or [0.0])
        dropped, refused = self.gate.counts()
        return {"view_updates": len(self.update_ms), "view_update_p50_ms": float(np.median(u)),
                "view_update_p99_ms": float(np.percentile(u, 99)),
                "view_update_max_ms": float(u.max()), "view_dropped": dropped,
                "view_refused": refused}

    def _report_drops(self, final: bool = False) -> None:
        """Report the messages the gate dropped (and the requests it refused) since the
        last report: at most every DROP_REPORT_PERIOD s, and whatever is left at the end."""
        now = time.monotonic()
        if not final and now - self._last_report < DROP_REPORT_PERIOD:
            return
        with self.gate._lock:
            dropped, refused = self.gate.dropped.copy(), self.gate.refused.copy()
        new_d, new_r = dropped - self._reported[0], refused - self._reported[1]
        if not new_d and not new_r:
            return
        self._reported, self._last_report = (dropped, refused), now

        def part(c: collections.Counter, what: str) -> str:
            n = sum(c.values())
            why = ", ".join(f"{k} {v}" for k, v in c.most_common())
            return f"{what} {n} ({why})"

        parts = [part(new_d, "dropped messages:")] if new_d else []
        parts += [part(new_r, "refused requests:")] if new_r else []
        text = (f"web view: {'; '.join(parts)}; {sum(dropped.values())} dropped and "
                f"{sum(refused.values())} refused so far")
        try:
            if self.on_drop is not None:
                self.on_drop(text)
            else:
                print(text, file=sys.stderr, flush=True)
        except Exception:  # noqa: BLE001 (the flight may be closing)
            pass

    # -- scene -----------------------------------------------------------------------------

    def _build_scene(self) -> None:
        sc = self.server.scene
        sc.set_up_direction("+z")
        # light enough for a laptop without a GPU (software WebGL): the environment map's
        # prefiltering froze such a page for 5-20 s after it loaded, and shadows tripled
        # the cost of every frame
        sc.configure_environment_map(None)
        sc.configure_default_lights(enabled=True, cast_shadow=False)
        lo = np.asarray(self.setup.geofence_lo, float)
        hi = np.asarray(self.setup.geofence_hi, float)
        size = hi - lo
        mid = (lo + hi) / 2
        self.server.initial_camera.position = (mid[0] - 0.2 * size[0], mid[1] - 0.75 * size[1],
                                               hi[2] + 0.25 * max(size[0], size[1]))
        self.server.initial_camera.look_at = (mid[0] + 0.15 * size[0], mid[1], 2.0)
        sc.add_grid("/ground", width=float(size[0]), height=float(size[1]), plane="xy",
                    cell_size=1.0, section_size=5.0, position=(mid[0], mid[1], 0.0))
        sc.add_line_segments("/geofence", scene.box_edges(lo, hi), (200, 60, 60),
                             thickness=2.0, thickness_units="screen")
        verts, faces = scene.quadrotor()
        self._frames, self._bodies, self._labelh = {}, {}, {}
        for name in self._names:
            colour = scene.TARGET_COLOUR if name == self.setup.target else scene.IDLE_COLOUR
            self._frames[name] = sc.add_frame(f"/vehicles/{name}", show_axes=False,
                                              visible=False)
            self._bodies[name] = sc.add_mesh_simple(f"/vehicles/{name}/body", verts, faces,
                                                    color=colour, flat_shading=True, scale=2.0)
            self._labelh[name] = sc.add_label(f"/vehicles/{name}/label", name,
                                              position=(0.0, 0.0, 0.35))
            self._colours[name] = colour
        empty = np.zeros((0, 2, 3))
        self._trail_h = sc.add_line_segments("/trails", empty, (0, 0, 0), thickness=2.0,
                                             thickness_units="screen")
        self._assign_h = sc.add_line_segments("/assigned", empty, (40, 40, 40), thickness=1.5,
                                              thickness_units="screen")
        self._pipe = sc.add_frame("/pipeline", show_axes=False, visible=False)
        self._points_h = sc.add_point_cloud("/capture_points", np.zeros((0, 3)),
                                            (20, 20, 200), point_size=0.12,
                                            point_shape="diamond")
        self._pred_h = sc.add_point_cloud("/predicted", np.zeros((0, 3)), (255, 0, 200),
                                          point_size=0.15, point_shape="circle")
        self._own_h = self._own_trail_h = None
        if getattr(self.timeline, "px4", None):  # a replay with the vehicles' own logs
            self._own_h = sc.add_point_cloud("/px4_estimate", np.zeros((0, 3)), OWN_COLOUR,
                                             point_size=0.14, point_shape="square")
            self._own_trail_h = sc.add_line_segments("/px4_trails", empty, OWN_COLOUR,
                                                     thickness=1.0, thickness_units="screen")
        self._set_ring(self.setup.r_l, self.setup.r_x)

    def _set_ring(self, r_l: float, r_x: float) -> None:
        """(Re)make the torus and its centreline for new radii, under /pipeline."""
        sc = self.server.scene
        verts, faces = scene.torus(r_l, r_x)
        sc.add_mesh_simple("/pipeline/torus", verts, faces, color=(60, 160, 255), opacity=0.25,
                           side="double", cast_shadow=False, receive_shadow=False)
        sc.add_line_segments("/pipeline/centreline", scene.circle(r_l), (20, 90, 200),
                             thickness=2.0, thickness_units="screen")
        self._ring = (r_l, r_x)

    # -- panel: shared, read-only ----------------------------------------------------------

    def _build_panel(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large")
        with gui.add_folder("Mission", order=ORDER["Mission"]):
            self._mission_h = gui.add_html("")
        with gui.add_folder("Vehicles", order=ORDER["Vehicles"]):
            self._vehicles_h = gui.add_html("")
        with gui.add_folder("Status", order=ORDER["Status"]):
            if self.timeline is not None:
                self._time_h = gui.add_html("")
            self._status_h = gui.add_html("")
        with gui.add_folder("Distance to target", order=ORDER["Distance to target"]):
            n = len(self.setup.captures)
            palette = ("#1e8cff", "#ff8c00", "#9b30ff", "#00a0a0", "#c04040", "#808000")
            series = [{"label": "t (s)"}]
            series += [{"label": c, "stroke": palette[i % len(palette)], "width": 1.5}
                       for i, c in enumerate(self.setup.captures)]
            series += [{"label": "r_l - r_x", "stroke": "#14b43c", "width": 1},
                       {"label": "r_l + r_x", "stroke": "#14b43c", "width": 1}]
            z = np.zeros(2)
            self._plot_h = gui.add_uplot(
                tuple([np.array([0.0, 1.0])] + [z] * (n + 2)), tuple(series),
                bands=({"series": (n + 2, n + 1), "fill": "rgba(20,180,60,0.15)"},),
                scales={"x": {"time": False}}, aspect=1.4)

    # -- panel: per client -----------------------------------------------------------------

    def _on_client(self, client, session: vg.Session | None) -> None:
        """A client connected (viser's event loop): its controls, if it holds the token."""
        if self.timeline is None and self.control is None:
            return
        folder = "Timeline" if self.timeline is not None else "Controls"
        gui = client.gui
        if session is None or not session.authorised:
            with gui.add_folder(folder, order=ORDER[folder]):
                gui.add_markdown(READ_ONLY.format(
                    what="timeline" if self.timeline is not None else "controls"))
            return
        panel = _ClientPanel(session, client)
        if self.timeline is not None:
            self._build_timeline(gui, panel)
        else:
            self._build_controls(gui, panel)
        with self._clients_lock:
            self._clients[client.client_id] = panel

    def _on_client_gone(self, client) -> None:
        with self._clients_lock:
            self._clients.pop(client.client_id, None)

    def _panels(self) -> list[_ClientPanel]:
        with self._clients_lock:
            return list(self._clients.values())

    def _may(self, event, timeline: bool = False) -> bool:
        """Defence in depth, in every callback: the gate let the message through, and it
        comes from an authorised client (a value the server set has no client)."""
        return ((timeline or self.controls_enabled) and event.client_id is not None
                and self.gate.authorised(event.client_id))

    def _build_timeline(self, gui, panel: _ClientPanel) -> None:
        """Replay: play / pause, speed and a time slider where the live view has controls."""
        r, allow = self.timeline, self.gate.allow
        with gui.add_folder("Timeline", order=ORDER["Timeline"]):
            panel.play_h = allow(panel.session, gui.add_button("pause" if r.playing else "play"),
                                 vg.button)
            panel.play_h.on_click(lambda e: self._may(e, True) and self._toggle_play())
            panel.speed_h = allow(panel.session, gui.add_dropdown(
                "speed", SPEEDS, initial_value=_speed_str(r.speed)), vg.choice(SPEEDS))
            panel.speed_h.on_update(lambda e: self._may(e, True) and self._set_speed(e))
            step = max(r.dt, round(r.duration / 2000, 2))
            lo, hi = round(r.t0, 2), round(r.t1, 2)
            panel.slider_h = allow(panel.session, gui.add_slider(
                "t (s)", min=lo, max=hi, step=step, initial_value=min(max(
                    round(r.cursor, 2), lo), hi)), vg.number(lo - step, hi + step))
            panel.slider_h.on_update(lambda e: self._may(e, True) and self._scrub(e))

    def _toggle_play(self) -> None:
        r = self.timeline
        if not r.playing and r.cursor >= r.t1:
            r.seek(r.t0)
        r.playing = not r.playing

    def _set_speed(self, event) -> None:
        self.timeline.speed = float(event.target.value)

    def _scrub(self, event) -> None:
        value = float(event.target.value)
        self.loop.call_soon_threadsafe(self.timeline.seek, value)  # where the redraw runs

    def _update_timeline(self) -> None:
        r = self.timeline
        value = round(r.cursor, 2)
        label = "pause" if r.playing else "play"
        speed = _speed_str(r.speed)
        for p in self._panels():  # a value the server sets reaches the callbacks without a
            if abs(p.slider_h.value - value) >= 0.005:  # client: _may() ignores it
                p.slider_h.value = value
            if p.play_h.label != label:
                p.play_h.label = label
            if p.speed_h.value != speed:
                p.speed_h.value = speed
        self._set_html("time", self._time_h,
                       f'<p class="replay-time">t = {r.cursor:.2f} s of {r.t1:.2f} s '
                       f"&middot; x{r.speed:g} &middot; "
                       f'{"playing" if r.playing else "paused"}</p>')

    def _build_controls(self, gui, panel: _ClientPanel) -> None:
        disabled = not self.controls_enabled
        allow = self.gate.allow
        with gui.add_folder("Controls", order=ORDER["Controls"]):
            if self.controls_enabled:
                gui.add_markdown("*start*: take-off once the pre-flight checks pass (`swarmcap "
                                 "sim` starts by itself); *resume*: offboard again after a hold.")
            else:
                gui.add_markdown(f"**Controls disabled**: the view is bound to `{self.host}`; "
                                 "restart with `--allow-remote-control` to allow them.")
            for label, method in COMMANDS:
                b = allow(panel.session, gui.add_button(label, disabled=disabled), vg.button)
                b.on_click(lambda e, m=method, lab=label: self._command(e, m, lab))
                panel.buttons.append(b)
            kill = allow(panel.session, gui.add_button("kill all", color="red",
                                                       disabled=disabled), vg.button)
            kill.on_click(lambda e: self._ask_kill(e, panel))
            panel.buttons.append(kill)
        with gui.add_folder("Parameters", order=ORDER["Parameters"]):
            for name in EDITABLE:
                h = allow(panel.session, gui.add_number(
                    name, float(self._pipeline.get(name, 0.0)), step=0.05, disabled=disabled),
                    vg.number())
                h.on_update(lambda e, k=name: self._param(e, k, panel))
                panel.inputs[name] = h
            panel.param_h = gui.add_html("")

    def _set_html(self, key: str, handle, content: str) -> None:
        if self._html.get(key) != content:
            self._html[key] = content
            handle.content = content

    def _done(self, label: str) -> Callable:
        def done(f) -> None:
            error = "cancelled" if f.cancelled() else f.exception()
            self._note = f"{label}: {error}" if error else f"done: {label}"
        return done

    def _command(self, event, method: str, label: str) -> None:
        if not self._may(event):
            return
        fut = asyncio.run_coroutine_threadsafe(getattr(self.control, method)(), self.loop)
        self._note = f"sent: {label}"
        fut.add_done_callback(self._done(label))

    def _ask_kill(self, event, panel: _ClientPanel) -> None:
        if not self._may(event) or event.client is None:
            return
        gui = event.client.gui
        with gui.add_modal("Kill all?") as modal:
            gui.add_markdown("Motors stop on **every** vehicle and they **fall**.")
            yes = gui.add_button("KILL ALL: confirm", color="red")
            no = gui.add_button("cancel")
        # one-shot: a double click on confirm kills once
        self.gate.allow(panel.session, yes, vg.button, one_shot=True)
        self.gate.allow(panel.session, no, vg.button, one_shot=True)

        def close() -> None:
            self.gate.forget(panel.session, yes, no)
            modal.close()

        def confirm(e) -> None:
            close()
            if not self._may(e):
                return
            fut = asyncio.run_coroutine_threadsafe(self.control.kill_all(confirm=True),
                                                   self.loop)
            self._note = "sent: KILL ALL"
            fut.add_done_callback(self._done("KILL ALL"))

        yes.on_click(confirm)
        no.on_click(lambda _e: close())

    def _param(self, event, name: str, panel: _ClientPanel) -> None:
        if not self._may(event):
            return
        value = float(event.target.value)
        fut = asyncio.run_coroutine_threadsafe(self.control.set_pipeline(name, value),
                                               self.loop)
        try:
            error = fut.result(timeout=2.0)
        except Exception as e:  # noqa: BLE001 (a timeout: the loop is busy or gone)
            error = f"not applied ({type(e).__name__})"
        if error:
            msg = (f'<p style="color:#c00" class="param-error">refused: '
                   f"{html.escape(str(error))}</p>")
        else:
            self._pipeline[name] = value
            msg = f'<p class="param-ok">{name} = {value:g}: applied</p>'
        panel.param_h.content = msg
        # every client's input shows the value in force (client inputs do not sync)
        current = float(self._pipeline.get(name, 0.0))
        for p in self._panels():
            h = p.inputs.get(name)
            if h is not None and h.value != current:
                h.value = current

    # -- one redraw ------------------------------------------------------------------------

    def update(self) -> None:
        """Redraw from the latest record (or status), as one frame."""
        t0 = time.perf_counter()
        with self.server.atomic():
            self._update_scene()
            self._update_panel()
        self.update_ms.append(1e3 * (time.perf_counter() - t0))
        if len(self.update_ms) > 100_000:
            del self.update_ms[:50_000]

    def _vehicles(self):
        """(mode, vehicle samples) to draw: the latest record's, or the status's."""
        if self._status is not None:
            return self._status
        r = self._record
        return (None, ()) if r is None else (r.mode, r.vehicles)

    def _update_scene(self) -> None:
        r = self._record
        _, vehicles = self._vehicles()
        fresh = r is not None and r.k != self._last_k
        segs, cols = [], []
        for i, v in enumerate(vehicles):
            is_target = v.name == self.setup.target
            p = v.position
            if r is not None and self._status is None:  # the mission's view of it
                p = r.target_position if is_target else r.positions[i]
            ok = bool(np.isfinite(p).all())
            frame = self._frames[v.name]
            if ok != frame.visible:
                frame.visible = ok
            if not ok:
                continue
            frame.position = p
            self._bodies[v.name].wxyz = scene.attitude_enu(v.attitude)
            ph = None if (is_target or r is None) else int(r.out.phase[i])
            colour = (scene.TARGET_COLOUR if is_target else
                      scene.IDLE_COLOUR if ph is None else scene.PHASE_COLOURS[ph])
            if colour != self._colours[v.name]:
                self._colours[v.name] = colour
                self._bodies[v.name].color = colour
            text = v.name if ph is None else f"{v.name} {PHASE_NAMES[ph]}"
            if self._labels.get(v.name) != text:
                self._labels[v.name] = text
                self._labelh[v.name].text = text
            if self.timeline is not None:
                pts = self.timeline.trail(i, self.trail_seconds)
            else:
                trail = self._trails[v.name]
                trail.append(np.array(p, float))
                pts = np.array(trail)
            sg, cl = scene.trail_segments(pts, colour)
            segs.append(sg)
            cols.append(cl)
        if segs:
            self._trail_h.points = np.concatenate(segs).astype(np.float32)
            self._trail_h.colors = np.concatenate(cols)
        if self._own_h is not None and fresh:
            own = self.timeline.own_estimate()
            self._own_h.points = own[np.isfinite(own).all(axis=1)].astype(np.float32)
            lines = [scene.trail_segments(self.timeline.own_trail(j, self.trail_seconds),
                                          OWN_COLOUR)[0] for j in range(len(own))]
            lines = [x for x in lines if len(x)]
            self._own_trail_h.points = (np.concatenate(lines).astype(np.float32) if lines
                                        else np.zeros((0, 2, 3), np.float32))
        if r is None or not fresh:
            return
        self._last_k = r.k
        out = r.out
        if (r.r_l, r.r_x) != self._ring:
            self._set_ring(r.r_l, r.r_x)
        if not self._pipe.visible:
            self._pipe.visible = True
        self._pipe.position = out.centre
        k = int(r.active.sum())
        pts = scene.capture_points(out.centre, r.r_l, k, out.ring_angle)
        self._points_h.points = pts.astype(np.float32)
        pred = out.predicted[r.active & np.isfinite(out.predicted).all(1)]
        self._pred_h.points = pred.astype(np.float32)
        lines = [(r.positions[i], pts[a]) for i, a in enumerate(out.assigned)
                 if r.active[i] and 0 <= a < k]
        self._assign_h.points = (np.array(lines, np.float32) if lines
                                 else np.zeros((0, 2, 3), np.float32))

    def _update_panel(self) -> None:
        r = self._record
        mode, vehicles = self._vehicles()
        tgt = next((v.position for v in vehicles if v.name == self.setup.target), None)
        rows = []
        for i, v in enumerate(vehicles):
            is_target = v.name == self.setup.target
            ph = None if (is_target or r is None) else int(r.out.phase[i])
            d = "" if is_target or tgt is None else f"{np.linalg.norm(v.position - tgt):.1f}"
            phase = "target" if is_target else PHASE_NAMES[ph] if ph is not None else "-"
            # names and modes come from the configuration or a recording: text, not HTML
            name, vmode = html.escape(v.name), html.escape(str(v.mode))
            if math.isfinite(v.age):
                rows.append(
                    f'<tr data-vehicle="{name}"><td>{name}</td>'
                    f'<td>{"yes" if v.connected else "NO"}</td>'
                    f'<td class="mode">{vmode}</td>'
                    f'<td>{"armed" if v.armed else "disarmed"}</td>'
                    f"<td>{v.battery:.0%}</td><td>{v.age:.2f}</td><td>{d}</td>"
                    f"<td>{phase}</td></tr>")
            else:
                rows.append(f'<tr data-vehicle="{name}"><td>{name}</td><td>NO</td>'
                            f'<td class="mode">{vmode}</td>' + "<td>-</td>" * 5 + "</tr>")
        table = ('<table style="font-size:0.8em;width:100%" class="vehicles"><tr><th>name</th>'
                 "<th>link</th><th>mode</th><th>arm</th><th>batt</th><th>age s</th>"
                 "<th>d tgt m</th><th>phase</th></tr>" + "".join(rows) + "</table>")
        self._set_html("vehicles", self._vehicles_h, table)
        if r is None:
            phases = "waiting for the first tick (pre-flight, take-off)"
            t, cap = 0.0, "not captured"
        else:
            phases = " ".join(
                f'<span style="color:{_hex(scene.PHASE_COLOURS[int(p)])}">{html.escape(c)}: '
                f"{PHASE_NAMES[int(p)]}</span>" for c, p in zip(r.captures, r.out.phase,
                                                                strict=True))
            t = r.t
            cap = (f"<b>captured</b> at {r.out.capture_time:.1f} s" if r.out.captured
                   else "not captured")
        mission = (f'<div class="mission"><p>mode <b class="flight-mode">'
                   f'{html.escape(str(mode or "-"))}</b> '
                   f"&middot; t = {t:.1f} s &middot; {cap}</p><p>{phases}</p></div>")
        self._set_html("mission", self._mission_h, mission)
        events = (self.timeline.events_until() if self.timeline is not None
                  else list(self._events))
        last = "<br>".join(html.escape(f"{e.t:.1f} {e.kind}: {e.text}") for e in events[-4:])
        self._set_html("status", self._status_h,
                       f'<p class="note">{html.escape(self._note)}</p>'
                       f'<p style="font-size:0.75em">{last}</p>')
        if self.timeline is not None:
            self._update_timeline()
        now = time.monotonic()
        if r is not None and now - self._last_plot >= 0.5:
            self._last_plot = now
            if self.timeline is not None:
                t_arr, d = self.timeline.plot_window(self.plot_seconds)
            else:
                self._plot_t.append(r.t)
                self._plot_d.append(np.linalg.norm(r.positions - r.target_position, axis=1))
                t_arr, d = np.array(self._plot_t), np.array(self._plot_d)
            self._plot_h.data = tuple([t_arr] + [d[:, i] for i in range(d.shape[1])]
                                      + [np.full(len(t_arr), r.r_l - r.r_x),
                                         np.full(len(t_arr), r.r_l + r.r_x)])


def _speed_str(speed: float) -> str:
    return min(SPEEDS, key=lambda x: abs(float(x) - speed))
