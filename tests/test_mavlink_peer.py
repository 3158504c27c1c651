"""The gateway as a MAVLink peer: parameters, commands, rates per link, routing and signing.

Every test runs the real gateway as a subprocess on the simulated IMU and
talks to it with pymavlink over UDP on 127.0.0.1, as a ground station would.
"""

from __future__ import annotations

import math
import os
import re
import socket
import struct
import time
from pathlib import Path

import pytest
import yaml
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from fusion.boards import load_board
from fusion.sim import SCENARIOS, FlightSimulator
from harness import warm
from harness.process import Gateway, free_port
from tests.support import MavProxy, needs_mavproxy

# real time: gateway subprocesses and their sockets
pytestmark = pytest.mark.slow

ROOT = Path(__file__).parents[1]
TIMEOUT_S = 10.0


def connect(port: int, **kwargs) -> mavutil.mavfile:
    """A ground station listening where the gateway sends (``udpout:``), replying to its socket."""
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common", source_system=255,
                                      source_component=190, **kwargs)
    assert conn.wait_heartbeat(timeout=TIMEOUT_S), "no HEARTBEAT from the gateway"
    return conn


def wait(conn: mavutil.mavfile, mtype, timeout_s: float = 3.0, where=lambda m: True):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=mtype, blocking=True, timeout=max(0.01, deadline - time.monotonic()))
        if msg is not None and where(msg):
            return msg
    raise AssertionError(f"no {mtype} within {timeout_s} s")


def all_params(conn: mavutil.mavfile) -> dict[str, mavlink2.MAVLink_param_value_message]:
    conn.mav.param_request_list_send(1, 1)
    return all_params_after_request(conn)


