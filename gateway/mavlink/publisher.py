"""MAVLink 2 telemetry from samples, with message rates of their own on every link.

The publisher puts three parts together: what is due on which link (``schedule``), the messages'
field values from the latest sample (``telemetry``), and each link's packer (``packer``). A message
is built once per sample it is due on, whatever the number of links due, and only when some link is
due.
"""

from __future__ import annotations

from typing import Sequence

from pymavlink.dialects.v20 import common as mavlink

from fusion.estimators.base import Attitude
from fusion.saturation import RailDetector
from gateway.framing import DecoderStats
from gateway.mavlink.endpoints import Endpoint
from gateway.mavlink.packer import FORMATS, Identity, LinkPackers
from gateway.mavlink.schedule import LinkRates, Schedule
from gateway.mavlink.telemetry import Telemetry


class Publisher:
    """Turns samples into MAVLink packets, each link at its own rates."""

    def __init__(self, identity: Identity, endpoints: Sequence[Endpoint], sample_rate_hz: float,
                 rates_hz: dict[str, float], decoder_stats: DecoderStats, epoch_us: int = 0) -> None:
        self.identity = identity
        self.telemetry = Telemetry(identity, decoder_stats, sample_rate_hz, epoch_us)
        self.schedule = Schedule(endpoints, sample_rate_hz, rates_hz)
        self.defaults_hz = self.schedule.defaults_hz
        self.packers = LinkPackers(identity, endpoints, lambda: self.telemetry.time_us)

    def sign(self, key: bytes, timestamp: int) -> None:
        """Sign every packet from now on; each link is its own signing stream (its link id)."""
        self.packers.sign(key, timestamp)

    def set_rails(self, rails: RailDetector) -> None:
        """The railed-channel detector the pipeline feeds (a new one with each calibration)."""
        self.telemetry.set_rails(rails)

    @property
    def time_us(self) -> int:
        """The sample clock as a Unix time (µs), for tlog stamps and SYSTEM_TIME."""
        return self.telemetry.time_us

    @property
    def time_boot_ms(self) -> int:
        return self.telemetry.time_boot_ms

    def link_for(self, endpoint: Endpoint) -> LinkRates:
        return self.schedule.link_for(endpoint)

    def set_rate(self, endpoint: Endpoint, name: str, hz: float | None) -> None:
        self.schedule.set_rate(endpoint, name, hz)

    def set_default_rate(self, name: str, hz: float) -> None:
        """A new rate for ``name`` on every link, replacing what links asked for."""
        self.schedule.set_default_rate(name, hz)

    def build(self, name: str) -> mavlink.MAVLink_message | None:
        """The message ``name`` from the latest sample (None where there is nothing to say)."""
        values = self.telemetry.fields[name]()
        return FORMATS[name].message(values) if values is not None else None

    def on_sample(self, t_s: float, counts: Sequence[int] | None, sample: Sequence[float],
                  attitude: Attitude) -> None:
        """One calibrated sample (body g, °/s) at IMU time ``t_s``; ``counts`` None for protocol 2."""
        self.telemetry.on_sample(t_s, counts, sample, attitude)
        if not self.schedule.advance():
            return
        fields, packers = self.telemetry.fields, self.packers
        for name, endpoints in self.schedule.due():
            values = fields[name]()
            if values is not None:
                packers.send_fields(name, values, endpoints)
        warning = self.telemetry.rail_warning()
        if warning is not None:
            packers.send(packers.mav.statustext_encode(mavlink.MAV_SEVERITY_WARNING, warning.encode()[:50]))

    def samples_until_due(self) -> float:
        """Samples until the next one a message goes out on (inf: none): the live loop need not wake before."""
        return self.schedule.samples_until_due()

    def on_idle(self, t_s: float) -> None:
        """No frames lately: heartbeat and status go on, reporting the sensors unhealthy."""
        self.telemetry.on_idle(t_s)
        for name in ("HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME"):
            endpoints = self.schedule.sending(name)
            if endpoints:
                values = self.telemetry.fields[name]()
                if values is not None:
                    self.packers.send_fields(name, values, endpoints)
