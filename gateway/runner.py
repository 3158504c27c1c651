"""The live loop: bytes from a link through the pipeline, and what ground stations send, answered."""

from __future__ import annotations

import logging
import threading
import time
from typing import Protocol, Sequence

from gateway.framing import DecoderStats
from gateway.links.base import Link
from gateway.pipeline import Pipeline

log = logging.getLogger("imu-gateway")

_READ_TIMEOUT_S = 0.02
_IDLE_AFTER_S = 1.0     # no frame for this long: the link is unhealthy
_STATUS_EVERY_S = 5.0   # how often a live gateway logs its counters
_POLL_EVERY_S = 0.01    # ground stations' messages are taken this often, not once per frame


class Pollable(Protocol):
    """What a loop polls between chunks of frames: the MAVLink service, or bare endpoints."""

    def poll(self) -> object: ...


class Service(Pollable, Protocol):
    """A pollable that also reports its counters (the MAVLink service)."""

    def describe(self) -> str: ...


def poll_all(peers: Sequence[Pollable]) -> None:
    """Take (and, for the service, answer) what ground stations sent since the last poll."""
    for peer in peers:
        peer.poll()


def run_live(link: Link, pipeline: Pipeline, peers: Sequence[Service], stop: threading.Event) -> None:
    """Until ``stop`` is set: bytes in, MAVLink out; heartbeats go on when the link goes quiet."""
    publisher, clock, stats = pipeline.publisher, pipeline.clock, pipeline.decoder.stats
    start = time.monotonic()
    last_frame = last_idle = last_log = last_poll = start
    warned_quiet = False
    failures = 0
    while not stop.is_set():
        data = link.read(_READ_TIMEOUT_S)
        now = time.monotonic()
        try:
            fed = pipeline.feed(data, now - start) if data else 0
        except Exception:  # a bug in a stage costs this chunk's frames, not the flight's telemetry
            fed, failures = 0, failures + 1
            if failures == 1 or failures % 100 == 0:
                log.exception("a pipeline stage failed (%d times so far); its frames are lost, the gateway "
                              "goes on", failures)
        if fed:
            last_frame = now
            if warned_quiet:
                log.info("frames from %s again", link.name)
                warned_quiet = False
        elif now - last_frame > _IDLE_AFTER_S and now - last_idle >= 1.0:
            last_idle = now
            if not warned_quiet:
                log.warning("no frames from %s for %.0f s: sensors reported unhealthy", link.name, _IDLE_AFTER_S)
                warned_quiet = True
            if publisher is not None:
                publisher.on_idle(clock.t_s + (now - last_frame))
        if now - last_poll >= _POLL_EVERY_S:
            last_poll = now
            poll_all(peers)
        if not link.realtime:
            ahead_s = start + clock.t_s - time.monotonic()
            if ahead_s > 0:
                stop.wait(ahead_s)
        if now - last_log >= _STATUS_EVERY_S:
            last_log = now
            log.info("%s", "; ".join([summary(stats, clock.t_s)] + [peer.describe() for peer in peers]))
        if link.at_end:
            log.info("%s: end of input", link.name)
            return


def summary(stats: DecoderStats, span_s: float) -> str:
    """One line a user reads at the end of a replay and in the live log."""
    kinds = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in stats.as_dict().items()
                      if v and k not in ("frames", "dropped", "garbage_bytes"))
    errors = f"{stats.errors} decoder errors" + (f" ({kinds})" if kinds else "")
    garbage = f", {stats.garbage_bytes} garbage bytes" if stats.garbage_bytes else ""
    return f"{stats.frames} frames, {errors}, {stats.dropped} dropped{garbage}, span {span_s:.2f} s"
