"""Fixtures every test module may use."""

from __future__ import annotations

import signal

import pytest

from gateway import cli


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
