"""The built-in simulated IMU (``sim``): protocol-1 bytes paced at the sample rate, live."""

from __future__ import annotations

import time

from fusion.boards import Calibration
from gateway.simulator import SCENARIOS, FlightSimulator, encode_block


class SimLink:
    at_end = False
    reconnects = 0

    def __init__(self, calibration: Calibration, rate_hz: float, scenario: str = "flight",
                 seed: int = 0) -> None:
        self.name = f"sim ({scenario})"
        self.rate_hz = rate_hz
        self.simulator = FlightSimulator(SCENARIOS[scenario], calibration, rate_hz, seed)
        self._start = time.monotonic()
        self._sent = 0

    def read(self, timeout_s: float) -> bytes:
        due = int((time.monotonic() - self._start) * self.rate_hz) - self._sent
        if due <= 0:
            time.sleep(max(0.0, min(timeout_s, (self._sent + 1) / self.rate_hz - (time.monotonic() - self._start))))
            return b""
        self._sent += due
        return encode_block(self.simulator.next_block(due))

    def close(self) -> None:
        pass
