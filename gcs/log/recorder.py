"""The flight's recorder: an observer that hands every tick record, event and mocap frame
to a process of its own, which writes the MCAP file (gcs.log.writer.McapWriter).

Why a process: encoding a tick of 8 + 1 vehicles takes milliseconds of Python, and in the
flight's interpreter that time was held under the GIL the control loop and MAVSDK's
callbacks need (at 8 + 1 real PX4 the loop fell behind). Here a tick is pickled (a few
hundred microseconds) onto a pipe that is never waited on. The process finishes the file
when the flight's end of the pipe closes, even if the flight was killed: a flight killed
with SIGKILL leaves a whole file, up to its last tick.
"""

from __future__ import annotations

import contextlib
import fcntl
import io
import math
import multiprocessing
import os
import pickle
import select
import signal
import struct
import threading
import time
import weakref
from pathlib import Path

import numpy as np

from gcs.flight.tick import Event, Observer, TickRecord
from gcs.log.writer import McapWriter

__all__ = ["Recorder"]

F_SETPIPE_SZ = 1031  # fcntl: a pipe's buffer (Linux)
NICE = 10  # the writer's niceness: it may fall behind (PENDING_MAX) on a busy machine
PENDING_MAX = 64 * 1024 * 1024  # bytes queued for a writer that falls behind, then dropped
_LEN = struct.Struct("<I")


