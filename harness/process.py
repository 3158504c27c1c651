"""The gateway as a subprocess, as a user starts it: its output in files (never a full pipe), every wait bounded."""

from __future__ import annotations

import atexit
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, ClassVar, Sequence, TypeVar

from harness import warm

ROOT = Path(__file__).resolve().parents[1]
# the checkout whose gateway runs: this one, or another for a before/after comparison of a benchmark
GATEWAY_ROOT = Path(os.environ.get("IMU_GATEWAY_ROOT", ROOT))
START_TIMEOUT_S = 15.0   # interpreter + numpy + pymavlink import on a loaded 2-core machine
_CLK_TCK = os.sysconf("SC_CLK_TCK")
_G = TypeVar("_G", bound="Gateway")


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A UDP (or, with ``socket.SOCK_STREAM``, TCP) port on 127.0.0.1 nobody holds now (so nothing
    started here touches a ground station on 14550)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for(condition: Callable[[], Any], timeout_s: float, what: str, every_s: float = 0.1) -> Any:
    """The first truthy value of ``condition()``; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(every_s)


def workdir() -> Path:
    """A fresh folder for a gateway's HOME, parameters, log and recordings; removed at exit."""
    folder = Path(tempfile.mkdtemp(prefix="imu-gateway-bench-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    return folder


class Gateway:
    """``python -m gateway.cli ARGS`` started at once, with stdout and stderr in files in ``folder``.

    ARGS that begin with an option are ``run``'s. ``run`` gets a ``--params-file`` in ``folder``
    unless ARGS name one, and HOME and XDG_CONFIG_HOME are ``folder`` as well, so no gateway
    started here reads or writes the user's overrides. ``n`` numbers the gateways sharing a folder
    (their files are ``gateway{n}.*``); by default the next free number. ``cold``: start it as
    ``python -m gateway.cli`` even where :attr:`warm_start` is set.
    """

    # The tests start theirs warm (harness.warm: 0.05 s of CPU instead of 0.25 s; tests/conftest.py
    # sets this); the benchmarks, which measure a gateway's CPU and memory from its start, cold.
    warm_start: ClassVar[bool] = False

    def __init__(self, args: Sequence[str], folder: Path, n: int | None = None, cold: bool = False) -> None:
        args = list(args)
        if not args or args[0].startswith("-"):
            args = ["run", *args]
        if n is None:
            n = len(list(folder.glob("gateway*.stderr")))
        if args[0] == "run" and "--params-file" not in args:
            args += ["--params-file", str(folder / f"gateway{n}.params.yaml")]
        self.args = args
        self.out_path = folder / f"gateway{n}.stdout"
        self.err_path = folder / f"gateway{n}.stderr"
        env = dict(os.environ, HOME=str(folder), XDG_CONFIG_HOME=str(folder / ".config"),
                   PYTHONPATH=str(GATEWAY_ROOT))
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            options: dict[str, Any] = dict(cwd=GATEWAY_ROOT, env=env, stdin=subprocess.DEVNULL, stdout=out, stderr=err)
            self.proc: subprocess.Popen | warm.WarmProcess
            if self.warm_start and not cold and GATEWAY_ROOT == ROOT:
                self.proc = warm.popen(args, **options)
            else:
                self.proc = subprocess.Popen(warm.cold_command(args), **options)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stderr(self) -> str:
        """The gateway's log so far."""
        return self.err_path.read_text(errors="replace")

    def wait_for_log(self, text: str, timeout_s: float = START_TIMEOUT_S) -> float:
        """Monotonic time at which ``text`` was first seen in the log; AssertionError if the gateway
        exits or the time is up first."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.stderr():
                return time.monotonic()
            assert self.proc.poll() is None, f"gateway exited {self.proc.returncode}:\n{self.stderr()}"
            time.sleep(0.01)
        raise AssertionError(f"no {text!r} in the gateway's log within {timeout_s} s:\n{self.stderr()}")

    def cpu_s(self) -> float:
        """User + system CPU seconds the process has used."""
        fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / _CLK_TCK

    def rss_kb(self) -> int:
        for line in Path(f"/proc/{self.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
        raise AssertionError("no VmRSS")

    def terminate(self, timeout_s: float = 5.0) -> int:
        """SIGTERM, then the exit status; fails (and kills) if it does not stop in time."""
        self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"gateway still running {timeout_s} s after SIGTERM:\n{self.stderr()}") from None

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGTERM if it still runs, SIGKILL if that does not stop it in time; the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
        return self.proc.wait()

    def kill(self) -> None:
        """SIGKILL (kill -9: no clean-up) if it still runs."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)

    def __enter__(self: _G) -> _G:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
