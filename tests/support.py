"""What the tests share beyond harness/ (the gateway subprocess, ports, pty, listeners, browser):
the science tests' worker group, recordings in capture files, and MAVProxy as a ground station."""

from __future__ import annotations

import math
import os
import re
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fusion.recordings import ReferenceTrial
from fusion.sim import SimBlock
from gateway.files.capture import CaptureHeader, CaptureWriter
from gateway.links.sim import encode_block
from harness.device import RATE_HZ

# The modules that run scipy, filterpy or matplotlib in the test process run on one test worker:
# importing that stack costs about 1.5 s of CPU in each worker that needs it, and the suite's wall
# time on two cores is its CPU time. (Their module fixtures are made once as well.)
SCIENCE_GROUP = pytest.mark.xdist_group("science")


# ---------------------------------------------------------------- recordings

CHUNK_FRAMES = 10           # ~20 ms of frames per chunk, as a live read delivers them
HEADER = CaptureHeader("ts2", "4g", 1, None, RATE_HZ, 1_800_000_000.0)


def chunks_of(block: SimBlock, frames: int = CHUNK_FRAMES) -> list[tuple[float, bytes]]:
    """``(arrival_s, bytes)`` as a live link would deliver the block: one read per ``frames`` frames."""
    out = []
    for start in range(0, len(block.t_s), frames):
        piece = SimBlock(*(column[start:start + frames] for column in block))
        # read just after its last frame was sampled
        out.append((float(piece.t_s[-1]) + 1 / RATE_HZ, encode_block(piece)))
    return out


def still_tilt_check_deg(trial: ReferenceTrial, seconds: float = 1.0) -> float:
    """Angle (°) between mean accelerometer and reference gravity over the first ``seconds`` with a reference.

    A still board's specific force is −down: a sign or axis mistake in a
    reader shows here as tens of degrees, a good conversion as one or two.
    """
    known = np.flatnonzero(np.isfinite(trial.down_body).all(axis=1))
    if not len(known):
        return math.nan
    first = known[:max(1, int(seconds * trial.rate_hz))]
    acc = -trial.accel_g[first].mean(axis=0)
    ref = trial.down_body[first].mean(axis=0)
    cos = float(np.dot(acc, ref) / (np.linalg.norm(acc) * np.linalg.norm(ref)))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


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
