"""A raw client of the view's websocket, in viser's wire format (viser 1.1): what a script
(or a hostile page) can send without the browser's page. The tests use it to check the
gate; an operator can use it to see what a lab client without the token gets.

Wire format: client to server, one binary frame per message, plain msgpack of
`{"type": "<MessageClassName>", ...fields}`; server to client, one binary frame per
window of messages, `[u64 LE raw size][u64 LE zstd size][zstd(msgpack({"messages": [...],
...}))][binary buffers]`. The subprotocol is `viser-v<version>`; the server counts a
client as connected after its first camera message.

    async with Probe("ws://127.0.0.1:8080/?token=T", origin="http://127.0.0.1:8080") as c:
        await c.wait_for(lambda: "start" in c.gui())
        await c.click(c.gui()["start"])
"""

from __future__ import annotations

import asyncio
import contextlib
import urllib.parse

import msgspec.msgpack
import viser
import websockets.asyncio.client
import zstandard

__all__ = ["CAMERA", "Probe", "decode_frame"]

CAMERA = {"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
          "position": [3.0, 3.0, 3.0], "fov": 1.0, "near": 0.01, "far": 1000.0,
          "image_height": 600, "image_width": 800, "look_at": [0.0, 0.0, 0.0],
          "up_direction": [0.0, 0.0, 1.0]}


def decode_frame(frame: bytes) -> list[dict]:
    """The messages of one server frame."""
    n_inner = int.from_bytes(frame[0:8], "little")
    n_comp = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + n_comp],
                                                    max_output_size=n_inner)
    return msgspec.msgpack.decode(inner)["messages"]


class Probe:
    """One websocket client: `origin` (None: no Origin header), `cookie`, `host` (a Host
    header other than the address connected to)."""

    def __init__(self, uri: str, origin: str | None = None, cookie: str | None = None,
                 host: str | None = None) -> None:
        self.uri, self.origin, self.cookie, self.host = uri, origin, cookie, host
        self.messages: list[dict] = []
        self.ws = None
        self._task: asyncio.Task | None = None

    async def __aenter__(self) -> Probe:
        headers = {"Cookie": self.cookie} if self.cookie else None
        uri, extra = self.uri, {}
        if self.host:
            u = urllib.parse.urlsplit(self.uri)
            extra = {"host": u.hostname, "port": u.port}
            uri = urllib.parse.urlunsplit(u._replace(netloc=self.host))
        self.ws = await websockets.asyncio.client.connect(
            uri, origin=self.origin, additional_headers=headers, **extra,
            subprotocols=[f"viser-v{viser.__version__}"], open_timeout=5, max_size=None)
        self._task = asyncio.create_task(self._reader())
        await self.send(CAMERA)
        return self

    async def __aexit__(self, *exc) -> None:
        self._task.cancel()
        with contextlib.suppress(BaseException):
            await self._task
        await self.ws.close()

    async def _reader(self) -> None:
        async for frame in self.ws:
            if isinstance(frame, bytes):
                self.messages.extend(decode_frame(frame))

    async def send(self, msg) -> None:
        """A message (a dict, msgpacked) or a raw frame (bytes or str)."""
        await self.ws.send(msg if isinstance(msg, bytes | str) else msgspec.msgpack.encode(msg))

    async def click(self, uuid: str) -> None:
        await self.update(uuid, value=True)

    async def update(self, uuid: str, **updates) -> None:
        await self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates})

    def gui(self) -> dict[str, str]:
        """Label -> id of every GUI element with a label this client was sent."""
        out = {}
        for m in self.messages:
            props = m.get("props")
            if (isinstance(props, dict) and "label" in props and "uuid" in m
                    and m["type"].startswith("Gui") and m["type"].endswith("Message")):
                out[props["label"]] = m["uuid"]
        return out

    def types(self) -> set[str]:
        return {m["type"] for m in self.messages}

    @property
    def open(self) -> bool:
        return self.ws.state.name == "OPEN"

    async def wait_for(self, predicate, timeout: float = 5.0) -> bool:
        for _ in range(int(timeout / 0.05)):
            if predicate():
                return True
            await asyncio.sleep(0.05)
        return bool(predicate())
