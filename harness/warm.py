"""Gateways started warm: forked from a server that has already imported what ``run`` and ``replay`` import.

A cold start of ``python -m gateway.cli`` costs 0.25 s of CPU, nearly all of it imports (numpy,
pymavlink's dialect, PyYAML, the gateway itself), and the suite starts about a hundred gateways on
two cores. Forked from a server that has done those imports once, and frozen them out of the
collector's reach (``gc.freeze``: the child's collections would otherwise copy every page it
shares), a start costs 0.05 s.

From the fork on, the child is what the console command runs: ``gateway.cli.main`` in its own
process, with its own pid, argv, environment, working folder and standard streams, Python's
default signal handlers, and the interpreter's own exit (threads joined, ``atexit`` handlers run,
streams flushed). What a warm start leaves out is the interpreter's start and the imports: the
tests of those (the console script, every module imported alone) and the benchmarks (a gateway's
CPU and memory from its start) start cold.

:func:`popen` and :func:`run` take ``gateway.cli``'s arguments and what a test uses of
``subprocess.Popen`` and ``subprocess.run``. Each test process has one server, started at its
first warm start; its children are killed when that process exits. ``IMU_GATEWAY_COLD_STARTS=1``
starts every one of them cold instead (``python -m gateway.cli``), to compare.
"""

from __future__ import annotations

import atexit
import gc
import json
import os
import selectors
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path
from typing import IO, Any, Sequence

from gateway import cli

ROOT = Path(__file__).resolve().parents[1]
_MAX_MESSAGE = 1 << 20          # a request: argv and the environment, as JSON
_START_TIMEOUT_S = 30.0         # the server's own (cold) start on a loaded machine, then a fork
COLD = os.environ.get("IMU_GATEWAY_COLD_STARTS") == "1"

# ----------------------------------------------------------------------------- the server


def _serve(channel: socket.socket) -> None:
    """Fork a gateway for every request on ``channel``; tell its pid, then its exit status."""
    for command in ("run", "replay"):     # their parsers import everything a start of either imports
        cli.build_parser(command)
    gc.freeze()
    children: set[int] = set()
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_w, False)
    signal.set_wakeup_fd(wake_w)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # ctrl-c in a terminal is the test run's, not ours
    events = selectors.DefaultSelector()
    events.register(channel, selectors.EVENT_READ)
    events.register(wake_r, selectors.EVENT_READ)
    while True:
        for key, _ in events.select():
            if key.fileobj is channel:
                message, fds, _, _ = socket.recv_fds(channel, _MAX_MESSAGE, 3)
                if not message:                      # the test process is gone: so are its gateways
                    for pid in children:
                        os.kill(pid, signal.SIGKILL)
                    return
                pid = os.fork()
                if pid == 0:
                    events.close()
                    os.close(wake_r)
                    os.close(wake_w)
                    channel.close()
                    _become_gateway(json.loads(message), fds)
                for fd in fds:
                    os.close(fd)
                children.add(pid)
                channel.send(f"started {pid}".encode())
            else:
                os.read(wake_r, 4096)
                while children:
                    pid, status = os.waitpid(-1, os.WNOHANG)
                    if pid == 0:
                        break
                    children.discard(pid)
                    channel.send(f"exited {pid} {os.waitstatus_to_exitcode(status)}".encode())


