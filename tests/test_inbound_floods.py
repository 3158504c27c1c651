"""Floods at every inbound endpoint of a live gateway (the bounded form of ``bench/inbound.py``).

What a user relies on: telemetry goes on while a client floods, a new ground station is still served
after idle connections pile up, and no accepted parameter value is lost to a kill -9 after a burst of
PARAM_SET. The 100 ms ATTITUDE-gap target is the benchmark's (timing on a shared machine is noisy);
here the gateway must not stop publishing for half a second.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

# real time: gateway subprocesses and their sockets
pytestmark = pytest.mark.slow

_spec = importlib.util.spec_from_file_location("bench_inbound", Path(__file__).parents[1] / "bench" / "inbound.py")
assert _spec is not None and _spec.loader is not None
inbound = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(inbound)


# every flood once and every endpoint kind several times (the benchmark runs the full cross product);
# each pair against its own gateway, so the pairs run side by side on the test workers (the
# PARAM_SET burst at udpout and idle connections at tcpin have tests of their own below)
PAIRS = [("param-requests", "udpin"), ("64k-datagrams", "udpout"), ("garbage", "tcpin"), ("wrong-mavlink", "udpin")]


def flooded(flood: str, endpoint: str) -> dict:
    (row,) = inbound.run(1.0, [flood], [endpoint])
    print(inbound.format_row(row))
    return row


@pytest.mark.parametrize("flood,endpoint", PAIRS)
def test_telemetry_goes_on_under_the_flood(flood, endpoint):
    row = flooded(flood, endpoint)
    assert row["gap_ms"] < 500, inbound.format_row(row)


@pytest.mark.slow(seconds=7)
def test_no_accepted_parameter_is_lost_to_a_kill_after_a_burst():
    row = flooded("param-set-burst", "udpout")
    assert row["gap_ms"] < 500, inbound.format_row(row)
    assert row["accepted"] > 0 and row["lost"] == [], inbound.format_row(row)


def test_a_new_ground_station_is_served_beside_idle_connections():
    row = flooded("idle-tcp", "tcpin")
    assert row["gap_ms"] < 500, inbound.format_row(row)
    assert row["newcomer_s"] is not None and row["newcomer_s"] < 3.0