class Recorder(Observer):
    """Records one flight of configuration `cfg` to `path`; `on_tick`, `on_event` and
    `mocap` only hand the item over; `close()` finishes the file and returns the stats.

    The file is written by a process of its own (McapWriter in `_serve`): encoding a
    tick of 8 + 1 vehicles takes milliseconds of Python, and in the flight's interpreter
    that time was held under the GIL the control loop and MAVSDK's callbacks need (at
    8 + 1 real PX4 the loop fell behind). Here a tick is pickled (a few hundred
    microseconds) and written to a pipe that is never waited on: what the pipe cannot
    take waits in a buffer (up to PENDING_MAX, then dropped and counted). The process
    ignores SIGINT and SIGTERM (the flight decides how it ends) and finishes the file
    when the flight's end of the pipe closes, even if the flight was killed."""

    def __init__(self, path: str | Path, cfg, config_text: str | None = None,
                 command: str = "", flush_every: float = 1.0, scene_rate: float = 10.0,
                 chunk_size: int = 512 * 1024, log=None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.touch()  # an OSError here, in the flight, names the path
        self.log = log
        self.tick_seconds: list[float] = []  # time each on_tick took in the control loop
        self.dropped = 0
        self.error: str | None = None
        self._lock = threading.Lock()  # the loop's items and the mocap thread's frames
        self._pending = bytearray()
        ctx = multiprocessing.get_context("spawn")
        self._out, child_out = ctx.Pipe(duplex=False)  # stats back at the end
        read, self._pipe = ctx.Pipe(duplex=False)
        with contextlib.suppress(OSError):
            fcntl.fcntl(self._pipe.fileno(), F_SETPIPE_SZ, 1 << 20)
        os.set_blocking(self._pipe.fileno(), False)
        self._process = ctx.Process(
            target=_serve, name="swarmcap-recorder", daemon=False,
            args=(str(self.path), cfg, config_text, command, flush_every, scene_rate,
                  chunk_size, time.monotonic(), time.time_ns(), read, child_out))
        self._process.start()
        read.close()
        child_out.close()
        # at exit, before multiprocessing joins its children: the writer ends on EOF
        weakref.finalize(self, _close_quietly, self._pipe)

    def on_tick(self, record: TickRecord) -> None:
        t0 = time.perf_counter()
        self._send(("tick", record))
        self.tick_seconds.append(time.perf_counter() - t0)

    def on_event(self, event: Event) -> None:
        self._send(("event", time.monotonic(), event))

    def mocap(self, frame_time: float, bodies: dict, raw: dict | None = None,
              rejected=()) -> None:
        """A mocap frame: `raw` {name: (position, quaternion wxyz)} as the source gave every
        body (its axes), `bodies` the same for the mapped ones in the world ENU frame,
        `rejected` the names rejected as outliers (the mocap thread calls this)."""
        self._send(("mocap", frame_time, bodies, raw or {}, tuple(rejected)))

    def metadata(self, name: str, values: dict[str, str]) -> None:
        """A named MCAP metadata record (e.g. "ulogs": each vehicle's PX4 logs, known only
        at the flight's end)."""
        self._send(("metadata", name, dict(values)))

    def _send(self, item) -> None:
        data = _dumps(item)
        with self._lock:
            if self.error is not None:
                self.dropped += 1
                return
            if len(self._pending) > PENDING_MAX:
                self.dropped += 1
            else:
                self._pending += _LEN.pack(len(data)) + data
            self._write()

    def _write(self) -> None:
        """As much of the pending bytes as the pipe takes now (never waits)."""
        try:
            while self._pending:
                n = os.write(self._pipe.fileno(), self._pending)
                del self._pending[:n]
        except BlockingIOError:
            pass
        except OSError as e:  # the writer is gone (a crash, a full disk)
            self.error = f"recording stopped: {e.strerror or e}"
            self._pending.clear()
            if self.log:
                self.log(f"recorder: {self.error}")

    def close(self) -> dict:
        """Write what is queued, finish the file (summary, footer); returns the stats."""
        with self._lock:
            if self._pending and self.error is None:
                os.set_blocking(self._pipe.fileno(), True)
                self._write()
            self._pipe.close()
        messages, error = 0, None
        if self._out.poll(60):
            with contextlib.suppress(EOFError, OSError):
                messages, error = self._out.recv()
        self._process.join(10)
        self.error = self.error or error
        cost = np.array(self.tick_seconds or [math.nan]) * 1e3
        return {"path": str(self.path), "messages": messages,
                "tick_cost_p50_ms": float(np.median(cost)),
                "tick_cost_p99_ms": float(np.percentile(cost, 99)),
                "bytes": self.path.stat().st_size if self.path.exists() else 0,
                "error": self.error, "dropped": self.dropped}


def _array(data: bytes, dtype: str, shape: tuple) -> np.ndarray:
    out = np.frombuffer(data, dtype).reshape(shape)
    out.flags.writeable = False  # a record's arrays are read-only (gcs.flight.tick)
    return out


class _Pickler(pickle.Pickler):
    """numpy arrays as their bytes (half the time of numpy's own reduction, which was
    most of a tick's pickling), numpy scalars as floats."""

    def reducer_override(self, obj):
        kind = type(obj)
        if kind is np.ndarray:
            return _array, (obj.tobytes(), obj.dtype.str, obj.shape)
        if kind is np.float64:
            return float, (float(obj),)
        return NotImplemented


def _dumps(item) -> bytes:
    f = io.BytesIO()
    _Pickler(f, pickle.HIGHEST_PROTOCOL).dump(item)
    return f.getvalue()


def _close_quietly(conn) -> None:
    with contextlib.suppress(OSError):
        conn.close()


def _serve(path, cfg, config_text, command, flush_every, scene_rate, chunk_size, mono0,
           wall0, read, out) -> None:
    """The recorder process: items from the pipe into the file until the pipe ends."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    with contextlib.suppress(OSError):  # deferrable work: the flight's processes first
        os.nice(NICE)
    error, w = None, None
    try:
        w = McapWriter(path, cfg, config_text, command, scene_rate, chunk_size, mono0, wall0)
        fd = read.fileno()
        buf = bytearray()
        last_flush = time.monotonic()
        while True:
            ready = select.select([fd], [], [], flush_every / 2)[0]
            if ready:
                chunk = os.read(fd, 1 << 20)
                if not chunk:
                    break
                buf += chunk
                at = 0
                while len(buf) - at >= 4:
                    (n,) = _LEN.unpack_from(buf, at)
                    if len(buf) - at < 4 + n:
                        break
                    w.write(pickle.loads(buf[at + 4:at + 4 + n]))
                    at += 4 + n
                del buf[:at]
            if time.monotonic() - last_flush >= flush_every:
                w.flush()
                last_flush = time.monotonic()
    except Exception as e:  # noqa: BLE001 (recording must never stop the flight)
        error = f"recording stopped: {e}"
    finally:
        if w is not None:
            with contextlib.suppress(Exception):
                w.finish()
        with contextlib.suppress(OSError):
            out.send((w.messages if w is not None else 0, error))
