"""The web view's gate: who may connect, and which of their messages reach viser.

viser (1.1) has no origin list, no authentication and no request hook, and it acts on any
client's GUI message (it does not even check `disabled`, and an update of a property that
does not exist raises inside it). The gate puts three checks in front of it:

* **A secret per run.** `token` (secrets.token_urlsafe, or `--token`); the view's address
  is `http://127.0.0.1:PORT/?token=T`. The page GET that carries it is answered with an
  HttpOnly, SameSite=Strict cookie named for the port and a redirect (303) to the same
  page without the token, which leaves the address bar and the history; the page's
  websocket (viser's client opens it without the page's query string) then carries the
  secret in the cookie. A websocket is *authorised* when it presents the cookie or
  `?token=T` on its own path.
* **The page's own address only**: a request whose query holds anything but `token` is
  refused (403). viser's page obeys `?websocket=` (it connects to that server, which may
  send it script to run) and `?playbackPath=`; a link to the view must not aim it
  elsewhere. Every response forbids framing by any page (`frame-ancestors 'none'`,
  X-Frame-Options) and connections to any server but the view's (`connect-src`), and
  sends no Referer.
* **Host and Origin**, before the upgrade (403 otherwise): exactly one Host, one of the
  view's own names (127.0.0.1 / localhost / [::1] on a loopback bind: no DNS rebinding;
  any name on 0.0.0.0), and an Origin, when there is one, equal to `http://<Host>` (a web
  page from another site or another local port is refused even with the cookie, which
  browsers do not scope by port). No Origin is a non-browser client: read-only without
  the token. The subprotocol must be viser's own version.
* **Few, slow connections**: at most MAX_CONNECTIONS websockets at once (503 beyond);
  a session sending more than RATE_PER_S frames a second (RATE_BURST at once) has the
  excess dropped undecoded, and is closed after RATE_CLOSE such frames.
* **Every incoming frame** is decoded and checked before viser sees it: a well-formed
  camera message from anyone (viser needs it to register the client); a `GuiUpdateMessage`
  only from an authorised session, only `{"value": v}`, only to a control registered with
  `allow()` for that session, enabled (not disabled, visible, not removed), with `v`
  accepted by the control's validator; one-shot controls (a modal's buttons) pass once.
  Everything else is dropped and counted (`dropped`, by reason), never a traceback, and
  the connection stays open.

The hook: `start_server()` replaces `websockets.asyncio.server.serve` only while the
ViserServer is being constructed (under a lock) and wraps viser's own call (its handler
lives in a `viser.` module): the HTTP/handshake hook, the connection handler (a proxy
whose `recv()` filters) and a 64 KiB message limit (a frame over MAX_FRAME, 16 KiB, is
dropped before it is decoded: decoding holds the GIL the flight loop needs). If viser
stops calling `serve` that way the gate is not installed and `start_server()` raises: it
fails closed. Sessions are
linked to viser's client ids through a ContextVar that viser's async connect callback
inherits; a client that cannot be linked is treated as unauthorised. Tested against viser
1.1.1 and websockets 16 (tests/test_web_security.py is the canary for an upgrade).

Long because the hook, the handshake checks and the frame filter are one mechanism that
shares the sessions; each is a section.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import contextvars
import dataclasses
import functools
import hashlib
import hmac
import http
import http.cookies
import io
import ipaddress
import math
import secrets
import threading
import time
import urllib.parse
from collections.abc import Callable
from typing import Any

import msgspec.msgpack
import viser
import websockets.asyncio.server as _ws_server
import websockets.exceptions
from viser.infra import _messages as _viser_messages

__all__ = ["Session", "ViewGate", "button", "choice", "number"]

_SERVE_PATCH_LOCK = threading.Lock()
_SESSION: contextvars.ContextVar[Session | None] = contextvars.ContextVar(
    "swarmcap_view_session", default=None)
_LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
WILDCARD = ("0.0.0.0", "::", "")
_CAMERA_FIELDS = {"wxyz": 4, "position": 3, "fov": 0, "near": 0, "far": 0,
                  "image_height": 0, "image_width": 0, "look_at": 3, "up_direction": 3}


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def number(lo: float | None = None, hi: float | None = None) -> Callable[[Any], bool]:
    """Validator of a number input's value: finite, not a bool, within [lo, hi]."""
    return lambda v: _is_number(v) and (lo is None or v >= lo) and (hi is None or v <= hi)


