"""The web view's server: one page and a Server-Sent Events stream, on the standard library.

Why the standard library: the page only listens (it changes nothing on
the gateway), so one-way Server-Sent Events are enough; the browser's
``EventSource`` reconnects by itself, and ``http.server``'s threading
server gives each page a thread of its own that may block on a slow
socket without touching the live loop. A WebSocket library would add a
dependency and an event loop for a channel the page never talks back on.

Each event-stream thread waits for the tap's next point, copies the points
it has not sent (bounded by the tap's 30 s history) and writes them as one
JSON event, at most ``MAX_PUSH_HZ`` times a second. A page that reads slowly
gets fewer, larger events; one that stops reading blocks only its own
thread, until the write times out after ``WRITE_TIMEOUT_S`` and the thread
ends. The socket's small send buffer bounds what a stuck page holds.
"""

from __future__ import annotations

import json
import logging
import mimetypes
import os
import socket
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qs, urlsplit

from fusion.boards import Board
from fusion.estimators import ESTIMATORS
from fusion.estimators.baselines import AccelOnly
from gateway import __version__
from gateway.config import GatewayConfig
from gateway.errors import UserError
from gateway.framing import DecoderStats
from gateway.links.base import Source
from gateway.peerlog import escape_peer_text, peer_log
from gateway.pipeline import Pipeline
from gateway.web.tap import HISTORY_S, PUSH_HZ, WebTap

log = logging.getLogger("imu-gateway")

MAX_PUSH_HZ = 50.0          # a replay faster than real time sends batches, not more events
MAX_CLIENTS = 16
WRITE_TIMEOUT_S = 15.0      # a page that reads nothing for this long is dropped
_SEND_BUFFER_BYTES = 64 * 1024
_HEALTH_EVERY_S = 1.0
_RETRY_MS = 1000            # EventSource's reconnect delay


def _static_files() -> dict[str, tuple[bytes, str]]:
    """URL path → (body, content type) of everything under static/, read once at start."""
    files: dict[str, tuple[bytes, str]] = {}
    root = resources.files("gateway.web") / "static"

    def walk(folder: Any, prefix: str) -> None:
        for entry in folder.iterdir():
            if entry.is_dir():
                walk(entry, f"{prefix}{entry.name}/")
            elif not entry.name.startswith("."):
                kind = "text/javascript" if entry.name.endswith(".js") else (
                    mimetypes.guess_type(entry.name)[0] or "application/octet-stream")
                if kind.startswith("text/") or kind.endswith("javascript"):
                    kind += "; charset=utf-8"
                files[f"/static/{prefix}{entry.name}"] = (entry.read_bytes(), kind)

    walk(root, "")
    files["/"] = files["/static/index.html"]
    return files


class LinkHealth:
    """Frames/s and the decoder's counters, measured once a second on the wall clock."""

    def __init__(self, stats: DecoderStats, link: Source) -> None:
        self.stats, self.link = stats, link
        self._frames, self._at = stats.frames, time.monotonic()
        self.latest: dict[str, Any] = self.measure()

    def measure(self) -> dict[str, Any]:
        now, counters = time.monotonic(), self.stats.as_dict()
        elapsed = now - self._at
        rate = (counters["frames"] - self._frames) / elapsed if elapsed > 0 else 0.0
        self._frames, self._at = counters["frames"], now
        errors = {k: v for k, v in counters.items() if k not in ("frames", "dropped", "garbage_bytes")}
        self.latest = {"frames_per_s": round(rate, 1), "frames": counters["frames"],
                       "dropped": counters["dropped"], "errors": errors, "error_total": self.stats.errors,
                       "garbage_bytes": counters["garbage_bytes"], "reconnects": self.link.reconnects,
                       "recording": self._recording()}
        return self.latest

    def _recording(self) -> dict[str, Any] | None:
        """``run --record``: where to, and whether the capture still takes the bytes."""
        recorder = self.link.recorder
        if recorder is None:
            return None
        return {"path": recorder.path, "failed": recorder.failed, "chunks": recorder.chunks}


