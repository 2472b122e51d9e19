"""`aerodisp ground --web HOST:PORT`: the operator's live view in a browser.

One MAVLink receiver (the main thread: GCS HEARTBEAT at 1 Hz, `GroundDecoder` for everything the
payload sends) feeds a `GroundState`; a stdlib ThreadingHTTPServer serves
- `/` the page (ground/static: hand-written HTML/JS/CSS, no external resources: the field laptop
  is offline),
- `/api/state` a JSON snapshot (targets with ~60 s of history, health, events, camera, link),
- `/api/events` Server-Sent Events: each decoded item as it arrives (bounded queue per client; a
  client that cannot keep up or vanished is dropped, never waited for),
- `POST /api/record` {"action": "start"|"stop"}: MAV_CMD_VIDEO_START/STOP_CAPTURE to the payload's
  camera component, answered with the COMMAND_ACK result (or TIMEOUT) as JSON.
Nothing a client sends can stop the receiver: bad requests get a 400 with a one-line error.
"""

from __future__ import annotations

import json
import math
import queue
import sys
import threading
import time
from collections import Counter, deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any, TextIO
from urllib.parse import parse_qs, urlsplit

from aerodisp.ground.decode import CameraSeen, GroundDecoder, NamedValue
from aerodisp.mavlink import mavlink2 as mav2
from aerodisp.messages import Event, Summary, to_dict
from aerodisp.timebase import NS_PER_S, now_ns

HISTORY_S = 60.0
MAX_EVENTS = 200
CLIENT_QUEUE = 512  # items buffered per SSE client before it counts as gone
REPLAY = 256  # recent SSE items kept to replay to a client that reconnects (Last-Event-ID)
KEEPALIVE_S = 5.0  # SSE comment so dead peers show up
SSE_RENEW_S = 15.0  # each SSE response ends after this; see `_events`
SSE_RETRY_MS = 1000
MAX_BODY_BYTES = 4096
GROUND_LINK_STALE_S = 3.0
CAPTURE_POLL_S = 5.0  # ask the camera for CAMERA_CAPTURE_STATUS (recording time) this often
CAPTURE_STATUS_HZ = 1.0  # asked for in VIDEO_START_CAPTURE: recording time while recording
COMMAND_TRIES = 3
COMMAND_TRY_S = 1.5
STATIC = {"/": ("index.html", "text/html; charset=utf-8"),
          "/app.js": ("app.js", "text/javascript; charset=utf-8"),
          "/app.css": ("app.css", "text/css; charset=utf-8")}
RECORD_COMMANDS = {"start": mav2.MAV_CMD_VIDEO_START_CAPTURE, "stop": mav2.MAV_CMD_VIDEO_STOP_CAPTURE}
# Every MAV_RESULT this dialect knows, by code (IN_PROGRESS, COMMAND_INT_ONLY, ... as well).
RESULT_NAMES = {getattr(mav2, n): n.removeprefix("MAV_RESULT_") for n in dir(mav2)
                if n.startswith("MAV_RESULT_") and n != "MAV_RESULT_ENUM_END"}


def parse_host_port(text: str) -> tuple[str, int]:
    """'HOST:PORT' (PORT 0 = any free port); ValueError with a one-line reason otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise ValueError(f"--web {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8080")
    return host.strip("[]"), int(port)


def _s(t_ns: int) -> float:
    return round(t_ns / NS_PER_S, 3)


def _finite(obj: Any) -> Any:
    """JSON-safe: NaN and infinities (a NAMED_VALUE_FLOAT may carry them) become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


