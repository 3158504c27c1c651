"""A pty standing in for the IMU's serial device, and the simulated flight the board would send over it."""

from __future__ import annotations

import os
import select
import time
import tty
from pathlib import Path

from fusion.boards import load_board
from fusion.sim import SCENARIOS, FlightSimulator, SimBlock
from gateway.links.sim import encode_block

RATE_HZ = 510.0


def flight(seconds: float, seed: int = 5, scenario: str = "flight") -> SimBlock:
    """A simulated flight on TS2 at 4 g (the gateway's defaults)."""
    sim = FlightSimulator(SCENARIOS[scenario], load_board("ts2").calibration("4g"), RATE_HZ, seed)
    return sim.next_block(int(round(seconds * RATE_HZ)))


def flight_frames(seconds: float, seed: int = 11, scenario: str = "flight") -> tuple[SimBlock, list[bytes]]:
    """A simulated flight on TS2 at 4 g (the gateway's defaults) and its protocol-1 frames, one each."""
    block = flight(seconds, seed, scenario)
    data = encode_block(block)
    # frames end at their end byte; escapes never contain 0xFC, so splitting there is exact
    frames = [part + b"\xfc" for part in data.split(b"\xfc")[:-1]]
    assert len(frames) == len(block.t_s)
    return block, frames


class PtyDevice:
    """A serial device at ``path`` (a symlink to a pty's slave) that can vanish and come back."""

    def __init__(self, path: Path, present: bool = True) -> None:
        self.path = path
        self.master: int | None = None
        self.slave: int | None = None
        if present:
            self.appear()

    @property
    def source(self) -> str:
        return f"{self.path},115200"

    def appear(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        tmp = self.path.with_suffix(".new")
        os.symlink(os.ttyname(self.slave), tmp)
        os.replace(tmp, self.path)

    def vanish(self) -> None:
        """The device goes: its name disappears and the open port hangs up."""
        try:
            self.path.unlink()
        except FileNotFoundError:
            pass
        for fd in (self.master, self.slave):
            if fd is not None:
                os.close(fd)
        self.master = self.slave = None

    def write(self, data: bytes, timeout_s: float = 5.0) -> None:
        """All of ``data`` into the master, blocking (the pty's buffer is the flow control)."""
        assert self.master is not None
        view = memoryview(data)
        deadline = time.monotonic() + timeout_s
        while view:
            try:
                view = view[os.write(self.master, view):]
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise TimeoutError("the gateway stopped reading the pty") from None
                select.select([], [self.master], [], 0.05)

    def close(self) -> None:
        self.vanish()