def button(v: Any) -> bool:
    """Validator of a button click (the browser sends `{"value": true}`)."""
    return v is True


def choice(options) -> Callable[[Any], bool]:
    """Validator of a dropdown's value: one of `options`."""
    options = tuple(options)
    return lambda v: isinstance(v, str) and v in options


MAX_FRAME = 16 << 10  # bytes: a browser's camera or GUI message is well under 1 KiB
# A browser sends a camera or GUI message per animation frame while dragging (~60/s): more
# than RATE_PER_S (RATE_BURST at once) is dropped undecoded, and a connection that keeps
# it up for RATE_CLOSE frames is closed. At most MAX_CONNECTIONS at once (viser encodes
# the scene for each).
RATE_PER_S, RATE_BURST, RATE_CLOSE = 120.0, 240, 2000
MAX_CONNECTIONS = 32


@dataclasses.dataclass
class _Control:
    handle: Any  # a viser GUI input handle
    validate: Callable[[Any], bool]
    one_shot: bool = False  # accepted at most once (a modal's confirm)

    def enabled(self) -> bool:
        h = self.handle
        return not h._impl.removed and not h.disabled and bool(h.visible)


@dataclasses.dataclass
class Session:
    """One websocket connection, as the gate saw its handshake."""

    n: int
    authorised: bool
    origin: str | None
    peer: Any
    client_id: int | None = None
    controls: dict[str, _Control] = dataclasses.field(default_factory=dict)
    dropped: int = 0
    closed: bool = False
    budget: float = float(RATE_BURST)  # frames it may send now (a token bucket)
    t_budget: float = dataclasses.field(default_factory=time.monotonic)
    over_rate: int = 0  # frames dropped for the rate


@contextlib.contextmanager
def _quiet_viser():
    """viser prints through rich's global console, to stdout (its banner, with the address
    but not the token, and "Server stopped"): stdout is the summary's with --json."""
    import rich
    from rich.console import Console

    console = rich.get_console()
    rich._console = Console(file=io.StringIO())
    try:
        yield
    finally:
        rich._console = console


def _uuid(handle) -> str:
    return handle._impl.uuid  # viser's id of the element on the wire (private, stable)