def saved(path: Path, timeout_s: float = 3.0) -> dict:
    """The overrides file once the gateway has written it (changes are saved after a short quiet time)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            return yaml.safe_load(path.read_text()) or {}
        time.sleep(0.05)
    raise AssertionError(f"{path} not written within {timeout_s} s")


def command(conn: mavutil.mavfile, cmd: int, *params: float) -> mavlink2.MAVLink_command_ack_message:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(1, 1, cmd, 0, *p)
    return wait(conn, "COMMAND_ACK", where=lambda m: m.command == cmd)


@pytest.fixture
def start(tmp_path):
    """``start(*args)`` runs the gateway with its overrides in tmp_path; all are stopped at teardown."""
    started: list[Gateway] = []

    def run(*args: str, params: Path | None = None) -> Gateway:
        params = params or tmp_path / "params.yaml"
        gw = Gateway([*args, "--params-file", str(params)], tmp_path, len(started))
        started.append(gw)
        return gw

    yield run
    for gw in started:
        gw.kill()


def test_param_list_read_and_set_apply_persist_and_survive_a_restart(start, tmp_path):
    port = free_port()
    gw = start("run", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    params = all_params(conn)
    names = set(params)
    assert {"CAL_AX_BIAS", "CAL_AX_K", "CAL_WZ_BIAS", "MNT_AXES", "SR_ATTITUDE"} <= names
    assert all(len(n) <= 16 for n in names)
    assert params["CAL_AX_BIAS"].param_value == pytest.approx(1.83)        # TS2 4g (docs/conventions.md §4)
    # every value REAL32 holding its number, integers too (clients disagree on how to decode an INT32)
    assert (params["MNT_AXES"].param_type, params["MNT_AXES"].param_value) == (mavlink2.MAV_PARAM_TYPE_REAL32, 123)

    conn.mav.param_request_read_send(1, 1, b"CAL_WY_K", -1)
    assert wait(conn, "PARAM_VALUE").param_value == pytest.approx(1304.4, rel=1e-6)
    conn.mav.param_request_read_send(1, 1, b"", params["SR_ATTITUDE"].param_index)
    assert wait(conn, "PARAM_VALUE").param_id == "SR_ATTITUDE"

    conn.mav.param_set_send(1, 1, b"CAL_AZ_BIAS", 1.9, mavlink2.MAV_PARAM_TYPE_REAL32)
    assert wait(conn, "PARAM_VALUE", where=lambda m: m.param_id == "CAL_AZ_BIAS").param_value == pytest.approx(1.9)
    assert saved(tmp_path / "params.yaml")["calibration"]["config/ts2.yaml 4g"]["CAL_AZ_BIAS"] == pytest.approx(1.9)

    # refused: out of range, read-only, wrong type; the unchanged value comes back with a reason
    for name, value, ptype in ((b"CAL_AX_BIAS", 7.5, 9), (b"CAL_ACC_RANGE_G", 2.0, 9), (b"MNT_AXES", 122, 6)):
        conn.mav.param_set_send(1, 1, name, value, ptype)
        error = wait(conn, "PARAM_ERROR")             # at once, for current clients …
        assert error.param_id == name.decode() and error.error != mavlink2.MAV_PARAM_ERROR_NO_ERROR
        reply = wait(conn, "PARAM_VALUE", where=lambda m, n=error.param_id: m.param_id == n)
        assert reply.param_value == params[error.param_id].param_value     # … and the value, for older ones
        assert wait(conn, "STATUSTEXT").text

    assert gw.terminate() == 0
    conn.close()
    start("run", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    assert all_params(conn)["CAL_AZ_BIAS"].param_value == pytest.approx(1.9)
    conn.close()


def test_param_set_changes_the_running_pipeline(start):
    """Flipping body z by MNT_SIGNS turns the level board's −1 g into +1 g on SCALED_IMU at once."""
    port = free_port()
    start("run", "--source", "sim:still", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    assert wait(conn, "SCALED_IMU").zacc == pytest.approx(-1000, abs=60)
    conn.mav.param_set_send(1, 1, b"MNT_SIGNS", 4, mavlink2.MAV_PARAM_TYPE_INT32)
    wait(conn, "PARAM_VALUE", where=lambda m: m.param_id == "MNT_SIGNS")
    assert wait(conn, "SCALED_IMU", where=lambda m: m.zacc > 0).zacc == pytest.approx(1000, abs=60)


def test_commands_are_always_acknowledged(start):
    port = free_port()
    start("run", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    assert command(conn, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink2.MAV_RESULT_UNSUPPORTED
    assert command(conn, mavlink2.MAV_CMD_REQUEST_MESSAGE,
                   mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == mavlink2.MAV_RESULT_ACCEPTED
    caps = wait(conn, "AUTOPILOT_VERSION").capabilities
    assert caps & mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and caps & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    assert command(conn, mavlink2.MAV_CMD_REQUEST_MESSAGE,
                   mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU).result == mavlink2.MAV_RESULT_ACCEPTED
    assert command(conn, mavlink2.MAV_CMD_REQUEST_MESSAGE, 300).result == mavlink2.MAV_RESULT_ACCEPTED
    assert command(conn, mavlink2.MAV_CMD_REQUEST_MESSAGE,
                   mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT).result == mavlink2.MAV_RESULT_DENIED
    conn.mav.command_int_send(1, 1, 0, mavlink2.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert wait(conn, "COMMAND_ACK", where=lambda m: m.command == mavlink2.MAV_CMD_DO_SET_HOME).result \
        == mavlink2.MAV_RESULT_UNSUPPORTED
    conn.mav.mission_request_list_send(1, 1)
    assert wait(conn, "MISSION_COUNT").count == 0
    conn.mav.timesync_send(0, 424242)
    assert wait(conn, "TIMESYNC", where=lambda m: m.ts1 == 424242).tc1 > 0
    assert wait(conn, "SYSTEM_TIME").time_unix_usec > 1_600_000_000_000_000


def test_mavftp_is_refused_at_once_with_file_not_found(start):
    port = free_port()
    start("run", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    payload = [7, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0] + [0] * 239   # seq 7, OpenFileRO
    conn.mav.file_transfer_protocol_send(0, 1, 1, payload)
    reply = wait(conn, "FILE_TRANSFER_PROTOCOL", timeout_s=2)
    seq = reply.payload[0] | reply.payload[1] << 8
    assert (seq, reply.payload[3], reply.payload[5], reply.payload[12]) == (8, 129, 4, 10)   # NAK FileNotFound


def _rate_hz(conn: mavutil.mavfile, seconds: float) -> float:
    stamps = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
        if msg is not None:
            stamps.append(msg.time_boot_ms / 1000)
    return (len(stamps) - 1) / (stamps[-1] - stamps[0])


@pytest.mark.slow(seconds=8)
def test_set_message_interval_is_per_link(start):
    slow, fast = free_port(), free_port()
    gw = start("run", "--out", f"udpout:127.0.0.1:{slow}", "--out", f"udpout:127.0.0.1:{fast}")
    slow_conn, fast_conn = connect(slow), connect(fast)
    ack = command(slow_conn, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 100_000)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    time.sleep(0.3)
    slow_hz, fast_hz = _rate_hz(slow_conn, 2.0), _rate_hz(fast_conn, 2.0)
    print(f"\nATTITUDE after SET_MESSAGE_INTERVAL 100 ms on one link: {slow_hz:.2f} Hz there, "
          f"{fast_hz:.2f} Hz on the other")
    assert slow_hz == pytest.approx(10, rel=0.05)
    assert fast_hz == pytest.approx(50, rel=0.05)
    gw.wait_for_log(f"udpout:127.0.0.1:{slow}: SET_MESSAGE_INTERVAL from 255:190 changes this link's rates: "
                    "ATTITUDE 50 → 10 Hz")
    assert command(slow_conn, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE,
                   -1).result == mavlink2.MAV_RESULT_ACCEPTED
    time.sleep(0.3)
    slow_conn.recv_match(type="ATTITUDE", blocking=False)
    assert slow_conn.recv_match(type="ATTITUDE", blocking=True, timeout=0.5) is None
    assert command(slow_conn, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE,
                   0).result == mavlink2.MAV_RESULT_ACCEPTED
    assert _rate_hz(slow_conn, 1.5) == pytest.approx(50, rel=0.05)


@pytest.mark.slow(seconds=12)
def test_a_stream_rate_request_is_said_once_with_the_link_and_the_rates_before_and_after(start):
    port = free_port()
    gw = start("run", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    for _ in range(3):      # MAVProxy sends its request again every 15 s
        conn.mav.request_data_stream_send(1, 1, mavlink2.MAV_DATA_STREAM_ALL, 4, 1)
    conn.mav.request_data_stream_send(1, 1, mavlink2.MAV_DATA_STREAM_EXTRA1, 20, 1)
    # a peer can send these as fast as it likes: the second change within the peer log's 10 s
    # comes in its summary
    gw.wait_for_log("ATTITUDE 4 → 20 Hz", timeout_s=15)
    said = [line for line in gw.stderr().splitlines() if "REQUEST_DATA_STREAM" in line]
    assert len(said) == 2, said
    assert "message rates set: 1 more in the last 10 s" in said[1], said[1]
    assert said[0].endswith(f"udpout:127.0.0.1:{port}: REQUEST_DATA_STREAM from 255:190 changes this link's rates: "
                            "RAW_IMU 10 → 4 Hz, SCALED_IMU 10 → 4 Hz, HIGHRES_IMU 10 → 4 Hz, SYS_STATUS 1 → 4 Hz, "
                            "SYSTEM_TIME 1 → 4 Hz, ATTITUDE 50 → 4 Hz, VIBRATION 2 → 4 Hz")


def test_gyro_preflight_calibration_finds_the_true_bias(start, tmp_path):
    port = free_port()
    start("run", "--source", "sim:still", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    cal = load_board("ts2").calibration("4g")
    # the simulator's true gyro bias, from the same seed the sim source uses
    truth = FlightSimulator(SCENARIOS["still"], cal, 510.0, seed=0).next_block(int(8 * 510)).gyro_bias_dps
    conn.mav.command_long_send(1, 1, mavlink2.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 1, 0, 0, 0, 0, 0, 0)
    assert wait(conn, "COMMAND_ACK").result == mavlink2.MAV_RESULT_IN_PROGRESS
    final = wait(conn, "COMMAND_ACK", timeout_s=8, where=lambda m: m.result != mavlink2.MAV_RESULT_IN_PROGRESS)
    assert final.result == mavlink2.MAV_RESULT_ACCEPTED
    params = all_params(conn)
    errors = []
    for i, axis in enumerate("XYZ"):
        k = cal.k[3 + i]
        expected_v = cal.bias_v[3 + i] + truth[:, i].mean() / k
        errors.append(k * (params[f"CAL_W{axis}_BIAS"].param_value - expected_v))
    print(f"\ngyro bias error after preflight calibration (deg/s): {', '.join(f'{e:+.3f}' for e in errors)}")
    assert max(abs(e) for e in errors) < 0.1
    assert set(saved(tmp_path / "params.yaml")["calibration"]["config/ts2.yaml"]) == {
        "CAL_WX_BIAS", "CAL_WY_BIAS", "CAL_WZ_BIAS"}


def test_gyro_calibration_is_refused_when_the_board_moves(start):
    port = free_port()
    start("run", "--source", "sim:aggressive", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    before = all_params(conn)["CAL_WX_BIAS"].param_value
    conn.mav.command_long_send(1, 1, mavlink2.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 1, 0, 0, 0, 0, 0, 0)
    final = wait(conn, "COMMAND_ACK", timeout_s=8, where=lambda m: m.result != mavlink2.MAV_RESULT_IN_PROGRESS)
    assert final.result == mavlink2.MAV_RESULT_FAILED
    assert "moved" in wait(conn, "STATUSTEXT", where=lambda m: "moved" in m.text).text
    assert all_params(conn)["CAL_WX_BIAS"].param_value == before


def test_messages_not_for_the_gateway_are_forwarded_to_the_other_links(start):
    a, b = free_port(), free_port()
    start("run", "--out", f"udpout:127.0.0.1:{a}", "--out", f"udpout:127.0.0.1:{b}")
    gcs_a, gcs_b = connect(a), connect(b)
    gcs_a.mav.statustext_send(mavlink2.MAV_SEVERITY_INFO, b"hello from A")
    assert wait(gcs_b, "STATUSTEXT", where=lambda m: m.text == "hello from A").get_srcSystem() == 255
    # a command for system 7 is not the gateway's: forwarded, not answered
    gcs_a.mav.command_long_send(7, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert wait(gcs_b, "COMMAND_LONG").target_system == 7
    assert gcs_a.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5) is None
    # never back to its source
    assert gcs_a.recv_match(type="STATUSTEXT", blocking=True, timeout=0.3,
                            condition="STATUSTEXT.text=='hello from A'") is None


def test_hostile_datagrams_are_survived(start):
    port = free_port()
    gw = start("run", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    gateway_addr = next(iter(conn.clients))
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = __import__("random").Random(1)
    for _n in range(300):
        junk.sendto(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))), gateway_addr)
        junk.sendto(b"\xfd\xff" + bytes(20), gateway_addr)    # a MAVLink 2 header with a lying length
    junk.close()
    # the flood may overflow the socket's buffer and drop a request, as on a real link: ask again
    # as a ground station does
    for _ in range(5):
        conn.mav.param_request_read_send(1, 1, b"SR_ATTITUDE", -1)
        reply = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
        if reply is not None:
            break
    assert reply is not None and reply.param_id == "SR_ATTITUDE"
    assert gw.proc.poll() is None


def _key_file(tmp_path: Path, key: bytes) -> str:
    path = tmp_path / "mavlink.key"
    path.write_text(key.hex() + "\n")
    return str(path)


def _signed(conn: mavutil.mavfile, key: bytes) -> None:
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)


def test_signing_refuses_unsigned_and_badly_signed_writes(start, tmp_path):
    key = bytes(range(32))
    port = free_port()
    start("run", "--out", f"udpout:127.0.0.1:{port}", "--signing-key", _key_file(tmp_path, key))
    conn = connect(port)
    hb = wait(conn, "HEARTBEAT")
    assert hb._signed is False and len(hb.get_msgbuf()) > 12 + 9    # signature block present
    # unsigned PARAM_SET: refused, nothing changes, no answer
    conn.mav.param_set_send(1, 1, b"SR_ATTITUDE", 5.0, 9)
    assert conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0) is None
    # reads stay open without a signature
    conn.mav.param_request_read_send(1, 1, b"SR_ATTITUDE", -1)
    assert wait(conn, "PARAM_VALUE").param_value == 50
    # signed with the wrong key: refused too
    _signed(conn, bytes(32))
    conn.mav.param_set_send(1, 1, b"SR_ATTITUDE", 5.0, 9)
    assert conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0) is None
    # the right key: applied, and the gateway's packets verify with it
    _signed(conn, key)
    conn.mav.param_set_send(1, 1, b"SR_ATTITUDE", 5.0, 9)
    reply = wait(conn, "PARAM_VALUE", where=lambda m: m.param_id == "SR_ATTITUDE")
    assert reply.param_value == 5 and reply._signed
    assert command(conn, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == mavlink2.MAV_RESULT_UNSUPPORTED


def test_signing_keeps_unsigned_udpin_listeners_out_by_default(start, tmp_path, monkeypatch):
    key = bytes(range(32))
    port = free_port()
    gw = start("run", "--out", f"udpin:127.0.0.1:{port}", "--signing-key", _key_file(tmp_path, key))
    gw.wait_for_log(f"-> udpin:127.0.0.1:{port}")      # its socket is open: what is sent from now on arrives
    # MAVLink 2 from the first packet: this client hears nothing it could switch versions on, and a
    # MAVLink 1 packet cannot be signed (pymavlink would append a signature the gateway cannot read)
    monkeypatch.setenv("MAVLINK20", "1")
    silent = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", dialect="common", source_system=254)
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        silent.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert silent.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3) is None
    _signed(silent, key)
    silent.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert wait(silent, "HEARTBEAT", timeout_s=5)._signed


def test_bad_signing_key_file_is_a_clear_error(tmp_path):
    path = tmp_path / "short.key"
    path.write_bytes(b"tooshort")
    result = warm.run(["run", "--signing-key", str(path)], cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert "signing key" in result.stderr and "32 raw bytes or 64 hex digits" in result.stderr
    assert "Traceback" not in result.stderr


# ---------------------------------------------------------------- MAVProxy, a real ground station

@needs_mavproxy
def test_mavproxy_loads_every_parameter_and_its_param_set_persists(start, tmp_path):
    port = free_port()
    gw = start("run", "--out", f"udpout:127.0.0.1:{port}")
    proxy = MavProxy([f"--master=udpin:127.0.0.1:{port}"], tmp_path / "home")
    try:
        proxy.wait_for(r"Detected vehicle 1:1", 25)
        detected = time.monotonic()
        count = int(proxy.wait_for(r"Received (\d+) parameters", 25).group(1))
        received = time.monotonic()
        print(f"\nMAVProxy: {count} parameters {received - detected:.2f} s after detecting the vehicle")
        assert received - detected < 3.0

        proxy.command("param set SR_HIGHRES_IMU 5")
        params_file = tmp_path / "params.yaml"
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            if params_file.exists() and (yaml.safe_load(params_file.read_text()) or {}).get(
                    "settings", {}).get("SR_HIGHRES_IMU") == 5:
                break
            time.sleep(0.05)
        else:
            raise AssertionError("MAVProxy's param set did not reach the gateway")
    finally:
        proxy.close()
    assert gw.terminate() == 0
    start("run", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    params = all_params(conn)
    assert len(params) == count
    assert params["SR_HIGHRES_IMU"].param_value == 5
    assert math.isfinite(params["CAL_AX_K"].param_value)


def test_nan_and_infinite_command_parameters_are_denied_not_fatal(start):
    port = free_port()
    gw = start("run", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    for cmd in (mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL):
        for bad in (float("nan"), float("inf"), -5.0):
            assert command(conn, cmd, bad, 1000).result == mavlink2.MAV_RESULT_DENIED
    conn.mav.command_int_send(1, 1, 0, mavlink2.MAV_CMD_REQUEST_MESSAGE, 0, 0, float("nan"), 0, 0, 0, 0, 0, 0)
    assert wait(conn, "COMMAND_ACK").result == mavlink2.MAV_RESULT_DENIED
    assert gw.proc.poll() is None and wait(conn, "HEARTBEAT")


def test_a_signed_write_replayed_from_another_port_is_refused(start, tmp_path):
    key = bytes(range(32))
    port = free_port()
    start("run", "--out", f"udpout:127.0.0.1:{port}", "--signing-key", _key_file(tmp_path, key))
    conn = connect(port)
    _signed(conn, key)
    gateway_addr = next(iter(conn.clients))
    first = conn.mav.param_set_encode(1, 1, b"SR_RAW_IMU", 5.0, 9).pack(conn.mav)
    conn.write(first)
    assert wait(conn, "PARAM_VALUE", where=lambda m: m.param_id == "SR_RAW_IMU").param_value == 5
    conn.mav.param_set_send(1, 1, b"SR_RAW_IMU", 7.0, 9)
    assert wait(conn, "PARAM_VALUE", where=lambda m: m.param_id == "SR_RAW_IMU").param_value == 7
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    attacker.sendto(first, gateway_addr)        # the recorded packet, from a new port
    attacker.close()
    time.sleep(0.5)
    conn.mav.param_request_read_send(1, 1, b"SR_RAW_IMU", -1)
    assert wait(conn, "PARAM_VALUE", where=lambda m: m.param_id == "SR_RAW_IMU").param_value == 7


def test_an_overrides_file_broken_while_running_keeps_the_gateway_up(start, tmp_path):
    port = free_port()
    gw = start("run", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    (tmp_path / "params.yaml").write_text("settings: [\n")
    conn.mav.param_set_send(1, 1, b"SR_RAW_IMU", 4.0, 9)
    assert wait(conn, "PARAM_VALUE", where=lambda m: m.param_id == "SR_RAW_IMU").param_value == 4
    assert gw.proc.poll() is None
    assert (tmp_path / "params.yaml").read_text() == "settings: [\n"   # their file is left alone


def test_replay_does_not_pick_up_the_live_gateways_overrides(tmp_path):
    home = tmp_path / "xdg"
    (home / "imu-gateway").mkdir(parents=True)
    (home / "imu-gateway" / "params.yaml").write_text("settings: {SR_ATTITUDE: 5}\n")
    cal = load_board("ts2").calibration("4g")
    from gateway.links.sim import encode_block
    (tmp_path / "f.bin").write_bytes(encode_block(FlightSimulator(SCENARIOS["bench"], cal, 510.0, 1).next_block(1020)))
    env = {**os.environ, "XDG_CONFIG_HOME": str(home)}
    done = warm.run(["replay", str(tmp_path / "f.bin"), "--speed", "0", "-q", "--out", f"tlog:{tmp_path / 'f.tlog'}"],
                    cwd=ROOT, env=env, timeout=60, capture_output=True)
    assert done.returncode == 0, done.stderr
    log = mavutil.mavlink_connection(str(tmp_path / "f.tlog"), dialect="common")
    count = 0
    while log.recv_match(type="ATTITUDE") is not None:
        count += 1
    assert count == 100     # 2 s at the configured 50 Hz, not the live override's 5 Hz


# ---------------------------------------------------------------- sequence, routing and fairness

def _gateway_packets_from(conn: mavutil.mavfile, sysid: int, seconds: float) -> list:
    got = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is not None and msg.get_srcSystem() == sysid and msg.get_type() != "BAD_DATA":
            got.append(msg)
    return got


def _gateway_packets(conn: mavutil.mavfile, seconds: float) -> list:
    return _gateway_packets_from(conn, 1, seconds)


def test_every_link_sees_its_own_sequence_without_a_gap(start):
    """Packets counted 0, 1, 2 … per link, replies included, even when one link gets a fifth of the other's."""
    slow, fast = free_port(), free_port()
    start("run", "--out", f"udpout:127.0.0.1:{slow}", "--out", f"udpout:127.0.0.1:{fast}")
    slow_conn, fast_conn = connect(slow), connect(fast)
    command(slow_conn, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 100_000)
    slow_conn.mav.param_request_list_send(1, 1)
    for conn in (slow_conn, fast_conn):
        packets = _gateway_packets(conn, 2.0)
        seqs = [m.get_seq() for m in packets]
        gaps = [(a, b) for a, b in zip(seqs, seqs[1:], strict=False) if (b - a) % 256 != 1]
        assert len(seqs) > 50 and not gaps, gaps[:5]


def test_a_reply_goes_only_to_the_udpin_client_that_asked(start):
    port = free_port()
    start("run", "--out", f"udpin:127.0.0.1:{port}")
    asker, bystander = (mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", dialect="common",
                                                   source_system=sysid) for sysid in (250, 251))
    for conn in (asker, bystander):
        deadline = time.monotonic() + TIMEOUT_S      # the gateway may still be starting: say hello until heard
        while conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5) is None:
            assert time.monotonic() < deadline, "the udpin gateway never answered"
            conn.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    asker.mav.param_request_list_send(1, 1)
    assert len(all_params_after_request(asker)) > 30
    bystander_got = [m for m in _gateway_packets(bystander, 1.0) if m.get_type() == "PARAM_VALUE"]
    assert bystander_got == []


def all_params_after_request(conn: mavutil.mavfile) -> dict[str, mavlink2.MAVLink_param_value_message]:
    """Every PARAM_VALUE of the list a request started, by name."""
    got: dict[str, mavlink2.MAVLink_param_value_message] = {}
    first = wait(conn, "PARAM_VALUE")
    got[first.param_id] = first
    while len(got) < first.param_count:
        msg = wait(conn, "PARAM_VALUE")
        got[msg.param_id] = msg
    return got


def test_with_signing_nothing_unsigned_is_forwarded(start, tmp_path):
    key = bytes(range(32))
    a, b = free_port(), free_port()
    start("run", "--out", f"udpout:127.0.0.1:{a}", "--out", f"udpout:127.0.0.1:{b}",
          "--signing-key", _key_file(tmp_path, key))
    gcs_a, gcs_b = connect(a), connect(b)
    gcs_a.mav.manual_control_send(7, 100, 0, 500, 0, 0)
    gcs_a.mav.statustext_send(mavlink2.MAV_SEVERITY_INFO, b"unsigned hello")
    from_a = _gateway_packets_from(gcs_b, 255, 1.0)
    assert [m for m in from_a if m.get_type() in ("MANUAL_CONTROL", "STATUSTEXT")] == []
    _signed(gcs_a, key)
    gcs_a.mav.statustext_send(mavlink2.MAV_SEVERITY_INFO, b"signed hello")
    forwarded = wait(gcs_b, "STATUSTEXT", where=lambda m: m.text == "signed hello")
    assert forwarded.get_header().incompat_flags & 1          # forwarded as it came: signed


def test_undecodable_datagrams_are_counted_and_never_forwarded(start):
    port, tcp_port = free_port(), free_port()
    gw = start("run", "--out", f"udpout:127.0.0.1:{port}", "--out", f"tcpin:127.0.0.1:{tcp_port}")
    conn = connect(port)
    gateway_addr = next(iter(conn.clients))
    tcp = mavutil.mavlink_connection(f"tcp:127.0.0.1:{tcp_port}", dialect="common", source_system=252)
    tcp.mav.heartbeat_send(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert tcp.wait_heartbeat(timeout=TIMEOUT_S)
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = __import__("random").Random(2)
    for _ in range(200):
        # a well-framed MAVLink 2 packet of an id no dialect knows (its checksum cannot be checked)
        payload = bytes(rng.randrange(256) for _ in range(20))
        junk.sendto(bytes([0xFD, len(payload), 0, 0, 0, 9, 9, 0x0F, 0x27, 0]) + payload + b"\0\0", gateway_addr)
        junk.sendto(bytes(rng.randrange(256) for _ in range(100)), gateway_addr)
    junk.close()
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        msg = tcp.recv_match(blocking=True, timeout=0.2)
        assert msg is None or msg.get_srcSystem() == 1 or msg.get_type() == "BAD_DATA", msg
    tcp.close()
    assert gw.terminate() == 0
    assert re.search(r"MAVLink in: .* [1-9]\d* unknown", gw.stderr())


def _metadata_files():
    """The gateway's two metadata files as this table makes them (the same board, config and estimator)."""
    from gateway.config import load_config
    from gateway.mavlink.service import build_service
    from gateway.pipeline import build_pipeline
    pipeline = build_pipeline(load_config(None, {}), load_board("ts2").calibration("4g"), [])
    return build_service(pipeline, [], None).metadata


def test_component_metadata_points_to_files_mavftp_serves_byte_for_byte_and_both_validate(start, tmp_path):
    import json
    import zlib

    import jsonschema
    from pymavlink import mavftp
    from pymavlink.generator import mavcrc

    port = free_port()
    start("run", "--out", f"udpout:127.0.0.1:{port}")
    conn = connect(port)
    # COMPONENT_METADATA (397): pymavlink 2.4.50 cannot decode it, so its frame is checked here by hand
    assert command(conn, mavlink2.MAV_CMD_REQUEST_MESSAGE, 397).result == mavlink2.MAV_RESULT_ACCEPTED
    reply = wait(conn, "UNKNOWN_397")
    packet = bytes(reply.get_msgbuf())
    crc = mavcrc.x25crc(packet[1:-2])
    crc.accumulate([182])                                   # COMPONENT_METADATA's CRC extra
    assert crc.crc == int.from_bytes(packet[-2:], "little"), "COMPONENT_METADATA framed with a wrong CRC"
    payload = packet[10:10 + packet[1]].ljust(108, b"\0")    # MAVLink 2: 10 header bytes, then the payload
    _time_boot_ms, file_crc = struct.unpack_from("<II", payload)
    uri = payload[8:].split(b"\0")[0].decode()
    assert uri == "mftp:///imu-gateway/general.json"

    ftp = mavftp.MAVFTP(conn, 1, 1)
    t0 = time.monotonic()
    general = ftp.read("/imu-gateway/general.json", 1 << 20)
    expected = _metadata_files()
    assert general == expected.general and zlib.crc32(general) == file_crc
    entry = json.loads(general)["metadataTypes"][0]
    parameters = ftp.read(entry["uri"].removeprefix("mftp://"), 1 << 20)
    print(f"\nMAVFTP (pymavlink): general.json {len(general)} B and parameters.json {len(parameters)} B "
          f"in {time.monotonic() - t0:.2f} s")
    assert parameters == expected.parameters and zlib.crc32(parameters) == entry["fileCrc"]

    schemas = ROOT / "tests" / "data" / "component_metadata"
    jsonschema.validate(json.loads(general), json.loads((schemas / "general.schema.json").read_text()))
    # parameter.schema.json asks version >= 2, but QGroundControl reads parameter metadata of version 1
    # only (CompInfoParam::setJson), as PX4 writes it: the file says 1 and is checked against the rest
    parameter_schema = json.loads((schemas / "parameter.schema.json").read_text())
    assert parameter_schema["properties"]["version"] == {
        "description": "Version number for the format of this file.", "type": "integer", "minimum": 2}
    del parameter_schema["properties"]["version"]["minimum"]
    document = json.loads(parameters)
    jsonschema.validate(document, parameter_schema)
    assert document["version"] == 1
    table = all_params(conn)
    described = {p["name"]: p for p in document["parameters"]}
    assert set(described) == set(table)
    axes = described["MNT_AXES"]
    assert [v["value"] for v in axes["values"]] == [123, 132, 213, 231, 312, 321]
    assert (axes["decimalPlaces"], axes["increment"], axes["group"]) == (0, 1, "mounting")
    assert [b["index"] for b in described["MNT_SIGNS"]["bitmask"]] == [0, 1, 2]
    bias = described["CAL_AX_BIAS"]
    assert (bias["units"], bias["default"], bias["min"], bias["group"]) == ("V", pytest.approx(1.83), 0.0,
                                                                             "calibration")
    assert described["CAL_AX_K"]["units"] == "gn/V"         # the schema's known unit "g" is grams
    assert {p["group"] for p in document["parameters"]} == {"calibration", "mounting", "estimator", "streams"}

    # read-only: nothing can be written there, and every other path is still refused
    for opcode, path in ((6, b"/imu-gateway/general.json"), (8, b"/imu-gateway/parameters.json"),
                         (4, b"@PARAM/param.pck")):
        data = list(path) + [0] * (239 - len(path))
        conn.mav.file_transfer_protocol_send(0, 1, 1, [9, 0, 0, opcode, len(path), 0, 0, 0, 0, 0, 0, 0] + data)
        nak = wait(conn, "FILE_TRANSFER_PROTOCOL", where=lambda m, op=opcode: m.payload[5] == op)
        assert (nak.payload[3], nak.payload[12]) == (129, 10)
