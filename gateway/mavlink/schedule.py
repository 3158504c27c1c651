"""What is due: each link's message rates on the sample clock, and the SR_ parameters that set them.

Messages go out on the sample clock (every N-th sample, N fractional so 50 Hz from 510 Hz is 50 Hz,
not 51), so a replay's output is the same every time. Each link has rates of its own: the defaults
(the SR_ parameters), then what its ground station asked for.
"""

from __future__ import annotations

from typing import Callable, Sequence

from gateway.mavlink.endpoints import Endpoint
from gateway.mavlink.parameters import REAL32, Param

DEFAULT_RATES_HZ = {"HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "SYSTEM_TIME": 1.0, "ATTITUDE": 50.0,
                    "ATTITUDE_QUATERNION": 0.0, "RAW_IMU": 10.0, "SCALED_IMU": 10.0, "HIGHRES_IMU": 10.0,
                    "VIBRATION": 2.0}
PUBLISHED = tuple(DEFAULT_RATES_HZ)
# SR_ and the message's name, shortened where it would pass MAVLink's 16 characters
RATE_PARAM_NAMES = {name: "SR_" + {"ATTITUDE_QUATERNION": "ATT_QUAT"}.get(name, name) for name in PUBLISHED}
_NEVER = float("inf")


class LinkRates:
    """One endpoint's message rates: defaults, then what its ground station asked for."""

    def __init__(self, endpoint: Endpoint, defaults_hz: dict[str, float], sample_rate_hz: float) -> None:
        self.endpoint = endpoint
        self.defaults_hz = defaults_hz
        self.sample_rate_hz = sample_rate_hz
        self.rates_hz = dict(defaults_hz)
        # samples between two sends; fractional, so 50 Hz from 510 Hz is 50 Hz, not 51
        self.every: dict[str, float] = {}
        self.next_index: dict[str, float] = {}
        for name in defaults_hz:
            self.set(name, None, 0)

    def set(self, name: str, hz: float | None, now_index: int) -> None:
        """``hz`` None restores the default; 0 stops the message."""
        hz = self.defaults_hz[name] if hz is None else hz
        self.rates_hz[name] = hz
        if hz > 0:
            self.every[name] = max(1.0, self.sample_rate_hz / hz)
            self.next_index[name] = now_index
        else:
            self.every[name] = 0.0
            self.next_index[name] = _NEVER


class Schedule:
    """Which message is due on which link at which sample."""

    def __init__(self, endpoints: Sequence[Endpoint], sample_rate_hz: float, rates_hz: dict[str, float]) -> None:
        self.defaults_hz = {**DEFAULT_RATES_HZ, **rates_hz}
        self.links = [LinkRates(e, self.defaults_hz, sample_rate_hz) for e in endpoints]
        self.index = -1          # the latest sample's
        self._next_due = 0.0

    def link_for(self, endpoint: Endpoint) -> LinkRates:
        return next(link for link in self.links if link.endpoint is endpoint)

    def set_rate(self, endpoint: Endpoint, name: str, hz: float | None) -> None:
        self.link_for(endpoint).set(name, hz, self.index + 1)
        self._next_due = min(self._next_due, self.index + 1)

    def set_default_rate(self, name: str, hz: float) -> None:
        """A new rate for ``name`` on every link, replacing what links asked for."""
        self.defaults_hz[name] = hz
        for link in self.links:
            link.set(name, None, self.index + 1)
        self._next_due = min(self._next_due, self.index + 1)

    def advance(self) -> bool:
        """One more sample; True when some message may be due on it."""
        self.index += 1
        return self.index >= self._next_due

    def due(self) -> list[tuple[str, list[Endpoint]]]:
        """The messages due on the latest sample, each with the links it is due on."""
        index, next_due, out = self.index, _NEVER, []
        for name in PUBLISHED:
            due = []
            for link in self.links:
                at = link.next_index[name]
                if at <= index:
                    due.append(link.endpoint)
                    # from the schedule, not from now, so the mean rate is exact
                    at = link.next_index[name] = max(at + link.every[name], index + 0.5)
                next_due = min(next_due, at)
            if due:
                out.append((name, due))
        self._next_due = next_due
        return out

    def sending(self, name: str) -> list[Endpoint]:
        """The links ``name`` is on for (at any rate)."""
        return [link.endpoint for link in self.links if link.every[name]]

    def samples_until_due(self) -> float:
        """Samples until the next one a message goes out on (inf: none): the live loop need not wake before."""
        return self._next_due - self.index


def rate_params(defaults_hz: dict[str, float], set_default: Callable[[str, float], None]) -> list[Param]:
    """SR_*: each message's rate on every link (a link's own MAV_CMD_SET_MESSAGE_INTERVAL comes on top)."""
    def param(name: str) -> Param:
        return Param(RATE_PARAM_NAMES[name], REAL32, "Hz", f"{name} messages per second, 0 off",
                     lambda: defaults_hz[name], lambda hz: set_default(name, hz), 0.0, 1000.0)
    return [param(name) for name in PUBLISHED]