class ViewGate:
    """The checks in front of one viser server (see the module doc)."""

    def __init__(self, bind_host: str, token: str | None = None, *,
                 allow_missing_origin: bool = True, max_message_size: int = 1 << 16) -> None:
        self.bind_host = bind_host
        self.token = token or secrets.token_urlsafe(32)
        # the cookie carries a digest of the token: always cookie-safe, whatever --token is
        self._cookie_value = hashlib.sha256(b"swarmcap-view:" + self.token.encode()).hexdigest()
        self.allow_missing_origin = allow_missing_origin
        self.max_message_size = max_message_size
        self.dropped: collections.Counter[str] = collections.Counter()  # frames, by reason
        self.refused: collections.Counter[str] = collections.Counter()  # requests, by reason
        self._lock = threading.Lock()
        self._n = 0
        self._open = 0  # websocket connections open now
        self.max_connections = MAX_CONNECTIONS
        self._sessions: dict[int, Session] = {}  # viser client id -> session
        self._connect_cbs: list[Callable[[Any, Session | None], Any]] = []
        self._installed = False
        self.port: int | None = None

    # -- starting viser behind the gate ---------------------------------------------------

    def start_server(self, **kwargs) -> viser.ViserServer:
        """`viser.ViserServer(host=bind_host, **kwargs)` with the gate installed (its
        banner, which shows the address without the token, is not printed)."""
        with _SERVE_PATCH_LOCK, _quiet_viser():
            original = _ws_server.serve

            def serve(handler, *args, **kw):
                if getattr(handler, "__module__", "").startswith("viser."):
                    self._installed = True
                    handler = self._wrap_handler(handler)
                    kw["process_request"] = self._wrap_process_request(kw.get("process_request"))
                    kw["max_size"] = self.max_message_size  # viser's 50 MiB: renders, uploads
                return original(handler, *args, **kw)

            _ws_server.serve = serve
            try:
                server = viser.ViserServer(host=self.bind_host, **kwargs)
            finally:
                _ws_server.serve = original
        if not self._installed:
            server.stop()
            raise RuntimeError("viser no longer starts its server with websockets.asyncio."
                               "server.serve(): the web view's gate is not installed")
        self.port = server.get_port()
        server.on_client_connect(self._on_connect)  # async: it sees the session's ContextVar
        server.on_client_disconnect(self._on_disconnect)
        return server

    @staticmethod
    def stop_server(server: viser.ViserServer) -> None:
        """`server.stop()` without viser's "Server stopped" line on stdout."""
        with _SERVE_PATCH_LOCK, _quiet_viser():
            server.stop()

    def url(self, host: str | None = None) -> str:
        """The address to open: it carries the token."""
        host = host or ("127.0.0.1" if self.bind_host in WILDCARD else self.bind_host)
        if ":" in host and not host.startswith("["):
            host = f"[{host}]"
        return f"http://{host}:{self.port}/?token={urllib.parse.quote(self.token, safe='')}"

    @property
    def cookie_name(self) -> str:
        return f"swarmcap-view-{self.port}"  # browsers do not scope cookies by port

    # -- the handshake --------------------------------------------------------------------

    def _refuse(self, connection, reason: str, status=http.HTTPStatus.FORBIDDEN):
        with self._lock:
            self.refused[reason] += 1
        return connection.respond(status, f"refused: {reason}\n")

    def _own_hosts(self, port: int) -> set[str] | None:
        """The Host header values the view answers to; None: any (a wildcard bind)."""
        if self.bind_host in WILDCARD:
            return None
        h = self.bind_host
        try:
            loopback = ipaddress.ip_address(h.strip("[]")).is_loopback
        except ValueError:
            loopback = h == "localhost"
        names = set(_LOOPBACK_NAMES) if loopback else set()
        names.add(f"[{h}]" if ":" in h and not h.startswith("[") else h)
        out = {f"{n}:{port}" for n in names}
        if port == 80:
            out |= names  # a browser leaves the default port out of Host and Origin
        return out

    def _token_ok(self, request) -> bool:
        query = urllib.parse.parse_qs(urllib.parse.urlsplit(request.path).query)
        want = self.token.encode()
        if any(hmac.compare_digest(t.encode(), want) for t in query.get("token", [])):
            return True
        want = self._cookie_value.encode()
        for header in request.headers.get_all("Cookie"):
            jar = http.cookies.SimpleCookie()
            with contextlib.suppress(http.cookies.CookieError):
                jar.load(header)
            m = jar.get(self.cookie_name)
            if m is not None and hmac.compare_digest(m.value.encode(), want):
                return True
        return False

    def _wrap_process_request(self, inner):
        protocol = f"viser-v{viser.__version__}"

        def process_request(connection, request):
            try:
                hosts = request.headers.get_all("Host")
                own = self._own_hosts(connection.local_address[1])
                if len(hosts) != 1 or (own is not None and hosts[0].lower() not in own):
                    return self._refuse(connection, "host")
                # viser's page obeys its address: ?websocket= connects it to any server
                # (which may send it script to run) and ?playbackPath= loads any file of
                # messages. A link to our own address must not do that: only ?token=.
                query = urllib.parse.parse_qs(urllib.parse.urlsplit(request.path).query,
                                              keep_blank_values=True)
                if set(query) - {"token"}:
                    return self._refuse(connection, "query")
                if "websocket" in request.headers.get("Upgrade", "").lower():
                    with self._lock:
                        full = self._open >= self.max_connections
                    if full:
                        return self._refuse(connection, "too many connections",
                                            http.HTTPStatus.SERVICE_UNAVAILABLE)
                    origins = request.headers.get_all("Origin")
                    if len(origins) > 1 or (not origins and not self.allow_missing_origin):
                        return self._refuse(connection, "origin")
                    # a page's origin is the scheme and the authority it was loaded from;
                    # the Host check pinned that authority to the view's own names
                    if origins and origins[0].lower() != f"http://{hosts[0].lower()}":
                        return self._refuse(connection, "origin")
                    offered = ",".join(request.headers.get_all("Sec-WebSocket-Protocol"))
                    if protocol not in (p.strip() for p in offered.split(",")):
                        return self._refuse(connection, "subprotocol")  # viser prints these
                    connection._swarmcap_authorised = self._token_ok(request)
                    return inner(connection, request) if inner is not None else None
                response = inner(connection, request) if inner is not None else None
                authorised = response is not None and response.status_code == 200 \
                    and self._token_ok(request)
                if authorised and "token" in query:
                    # off the address bar and the history: the cookie carries it from here
                    response = connection.respond(http.HTTPStatus.SEE_OTHER, "")
                    path = urllib.parse.urlsplit(request.path).path
                    response.headers["Location"] = "/" + path.lstrip("/\\")  # this host
                if response is not None:
                    # the page talks to its own server only, is framed by no other page
                    # (cookies are not scoped by port) and sends no Referer with the token
                    host = hosts[0]
                    response.headers["Content-Security-Policy"] = (
                        f"connect-src 'self' ws://{host} blob: data:; frame-ancestors 'none'")
                    response.headers["X-Frame-Options"] = "DENY"
                    response.headers["Referrer-Policy"] = "no-referrer"
                    response.headers["X-Content-Type-Options"] = "nosniff"
                if authorised:
                    response.headers["Set-Cookie"] = (f"{self.cookie_name}={self._cookie_value}; "
                                                      "Path=/; HttpOnly; SameSite=Strict")
                    response.headers["Cache-Control"] = "no-store"
                return response
            except Exception as e:  # noqa: BLE001 (never a traceback from a request)
                return self._refuse(connection, f"bad request ({type(e).__name__})",
                                    http.HTTPStatus.BAD_REQUEST)

        return process_request

    # -- the connection -------------------------------------------------------------------

    def _wrap_handler(self, inner):
        async def handler(connection) -> None:
            with self._lock:
                self._n += 1
                self._open += 1
                n = self._n
            session = Session(n, bool(getattr(connection, "_swarmcap_authorised", False)),
                              connection.request.headers.get("Origin"),
                              connection.remote_address)
            _SESSION.set(session)  # this task's context, copied into viser's child tasks
            try:
                await inner(_FilteredConnection(connection, self, session))
            finally:
                session.closed = True
                with self._lock:
                    self._open -= 1

        return handler

    async def _on_connect(self, client) -> None:
        session = _SESSION.get()
        if session is not None and session.client_id is None and not session.closed:
            session.client_id = client.client_id
            with self._lock:
                self._sessions[client.client_id] = session
        else:
            session = None  # which connection this is cannot be told: unauthorised
        for cb in self._connect_cbs:
            r = cb(client, session)
            if asyncio.iscoroutine(r):
                await r

    async def _on_disconnect(self, client) -> None:
        with self._lock:
            s = self._sessions.pop(client.client_id, None)
            if s is not None:
                s.controls.clear()

    def on_client_connect(self, cb: Callable[[Any, Session | None], Any]) -> None:
        """`cb(client, session)` once the gate linked the client to its connection (in
        viser's event loop); `session` None or not `authorised`: give it no control."""
        self._connect_cbs.append(cb)

    # -- controls -------------------------------------------------------------------------

    def authorised(self, client_id: int | None) -> bool:
        with self._lock:
            s = self._sessions.get(client_id)
        return s is not None and s.authorised and not s.closed

    def allow(self, session: Session, handle, validate: Callable[[Any], bool],
              one_shot: bool = False):
        """Let `session` (authorised) send values to `handle`; returns the handle."""
        if not session.authorised:
            raise PermissionError("controls are for an authorised session only")
        with self._lock:
            session.controls[_uuid(handle)] = _Control(handle, validate, one_shot)
        return handle

    def forget(self, session: Session, *handles) -> None:
        with self._lock:
            for h in handles:
                session.controls.pop(_uuid(h), None)

    # -- the filter -----------------------------------------------------------------------

    def _drop(self, session: Session, reason: str) -> None:
        with self._lock:
            self.dropped[reason] += 1
            session.dropped += 1

    def _check(self, session: Session, raw) -> str | None:
        """None: pass the frame on to viser; else why it is dropped."""
        now = time.monotonic()
        session.budget = min(RATE_BURST, session.budget + (now - session.t_budget) * RATE_PER_S)
        session.t_budget = now
        if session.budget < 1.0:
            session.over_rate += 1
            return "rate"
        session.budget -= 1.0
        if not isinstance(raw, bytes | bytearray):
            return "text frame"
        if len(raw) > MAX_FRAME:  # not decoded: a big frame would hold the GIL for long
            return "too long"
        try:
            msg = msgspec.msgpack.decode(raw)
        except Exception:  # noqa: BLE001
            return "malformed"
        if not isinstance(msg, dict):
            return "malformed"
        kind = msg.get("type")
        if kind == "ViewerCameraMessage":
            return None if _camera_ok(msg) else "bad camera"
        if kind == "GuiUpdateMessage":
            return self._gui_update(session, msg)
        known = isinstance(kind, str) and kind in _message_types()
        return f"type {kind}" if known else "unknown type"  # a bounded set of reasons

    def _gui_update(self, session: Session, msg: dict) -> str | None:
        if not session.authorised:
            return "unauthorised"
        if set(msg) != {"type", "uuid", "updates"}:
            return "bad message"
        uuid, updates = msg["uuid"], msg["updates"]
        if not isinstance(uuid, str) or not isinstance(updates, dict):
            return "bad message"
        with self._lock:
            control = session.controls.get(uuid)
        if control is None:
            return "unknown control"
        if set(updates) != {"value"}:
            return "bad property"
        if not control.enabled():
            return "disabled"
        try:
            ok = bool(control.validate(updates["value"]))
        except Exception:  # noqa: BLE001
            ok = False
        if not ok:
            return "bad value"
        if control.one_shot:
            with self._lock:
                if session.controls.pop(uuid, None) is None:
                    return "used"
        return None

    def counts(self) -> tuple[int, int]:
        """(frames dropped, requests refused) so far."""
        with self._lock:
            return sum(self.dropped.values()), sum(self.refused.values())

    def stats(self) -> dict[str, Any]:
        with self._lock:
            return {"dropped": dict(self.dropped), "dropped_total": sum(self.dropped.values()),
                    "refused": dict(self.refused), "refused_total": sum(self.refused.values()),
                    "sessions": {cid: {"authorised": s.authorised, "dropped": s.dropped,
                                       "controls": len(s.controls)}
                                 for cid, s in self._sessions.items()}}


