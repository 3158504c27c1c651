"""What the subprocess tests share: the gateway as a user starts it, and free loopback ports."""

from __future__ import annotations

import os
import re
import select
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fusion.boards import load_board
from fusion.sim import SCENARIOS, FlightSimulator, SimBlock
from gateway.files.capture import CaptureHeader, CaptureWriter
from gateway.links.sim import encode_block

ROOT = Path(__file__).parents[1]
START_TIMEOUT_S = 10.0   # interpreter + numpy + pymavlink import on a loaded 2-core machine

# The modules that run scipy, filterpy or matplotlib in the test process run on one test worker:
# importing that stack costs about 1.5 s of CPU in each worker that needs it, and the suite's wall
# time on two cores is its CPU time. (Their module fixtures are made once as well.)
SCIENCE_GROUP = pytest.mark.xdist_group("science")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 nobody holds now (so no test touches a ground station on 14550)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Gateway:
    """``python -m gateway.cli ARGS`` with stdout and stderr in files (never a full pipe).

    ``run`` gets a ``--params-file`` in ``log_dir`` unless the test names one, so no gateway a test
    starts reads or writes the user's overrides (HOME is a temporary folder too: tests/conftest.py).
    """

    def __init__(self, args: list[str], log_dir: Path, n: int) -> None:
        if args[:1] == ["run"] and "--params-file" not in args:
            args = [*args, "--params-file", str(log_dir / f"gateway{n}.params.yaml")]
        self.args = args
        self.out_path = log_dir / f"gateway{n}.stdout"
        self.err_path = log_dir / f"gateway{n}.stderr"
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            self.proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", *args], cwd=ROOT,
                                         stdin=subprocess.DEVNULL, stdout=out, stderr=err)

    def stderr(self) -> str:
        return self.err_path.read_text(errors="replace")

    def wait_for_log(self, text: str, timeout_s: float = START_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.stderr():
                return
            assert self.proc.poll() is None, f"gateway exited {self.proc.returncode}:\n{self.stderr()}"
            time.sleep(0.02)
        raise AssertionError(f"no {text!r} in the gateway's log within {timeout_s} s:\n{self.stderr()}")

    def terminate(self, timeout_s: float = 5.0) -> int:
        """SIGTERM, then the exit status; fails (and kills) if it does not stop in time."""
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"gateway still running {timeout_s} s after SIGTERM:\n{self.stderr()}") from None

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)


# ---------------------------------------------------------------- recordings

RATE_HZ = 510.0
CHUNK_FRAMES = 10           # ~20 ms of frames per chunk, as a live read delivers them
HEADER = CaptureHeader("ts2", "4g", 1, None, RATE_HZ, 1_800_000_000.0)


def flight(seconds: float, seed: int = 5) -> SimBlock:
    """A simulated flight on TS2 at 4 g."""
    sim = FlightSimulator(SCENARIOS["flight"], load_board("ts2").calibration("4g"), RATE_HZ, seed)
    return sim.next_block(int(seconds * RATE_HZ))


def chunks_of(block: SimBlock, frames: int = CHUNK_FRAMES) -> list[tuple[float, bytes]]:
    """``(arrival_s, bytes)`` as a live link would deliver the block: one read per ``frames`` frames."""
    out = []
    for start in range(0, len(block.t_s), frames):
        piece = SimBlock(*(column[start:start + frames] for column in block))
        # read just after its last frame was sampled
        out.append((float(piece.t_s[-1]) + 1 / RATE_HZ, encode_block(piece)))
    return out


def write_capture(path: Path, chunks: list[tuple[float, bytes]], header: CaptureHeader = HEADER) -> Path:
    writer = CaptureWriter(str(path), header)
    for arrival_s, data in chunks:
        writer.write(data, arrival_s)
    writer.close()
    return path


# ---------------------------------------------------------------- MAVProxy, a real ground station

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).with_name("mavproxy.py"))
needs_mavproxy = pytest.mark.skipif(not os.path.exists(MAVPROXY), reason="MAVProxy not installed "
                                    "(make test installs it: pip install --no-deps MAVProxy)")


class MavProxy:
    """mavproxy.py with its console on pipes; lines read with a deadline, never a blocking read."""

    def __init__(self, args: list[str], home: Path) -> None:
        home.mkdir(exist_ok=True)
        # unbuffered: each console line reaches the pipe when printed, not when a block fills
        self.proc = subprocess.Popen([sys.executable, MAVPROXY, *args, "--nodtr", "--state-basedir", str(home)],
                                     cwd=home, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.lines: list[str] = []
        self._partial = b""      # the console's bytes after its last newline

    def command(self, text: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def wait_for(self, pattern: str, timeout_s: float, since: int = 0) -> re.Match:
        """The first line from line ``since`` on that matches."""
        deadline = time.monotonic() + timeout_s
        regex = re.compile(pattern)
        checked = since
        while True:
            for line in self.lines[checked:]:
                found = regex.search(line)
                if found:
                    return found
            checked = len(self.lines)
            if time.monotonic() > deadline:
                raise AssertionError(f"MAVProxy printed no {pattern!r} in {timeout_s} s:\n" + "\n".join(self.lines))
            # the pipe's own descriptor, read whole: a buffered readline() keeps the lines after the
            # first in its buffer, where select() cannot see them, until MAVProxy prints again
            assert self.proc.stdout is not None
            fd = self.proc.stdout.fileno()
            ready, _, _ = select.select([fd], [], [], 0.1)
            if ready:
                data = os.read(fd, 65536)
                if not data:
                    raise AssertionError("MAVProxy exited:\n" + "\n".join(self.lines))
                *complete, self._partial = (self._partial + data).split(b"\n")
                self.lines.extend(line.decode(errors="replace").rstrip() for line in complete)

    def shown(self, name: str, expected: float, timeout_s: float = 5.0) -> float:
        """What ``param show NAME`` prints, asked again until it is ``expected`` or the time is up.

        MAVProxy's ``param set`` is queued and its cache updated when the PARAM_VALUE comes back, so
        a ``param show`` right after a set can still print the old value on a busy machine.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            since = len(self.lines)
            self.command(f"param show {name}")
            value = float(self.wait_for(rf"{name}\s+([-\d.e+]+)", timeout_s, since).group(1))
            if value == pytest.approx(expected) or time.monotonic() > deadline:
                return value
            time.sleep(0.2)

    def close(self) -> None:
        if self.proc.stdin:
            self.proc.stdin.close()
        self.proc.kill()
        self.proc.wait(5)