# ---------------------------------------------------------------------------------------------- state
class GroundState:
    """What the page shows, built from decoded items; every method is thread-safe."""

    def __init__(self, history_s: float = HISTORY_S) -> None:
        self.history_s = history_s
        self._lock = threading.Lock()
        self._summary: dict[str, Any] | None = None
        self._t_summary_ns: int | None = None
        self._history: dict[str, deque] = {}  # name -> (t_s, x, y, z)
        self._events: deque = deque(maxlen=MAX_EVENTS)
        self._values: dict[str, dict[str, Any]] = {}
        self._camera: tuple[int, int] | None = None
        self._capture: dict[str, Any] | None = None
        self._t_capture_ns: int | None = None
        self._t_rx_ns: int | None = None
        self._rx_messages = 0
        self._record_result: dict[str, Any] | None = None

    @property
    def camera(self) -> tuple[int, int] | None:
        with self._lock:
            return self._camera

    def on_message(self, msg: Any, t_ns: int) -> dict[str, Any] | None:
        """Every received message (link liveness); CAMERA_CAPTURE_STATUS gives the recording time.
        Returns the capture status as published, if this was one."""
        with self._lock:
            self._t_rx_ns = t_ns
            self._rx_messages += 1
            if msg.get_type() != "CAMERA_CAPTURE_STATUS" or self._camera is None:
                return None
            if (msg.get_srcSystem(), msg.get_srcComponent()) != self._camera:
                return None
            self._capture = _finite({"t_s": _s(t_ns), "recording": int(msg.video_status) == 1,
                                     "recording_time_s": int(msg.recording_time_ms) / 1000.0,
                                     "available_mib": float(msg.available_capacity)})
            self._t_capture_ns = t_ns
            return dict(self._capture)

    def apply(self, item: Any, t_ns: int) -> tuple[str, dict[str, Any]] | None:
        """A decoded item -> (SSE event name, JSON payload), or None for items the page ignores."""
        with self._lock:
            if isinstance(item, Summary):
                return "summary", self._apply_summary(item, t_ns)
            if isinstance(item, Event):
                ev = {"t_s": _s(t_ns), "severity": int(item.severity), "source": item.source, "text": item.text}
                self._events.append(ev)
                return "event", ev
            if isinstance(item, NamedValue):
                v = _finite({"t_s": _s(t_ns), "source": item.source, "name": item.name, "value": item.value})
                self._values[item.name] = v
                return "value", v
            if isinstance(item, CameraSeen):
                if self._camera is None:
                    self._camera = (item.system_id, item.component_id)
                return "camera", {"system_id": item.system_id, "component_id": item.component_id}
        return None

    def _apply_summary(self, s: Summary, t_ns: int) -> dict[str, Any]:
        d = _finite(to_dict(s))
        d["t_rx_s"] = _s(t_ns)
        t_s = t_ns / NS_PER_S
        for t in s.targets:
            h = self._history.setdefault(t.name, deque())
            h.append((round(t_s, 3), *t.latest_mm))
            while h and h[0][0] < t_s - self.history_s:
                h.popleft()
        self._summary = d
        self._t_summary_ns = t_ns
        return d

    def set_record_result(self, result: dict[str, Any]) -> None:
        with self._lock:
            self._record_result = dict(result)

    def recording(self, t_ns: int) -> dict[str, Any]:
        """The newest word on recording: the payload's health (2 Hz) or the camera's capture status."""
        with self._lock:
            return self._recording(t_ns)

    def _recording(self, t_ns: int) -> dict[str, Any]:
        health = (self._summary or {}).get("health")
        cap = self._capture
        cap_newer = cap is not None and (health is None or (self._t_capture_ns or 0) >= (self._t_summary_ns or 0))
        if cap_newer:
            recording, source = cap["recording"], "camera"
        elif health is not None:
            recording, source = bool(health["recording"]), "health"
        else:
            return {"recording": None, "recording_time_s": None, "source": None}
        rec_s = None
        if recording and cap is not None and cap["recording"]:  # only the camera knows the segment's age
            rec_s = round(cap["recording_time_s"] + (t_ns - (self._t_capture_ns or t_ns)) / NS_PER_S, 1)
        return {"recording": recording, "recording_time_s": rec_s, "source": source}

    def snapshot(self, t_ns: int, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        with self._lock:
            age_s = None if self._t_rx_ns is None else (t_ns - self._t_rx_ns) / NS_PER_S
            link = "waiting" if age_s is None else ("up" if age_s < GROUND_LINK_STALE_S else "stale")
            cam = self._camera
            return {
                "now_s": _s(t_ns),
                "summary": self._summary,
                "history": {k: list(v) for k, v in self._history.items()},
                "history_s": self.history_s,
                "events": list(self._events),
                "values": dict(self._values),
                "camera": None if cam is None else {"system_id": cam[0], "component_id": cam[1]},
                "capture": self._capture,
                "recording": self._recording(t_ns),
                "record_result": self._record_result,
                "ground_link": {"state": link, "last_rx_age_s": None if age_s is None else round(age_s, 2),
                                "messages": self._rx_messages},
                **(extra or {}),
            }


# ---------------------------------------------------------------------------------------------- SSE hub
class _Client:
    __slots__ = ("q", "dropped")

    def __init__(self) -> None:
        self.q: queue.Queue = queue.Queue(maxsize=CLIENT_QUEUE)
        self.dropped = False


class EventHub:
    """Fan-out to SSE clients; publishing never blocks: a full queue drops that client. Every item
    has an id; the last REPLAY are kept so a client that reconnects (or one that just loaded
    /api/state, which says the id it is current to) gets exactly what it missed."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._clients: set[_Client] = set()
        self._recent: deque[tuple[int, bytes]] = deque(maxlen=REPLAY)
        self._last_id = 0
        self.dropped = 0
        self.closed = False

    @property
    def last_id(self) -> int:
        with self._lock:
            return self._last_id

    def subscribe(self, after_id: int | None = None) -> _Client:
        """A new client; with `after_id`, first everything published since that id, or a `resync`
        item when that is no longer (or never was: a restarted server) in the replay buffer."""
        c = _Client()
        with self._lock:
            if after_id is not None and after_id != self._last_id:
                oldest = self._recent[0][0] if self._recent else self._last_id + 1
                if after_id > self._last_id or after_id < oldest - 1:
                    c.q.put_nowait(f"id: {self._last_id}\nevent: resync\ndata: {{}}\n\n".encode())
                else:
                    for i, frame in self._recent:
                        if i > after_id:
                            c.q.put_nowait(frame)
            self._clients.add(c)
        return c

    def unsubscribe(self, c: _Client) -> None:
        with self._lock:
            self._clients.discard(c)

    def count(self) -> int:
        with self._lock:
            return len(self._clients)

    def publish(self, kind: str, data: dict[str, Any]) -> None:
        body = json.dumps(data, separators=(",", ":"), allow_nan=False)
        with self._lock:
            self._last_id += 1
            frame = f"id: {self._last_id}\nevent: {kind}\ndata: {body}\n\n".encode()
            self._recent.append((self._last_id, frame))
            for c in list(self._clients):
                try:
                    c.q.put_nowait(frame)
                except queue.Full:
                    c.dropped = True
                    self._clients.discard(c)
                    self.dropped += 1

    def close(self) -> None:
        with self._lock:
            self.closed = True
            for c in self._clients:
                try:
                    c.q.put_nowait(None)
                except queue.Full:
                    c.dropped = True


# ---------------------------------------------------------------------------------------------- commands
class CommandClient:
    """COMMAND_LONG out, the matching COMMAND_ACK back (from the reader thread), with retries as
    ground stations do (the camera's start/stop are idempotent, so a retry after a lost ACK is safe)."""

    def __init__(self, conn: Any, send_lock: threading.Lock) -> None:
        self.conn = conn
        self.send_lock = send_lock
        self._cond = threading.Condition()
        self._waiting: tuple[int, int, int] | None = None  # (command, system, component)
        self._result: int | None = None
        self._one_at_a_time = threading.Lock()

    def on_message(self, msg: Any) -> None:
        if msg.get_type() != "COMMAND_ACK":
            return
        with self._cond:
            if self._waiting == (int(msg.command), msg.get_srcSystem(), msg.get_srcComponent()):
                self._result = int(msg.result)
                self._cond.notify_all()

    def send(self, system: int, component: int, command: int, params: tuple[float, ...], confirmation: int = 0) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        with self.send_lock:
            self.conn.mav.command_long_send(system, component, command, confirmation, *p)

    def command(self, system: int, component: int, command: int, params: tuple[float, ...],
                tries: int = COMMAND_TRIES, try_s: float = COMMAND_TRY_S) -> dict[str, Any]:
        t0 = time.monotonic()
        with self._one_at_a_time:
            with self._cond:
                self._waiting, self._result = (command, system, component), None
            try:
                for attempt in range(tries):
                    try:
                        self.send(system, component, command, params, confirmation=attempt)
                    except OSError as e:
                        return {"result": "SEND_FAILED", "error": f"send failed: {e}", "tries": attempt + 1,
                                "elapsed_ms": round((time.monotonic() - t0) * 1000)}
                    t_end = time.monotonic() + try_s
                    with self._cond:
                        while self._result is None and (left := t_end - time.monotonic()) > 0:
                            self._cond.wait(left)
                        if self._result is not None:
                            return {"result": RESULT_NAMES.get(self._result, str(self._result)),
                                    "result_code": self._result, "tries": attempt + 1,
                                    "elapsed_ms": round((time.monotonic() - t0) * 1000)}
                return {"result": "TIMEOUT", "tries": tries, "elapsed_ms": round((time.monotonic() - t0) * 1000)}
            finally:
                with self._cond:
                    self._waiting = None


# ---------------------------------------------------------------------------------------------- HTTP
class _BadRequest(ValueError):
    pass


def _static_files() -> dict[str, bytes]:
    root = resources.files("aerodisp.ground") / "static"
    return {path: (root / name).read_bytes() for path, (name, _ctype) in STATIC.items()}


class _Handler(BaseHTTPRequestHandler):
    server_version = "aerodisp-ground"
    view: WebView  # set on the subclass made per server

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (the base class's name)
        pass  # the terminal shows the payload's stream, not every GET

    def _send(self, status: int, body: bytes, ctype: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, status: int, obj: Any) -> None:
        self._send(status, json.dumps(obj, allow_nan=False).encode(), "application/json")

    def _error(self, status: int, text: str) -> None:
        self._json(status, {"error": text})

    def do_GET(self) -> None:  # noqa: N802 (http.server's naming)
        path = self.path.split("?", 1)[0]
        try:
            if path in STATIC:
                self._send(200, self.view.static[path], STATIC[path][1])
            elif path == "/api/state":
                self._json(200, self.view.snapshot())
            elif path == "/api/events":
                self._events()
            elif path == "/favicon.ico":
                self._send(204, b"", "image/x-icon")
            else:
                self._error(404, f"no such page {path!r}: try /, /api/state, /api/events, POST /api/record")
        except (BrokenPipeError, ConnectionResetError):
            pass
        except Exception as e:  # one bad request must never take the view down
            self._try_error(500, f"GET {path}: {type(e).__name__}: {e}")

    def do_POST(self) -> None:  # noqa: N802
        path = self.path.split("?", 1)[0]
        try:
            if path != "/api/record":
                self._error(404, f"no such endpoint POST {path!r}: only POST /api/record")
                return
            action = self._action()
            result = self.view.record(action)
            status = {"NO_CAMERA": 503, "TIMEOUT": 504, "SEND_FAILED": 502}.get(result["result"], 200)
            self._json(status, result)
        except _BadRequest as e:
            self._error(400, str(e))
        except (BrokenPipeError, ConnectionResetError):
            pass
        except Exception as e:
            self._try_error(500, f"POST {path}: {type(e).__name__}: {e}")

    def _try_error(self, status: int, text: str) -> None:
        try:
            self._error(status, text)
        except OSError:
            pass

    def _action(self) -> str:
        try:
            n = int(self.headers.get("Content-Length", ""))
        except ValueError:
            raise _BadRequest("POST /api/record: missing or bad Content-Length") from None
        if not 0 < n <= MAX_BODY_BYTES:
            raise _BadRequest(f"POST /api/record: body of {n} bytes, expected 1..{MAX_BODY_BYTES}")
        raw = self.rfile.read(n)
        try:
            body = json.loads(raw)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise _BadRequest(f"POST /api/record: bad JSON body: {e}") from None
        if not isinstance(body, dict) or "action" not in body:
            raise _BadRequest('POST /api/record: expected a JSON object {"action": "start"|"stop"}')
        action = body["action"]
        if action not in RECORD_COMMANDS:
            raise _BadRequest(f"POST /api/record: unknown action {action!r}, expected 'start' or 'stop'")
        return action

    def _after_id(self) -> int | None:
        """Where the client is: EventSource's Last-Event-ID on a reconnect, else ?after=ID (the
        `event_id` of the /api/state snapshot the page loaded first)."""
        raw = self.headers.get("Last-Event-ID")
        if raw is None:
            query = parse_qs(urlsplit(self.path).query)
            raw = query.get("after", [None])[0]
        try:
            return None if raw is None else int(raw)
        except ValueError:
            return -1  # nonsense: resync

    def _events(self) -> None:
        """The stream ends after `sse_renew_s` and EventSource reconnects (with Last-Event-ID: nothing
        is lost). A never-ending response is what proxies cut at random, and what stops headless
        browsers that wait for pending fetches (Chromium's --virtual-time-budget) from ever finishing."""
        hub = self.view.hub
        client = hub.subscribe(self._after_id())
        t_end = time.monotonic() + self.view.sse_renew_s
        try:
            self.send_response(200)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(f"retry: {SSE_RETRY_MS}\n\n".encode())
            self.wfile.flush()
            while not hub.closed and not client.dropped and (left := t_end - time.monotonic()) > 0:
                try:
                    frame = client.q.get(timeout=min(KEEPALIVE_S, left))
                except queue.Empty:
                    frame = b": keepalive\n\n"
                if frame is None:
                    break
                self.wfile.write(frame)
                self.wfile.flush()
        except OSError:
            pass  # the browser went away
        finally:
            hub.unsubscribe(client)


# ---------------------------------------------------------------------------------------------- the view
class WebView:
    """Receiver + state + HTTP server around one open pymavlink connection."""

    def __init__(self, conn: Any, out: TextIO | None = None, history_s: float = HISTORY_S,
                 sse_renew_s: float = SSE_RENEW_S) -> None:
        self.conn = conn
        self.sse_renew_s = sse_renew_s
        self.out = out
        self.state = GroundState(history_s)
        self.hub = EventHub()
        self.decoder = GroundDecoder()
        self.send_lock = threading.Lock()
        self._pub_lock = threading.Lock()  # state + hub move together: a snapshot's event_id is exact
        self.commands = CommandClient(conn, self.send_lock)
        self.static = _static_files()
        self.httpd: ThreadingHTTPServer | None = None
        self._http_thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.errors: Counter[str] = Counter()  # messages the view failed on (never expected)

    # --------------------------------------------------------------- HTTP side
    def start_http(self, host: str, port: int) -> str:
        handler = type("Handler", (_Handler,), {"view": self})
        self.httpd = ThreadingHTTPServer((host, port), handler)
        self.httpd.daemon_threads = True
        self._http_thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.2},
                                             name="ground-web", daemon=True)
        self._http_thread.start()
        h, p = self.httpd.server_address[:2]
        return f"http://{h}:{p}/"

    def snapshot(self) -> dict[str, Any]:
        with self._pub_lock:
            extra = {"event_id": self.hub.last_id, "sse_clients": self.hub.count(), "sse_dropped": self.hub.dropped,
                     "decode_errors": dict(self.decoder.errors), "view_errors": dict(self.errors),
                     "summaries": self.decoder.summaries}
            return self.state.snapshot(now_ns(), extra)

    def record(self, action: str) -> dict[str, Any]:
        cam = self.state.camera
        if cam is None:
            out = {"action": action, "result": "NO_CAMERA", "error": "no camera HEARTBEAT seen yet"}
        else:
            params = (0.0, CAPTURE_STATUS_HZ) if action == "start" else (0.0,)
            out = {"action": action, "system_id": cam[0], "component_id": cam[1],
                   **self.commands.command(cam[0], cam[1], RECORD_COMMANDS[action], params)}
        with self._pub_lock:
            self.state.set_record_result(out)
            self.hub.publish("record", out)
        return out

    def _heartbeat(self) -> None:
        try:
            with self.send_lock:
                self.conn.mav.heartbeat_send(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, mav2.MAV_STATE_ACTIVE)
        except OSError:
            pass  # udpin: nobody to send to until the first packet arrives

    def _poll_capture(self) -> None:
        cam = self.state.camera
        if cam is None:
            return
        try:
            self.commands.send(cam[0], cam[1], mav2.MAV_CMD_REQUEST_MESSAGE,
                               (float(mav2.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS),))
        except OSError:
            pass

    def handle(self, msg: Any, t_ns: int) -> list[Any]:
        """One received message through decoder, state, command waiter and SSE; returns the decoded items."""
        self.commands.on_message(msg)
        with self._pub_lock:
            cap = self.state.on_message(msg, t_ns)
            if cap is not None:
                self.hub.publish("capture", {**cap, "recording_state": self.state.recording(t_ns)})
            items = self.decoder.feed(msg, t_ns)
            published = [(item, self.state.apply(item, t_ns)) for item in items]
            for _item, pub in published:
                if pub is not None:
                    self.hub.publish(*pub)
        if any(isinstance(item, CameraSeen) for item in items):
            self._poll_capture()  # recording state and time at once, not at the next poll
        return items

    def run(self, duration_s: float | None = None) -> None:
        from aerodisp.ground.cli import format_item

        t_end = None if duration_s is None else time.monotonic() + duration_s
        t_hb = t_cap = 0.0
        while not self._stop.is_set() and (t_end is None or time.monotonic() < t_end):
            t = time.monotonic()
            if t - t_hb >= 1.0:
                t_hb = t
                self._heartbeat()
            if t - t_cap >= CAPTURE_POLL_S:
                t_cap = t
                self._poll_capture()
            msg = self.conn.recv_match(blocking=True, timeout=0.2)
            if msg is None:
                continue
            try:
                items = self.handle(msg, now_ns())
            except Exception as e:  # a message we mishandle must not end the operator's view
                self.errors[f"{msg.get_type()}: {type(e).__name__}: {e}"] += 1
                continue
            for item in items:
                if self.out is not None:
                    print(format_item(item), file=self.out, flush=True)

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        self.hub.close()
        if self.httpd is not None:
            self.httpd.shutdown()
            self.httpd.server_close()


def serve(connect: str, web: str, duration_s: float | None, out: TextIO, system_id: int = 255,
          quiet: bool = False, sse_renew_s: float = SSE_RENEW_S) -> int:
    """The `aerodisp ground --web` entry: prints the bound URL, then (unless quiet) what it decodes."""
    from aerodisp.mavlink import mavutil

    try:
        host, port = parse_host_port(web)
    except ValueError as e:
        print(f"aerodisp ground: {e}", file=sys.stderr)
        return 2
    if not sse_renew_s > 0:
        print(f"aerodisp ground: --sse-renew-s {sse_renew_s}: must be > 0 s", file=sys.stderr)
        return 2
    try:
        conn = mavutil.mavlink_connection(connect, source_system=system_id, source_component=190)
    except Exception as e:  # pymavlink raises whatever the OS or its URL parser raises
        print(f"aerodisp ground: cannot open {connect!r}: {e}", file=sys.stderr)
        return 2
    view = WebView(conn, None if quiet else out, sse_renew_s=sse_renew_s)
    try:
        try:
            url = view.start_http(host, port)
        except OSError as e:
            print(f"aerodisp ground: cannot serve the web view on {web!r}: {e}", file=sys.stderr)
            return 2
        sock = getattr(conn, "port", None)
        if hasattr(sock, "getsockname"):
            print(f"listening on {connect} (udp port {sock.getsockname()[1]})", file=out, flush=True)
        print(f"web view at {url}", file=out, flush=True)
        try:
            view.run(duration_s)
        except KeyboardInterrupt:
            pass
    finally:
        view.close()
        conn.close()
    print(f"summaries: {view.decoder.summaries} ({view.decoder.partial_summaries} partial)", file=out, flush=True)
    return 0
