"""The gateway's data path: frame decoder → sample clock → calibration → estimator → publisher."""

from __future__ import annotations

from typing import Callable, Sequence

from fusion.boards import Calibration
from fusion.estimators import make_estimator
from fusion.estimators.base import Attitude, Estimator
from fusion.saturation import RailDetector
from gateway.clock import SampleClock
from gateway.config import GatewayConfig
from gateway.framing import Protocol1Decoder, Protocol2Decoder, RawFrame, ValueFrame, make_decoder
from gateway.mavlink.endpoints import Endpoint
from gateway.mavlink.publisher import Identity, Publisher
from gateway.screen import FrameScreen, LinkLock

# (t_s, counts or None, calibrated sample, attitude) for each sample, e.g. for export or scoring
SampleTap = Callable[[float, "Sequence[int] | None", Sequence[float], Attitude], None]


class Pipeline:
    """Each stage is a plain object with one job; this only wires them in order."""

    def __init__(self, decoder: Protocol1Decoder | Protocol2Decoder, clock: SampleClock,
                 calibration: Calibration, estimator: Estimator, publisher: Publisher | None,
                 tap: SampleTap | None = None) -> None:
        self.decoder = decoder
        self.clock = clock
        self.calibration = calibration
        self.rails = RailDetector(calibration)
        self.screen = FrameScreen(calibration, decoder.stats, 1.0 / clock.nominal_period_s)
        self.estimator = estimator
        self.publisher = publisher
        # what sees every sample besides the publisher (export, a gyro calibration, the web view):
        # a tuple, so the per-frame loop reads one attribute and adding or removing never races it
        self.taps: tuple[SampleTap, ...] = (tap,) if tap is not None else ()
        # a live link's frames wait for a run of consistent ones (see LinkLock); recordings need none
        self.lock: LinkLock | None = None
        if publisher is not None:
            publisher.set_rails(self.rails)

    def add_tap(self, tap: SampleTap) -> None:
        """Call ``tap`` with every sample from the next frame on."""
        self.taps = self.taps + (tap,)

    def remove_tap(self, tap: SampleTap) -> None:
        """Stop calling ``tap`` (a tap that was never added is ignored)."""
        self.taps = tuple(t for t in self.taps if t is not tap)

    def set_calibration(self, calibration: Calibration) -> None:
        """Calibrate from the next frame on with ``calibration`` (a parameter change, a gyro calibration)."""
        self.calibration = calibration
        self.rails = RailDetector(calibration)
        self.screen = FrameScreen(calibration, self.decoder.stats, 1.0 / self.clock.nominal_period_s)
        if self.publisher is not None:
            self.publisher.set_rails(self.rails)

    def feed(self, data: bytes, arrival_s: float | None = None) -> int:
        """Bytes from the link (arrival time on the monotonic clock, live only) → samples out."""
        frames: Sequence[RawFrame | ValueFrame] = self.decoder.feed(data)
        if self.lock is not None:
            frames = self.lock.admit(frames)
        return self.feed_frames(frames, arrival_s)

    def feed_frames(self, frames: Sequence[RawFrame | ValueFrame], arrival_s: float | None = None) -> int:
        """Decoded frames → samples out: the byte path's tail, and the way in for recordings of samples.

        Frames read together waited in the link's buffer: the newest arrived at ``arrival_s``, each
        older one a sample period before the next. Stamped so, a reader that stalled (a busy machine,
        a deferred read) and then reads the backlog at once neither moves the time stamps nor looks
        like an outage to the clock.
        """
        stamp, estimate, plausible = self.clock.stamp, self.estimator.update, self.screen.accept
        publish = self.publisher.on_sample if self.publisher is not None else None
        taps = self.taps
        sample: Sequence[float]
        period_s = self.clock.nominal_period_s
        if arrival_s is not None:
            arrival_s -= len(frames) * period_s
        for frame in frames:
            if arrival_s is not None:
                arrival_s += period_s
            if isinstance(frame, RawFrame):
                counts, counter = frame.counts, frame.counter
                if not plausible(counts):   # damaged on the link: dropped, its time step kept
                    if counter is None:
                        self.clock.skip()
                    continue
                sample = self.calibration.apply(counts)
                railed = self.rails.check(counts)
            else:
                counts, counter, railed = None, None, 0
                sample = self.calibration.apply_values(frame.values)
            t_s, dt_s = stamp(counter, arrival_s)
            attitude = estimate(sample, dt_s, railed)
            if publish is not None:
                publish(t_s, counts, sample, attitude)
            for tap in taps:
                tap(t_s, counts, sample, attitude)
        return len(frames)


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
