"""The loops that drive a pipeline: live from a link, or a replay of a file."""

from __future__ import annotations

import logging
import threading
import time
from typing import Sequence

from gateway.framing import DecoderStats
from gateway.links.base import Link
from gateway.mavlink.endpoints import Endpoint
from gateway.pipeline import Pipeline

log = logging.getLogger("imu-gateway")

_READ_TIMEOUT_S = 0.02
_IDLE_AFTER_S = 1.0     # no frame for this long: the link is unhealthy
_STATUS_EVERY_S = 5.0   # how often a live gateway logs its counters


def _poll(endpoints: Sequence[Endpoint]) -> int:
    """Take what ground stations sent; answering it is not this issue's job yet, so it is counted."""
    return sum(len(endpoint.poll()) for endpoint in endpoints)


def run_live(link: Link, pipeline: Pipeline, endpoints: Sequence[Endpoint], stop: threading.Event) -> None:
    """Until ``stop`` is set: bytes in, MAVLink out; heartbeats go on when the link goes quiet."""
    publisher, clock, stats = pipeline.publisher, pipeline.clock, pipeline.decoder.stats
    start = time.monotonic()
    last_frame = last_idle = last_log = start
    warned_quiet = False
    while not stop.is_set():
        data = link.read(_READ_TIMEOUT_S)
        now = time.monotonic()
        if data and pipeline.feed(data, now - start):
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
        _poll(endpoints)
        if now - last_log >= _STATUS_EVERY_S:
            last_log = now
            log.info("%s", summary(stats, clock.t_s))
        if link.at_end:
            log.info("%s: end of input", link.name)
            return


def run_replay(link: Link, pipeline: Pipeline, endpoints: Sequence[Endpoint], stop: threading.Event,
               speed: float = 0.0) -> None:
    """A file through the pipeline; ``speed`` 1 is real time, 0 as fast as possible.

    Times come from the sample clock alone, so two replays of one file give
    the same output byte for byte.
    """
    clock = pipeline.clock
    wall_start = time.monotonic()
    while not stop.is_set() and not link.at_end:
        data = link.read(0.0)
        if data:
            pipeline.feed(data)
        _poll(endpoints)
        if speed > 0:
            ahead_s = wall_start + clock.t_s / speed - time.monotonic()
            if ahead_s > 0:
                stop.wait(ahead_s)


def summary(stats: DecoderStats, span_s: float) -> str:
    """One line a user reads at the end of a replay and in the live log."""
    kinds = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in stats.as_dict().items()
                      if v and k not in ("frames", "dropped", "garbage_bytes"))
    errors = f"{stats.errors} decoder errors" + (f" ({kinds})" if kinds else "")
    garbage = f", {stats.garbage_bytes} garbage bytes" if stats.garbage_bytes else ""
    return f"{stats.frames} frames, {errors}, {stats.dropped} dropped{garbage}, span {span_s:.2f} s"
