"""The built-in simulated IMU (``sim``): protocol-1 bytes paced at the sample rate, live."""

from __future__ import annotations

import time

from fusion.boards import Calibration
from fusion.sim import SCENARIOS, FlightSimulator, SimBlock
from gateway.framing import encode_protocol1

_SIMULATE_AHEAD_S = 0.5


class SimLink:
    """The simulator's flight, released on the wall clock; it keeps its truth (``simulator``)."""

    at_end = False
    realtime = True
    reconnects = 0
    recorder = None
    connected = True

    def __init__(self, calibration: Calibration, rate_hz: float, scenario: str = "flight",
                 seed: int = 0) -> None:
        self.name = f"sim ({scenario})"
        self.rate_hz = rate_hz
        self.simulator = FlightSimulator(SCENARIOS[scenario], calibration, rate_hz, seed)
        self._start = time.monotonic()
        self._sent = 0
        self._batch = max(1, round(rate_hz / 25))
        self._ahead = max(self._batch, round(rate_hz * _SIMULATE_AHEAD_S))
        self._frames: list[bytes] = []     # simulated, encoded, not yet released

    def read(self, timeout_s: float) -> bytes:
        """The frames due by now, in batches of ~40 ms, as a Bluetooth serial port delivers them
        (its latency is tens of ms).

        A simulator block costs ~400 µs of numpy set-up whatever its length, so the flight is
        simulated half a second ahead and released in batches: 1 % of a core for 40 ms blocks,
        a tenth of that this way.
        """
        elapsed_s = time.monotonic() - self._start
        due = int(elapsed_s * self.rate_hz) - self._sent
        if due < self._batch:
            time.sleep(max(0.0, min(timeout_s, (self._sent + self._batch) / self.rate_hz - elapsed_s)))
            return b""
        while len(self._frames) < due:
            self._frames.extend(encode_frames(self.simulator.next_block(max(self._ahead, due))))
        out, self._frames = self._frames[:due], self._frames[due:]
        self._sent += due
        return b"".join(out)

    def fileno(self) -> None:
        """No descriptor: the live loop paces this source on its own clock."""
        return None

    def close(self) -> None:
        pass


def encode_frames(block: SimBlock, with_counter: bool = True) -> list[bytes]:
    """The block as protocol-1 frames, one bytes object each, as the board sends them."""
    counts = block.counts.tolist()
    if with_counter:
        return [encode_protocol1(c, k) for c, k in zip(counts, block.counters.tolist(), strict=True)]
    return [encode_protocol1(c) for c in counts]


def encode_block(block: SimBlock, with_counter: bool = True) -> bytes:
    """The block as protocol-1 bytes, as the board sends them."""
    return b"".join(encode_frames(block, with_counter))
