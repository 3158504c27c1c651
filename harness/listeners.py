"""A ground station's end of the gateway's MAVLink: raw datagrams with kernel receive times, or pymavlink's ATTITUDE."""

from __future__ import annotations

import math
import select
import socket
import struct
import threading
import time
from itertools import pairwise
from typing import Any, Callable, NamedTuple

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


class Rx(NamedTuple):
    t_ns: int       # kernel receive time, CLOCK_REALTIME ns (SO_TIMESTAMPNS)
    msg: Any        # pymavlink message
    t: float        # when it was read, time.monotonic() s (to compare with the test's own clock)
    raw: bytes      # the datagram it came in


class Listener:
    """A ground station's UDP socket; each datagram stamped by the kernel as it arrived."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        self.port = self.sock.getsockname()[1]
        self.url = f"udpout:127.0.0.1:{self.port}"   # what the gateway is told
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True            # bad bytes become BAD_DATA, kept like any message
        self.received: list[Rx] = []

    def collect(self, until_monotonic: float, stop: Callable[[Rx], bool] | None = None) -> list[Rx]:
        """Receive until ``time.monotonic() >= until_monotonic`` or ``stop(rx)``; returns what arrived."""
        got: list[Rx] = []
        while (left := until_monotonic - time.monotonic()) > 0:
            if not select.select([self.sock], [], [], min(left, 0.05))[0]:
                continue
            data, ancillary, _, _ = self.sock.recvmsg(65536, 64)
            t_ns, now = time.time_ns(), time.monotonic()
            for level, kind, payload in ancillary:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("qq", payload[:16])
                    t_ns = sec * 1_000_000_000 + nsec
            for msg in self.parser.parse_buffer(data) or []:
                rx = Rx(t_ns, msg, now, data)
                got.append(rx)
                self.received.append(rx)
                if stop is not None and stop(rx):
                    return got
        return got

    def wait_for(self, mtype: str, timeout_s: float, where: Callable[[Any], bool] = lambda m: True) -> Rx:
        found: list[Rx] = []

        def hit(rx: Rx) -> bool:
            if rx.msg.get_type() == mtype and where(rx.msg):
                found.append(rx)
                return True
            return False

        self.collect(time.monotonic() + timeout_s, hit)
        if not found:
            raise AssertionError(f"no {mtype} within {timeout_s} s (got {self.types()})")
        return found[0]

    def of(self, mtype: str) -> list[Rx]:
        return [rx for rx in self.received if rx.msg.get_type() == mtype]

    def messages(self, mtype: str, after: float = -1.0, before: float = float("inf")) -> list[Any]:
        """The ``mtype`` messages read within [after, before) (time.monotonic() s)."""
        return [rx.msg for rx in self.received if rx.msg.get_type() == mtype and after <= rx.t < before]

    def arrivals(self, mtype: str, after: float = -1.0, before: float = float("inf")) -> list[float]:
        return [rx.t for rx in self.received if rx.msg.get_type() == mtype and after <= rx.t < before]

    def types(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for rx in self.received:
            out[rx.msg.get_type()] = out.get(rx.msg.get_type(), 0) + 1
        return out

    def clear(self) -> None:
        self.received.clear()

    def close(self) -> None:
        self.sock.close()


class AttitudeListener:
    """pymavlink on udpin:127.0.0.1:PORT, keeping every ATTITUDE as (arrival s, time_boot_ms, roll, pitch, yaw °)."""

    def __init__(self, port: int) -> None:
        self.connection = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
        self.messages: list[tuple[float, int, float, float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            msg = self.connection.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
            if msg is not None:
                self.messages.append((time.monotonic(), msg.time_boot_ms, math.degrees(msg.roll),
                                      math.degrees(msg.pitch), math.degrees(msg.yaw)))

    def rate_hz(self, start_s: float, end_s: float) -> float:
        """ATTITUDE messages per second that arrived between two monotonic times."""
        return sum(1 for m in list(self.messages) if start_s <= m[0] < end_s) / (end_s - start_s)

    def at(self, time_boot_ms: float) -> tuple[float, float, float] | None:
        """The attitude at IMU time ``time_boot_ms``, interpolated between the two messages around it."""
        messages = list(self.messages)
        for before, after in pairwise(messages):
            if before[1] <= time_boot_ms <= after[1] and after[1] - before[1] < 100:
                share = (time_boot_ms - before[1]) / max(after[1] - before[1], 1)
                roll, pitch, yaw = (b + share * _wrapped(a - b) for a, b in zip(after[2:], before[2:], strict=True))
                return roll, pitch, yaw
        return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.connection.close()

    def __enter__(self) -> "AttitudeListener":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _wrapped(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def angle_error_deg(a: float, b: float) -> float:
    return abs(_wrapped(a - b))
