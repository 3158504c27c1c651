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

_spec = importlib.util.spec_from_file_location("bench_inbound", Path(__file__).parents[1] / "bench" / "inbound.py")
assert _spec is not None and _spec.loader is not None
inbound = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(inbound)


# every flood once and every endpoint kind several times (the benchmark runs the full cross product)
PAIRS = {("param-requests", "udpin"), ("64k-datagrams", "udpout"), ("param-set-burst", "udpout"),
         ("garbage", "tcpin"), ("wrong-mavlink", "udpin"), ("idle-tcp", "tcpin")}


@pytest.fixture(scope="module")
def results():
    rows = inbound.run(1.0, list(inbound.FLOODS), list(inbound.ENDPOINTS), only=PAIRS)
    for row in rows:
        print(inbound.format_row(row))
    return rows


@pytest.mark.parametrize("flood", inbound.FLOODS)
def test_telemetry_goes_on_under_the_flood(results, flood):
    rows = [r for r in results if r["flood"] == flood]
    assert rows
    for row in rows:
        assert row["gap_ms"] < 500, inbound.format_row(row)


def test_no_accepted_parameter_is_lost_to_a_kill_after_a_burst(results):
    for row in (r for r in results if r["flood"] == "param-set-burst"):
        assert row["accepted"] > 0 and row["lost"] == [], inbound.format_row(row)


def test_a_new_ground_station_is_served_beside_idle_connections(results):
    (row,) = [r for r in results if r["flood"] == "idle-tcp"]
    assert row["newcomer_s"] is not None and row["newcomer_s"] < 3.0