@functools.cache
def _message_types() -> frozenset[str]:
    """The names of viser's messages (the only `type`s a reason may name)."""
    return frozenset(_viser_messages.Message._subclass_from_type_string())


def _camera_ok(msg: dict) -> bool:
    if set(msg) != set(_CAMERA_FIELDS) | {"type"}:
        return False
    for k, n in _CAMERA_FIELDS.items():
        v = msg[k]
        if n == 0:
            if not _is_number(v):
                return False
        elif not (isinstance(v, list) and len(v) == n and all(map(_is_number, v))):
            return False
    return True


class _FilteredConnection:
    """The connection viser's handler is given: the real one, except that incoming frames
    pass the gate's check first (viser reads them with `recv()`)."""

    def __init__(self, connection, gate: ViewGate, session: Session) -> None:
        self._connection, self._gate, self._session = connection, gate, session

    def __getattr__(self, name):
        return getattr(self._connection, name)

    async def recv(self, *args, **kwargs):
        while True:
            raw = await self._connection.recv(*args, **kwargs)
            reason = self._gate._check(self._session, raw)
            if reason is None:
                return raw
            self._gate._drop(self._session, reason)
            if self._session.over_rate >= RATE_CLOSE:
                await self._connection.close(1008, "too many messages")
            await asyncio.sleep(0)  # a flood of dropped frames must not starve the loop

    def __aiter__(self):
        return self._iterate()

    async def _iterate(self):
        try:
            while True:
                yield await self.recv()
        except websockets.exceptions.ConnectionClosedOK:
            return

    def recv_streaming(self, *args, **kwargs):
        raise NotImplementedError("the view's gate does not pass fragmented reads")
