"""The live loop: bytes from a link through the pipeline, and what ground stations send, answered.

One wait serves everything: the link's descriptor and the ground stations' sockets are waited on
together (``selectors``), with a timeout to the next timer (idle heartbeat, status log, the
outputs' housekeeping); timers are a compare. Frames on which no message is due are left in the
kernel and read together just before the next frame that has one, so that frame is read as soon
as it arrives and the others cost no wake of their own. Sources without a descriptor (the
simulator, a file) keep their own pacing, and the sockets are checked between their reads without
waiting.
"""

from __future__ import annotations

import gc
import logging
import select
import selectors
import socket
import threading
import time
from typing import Protocol, Sequence

from gateway.framing import NO_FRAMES_HINT
from gateway.links.base import Link
from gateway.mavlink.endpoints import Endpoint
from gateway.pipeline import Pipeline

log = logging.getLogger("imu-gateway")

_MAX_WAIT_S = 0.05          # the loop wakes at least this often (a recording writes its chunk at a read)
_PACED_READ_S = 0.02        # a source without a descriptor is read with this timeout
_IDLE_AFTER_S = 1.0         # no frame for this long: the link is unhealthy
_STATUS_EVERY_S = 5.0       # how often a live gateway logs its counters
_HOUSEKEEPING_EVERY_S = 0.1  # outputs polled without a ready socket: tlog flush, TCP backlog, expiry
_BUSY_REPOLL_S = 0.005       # a service with work left over from its poll budget is polled again this soon
# A timer due within this long runs at a wake the frames make, rather than with a wake of its own
# (~100 µs of CPU each on this kind of machine; housekeeping alone was 10 wakes a second)
_TIMER_SLACK_S = 0.02
_FIRST_FRAMES_S = 2.0       # live input that gives no frame this long after its first byte ...
_FIRST_FRAMES_BYTES = 4096  # ... or in this many bytes is not this IMU's protocol
# Frames on which no message is due may wait in the kernel and go through in one batch, hot in the
# caches, just before the next frame that has a message due (a wake costs ~100 µs of CPU on a busy
# machine, the pipeline in a batch ~25 µs a frame). The loop watches the link again this long
# before that frame's earliest arrival, and never sleeps on it longer than _MAX_DEFER_S. That wait
# is timed by select(2), whose timeout is in µs: epoll's is in whole ms (CPython rounds up), which
# made the loop wake up to 1 ms late, so the margin had to be 3 ms and the frames inside it cost a
# wake each (177 → 122 wakes a second at 510 Hz).
_FD_SETSIZE = 1024
_DEFER_MIN_SAMPLES = 3
_DEFER_MARGIN_S = 0.001
# ... plus how late such timed waits have woken lately (a busy machine wakes the loop late; the
# margin grows with it, then shrinks back at this rate per wake)
_WAKE_LATE_DECAY = 0.98
_MAX_WAKE_LATE_S = 0.004
_MAX_DEFER_S = 0.05
_FLOOR_RISE = 0.001         # the earliest-arrival estimate gives way this fast (s per s) to a slower link


class Pollable(Protocol):
    """What a loop polls between chunks of frames: the MAVLink service, or bare endpoints."""

    def poll(self) -> object: ...


class Service(Pollable, Protocol):
    """A pollable that also reports its counters and names its endpoints (the MAVLink service)."""

    @property
    def endpoints(self) -> Sequence[Endpoint]: ...

    @property
    def busy(self) -> bool:
        """Work left over from the last poll: poll again soon rather than at the next housekeeping."""

    def describe(self) -> str: ...


def poll_all(peers: Sequence[Pollable]) -> None:
    """Take (and, for the service, answer) what ground stations sent since the last poll."""
    for peer in peers:
        peer.poll()


def _sockets(peers: Sequence[Service]) -> list[socket.socket]:
    """The ground stations' sockets; an endpoint that names none is served by housekeeping alone."""
    found = []
    for peer in peers:
        for endpoint in peer.endpoints:
            found.extend(endpoint.selectables())
    return found


