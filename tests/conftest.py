"""Fixtures every test module may use."""

from __future__ import annotations

import gc
import logging
import os
import signal
from pathlib import Path

import pytest

from gateway import cli
from harness.process import Gateway

# Hypothesis looks for plugins through every installed package's entry points on its import, 0.1 s of
# each test worker's start; none is installed here
os.environ.setdefault("HYPOTHESIS_NO_PLUGINS", "1")

# gateways started through harness.process start warm (harness.warm), unless IMU_GATEWAY_COLD_STARTS=1
Gateway.warm_start = True


class _LoggerTable(dict):
    """The logging module's table of loggers, whose ``values()`` is a copy taken in one step.

    pytest's log capture walks ``loggerDict.values()`` when it starts each test, while threads
    a test left running (MAVSDK's, pymavlink listeners, selenium's) may create a logger: "dictionary
    changed size during iteration" failed a test at random. Copying the values in C holds the GIL.
    """

    def values(self):  # a list, not a live view
        return list(super().values())


logging.Logger.manager.loggerDict = _LoggerTable(logging.Logger.manager.loggerDict)

# `-n auto` (pyproject.toml) starts this many workers per core: most of the suite's time is
# real-time tests (gateway subprocesses, paced replays) that wait on sockets and clocks, so
# more workers than cores overlap those waits; past that, each worker costs about a second of CPU to
# start and collect, and the tests slow each other down (2 cores, quiet, the gateways started warm,
# the tests in the order below: 8 workers 57 s, 9 54-56 s, 10 52-55 s, 11 51-53 s, 12 56 s). But
# ten failed one of four fresh-clone runs: MAVProxy counted a lost packet in its link, most likely
# starved at the start, when the longest real-time tests begin together (a UDP socket here holds
# 256 small datagrams, 2 s of the gateway's stream). Six or eight never did, in 19 fresh-clone runs.
# The quick loop (`-m "not slow"`) hardly waits: its tests mostly compute, so one worker per core and
# one more for the few that wait on a loopback socket (each further worker is a second of CPU to start
# and collect; 2 cores, quiet: 2 workers 21 s, 3 workers 18 s, 4 workers 19 s).
# PYTEST_XDIST_AUTO_NUM_WORKERS=N overrides it (on a machine busy with other work, fewer).
WORKERS_PER_CORE = 4


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    override = os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS", "")
    if override.isdigit() and int(override) > 0:
        return int(override)
    cores = os.cpu_count() or 1
    return cores + 1 if config.getoption("markexpr", "") == "not slow" else WORKERS_PER_CORE * cores


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The order the workers take the tests in: they overlap one test's waits with another's computing.

    First the ``slow(seconds=N)`` tests, longest first: the workers start on the long ones at once,
    instead of a 15 s test starting last. Then the other real-time (``slow``) tests, which mostly wait
    on sockets and clocks, spread evenly among the first three quarters of the quick tests, which
    mostly compute: taken one after another, eight workers all waiting at once left the two cores
    a third idle for ten seconds, and the quick tests alone fill the gaps at the end. Each file's
    order is kept otherwise.
    """
    marks = {item: item.get_closest_marker("slow") for item in items}
    seconds = {item: float(mark.kwargs.get("seconds", 0)) for item, mark in marks.items() if mark is not None}
    longest = sorted((item for item, s in seconds.items() if s > 0), key=lambda item: -seconds[item])
    waiting = [item for item, s in seconds.items() if s == 0]
    quick = [item for item, mark in marks.items() if mark is None]
    mixed = quick[:len(quick) * 3 // 4]
    per_wait = len(mixed) / max(len(waiting), 1)
    interleaved = sorted([*((i * per_wait, 0, item) for i, item in enumerate(waiting)),
                          *((j, 1, item) for j, item in enumerate(mixed))], key=lambda entry: entry[:2])
    items[:] = [*longest, *(item for _, _, item in interleaved), *quick[len(mixed):]]


@pytest.fixture(autouse=True)
def isolated_home(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """HOME and XDG_CONFIG_HOME in a fresh temporary folder for every test.

    No test reads or writes the user's ``~/.config/imu-gateway/params.yaml``
    (a user's earlier ``param set`` would change the results). Subprocesses
    inherit the environment, so gateways a test starts are isolated too.
    """
    home = tmp_path_factory.mktemp("home")
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(home / ".config"))
    # the gateway speaks MAVLink 2 (signing needs it): pymavlink's mavutil clients in the tests and the
    # ground stations they start speak it too, whatever ran before in this worker
    monkeypatch.setenv("MAVLINK20", "1")
    return home


@pytest.fixture
def imu_gateway(capsys):
    """``imu-gateway ARGS`` in this process; returns stdout."""
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def run(*args: str) -> str:
        try:
            status = cli.main(list(args))
        finally:
            for signum, handler in handlers.items():
                signal.signal(signum, handler)
        out = capsys.readouterr()
        assert status == 0, out.err
        return out.out
    return run


def pytest_collection_finish(session: pytest.Session) -> None:
    """What the imports and the collection made lives as long as the session: out of the collector's
    reach (``gc.freeze``), its full collections stop walking them again and again (5 % of the CPU of
    test_fusion, test_framing and test_mavlink_peer run together)."""
    gc.freeze()
