"""The gateway's data path: frame decoder → sample clock → calibration → estimator → publisher."""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Sequence

from fusion.boards import Calibration
from fusion.estimators import make_estimator
from fusion.estimators.base import Attitude, Estimator
from fusion.saturation import RailDetector
from gateway.clock import SampleClock
from gateway.config import GatewayConfig
from gateway.framing import DecoderStats, Protocol1Decoder, Protocol2Decoder, RawFrame, ValueFrame, make_decoder
from gateway.framing import not_frames as _not_frames
from gateway.mavlink.endpoints import Endpoint
from gateway.mavlink.packer import Identity
from gateway.mavlink.publisher import Publisher
from gateway.screen import FrameScreen, LinkLock

# (t_s, counts or None, calibrated sample, attitude) for each sample, e.g. for export or scoring
SampleTap = Callable[[float, "Sequence[int] | None", Sequence[float], Attitude], None]


class Steering(NamedTuple):
    """The stages a MAVLink service steers: replies and message rates go out through the publisher,
    parameters retune the estimator and start from the calibration in use (``set_calibration`` replaces it)."""

    publisher: Publisher | None
    estimator: Estimator
    calibration: Calibration


class Pipeline:
    """Each stage is a plain object with one job; this only wires them in order.

    Its users go through its own methods (feeding, taps, the counters, when the next message is
    due), never through its stages, so a stage can change without them.
    """

    def __init__(self, decoder: Protocol1Decoder | Protocol2Decoder, clock: SampleClock,
                 calibration: Calibration, estimator: Estimator, publisher: Publisher | None,
                 tap: SampleTap | None = None) -> None:
        self._decoder = decoder
        self._clock = clock
        self._calibration = calibration
        self._rails = RailDetector(calibration)
        self._screen = FrameScreen(calibration, decoder.stats, 1.0 / clock.nominal_period_s)
        self._estimator = estimator
        self._publisher = publisher
        self._publish = publisher          # None while a replay warms up before --start
        # what sees every sample besides the publisher (export, a gyro calibration, the web view):
        # a tuple, so the per-frame loop reads one attribute and adding or removing never races it
        self._taps: tuple[SampleTap, ...] = (tap,) if tap is not None else ()
        # a live link's frames wait for a run of consistent ones (see LinkLock); recordings need none
        self._lock: LinkLock | None = None
        if publisher is not None:
            publisher.set_rails(self._rails)

    # -- what goes in ------------------------------------------------------------------------

    def add_tap(self, tap: SampleTap) -> None:
        """Call ``tap`` with every sample from the next frame on."""
        self._taps = self._taps + (tap,)

    def remove_tap(self, tap: SampleTap) -> None:
        """Stop calling ``tap`` (a tap that was never added is ignored)."""
        self._taps = tuple(t for t in self._taps if t is not tap)

    def set_calibration(self, calibration: Calibration) -> None:
        """Calibrate from the next frame on with ``calibration`` (a parameter change, a gyro calibration)."""
        self._calibration = calibration
        self._rails = RailDetector(calibration)
        self._screen = FrameScreen(calibration, self._decoder.stats, 1.0 / self._clock.nominal_period_s)
        if self._publisher is not None:
            self._publisher.set_rails(self._rails)

    def lock_to_link(self) -> None:
        """A live link's samples go on only once it carries consistent frames (:class:`LinkLock`)."""
        self._lock = LinkLock(self._decoder)

    def link_back(self) -> None:
        """The device came back: its first bytes may be anything, so a locked link waits for a new run."""
        if self._lock is not None:
            self._lock.reset()

    def set_publishing(self, on: bool) -> None:
        """Off: the samples go through the estimator and the taps, and nothing is published (a replay
        before its ``--start``)."""
        self._publish = self._publisher if on else None

    def _decode(self, data: bytes) -> Sequence[RawFrame | ValueFrame]:
        frames: Sequence[RawFrame | ValueFrame] = self._decoder.feed(data)
        return self._lock.admit(frames) if self._lock is not None else frames

    def feed(self, data: bytes, arrival_s: float | None = None) -> int:
        """Bytes from the link (arrival time on the monotonic clock, live only) → samples out."""
        return self.feed_frames(self._decode(data), arrival_s)

    def feed_until(self, data: bytes, end_t_s: float) -> bool:
        """Bytes in, a frame at a time while the sample clock is not past ``end_t_s``; True once it is.

        Raw bytes have no times of their own, so only the clock tells where a replay's ``--end``
        falls; the frames after it are not counted.
        """
        frames = self._decode(data)
        clock = self._clock
        for fed, frame in enumerate(frames):
            if clock.t_s > end_t_s:
                self._decoder.stats.frames -= len(frames) - fed
                return True
            self.feed_frames((frame,))
        return False

    def feed_samples(self, frames: Sequence[RawFrame | ValueFrame]) -> int:
        """The rows of a recording of samples (text), counted among the frames as if decoded."""
        fed = self.feed_frames(frames)
        self._decoder.stats.frames += fed
        return fed

    def flush(self) -> int:
        """The end of the input: the frames the decoder held back for a look at the next one go through."""
        return self.feed_frames(self._decoder.flush())

    def feed_frames(self, frames: Sequence[RawFrame | ValueFrame], arrival_s: float | None = None) -> int:
        """Decoded frames → samples out: the byte path's tail, and the way in for recordings of samples.

        Frames read together waited in the link's buffer: the newest arrived at ``arrival_s``, each
        older one a sample period before the next. Stamped so, a reader that stalled (a busy machine,
        a deferred read) and then reads the backlog at once neither moves the time stamps nor looks
        like an outage to the clock.
        """
        stamp, estimate, plausible = self._clock.stamp, self._estimator.update, self._screen.accept
        publish = self._publish.on_sample if self._publish is not None else None
        taps = self._taps
        sample: Sequence[float]
        period_s = self._clock.nominal_period_s
        if arrival_s is not None:
            arrival_s -= len(frames) * period_s
        for frame in frames:
            if arrival_s is not None:
                arrival_s += period_s
            if isinstance(frame, RawFrame):
                counts, counter = frame.counts, frame.counter
                if not plausible(counts):   # damaged on the link: dropped, its time step kept
                    if counter is None:
                        self._clock.skip()
                    continue
                sample = self._calibration.apply(counts)
                railed = self._rails.check(counts)
            else:
                counts, counter, railed = None, None, 0
                sample = self._calibration.apply_values(frame.values)
            t_s, dt_s = stamp(counter, arrival_s)
            attitude = estimate(sample, dt_s, railed)
            if publish is not None:
                publish(t_s, counts, sample, attitude)
            for tap in taps:
                tap(t_s, counts, sample, attitude)
        return len(frames)

    # -- what comes out, besides the samples ---------------------------------------------------

    def next_due_s(self, at_least: int) -> float | None:
        """When the next frame with a message due is stamped (s, sample clock), if at least
        ``at_least`` samples come before it; None if it comes sooner or nothing is published.

        The live loop lets the frames before it wait in the kernel and wakes just before it.
        """
        ahead = self._publisher.samples_until_due() if self._publisher is not None else 0.0
        if ahead < at_least:
            return None
        if ahead >= 1e9:        # nothing due at all (every rate 0)
            return math.inf
        return self._clock.t_s + math.ceil(ahead) * self._clock.period_s   # ceil(ahead) samples after the newest

    def on_idle(self, quiet_s: float) -> None:
        """No frame for ``quiet_s``: the heartbeat goes on, with the sensors reported unhealthy."""
        if self._publisher is not None:
            self._publisher.on_idle(self._clock.t_s + quiet_s)

    @property
    def stats(self) -> DecoderStats:
        """The decoder's counters: frames, errors by kind, frames lost, garbage bytes."""
        return self._decoder.stats

    @property
    def t_s(self) -> float:
        """The latest sample's time on the sample clock (s since the first): the span so far."""
        return self._clock.t_s

    @property
    def sample_index(self) -> int:
        """The latest sample's index on the sample clock (-1 before the first); lost frames leave gaps."""
        return self._clock.index

    @property
    def sample_rate_hz(self) -> float:
        """The sample rate in use: nominal in replays, tracked live."""
        return self._clock.rate_hz

    @property
    def frame_share(self) -> float:
        """The share of the bytes fed that were accepted frames (1.0 before any byte)."""
        return self._decoder.frame_share

    @property
    def railed_mask(self) -> int:
        """The channels railed in the latest sample (bits as :mod:`fusion.saturation` gives them)."""
        return self._rails.mask

    @property
    def rail_episodes(self) -> int:
        """Runs of railed frames since the calibration in use was set."""
        return self._rails.episodes

    @property
    def clip_counts(self) -> list[int]:
        """Railed samples per body channel since the calibration in use was set."""
        return self._rails.clip_counts

    def summary(self) -> str:
        """One line a user reads at the end of a replay and in the live log."""
        return self._decoder.stats.summary(self._clock.t_s)

    def not_frames(self) -> str | None:
        """Why a source read to its end is not a recording of this IMU, or None if it is one."""
        return _not_frames(self._decoder)

    def steering(self) -> Steering:
        """What a MAVLink service steers (:class:`Steering`)."""
        return Steering(self._publisher, self._estimator, self._calibration)


def build_pipeline(cfg: GatewayConfig, calibration: Calibration, endpoints: Sequence[Endpoint] | None,
                   track_arrivals: bool = False, epoch_us: int = 0, tap: SampleTap | None = None) -> Pipeline:
    """The pipeline a config describes; ``endpoints`` None for offline use with no publisher."""
    decoder = make_decoder(cfg.protocol, cfg.frame_variant)
    publisher = None
    if endpoints is not None:
        publisher = Publisher(Identity.for_component(cfg.component, cfg.sysid), endpoints, cfg.rate_hz,
                              cfg.message_rates_hz, decoder.stats, epoch_us)
    return Pipeline(decoder, SampleClock(cfg.rate_hz, track_arrivals), calibration,
                    make_estimator(cfg.estimator), publisher, tap)
