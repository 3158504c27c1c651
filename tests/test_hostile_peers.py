"""Hostile peers: garbage buys nothing, and no peer can flood or forge the log."""

from __future__ import annotations

import logging

import pytest

from bench import faults
from gateway.peerlog import PeerLog, escape_peer_text
from harness.process import Gateway, free_port
from tests.test_mavlink_peer import connect, wait


@pytest.mark.parametrize("text, shown", [
    ("SR_ATTITUDE", "SR_ATTITUDE"),
    ("X\n13:00 ERR FAKE", "X\\x0a13:00 ERR FAKE"),
    (b"\x1b[2J\x00\xff", "\\x1b[2J\\x00\\xff"),
    ("Calibración", "Calibraci\\xc3\\xb3n"),
    ("a\\x0ab \x7f", "a\\x0ab \\x7f"),
])
def test_peer_text_keeps_printable_ascii_and_shows_every_other_byte_as_hex(text, shown):
    assert escape_peer_text(text) == shown


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_reason_logs_its_first_line_then_one_summary_per_window(caplog):
    clock = Clock()
    peer_log = PeerLog(logging.getLogger("test-peerlog"), summary_s=10.0, clock=clock)
    with caplog.at_level(logging.INFO, logger="test-peerlog"):
        for n in range(1000):
            peer_log.info("clients connected", "client %d connected", n)
            peer_log.warning("refusals", "refused %d", n)
            clock.now += 0.001
        assert [r.getMessage() for r in caplog.records] == ["client 0 connected", "refused 0"]
        peer_log.flush()
        assert len(caplog.records) == 2           # the window has not passed yet
        clock.now += 10.0
        peer_log.flush()
        summaries = [r.getMessage() for r in caplog.records[2:]]
        assert summaries == ["clients connected: 999 more in the last 10 s (the last: client 999 connected)",
                             "refusals: 999 more in the last 10 s (the last: refused 999)"]
        assert caplog.records[3].levelno == logging.WARNING
        peer_log.flush()                          # nothing held: nothing written
        peer_log.info("clients connected", "client %d connected", 1000)   # a new window: said at once
        assert caplog.records[-1].getMessage() == "client 1000 connected" and len(caplog.records) == 5


def test_a_forged_parameter_name_is_escaped_in_the_log_and_in_the_statustext(tmp_path):
    port = free_port()
    gw = Gateway(["run", "--out", f"udpout:127.0.0.1:{port}"], tmp_path, 0)
    try:
        conn = connect(port)
        conn.mav.param_set_send(1, 1, faults.FORGED_NAME, 1.0, 9)
        text = wait(conn, "STATUSTEXT", where=lambda m: "no parameter" in m.text).text
        assert text == "no parameter X\\x0a13:00 ERR FAKE"
        gw.wait_for_log("no parameter X\\x0a13:00 ERR FAKE")
        assert "\n13:00 ERR FAKE" not in gw.stderr()
    finally:
        gw.kill()


@pytest.mark.slow(seconds=6)
def test_garbage_on_udpin_buys_nothing_and_a_flood_from_200_ports_writes_few_log_lines():
    result = faults.hostile_peers(datagrams=3000, ports=200, seconds=1.0, settle_s=1.5)
    assert result["bytes_in_before_valid"] > 0 and result["bytes_out_before_valid"] == 0, result
    assert result["never_valid_ports_got"] == 0
    assert result["bytes_out_after_valid"] > 0          # the valid peers did become clients
    assert result["log_lines"] <= 20, result["lines"]
    assert result["forged_lines"] == [] and result["escape_bytes"] == 0
