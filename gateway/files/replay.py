"""Playing recordings back: through the pipeline (bytes or samples), or tlogs straight to the outputs.

A recording is read as a stream of items, each stamped with the file's own
time where it has one (a capture's arrival times, a text file's time
column, a tlog's timestamps). Paced replays wait for each item's time, so
``speed`` 1 reproduces the original bursts and gaps. Files without times
(raw bytes) are paced by the sample clock instead. A capture's arrival
times also go to the sample clock, as live, so an outage longer than a
counter wrap keeps its length; they come from the file, so replays stay
reproducible.
"""

from __future__ import annotations

import bisect
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterator, NamedTuple, Sequence

from gateway.files import RAW_CHUNK_BYTES, RecordingFile, text
from gateway.framing import RawFrame
from gateway.mavlink.endpoints import Endpoint
from gateway.pipeline import Pipeline
from gateway.runner import Pollable, poll_all

# Paced replays of raw bytes read this much at a time (~40 frames), so pacing and
# --start/--end are as fine as a tenth of a second.
PACED_RAW_CHUNK_BYTES = 512
# Text recordings go in as blocks of this many samples (0.1 s at 510 Hz).
SAMPLES_PER_ITEM = 51
_POLL_EVERY_S = 0.05
# the pacer waits at most this long at once (s), so a long gap in a recording still
# notices ``stop`` and no wait overflows the timeout a lock accepts
_MAX_WAIT_S = 1.0


class ReplayItem(NamedTuple):
    """What goes in next, and when on the file's timeline (s); None where the file has no times.

    Samples from text carry each row's own time too, so ``--end`` cuts between rows.
    """

    time_s: float | None
    data: bytes | list[RawFrame]
    row_times_s: list[float] | None = None


@dataclass(frozen=True)
class Window:
    """Which part of a recording plays: seconds of flight from its first item, and how fast."""

    speed: float = 0.0
    start_s: float = 0.0
    end_s: float = math.inf


class ReplaySource:
    """A recording as the pipeline takes it in; ``items()`` starts it from the beginning each time (``--loop``)."""

    reconnects = 0      # as a link's (links.base.Source): the web view shows them
    recorder = None

    def __init__(self, recording: RecordingFile, chunk_bytes: int = RAW_CHUNK_BYTES) -> None:
        self.recording, self.chunk_bytes = recording, chunk_bytes
        self.path, self.format, self.name = recording.path, recording.format, recording.name

    def items(self) -> Iterator[ReplayItem]:
        if self.format in ("txt", "csv"):
            yield from _sample_items(self.recording.blocks())
        else:
            yield from (ReplayItem(t, data) for t, data in self.recording.chunks(self.chunk_bytes))

    def packets(self) -> Iterator[tuple[int, bytes]]:
        """A tlog's ``(time_us, packet)`` from the beginning."""
        return self.recording.packets()

    def close(self) -> None:
        self.recording.close()


def _sample_items(blocks: Iterator[text.SampleBlock]) -> Iterator[ReplayItem]:
    """Text rows as frames without counters: one row is one sample at the nominal rate."""
    for block in blocks:
        counts = block.counts.round().astype(int).clip(0, 4095).tolist()
        t = block.t_s.tolist()
        for i in range(0, len(t), SAMPLES_PER_ITEM):
            yield ReplayItem(t[i], [RawFrame(tuple(c), None) for c in counts[i:i + SAMPLES_PER_ITEM]],
                             t[i:i + SAMPLES_PER_ITEM])


# told the seconds of flight played so far (from the first item), for a progress bar
Progress = Callable[[float], None]


class _Pacer:
    """Waits until an item is due: its flight time after the first item played, over ``speed``."""

    def __init__(self, speed: float, stop: threading.Event) -> None:
        self.speed, self.stop = speed, stop
        self._origin: tuple[float, float] | None = None   # (monotonic s, flight s) of the first item played

    def wait(self, flight_s: float) -> None:
        if self.speed <= 0:
            return
        if self._origin is None:
            self._origin = (time.monotonic(), flight_s)
        wall_s, first_s = self._origin
        due_s = wall_s + (flight_s - first_s) / self.speed
        while (ahead_s := due_s - time.monotonic()) > 0 and not self.stop.is_set():
            self.stop.wait(min(ahead_s, _MAX_WAIT_S))


def play_pipeline(source: ReplaySource, pipeline: Pipeline, peers: Sequence[Pollable],
                  stop: threading.Event, window: Window, loop: bool = False,
                  progress: Progress | None = None) -> None:
    """Items through the pipeline; before ``start_s`` they only warm the estimator up (nothing is sent).

    ``end_s`` cuts at the item for captures (all of a chunk arrived at its time), at the row for
    text and at the frame for raw bytes.
    """
    cut = math.isfinite(window.end_s)
    while True:
        pacer, first_s, clock_start_s = _Pacer(window.speed, stop), None, pipeline.t_s
        next_poll = 0.0
        ended = False
        for item in source.items():
            if stop.is_set():
                return
            if item.time_s is not None:
                first_s = item.time_s if first_s is None else first_s
                flight_s = item.time_s - first_s
            else:
                flight_s = pipeline.t_s - clock_start_s
            if flight_s > window.end_s:
                break
            playing = flight_s >= window.start_s
            pipeline.set_publishing(playing)
            if playing:
                pacer.wait(flight_s)
            if isinstance(item.data, bytes):
                if item.time_s is not None:
                    # on the clock's timeline, so a --loop pass goes on from where the last one ended
                    pipeline.feed(item.data, clock_start_s + flight_s)
                elif cut:
                    ended = pipeline.feed_until(item.data, clock_start_s + window.end_s)
                else:
                    pipeline.feed(item.data)
            else:
                frames = item.data
                if cut and item.row_times_s is not None and first_s is not None:
                    frames = frames[:bisect.bisect_right(item.row_times_s, first_s + window.end_s)]
                    ended = len(frames) < len(item.data)
                pipeline.feed_samples(frames)
            if progress is not None:
                progress(flight_s)
            if ended:
                break
            now = time.monotonic()
            if now >= next_poll:
                next_poll = now + _POLL_EVERY_S
                poll_all(peers)
        pipeline.set_publishing(True)
        poll_all(peers)
        if not loop or stop.is_set():
            return


def play_tlog(source: ReplaySource, endpoints: Sequence[Endpoint], stop: threading.Event, window: Window,
              loop: bool = False, progress: Progress | None = None) -> int:
    """A tlog's packets to the outputs with their own timestamps and pacing; returns the packets sent.

    The endpoints are polled as the packets go, so ``udpin``/``tcpin`` outputs learn their clients.
    """
    sent = 0
    while True:
        pacer, first_us = _Pacer(window.speed, stop), None
        next_poll = 0.0
        for time_us, packet in source.packets():
            if stop.is_set():
                return sent
            first_us = time_us if first_us is None else first_us
            flight_s = (time_us - first_us) / 1e6
            if flight_s > window.end_s:
                break
            if flight_s < window.start_s:
                continue
            pacer.wait(flight_s)
            now = time.monotonic()
            if now >= next_poll:
                next_poll = now + _POLL_EVERY_S
                poll_all(endpoints)
            for endpoint in endpoints:
                endpoint.send(packet, time_us)
            sent += 1
            if progress is not None:
                progress(flight_s)
        poll_all(endpoints)
        if not loop or stop.is_set():
            return sent