class WebView:
    """The page's server and the tap feeding it; ``close()`` stops both."""

    def __init__(self, address: tuple[str, int], pipeline: Pipeline, cfg: GatewayConfig, board: Board,
                 link: Source) -> None:
        self.tap = WebTap(pipeline, cfg.rate_hz, cfg.estimator)
        self.health = LinkHealth(pipeline.stats, link)
        self.health_seq = 0
        self.closing = False
        self.files = _static_files()
        self.clients = threading.BoundedSemaphore(MAX_CLIENTS)
        self.info = {
            "session": f"{os.getpid()}-{time.time():.3f}", "version": __version__,
            "estimator": cfg.estimator, "estimators": list(ESTIMATORS), "right_default": AccelOnly.name,
            "board": board.name, "accel_range": cfg.accel_range, "gyro_range_dps": board.gyro_range_dps,
            "rate_hz": cfg.rate_hz, "source": link.name,
            "push_hz": PUSH_HZ, "history_s": HISTORY_S,
        }
        try:
            self.server = ThreadingHTTPServer(address, _handler_for(self))
        except OSError as exc:
            raise UserError(f"--web {address[0]}:{address[1]}: cannot listen ({exc.strerror or exc})") from None
        self.server.daemon_threads = True
        host, port = str(self.server.server_address[0]), int(self.server.server_address[1])
        self.url = f"http://{host}:{port}/"
        pipeline.add_tap(self.tap.on_sample)
        self._pipeline = pipeline
        self._threads = [threading.Thread(target=self.server.serve_forever, name="web", daemon=True),
                         threading.Thread(target=self._tick, name="web-health", daemon=True)]
        for thread in self._threads:
            thread.start()
        wide = "" if host in ("127.0.0.1", "localhost", "::1") else " (open to the network: read-only)"
        log.info("web view on %s%s", self.url, wide)

    def _tick(self) -> None:
        """Link health once a second, also while no frames arrive (no points then)."""
        while not self.closing:
            time.sleep(_HEALTH_EVERY_S)
            self.health.measure()
            with self.tap.changed:
                self.health_seq += 1
                self.tap.changed.notify_all()

    def close(self) -> None:
        self._pipeline.remove_tap(self.tap.on_sample)
        self.closing = True
        with self.tap.changed:
            self.tap.changed.notify_all()
        self.server.shutdown()
        self.server.server_close()


def _handler_for(view: WebView) -> type[BaseHTTPRequestHandler]:
    class Handler(_Handler):
        pass
    Handler.view = view
    return Handler


class _Handler(BaseHTTPRequestHandler):
    """GET only: the page, its files and the event stream; every other method is refused (read-only)."""

    view: WebView
    timeout = WRITE_TIMEOUT_S
    server_version = f"imu-gateway/{__version__}"

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("web %s: %s", self.address_string(), escape_peer_text(format % args))

    def do_GET(self) -> None:
        url = urlsplit(self.path)
        if url.path == "/events":
            self._events(parse_qs(url.query))
            return
        found = self.view.files.get(url.path)
        if found is None:
            self.send_error(HTTPStatus.NOT_FOUND, "not part of the web view")
            return
        body, kind = found
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-cache")
        self.end_headers()
        self.wfile.write(body)

    def _events(self, query: dict[str, list[str]]) -> None:
        view, tap = self.view, self.view.tap
        right = query.get("right", [AccelOnly.name])[0]
        if right not in ESTIMATORS:
            # peer text: escaped, so no CR LF of it reaches the status line
            self.send_error(HTTPStatus.BAD_REQUEST,
                            f"unknown estimator {escape_peer_text(right)}: {', '.join(ESTIMATORS)}")
            return
        if not view.clients.acquire(blocking=False):
            self.send_error(HTTPStatus.SERVICE_UNAVAILABLE, f"{MAX_CLIENTS} pages already watch")
            return
        self.connection.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SEND_BUFFER_BYTES)
        tap.watch(right)
        try:
            self.send_response(HTTPStatus.OK)
            self.send_header("Content-Type", "text/event-stream")
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(f"retry: {_RETRY_MS}\nevent: hello\ndata: {json.dumps(view.info)}\n\n".encode())
            # one reason per right-hand estimator (a checked name, few of them)
            peer_log.info(f"web pages connected, right-hand slot {right}",
                          "web: page %s connected (right-hand slot: %s)",
                          escape_peer_text(self.address_string()), right)
            self._stream()
        except (BrokenPipeError, ConnectionResetError):
            log.info("web: page %s went away", self.address_string())
        except TimeoutError:
            log.warning("web: page %s read nothing for %.0f s: dropped", self.address_string(), WRITE_TIMEOUT_S)
        finally:
            tap.unwatch(right)
            view.clients.release()
            self.close_connection = True

    def _stream(self) -> None:
        """Points as they come, health once a second, until the page goes or the gateway stops."""
        view, tap = self.view, self.view.tap
        sent_seq, sent_health = 0, -1
        next_send = time.monotonic()

        def news() -> bool:
            return tap.seq != sent_seq or view.health_seq != sent_health or view.closing

        while not view.closing:
            with tap.changed:
                tap.changed.wait_for(news, timeout=_HEALTH_EVERY_S * 2)
                points = tap.points_after(sent_seq)
                sent_seq = tap.seq
            event: dict[str, Any] = {"points": points}
            if view.health_seq != sent_health:
                sent_health = view.health_seq
                event["health"] = view.health.latest
            self.wfile.write(f"data: {json.dumps(event, separators=(',', ':'))}\n\n".encode())
            next_send = max(next_send + 1.0 / MAX_PUSH_HZ, time.monotonic())
            pause = next_send - time.monotonic()
            if pause > 0:
                time.sleep(pause)