class LiveLoop:
    """Waits, reads, feeds the pipeline, serves the ground stations and keeps the timers."""

    def __init__(self, link: Link, pipeline: Pipeline, peers: Sequence[Service], stop: threading.Event) -> None:
        self.link, self.pipeline, self.peers, self.stop = link, pipeline, peers, stop
        self.selector = selectors.DefaultSelector()          # the link and the ground stations
        self.peer_selector = selectors.DefaultSelector()     # the ground stations alone, while frames wait
        self._link_fd: int | None = None
        self._peer_fds: dict[tuple[int, int], socket.socket] = {}
        self._peer_socks: list[socket.socket] = []
        self._peers_selectable = True     # every peer descriptor fits select(2)
        self.failures = 0
        self.warned_quiet = False
        self.first_frame_seen = False
        self.bytes_before_frames = 0
        self.first_byte_s: float | None = None
        self.warned_no_frames = False
        self.was_connected = link.connected
        self.defer_until = 0.0
        self.wake_late_s = 0.0                 # how late the deferred waits woke lately
        self.lateness_floor_s = float("inf")   # least (arrival - IMU time) of a frame lately
        self._floor_at = 0.0

    # -- registration ---------------------------------------------------------------------------

    def _sync_peer_sockets(self) -> None:
        """Register sockets opened since the last poll (TCP clients), forget closed ones.

        Keyed by the socket as well as its number: a client's number is reused by the next one.
        """
        current = {(sock.fileno(), id(sock)): sock for sock in _sockets(self.peers) if sock.fileno() >= 0}
        if current.keys() == self._peer_fds.keys():
            return
        for fd, _ident in self._peer_fds.keys() - current.keys():
            self._unregister(fd)
            self._unregister(fd, self.peer_selector)
        for fd, _ident in current.keys() - self._peer_fds.keys():
            self.selector.register(fd, selectors.EVENT_READ, "peer")
            self.peer_selector.register(fd, selectors.EVENT_READ, "peer")
        self._peer_fds = current
        self._peer_socks = list(current.values())
        self._peers_selectable = all(fd < _FD_SETSIZE for fd, _ident in current)

    def _unregister(self, fd: int, selector: selectors.BaseSelector | None = None) -> None:
        try:
            (selector or self.selector).unregister(fd)
        except (KeyError, ValueError, OSError):
            pass

    def _sync_link_fd(self, fd: int | None) -> None:
        if fd == self._link_fd:
            return
        if self._link_fd is not None:
            self._unregister(self._link_fd)
        if fd is not None:
            self.selector.register(fd, selectors.EVENT_READ, "link")
        self._link_fd = fd

    # -- the loop -------------------------------------------------------------------------------

    def run(self) -> None:
        """Until ``stop`` is set or a finite source ends: bytes in, MAVLink out."""
        link, pipeline, stop = self.link, self.pipeline, self.stop
        self.start = start = time.monotonic()
        self.last_frame = start
        self.next_idle = start + _IDLE_AFTER_S
        self.next_log = start + _STATUS_EVERY_S
        self.next_housekeeping = start
        next_timer = start
        select, read, feed = self.selector.select, link.read, self._feed
        wait_peers = self._wait_peers
        self._sync_peer_sockets()
        # what start-up built lives as long as the gateway: out of the collector's way, so its passes
        # stay short and do not stall frames
        gc.freeze()
        try:
            while not stop.is_set():
                fd = link.fileno()
                if fd != self._link_fd:
                    self._sync_link_fd(fd)
                if fd is None and link.connected:
                    data = read(_PACED_READ_S)                 # the simulator or a file: its own pace
                    peers_ready = bool(self._peer_fds) and bool(select(0))
                elif (defer_s := self.defer_until - time.monotonic()) > 0:
                    # nothing due yet: the link's bytes wait in the kernel, the ground stations do not
                    wait_s = min(defer_s, next_timer - time.monotonic())
                    peers_ready = wait_peers(wait_s if wait_s > 0 else 0.0)
                    data = b""
                    if not peers_ready and (late_s := time.monotonic() - self.defer_until) >= 0:
                        self._woke(late_s)
                        data = read(0)      # the wait was for these bytes: no second wait to learn they are there
                else:
                    wait_s = next_timer - time.monotonic()
                    events = select(_MAX_WAIT_S if wait_s > _MAX_WAIT_S else wait_s if wait_s > 0 else 0)
                    peers_ready = any(key.data == "peer" for key, _ in events) if events else False
                    data = read(0)
                now = time.monotonic()
                if data:
                    feed(data, now)
                    if fd is not None:
                        self._plan_wake(now)
                elif self.was_connected != link.connected:
                    self.was_connected = link.connected
                    if link.connected:
                        pipeline.link_back()      # a device back: its first bytes may be anything
                    next_timer = self.next_idle = now      # an outage shows at once, not after 1 s
                if peers_ready:
                    poll_all(self.peers)
                    self._sync_peer_sockets()
                    if self._peers_busy():
                        self.next_housekeeping = now + _BUSY_REPOLL_S
                        next_timer = min(next_timer, self.next_housekeeping)
                if not link.realtime:
                    ahead_s = start + pipeline.t_s - time.monotonic()
                    if ahead_s > 0:
                        stop.wait(ahead_s)
                if now >= next_timer - _TIMER_SLACK_S:
                    next_timer = self._timers(now)
                if link.at_end:
                    pipeline.flush()
                    log.info("%s: end of input", link.name)
                    return
        finally:
            self.selector.close()
            self.peer_selector.close()

    def _wait_peers(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` (to the µs) for a ground station; True if one sent something."""
        if self._peers_selectable:
            return bool(select.select(self._peer_socks, (), (), timeout_s)[0])
        return bool(self.peer_selector.select(timeout_s))

    def _woke(self, late_s: float) -> None:
        """A deferred wait ended ``late_s`` after it was due: the next margin allows for that."""
        self.wake_late_s = max(min(late_s, _MAX_WAKE_LATE_S), self.wake_late_s * _WAKE_LATE_DECAY)

    def _plan_wake(self, now: float) -> None:
        """When to watch the link again: just before the earliest arrival of the next frame with a message due.

        The earliest arrival is the frame's IMU time plus the least lateness seen lately, so a frame
        never waits for the loop; frames between go through together when the loop wakes.
        """
        pipeline = self.pipeline
        lateness_s = now - self.start - pipeline.t_s
        floor_s = min(lateness_s, self.lateness_floor_s + (now - self._floor_at) * _FLOOR_RISE)
        self.lateness_floor_s, self._floor_at = floor_s, now
        due_s = pipeline.next_due_s(_DEFER_MIN_SAMPLES)
        if due_s is None:
            self.defer_until = 0.0
            return
        wake = self.start + due_s + floor_s - _DEFER_MARGIN_S - self.wake_late_s
        self.defer_until = min(wake, now + _MAX_DEFER_S)

    def _peers_busy(self) -> bool:
        """A service left work for later (its poll budget ran out, a parameter list is streaming)."""
        return any(peer.busy for peer in self.peers)

    def _feed(self, data: bytes, now: float) -> None:
        try:
            fed = self.pipeline.feed(data, now - self.start)
        except Exception:  # a bug in a stage costs this chunk's frames, not the flight's telemetry
            fed = 0
            self.failures += 1
            if self.failures == 1 or self.failures % 100 == 0:
                log.exception("a pipeline stage failed (%d times so far); its frames are lost, the gateway "
                              "goes on", self.failures)
        if fed:
            if self.warned_quiet:
                log.info("frames from %s again after %.1f s without", self.link.name, now - self.last_frame)
                self.warned_quiet = False
            self.last_frame = now
            self.first_frame_seen = True
        elif not self.first_frame_seen:
            self._check_first_frames(len(data), now)

    def _check_first_frames(self, nbytes: int, now: float) -> None:
        """Bytes but no frame: say the likely cause once, while the gateway goes on listening."""
        if self.first_byte_s is None:
            self.first_byte_s = now
        self.bytes_before_frames += nbytes
        if not self.warned_no_frames and (self.bytes_before_frames >= _FIRST_FRAMES_BYTES
                                          or now - self.first_byte_s >= _FIRST_FRAMES_S):
            self.warned_no_frames = True
            log.warning("%s from %s in %d bytes over %.1f s", NO_FRAMES_HINT, self.link.name,
                        self.bytes_before_frames, now - self.first_byte_s)

    def _timers(self, now: float) -> float:
        """Run what is due within the slack; returns when the next one is due at the latest."""
        link = self.link
        soon = now + _TIMER_SLACK_S
        if soon >= self.next_idle:
            quiet_s = now - self.last_frame
            if quiet_s > _IDLE_AFTER_S or not link.connected:
                self.next_idle = now + 1.0
                if not self.warned_quiet:
                    if link.connected:
                        log.warning("no frames from %s for %.1f s: sensors reported unhealthy", link.name, quiet_s)
                    else:   # a hang-up is seen at once, before any silence to speak of; the link says why
                        log.warning("no frames from %s while it is away: sensors reported unhealthy", link.name)
                    self.warned_quiet = True
                self.pipeline.on_idle(quiet_s)
            else:
                self.next_idle = self.last_frame + _IDLE_AFTER_S + 1e-3
        if soon >= self.next_housekeeping:
            poll_all(self.peers)
            self._sync_peer_sockets()
            self.next_housekeeping = now + (_BUSY_REPOLL_S if self._peers_busy() else _HOUSEKEEPING_EVERY_S)
        if soon >= self.next_log:
            self.next_log = now + _STATUS_EVERY_S
            log.info("%s", "; ".join([self.pipeline.summary()] + [peer.describe() for peer in self.peers]))
        return min(self.next_idle, self.next_housekeeping, self.next_log)


def run_live(link: Link, pipeline: Pipeline, peers: Sequence[Service], stop: threading.Event) -> None:
    """Until ``stop`` is set: bytes in, MAVLink out; heartbeats go on when the link goes quiet.

    A real-time link's samples go on only once it carries consistent frames (:class:`gateway.screen.LinkLock`).
    """
    if link.realtime:
        pipeline.lock_to_link()
    LiveLoop(link, pipeline, peers, stop).run()