def _become_gateway(request: dict[str, Any], fds: list[int]) -> None:
    """In the forked child: the process ``python -m gateway.cli ARGV`` would be. Never returns: the
    exit status leaves as ``SystemExit``, through the interpreter's own shutdown."""
    signal.set_wakeup_fd(-1)
    for signum in (signal.SIGCHLD, signal.SIGTERM):
        signal.signal(signum, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    os.chdir(request["cwd"])
    os.environ.clear()
    os.environ.update(request["env"])
    for target, fd in enumerate(fds):
        os.dup2(fd, target)
    for fd in set(fds) - {0, 1, 2}:
        os.close(fd)
    # as the interpreter sets them up at its start: line-buffered on a terminal, stderr always
    sys.stdin = open(0, closefd=False)
    sys.stdout = open(1, "w", buffering=1 if os.isatty(1) else -1, closefd=False)
    sys.stderr = open(2, "w", buffering=1, errors="backslashreplace", closefd=False)
    sys.argv = [cli.__file__, *request["argv"]]
    raise SystemExit(cli.main())


# ----------------------------------------------------------------------------- the client


class _Server:
    """This process's warm-start server and the exit statuses it has told."""

    def __init__(self) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._process = subprocess.Popen([sys.executable, "-m", "harness.warm", str(theirs.fileno())], cwd=ROOT,
                                         env=dict(os.environ, PYTHONPATH=str(ROOT)), stdin=subprocess.DEVNULL,
                                         stdout=subprocess.DEVNULL, pass_fds=[theirs.fileno()])
        theirs.close()
        self._channel = ours
        self._send_lock = threading.Lock()
        self._changed = threading.Condition()
        self._started: list[int] = []
        self._exits: dict[int, int] = {}
        self._gone = False
        threading.Thread(target=self._listen, name="warm-start server", daemon=True).start()
        atexit.register(self.close)

    def _listen(self) -> None:
        while True:
            try:
                message = self._channel.recv(256).decode()
            except OSError:
                message = ""
            with self._changed:
                if not message:
                    self._gone = True
                    self._changed.notify_all()
                    return
                word, *numbers = message.split()
                if word == "started":
                    self._started.append(int(numbers[0]))
                else:
                    self._exits[int(numbers[0])] = int(numbers[1])
                self._changed.notify_all()

    def spawn(self, argv: Sequence[str], cwd: str, env: dict[str, str], fds: Sequence[int]) -> int:
        request = json.dumps({"argv": list(argv), "cwd": cwd, "env": env}).encode()
        with self._send_lock:
            socket.send_fds(self._channel, [request], list(fds))
            with self._changed:
                if not self._changed.wait_for(lambda: self._started or self._gone, _START_TIMEOUT_S):
                    raise RuntimeError(f"the warm-start server did not fork within {_START_TIMEOUT_S:.0f} s")
                if not self._started:
                    raise RuntimeError(f"the warm-start server exited ({self._process.poll()})")
                return self._started.pop(0)

    def exit_status(self, pid: int, timeout_s: float | None) -> int | None:
        """``pid``'s exit status, waiting up to ``timeout_s`` (0: not at all; None: for ever)."""
        with self._changed:
            self._changed.wait_for(lambda: pid in self._exits or self._gone, timeout_s)
            if pid not in self._exits and self._gone:
                raise RuntimeError(f"the warm-start server exited ({self._process.poll()}) before gateway {pid}")
            return self._exits.get(pid)

    def close(self) -> None:
        if self._channel.fileno() < 0:
            return
        # shut down first: a close alone neither wakes the listening thread's recv nor tells the server
        self._channel.shutdown(socket.SHUT_RDWR)
        self._channel.close()
        try:
            self._process.wait(10)
        except subprocess.TimeoutExpired:
            self._process.kill()


_server: _Server | None = None
_server_lock = threading.Lock()


def _the_server() -> _Server:
    global _server
    with _server_lock:
        if _server is None:
            _server = _Server()
        return _server


class WarmProcess:
    """A warm-started gateway, with what the tests use of ``subprocess.Popen``.

    ``stdin``, ``stdout`` and ``stderr`` take what Popen's do: None (this process's own),
    ``subprocess.DEVNULL``, ``subprocess.PIPE``, a file or a file descriptor.
    """

    def __init__(self, args: Sequence[str], *, cwd: str | os.PathLike[str] = ROOT,
                 env: dict[str, str] | None = None, stdin: Any = None, stdout: Any = None, stderr: Any = None,
                 text: bool = False) -> None:
        self.args = list(args)
        self.returncode: int | None = None
        child_fds: list[int] = []
        close_after: list[int] = []
        ends: list[IO[Any] | None] = []
        for target, spec in enumerate((stdin, stdout, stderr)):
            end = None
            if spec is None:
                fd = target
            elif spec == subprocess.DEVNULL:
                fd = os.open(os.devnull, os.O_RDWR)
                close_after.append(fd)
            elif spec == subprocess.PIPE:
                read_fd, write_fd = os.pipe()
                ours, fd = (write_fd, read_fd) if target == 0 else (read_fd, write_fd)
                close_after.append(fd)
                end = os.fdopen(ours, ("w" if target == 0 else "r") + ("" if text else "b"))
            else:
                fd = spec if isinstance(spec, int) else spec.fileno()
            child_fds.append(fd)
            ends.append(end)
        self.stdin, self.stdout, self.stderr = ends
        self._readers: dict[int, tuple[threading.Thread, list[Any]]] = {}
        environment = dict(os.environ if env is None else env)
        try:
            self.pid = _the_server().spawn(self.args, os.fspath(cwd), environment, child_fds)
        finally:
            for fd in close_after:
                os.close(fd)

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = _the_server().exit_status(self.pid, 0)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is None:
            self.returncode = _the_server().exit_status(self.pid, timeout)
            if self.returncode is None:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return self.returncode

    def send_signal(self, signum: int) -> None:
        if self.poll() is None:
            try:
                os.kill(self.pid, signum)
            except ProcessLookupError:       # it has just exited; its status is on the way
                pass

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def communicate(self, timeout: float | None = None) -> tuple[Any, Any]:
        """Everything the gateway writes to its piped stdout and stderr, once it has exited."""
        if self.stdin is not None and not self.stdin.closed:
            self.stdin.close()
        for stream in (self.stdout, self.stderr):
            if stream is not None and stream.fileno() not in self._readers:
                chunks: list[Any] = []
                reader = threading.Thread(target=lambda s=stream, c=chunks: c.append(s.read()), daemon=True)
                reader.start()
                self._readers[stream.fileno()] = (reader, chunks)
        self.wait(timeout)
        outputs: list[Any] = []
        for stream in (self.stdout, self.stderr):
            if stream is None:
                outputs.append(None)
                continue
            reader, chunks = self._readers[stream.fileno()]
            reader.join(timeout)
            if reader.is_alive():
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
            outputs.append(chunks[0])
        for stream in (self.stdout, self.stderr):
            if stream is not None:
                stream.close()
        return outputs[0], outputs[1]

    def __enter__(self) -> "WarmProcess":
        return self

    def __exit__(self, *exc: object) -> None:
        for stream in (self.stdin, self.stdout, self.stderr):
            if stream is not None and not stream.closed:
                stream.close()
        self.wait()


def cold_command(args: Sequence[str]) -> list[str]:
    return [sys.executable, "-m", "gateway.cli", *args]


def popen(args: Sequence[str], **options: Any) -> WarmProcess | subprocess.Popen:
    """``subprocess.Popen([python, "-m", "gateway.cli", *args], **options)``, started warm."""
    if COLD:
        return subprocess.Popen(cold_command(args), **{"cwd": ROOT, **options})
    return WarmProcess(args, **options)


def run(args: Sequence[str], *, timeout: float | None = None, capture_output: bool = False,
        **options: Any) -> subprocess.CompletedProcess:
    """``subprocess.run([python, "-m", "gateway.cli", *args], ...)``, started warm: killed on timeout."""
    if COLD:
        return subprocess.run(cold_command(args), timeout=timeout, capture_output=capture_output,
                              **{"cwd": ROOT, **options})
    if capture_output:
        options.update(stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    with WarmProcess(args, **options) as process:
        try:
            out, err = process.communicate(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(10)
            raise
    return subprocess.CompletedProcess(process.args, process.wait(), out, err)


if __name__ == "__main__":
    _serve(socket.socket(fileno=int(sys.argv[1])))
