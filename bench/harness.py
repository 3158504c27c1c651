"""What the live benchmark and the fault suite share: a pty standing in for the serial device, the
gateway as a user starts it, a ground station's socket with kernel receive times, /proc figures.

Everything is real: ``os.openpty`` as the port (reached through a symlink, so it can vanish and
come back under the same name, as /dev/rfcomm0 does), ``python -m gateway.cli`` as a subprocess,
UDP on 127.0.0.1 parsed by pymavlink. Every wait has a deadline.
"""

from __future__ import annotations

import atexit
import os
import select
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import tty
from pathlib import Path
from typing import Any, Callable, NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

from fusion.boards import load_board
from fusion.sim import SCENARIOS, FlightSimulator, SimBlock
from gateway.links.sim import encode_block

ROOT = Path(__file__).resolve().parents[1]
# the checkout whose gateway runs: this one, or another for a before/after comparison
GATEWAY_ROOT = Path(os.environ.get("IMU_GATEWAY_ROOT", ROOT))
RATE_HZ = 510.0
START_TIMEOUT_S = 15.0
_CLK_TCK = os.sysconf("SC_CLK_TCK")
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)


def flight_frames(seconds: float, seed: int = 11, scenario: str = "flight") -> tuple[SimBlock, list[bytes]]:
    """A simulated flight on TS2 at 4 g (the gateway's defaults) and its protocol-1 frames, one each."""
    sim = FlightSimulator(SCENARIOS[scenario], load_board("ts2").calibration("4g"), RATE_HZ, seed)
    block = sim.next_block(int(round(seconds * RATE_HZ)))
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


class Gateway:
    """``python -m gateway.cli run ARGS``, its log in a file, HOME and the parameter file in a tmp dir."""

    def __init__(self, args: list[str], workdir: Path) -> None:
        self.workdir = workdir
        self.err_path = workdir / f"gateway-{time.monotonic_ns()}.log"
        env = dict(os.environ, HOME=str(workdir), XDG_CONFIG_HOME=str(workdir / ".config"),
                   PYTHONPATH=str(GATEWAY_ROOT))
        with open(self.err_path, "wb") as err:
            self.proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", "run", *args,
                                          "--params-file", str(workdir / "params.yaml")],
                                         cwd=GATEWAY_ROOT, env=env, stdin=subprocess.DEVNULL,
                                         stdout=subprocess.DEVNULL, stderr=err)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def log(self) -> str:
        return self.err_path.read_text(errors="replace")

    def wait_for_log(self, text: str, timeout_s: float = START_TIMEOUT_S) -> float:
        """Monotonic time at which ``text`` was first seen in the log."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.log():
                return time.monotonic()
            if self.proc.poll() is not None:
                raise AssertionError(f"gateway exited {self.proc.returncode}:\n{self.log()}")
            time.sleep(0.01)
        raise AssertionError(f"no {text!r} in the gateway's log within {timeout_s} s:\n{self.log()}")

    def cpu_s(self) -> float:
        """User + system CPU seconds the process has used."""
        fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK

    def rss_kb(self) -> int:
        for line in Path(f"/proc/{self.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
        raise AssertionError("no VmRSS")

    def stop(self, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode

    def kill9(self) -> None:
        self.proc.kill()
        self.proc.wait(5)


class Rx(NamedTuple):
    t_ns: int       # kernel receive time, CLOCK_REALTIME ns (SO_TIMESTAMPNS)
    msg: Any        # pymavlink message


class Listener:
    """A ground station's UDP socket; each datagram stamped by the kernel as it arrived."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        self.url = f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.received: list[Rx] = []

    def collect(self, until_monotonic: float, stop: Callable[[Rx], bool] | None = None) -> None:
        while (left := until_monotonic - time.monotonic()) > 0:
            if not select.select([self.sock], [], [], min(left, 0.05))[0]:
                continue
            data, ancillary, _, _ = self.sock.recvmsg(65536, 64)
            t_ns = time.time_ns()
            for level, kind, payload in ancillary:
                if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("qq", payload[:16])
                    t_ns = sec * 1_000_000_000 + nsec
            for msg in self.parser.parse_buffer(data) or []:
                rx = Rx(t_ns, msg)
                self.received.append(rx)
                if stop is not None and stop(rx):
                    return

    def wait_for(self, mtype: str, timeout_s: float, where: Callable[[Any], bool] = lambda m: True) -> Rx:
        found: list[Rx] = []

        def hit(rx: Rx) -> bool:
            if rx.msg.get_type() == mtype and where(rx.msg):
                found.append(rx)
                return True
            return False

        self.collect(time.monotonic() + timeout_s, hit)
        if not found:
            raise AssertionError(f"no {mtype} within {timeout_s} s")
        return found[0]

    def of(self, mtype: str) -> list[Rx]:
        return [rx for rx in self.received if rx.msg.get_type() == mtype]

    def clear(self) -> None:
        self.received.clear()

    def close(self) -> None:
        self.sock.close()


def workdir() -> Path:
    """A fresh folder for a gateway's HOME, parameters, log and recordings; removed at exit."""
    folder = Path(tempfile.mkdtemp(prefix="imu-gateway-bench-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q / 100 * len(ordered)))]
