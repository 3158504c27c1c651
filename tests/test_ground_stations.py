"""The gateway as ground stations the project did not write see it: MAVSDK (the C++ SDK behind many
ground stations, through its Python binding) and MAVProxy, on 127.0.0.1 with free ports.

Every subprocess gets HOME and XDG_CONFIG_HOME in tmp_path, and every wait is bounded.
"""

from __future__ import annotations

import os
import re
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from harness.process import Gateway, free_port
from tests.support import MavProxy, needs_mavproxy

mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK not installed (make test installs the test extra)")
from mavsdk.plugins.param import Param, ParamError, ParamResult  # noqa: E402
from mavsdk.plugins.telemetry import Telemetry  # noqa: E402

# real time: gateway subprocesses and their sockets
pytestmark = pytest.mark.slow

@pytest.fixture(autouse=True)
def private_home(tmp_path, monkeypatch):
    """No subprocess reads or writes the user's files."""
    for name in ("HOME", "XDG_CONFIG_HOME"):
        path = tmp_path / name.lower()
        path.mkdir()
        monkeypatch.setenv(name, str(path))


@pytest.fixture
def start(tmp_path):
    started: list[Gateway] = []

    def run(*args: str, params: str = "params.yaml") -> Gateway:
        gw = Gateway([*args, "--params-file", str(tmp_path / params)], tmp_path, len(started))
        started.append(gw)
        return gw

    yield run
    for gw in started:
        gw.kill()


@pytest.fixture
def ground_station():
    """A MAVSDK ground station listening on a free port; destroyed at teardown."""
    made = []

    def make(port: int):
        sdk = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        made.append(sdk)
        assert sdk.add_any_connection(f"udpin://127.0.0.1:{port}") == mavsdk.ConnectionResult.SUCCESS
        return sdk

    yield make
    for sdk in made:
        sdk.destroy()


def until(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"{what} within {timeout_s} s")


def test_mavsdk_finds_an_autopilot_with_the_attitude_imu_and_health_the_gateway_sent(start, ground_station):
    sdk_port, check_port = free_port(), free_port()
    sdk = ground_station(sdk_port)
    check = mavutil.mavlink_connection(f"udpin:127.0.0.1:{check_port}", dialect="common")
    start("run", "--source", "sim:still", "--out", f"udpout:127.0.0.1:{sdk_port}",
          "--out", f"udpout:127.0.0.1:{check_port}")
    system = sdk.first_autopilot(10.0)
    assert system is not None and system.has_autopilot() and system.get_system_id() == 1
    telemetry = Telemetry(system)
    seen: dict[int, tuple[float, float, float]] = {}
    lock = threading.Lock()

    def on_attitude(angle, _user_data=None):
        with lock:
            seen[angle.timestamp_us // 1000] = (angle.roll_deg, angle.pitch_deg, angle.yaw_deg)

    handle = telemetry.subscribe_attitude_euler(on_attitude)
    sent = {}
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        msg = check.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
        if msg is not None:
            sent[msg.time_boot_ms] = msg
    telemetry.unsubscribe_attitude_euler(handle)
    with lock:
        both = sorted(set(seen) & set(sent))
    assert len(both) > 50, "MAVSDK and the check link saw too few of the same ATTITUDE messages"
    import math
    for t in both:
        expected = tuple(math.degrees(getattr(sent[t], f)) for f in ("roll", "pitch", "yaw"))
        assert seen[t] == pytest.approx(expected, abs=1e-3)
    imu = until(lambda: (lambda m: m if m.timestamp_us else None)(telemetry.imu()), 3.0, "no IMU in MAVSDK")
    assert imu.acceleration_frd.down_m_s2 == pytest.approx(-9.81, abs=0.7)     # level and still: -1 g down
    health = until(lambda: (lambda h: h if h.is_gyrometer_calibration_ok else None)(telemetry.health()), 3.0,
                   "MAVSDK's health never had the gyro OK")
    assert health.is_accelerometer_calibration_ok
    check.close()


def test_mavsdk_reads_every_parameter_sets_float_and_integer_and_hears_a_refusal_at_once(start, ground_station,
                                                                                         tmp_path):
    port, check_port = free_port(), free_port()
    sdk = ground_station(port)
    check = mavutil.mavlink_connection(f"udpin:127.0.0.1:{check_port}", dialect="common", source_system=254)
    gw = start("run", "--out", f"udpout:127.0.0.1:{port}", "--out", f"udpout:127.0.0.1:{check_port}")
    system = sdk.first_autopilot(10.0)
    params = Param(system)
    everything = params.get_all_params()
    ints = {p.name: p.value for p in everything.int_params}
    floats = {p.name: p.value for p in everything.float_params}
    assert ints == {}                                   # every value REAL32 holding its number, integers too
    assert (floats["MNT_AXES"], floats["MNT_SIGNS"]) == (123.0, 0.0)
    assert floats["CAL_AX_BIAS"] == pytest.approx(1.83, abs=1e-6)
    announced = re.search(r"(\d+) MAVLink parameters", gw.stderr())
    assert announced and len(ints) + len(floats) == int(announced.group(1)), "MAVSDK missed parameters"

    timings = {}
    t0 = time.monotonic()
    params.set_param_float("CAL_AZ_BIAS", 1.9)
    timings["float"] = time.monotonic() - t0
    t0 = time.monotonic()
    params.set_param_float("MNT_AXES", 213)
    timings["integer"] = time.monotonic() - t0
    assert params.get_param_float("CAL_AZ_BIAS") == pytest.approx(1.9)
    assert params.get_param_float("MNT_AXES") == 213.0
    t0 = time.monotonic()
    with pytest.raises(ParamError) as refused:
        params.set_param_float("CAL_AX_BIAS", 7.5)
    timings["refused"] = time.monotonic() - t0
    assert refused.value.result == ParamResult.VALUE_OUT_OF_RANGE
    print("\nMAVSDK parameter round trips: " + ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in timings.items()))
    assert timings["refused"] < 1.0                 # answered, not timed out (MAVSDK waits seconds for that)
    assert params.get_param_float("CAL_AX_BIAS") == pytest.approx(1.83)

    # a second client's view of the integer is the same number, with nothing to decode
    check.wait_heartbeat(timeout=5)
    check.mav.param_request_read_send(1, 1, b"MNT_AXES", -1)
    reply = check.recv_match(type="PARAM_VALUE", blocking=True, timeout=3,
                             condition="PARAM_VALUE.param_id=='MNT_AXES'")
    assert reply is not None and reply.param_value == 213.0
    # the same refusal retried: answered every time, logged once
    for _ in range(5):
        check.mav.param_set_send(1, 1, b"CAL_AX_BIAS", 9.0, 9)
        assert check.recv_match(type="PARAM_ERROR", blocking=True, timeout=2) is not None
    check.close()
    # MAVSDK's refusal above opened the peer log's 10 s window: these come in its summary line
    gw.wait_for_log("CAL_AX_BIAS 9 out of range", timeout_s=20.0)
    assert gw.stderr().count("CAL_AX_BIAS 9 out of range") == 1


def test_mavsdk_changes_a_message_rate(start, ground_station):
    port = free_port()
    sdk = ground_station(port)
    start("run", "--out", f"udpout:127.0.0.1:{port}")
    system = sdk.first_autopilot(10.0)
    telemetry = Telemetry(system)
    telemetry.set_rate_attitude_euler(10.0)
    stamps: list[int] = []
    handle = telemetry.subscribe_attitude_euler(lambda angle, _u=None: stamps.append(angle.timestamp_us))
    time.sleep(0.5)
    stamps.clear()
    time.sleep(3.0)
    telemetry.unsubscribe_attitude_euler(handle)
    rate_hz = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e6)
    print(f"\nATTITUDE after MAVSDK's set_rate_attitude_euler(10): {rate_hz:.2f} Hz")
    assert rate_hz == pytest.approx(10.0, rel=0.1)


# ---------------------------------------------------------------- MAVProxy

@needs_mavproxy
@pytest.mark.slow(seconds=17)
def test_mavproxy_counts_no_loss_sets_and_shows_both_kinds_and_sees_no_fence(start, ground_station, tmp_path):
    port, sdk_port = free_port(), free_port()
    proxy = MavProxy([f"--master=udpin:127.0.0.1:{port}"], tmp_path / "proxy")
    sdk = ground_station(sdk_port)
    try:
        proxy.wait_for(r"Waiting for heartbeat", 15)
        gw = start("run", "--out", f"udpout:127.0.0.1:{port}", "--out", f"udpout:127.0.0.1:{sdk_port}")
        proxy.wait_for(r"Received \d+ parameters", 25)
        time.sleep(5.0)
        proxy.command("link")
        loss = proxy.wait_for(r"link \S+ OK \((\d+) packets.*?(\d+) lost, ([\d.]+)% loss", 5)
        print(f"\nMAVProxy link: {loss.group(0)}")
        assert int(loss.group(1)) > 300 and int(loss.group(2)) == 0
        proxy.command("param set MNT_AXES 213")
        proxy.command("param set CAL_AZ_BIAS 1.9")
        system = sdk.first_autopilot(10.0)
        params = Param(system)
        until(lambda: params.get_param_float("MNT_AXES") == 213, 5, "MAVProxy's integer set not seen by MAVSDK")
        assert params.get_param_float("CAL_AZ_BIAS") == pytest.approx(1.9)
        assert proxy.shown("CAL_AZ_BIAS", 1.9) == pytest.approx(1.9)
        assert proxy.shown("MNT_AXES", 213) == 213
        # a set MAVProxy thinks failed it says so and sends again, 1 s apart: wait those out, then
        # MAVSDK's integer set is seen by MAVProxy too
        time.sleep(2.5)
        params.set_param_float("MNT_AXES", 312)
        proxy.command("param fetch MNT_AXES")
        assert proxy.shown("MNT_AXES", 312) == 312
        print("\n".join(line for line in proxy.lines if "MNT_AXES" in line))
        assert not any("Failed" in line for line in proxy.lines), "\n".join(proxy.lines)
        # MAVProxy retries silently: the gateway saw each set once
        assert gw.stderr().count("parameter MNT_AXES set to 213") == 1, gw.stderr()
        assert not any("fence breach" in line for line in proxy.lines), "\n".join(proxy.lines)
        assert not any("is INT32" in line for line in proxy.lines)
        # MAVProxy's default stream rate (REQUEST_DATA_STREAM, all streams at 4 Hz, every 15 s from its
        # start to the vehicles it has detected) cuts its link's ATTITUDE: said, with the link and the rates
        gw.wait_for_log("REQUEST_DATA_STREAM", 20)
        said = [line for line in gw.stderr().splitlines() if "REQUEST_DATA_STREAM" in line]
        print("\n".join(said))
        assert len(said) == 1 and f"udpout:127.0.0.1:{port}" in said[0] and "ATTITUDE 50 → 4 Hz" in said[0]
    finally:
        proxy.close()


@needs_mavproxy
def test_three_gateways_behind_mavproxy_are_three_vehicles_to_two_ground_stations(start, ground_station, tmp_path):
    """MAVProxy routes three gateways (sysids 1, 2, 3, each with its own overrides file) to MAVSDK and to a
    pymavlink ground station; both see three vehicles, and MAVSDK reads each one's own parameters."""
    # every listener is up before any gateway starts: a gateway's own socket takes an ephemeral port,
    # which could otherwise be one picked here
    vehicles = {sysid: free_port() for sysid in (1, 2, 3)}
    sdk_port, gcs_port = free_port(), free_port()
    masters = [f"--master=udpin:127.0.0.1:{port}" for port in vehicles.values()]
    proxy = MavProxy([*masters, f"--out=udpout:127.0.0.1:{sdk_port}", f"--out=udpout:127.0.0.1:{gcs_port}"],
                     tmp_path / "proxy")
    sdk = ground_station(sdk_port)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", dialect="common", source_system=250)
    try:
        proxy.wait_for(r"Waiting for heartbeat", 15)
        for sysid, port in vehicles.items():
            (tmp_path / f"params{sysid}.yaml").write_text(f"settings: {{SR_RAW_IMU: {sysid}}}\n")
            start("run", "--sysid", str(sysid), "--out", f"udpout:127.0.0.1:{port}", params=f"params{sysid}.yaml")
        for sysid in vehicles:
            proxy.wait_for(rf"Detected vehicle {sysid}:1", 20)
        until(lambda: sdk.system_count() == 3, 15, "MAVSDK did not see three systems")
        systems = {s.get_system_id(): s for s in sdk.get_systems()}
        assert set(systems) == {1, 2, 3}
        for sysid, system in systems.items():
            until(system.has_autopilot, 5, f"system {sysid} not an autopilot")
            assert Param(system).get_param_float("SR_RAW_IMU") == sysid
        heard = set()
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(heard) < 3:
            msg = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None:
                heard.add(msg.get_srcSystem())
        assert heard >= {1, 2, 3}
    finally:
        gcs.close()
        proxy.close()


@needs_mavproxy
@pytest.mark.slow(seconds=12)
def test_mavproxy_started_with_streamrate_minus_1_keeps_50_hz_attitude(start, tmp_path):
    """The README's advice: MAVProxy asks no stream rates, so its link keeps the gateway's 50 Hz."""
    port, out_port = free_port(), free_port()
    behind = mavutil.mavlink_connection(f"udpin:127.0.0.1:{out_port}", dialect="common")
    proxy = MavProxy([f"--master=udpin:127.0.0.1:{port}", f"--out=udpout:127.0.0.1:{out_port}",
                      "--streamrate=-1"], tmp_path / "proxy")
    try:
        proxy.wait_for(r"Waiting for heartbeat", 15)
        gw = start("run", "--out", f"udpout:127.0.0.1:{port}")
        proxy.wait_for(r"Received \d+ parameters", 25)
        stamps = []
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            msg = behind.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
            if msg is not None:
                stamps.append(msg.time_boot_ms / 1000)
        rate_hz = (len(stamps) - 1) / (stamps[-1] - stamps[0])
        print(f"\nATTITUDE through MAVProxy --streamrate=-1: {rate_hz:.1f} Hz")
        assert rate_hz == pytest.approx(50, rel=0.1)
        assert "changes this link's rates" not in gw.stderr()
    finally:
        behind.close()
        proxy.close()


# ---------------------------------------------------------------- calibrating from the ground station

class PoseFeeder(threading.Thread):
    """A simulated board on a pseudo-terminal: protocol-1 frames at 510 Hz from a true calibration that
    is not the gateway's, in a pose (body specific force, g) the test changes while it runs; with
    ``moving`` it rocks (±20°/s about every axis, ±0.2 g)."""

    RATE_HZ = 510.0

    def __init__(self, truth, accel_g=(0.0, 0.0, -1.0)) -> None:
        super().__init__(daemon=True)
        import tty

        import numpy as np
        self.np = np
        self.truth = truth
        self.accel_g = accel_g
        self.moving = False
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.source = f"{os.ttyname(self.slave)},115200"
        self.rng = np.random.default_rng(19)
        self._halt = threading.Event()
        self.start()

    def _frames(self, n: int, t_s: float) -> bytes:
        from gateway.framing import encode_protocol1
        from tests.calibration_sim import ACCEL_NOISE_G, GYRO_NOISE_DPS
        np = self.np
        accel = np.tile(self.accel_g, (n, 1)) + self.rng.normal(0.0, ACCEL_NOISE_G, (n, 3))
        rates = self.rng.normal(0.0, GYRO_NOISE_DPS, (n, 3))
        if self.moving:
            wobble = np.sin(2 * np.pi * 1.5 * (t_s + np.arange(n) / self.RATE_HZ))[:, None]
            accel, rates = accel + 0.2 * wobble, rates + 20.0 * wobble
        counts = self.truth.counts_from_body(accel, rates)
        return b"".join(encode_protocol1(c) for c in counts.tolist())

    def run(self) -> None:
        start = time.monotonic()
        sent = 0
        pending = b""
        while not self._halt.is_set():
            due = int((time.monotonic() - start) * self.RATE_HZ)
            if due > sent:
                pending += self._frames(due - sent, sent / self.RATE_HZ)
                sent = due
            if pending:
                try:
                    pending = pending[os.write(self.master, pending):]
                except (BlockingIOError, OSError):
                    pass
            if len(pending) > 64_000:      # nobody reads: drop, as a UART would
                pending = b""
            self._halt.wait(0.01)

    def close(self) -> None:
        self._halt.set()
        self.join(2.0)
        os.close(self.master)
        os.close(self.slave)


def true_board():
    """TS2 at 4 g with the accelerometer off its table (what the calibration must find)."""
    import dataclasses

    from fusion.boards import AxisCalibration, load_board
    board = load_board("ts2")
    shipped = board.accel["4g"]
    accel = tuple(AxisCalibration(a.bias_v + db, a.k * sk) for a, db, sk in
                  zip(shipped, (0.030, -0.020, 0.025), (1.03, 0.97, 1.02), strict=True))
    return board, dataclasses.replace(board, accel={**board.accel, "4g": accel})


@pytest.fixture
def pose_feeder():
    made = []

    def make(truth, accel_g=(0.0, 0.0, -1.0)) -> PoseFeeder:
        made.append(PoseFeeder(truth, accel_g))
        return made[-1]

    yield make
    for feeder in made:
        feeder.close()


POSE_G = {"level": (0.0, 0.0, -1.0), "on its LEFT side": (0.0, 1.0, 0.0), "on its RIGHT side": (0.0, -1.0, 0.0),
          "nose DOWN": (-1.0, 0.0, 0.0), "nose UP": (1.0, 0.0, 0.0), "on its BACK": (0.0, 0.0, 1.0)}


def saved_params(path: Path, timeout_s: float = 5.0) -> dict:
    import yaml
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists():
            data = yaml.safe_load(path.read_text()) or {}
            values = {}
            for group in (data.get("calibration") or {}).values():
                values.update(group)
            return values
        time.sleep(0.05)
    raise AssertionError(f"{path} not written within {timeout_s} s")


@needs_mavproxy
@pytest.mark.slow(seconds=35)
def test_mavproxy_accelcal_refuses_a_wrong_pose_then_finds_the_simulated_bias_and_k(start, pose_feeder, tmp_path):
    import numpy as np
    shipped, truth = true_board()
    feeder = pose_feeder(truth.calibration("4g"))
    port = free_port()
    proxy = MavProxy([f"--master=udpin:127.0.0.1:{port}", "--streamrate=-1"], tmp_path / "proxy")
    try:
        proxy.wait_for(r"Waiting for heartbeat", 15)
        gw = start("run", "--source", feeder.source, "--out", f"udpout:127.0.0.1:{port}")
        proxy.wait_for(r"Received \d+ parameters", 25)
        # first the wrong pose: asked level, the board lies on its back
        feeder.accel_g = POSE_G["on its BACK"]
        since = len(proxy.lines)
        proxy.command("accelcal")
        proxy.wait_for(r"Place vehicle level and press any key", 10, since)
        time.sleep(0.3)
        proxy.command("")
        print("\n" + proxy.wait_for(r"not level: .*", 10, since).group(0))
        proxy.wait_for(r"Calibration FAILED", 5, since)
        assert not (tmp_path / "params.yaml").exists()
        t0 = time.monotonic()
        since = len(proxy.lines)
        proxy.command("accelcal")
        for _ in range(6):
            asked = proxy.wait_for(r"Place vehicle (.+) and press any key", 10, since)
            since = len(proxy.lines)         # the line that matched is the last one read
            feeder.accel_g = POSE_G[asked.group(1)]
            time.sleep(0.3)                  # the user places it, then presses Enter
            proxy.command("")
        proxy.wait_for(r"Calibration successful", 10, since)
        print(f"\nMAVProxy accelcal: six positions in {time.monotonic() - t0:.1f} s")
        values = saved_params(tmp_path / "params.yaml")
        cal = truth.calibration("4g")
        fitted_bias = np.array([values[f"CAL_A{a}_BIAS"] for a in "XYZ"])
        fitted_k = np.array([values[f"CAL_A{a}_K"] for a in "XYZ"])
        for i, a in enumerate("XYZ"):
            print(f"CAL_A{a}: bias {fitted_bias[i]:.4f} V (truth {cal.bias_v[i]:.4f}, shipped "
                  f"{shipped.accel['4g'][i].bias_v:.4f}), k {fitted_k[i]:.4f} g/V (truth {cal.k[i]:.4f}, "
                  f"shipped {shipped.accel['4g'][i].k:.4f})")
        # calibrate static's tolerances (tests/test_calibrate.py)
        np.testing.assert_allclose(fitted_bias, cal.bias_v[:3], atol=0.005)
        np.testing.assert_allclose(fitted_k, cal.k[:3], rtol=0.01)
        assert "accelerometer calibration done" in gw.stderr()
    finally:
        proxy.close()


def _answer(conn, position: int, form: str) -> None:
    from gateway.mavlink.accel_calibration import MAV_CMD_ACCELCAL_VEHICLE_POS
    if form == "ack":
        conn.mav.command_ack_send(position, 1)
    else:
        conn.mav.command_long_send(1, 1, MAV_CMD_ACCELCAL_VEHICLE_POS, 0, position, 0, 0, 0, 0, 0, 0)


def _statustext(conn, pattern: str, timeout_s: float = 10.0) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if msg is not None and re.search(pattern, msg.text):
            return msg.text
    raise AssertionError(f"no STATUSTEXT {pattern!r} within {timeout_s} s")


@pytest.mark.parametrize("case", ["wrong pose", "moving", "cancel"])
def test_accel_calibration_that_goes_wrong_says_why_fails_and_changes_nothing(start, pose_feeder, tmp_path, case):
    """The second position is answered with the board in the wrong pose, rocking, or the ground station
    cancels: a STATUSTEXT says why, the command fails, no parameter changes or persists."""
    from pymavlink.dialects.v20 import common as mavlink2
    _, truth = true_board()
    feeder = pose_feeder(truth.calibration("4g"))
    port = free_port()
    gw = start("run", "--source", feeder.source, "--out", f"udpout:127.0.0.1:{port}")
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common", source_system=255,
                                      source_component=190)
    assert conn.wait_heartbeat(timeout=10)
    conn.mav.param_request_read_send(1, 1, b"CAL_AX_BIAS", -1)
    before = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3).param_value
    conn.mav.command_long_send(1, 1, mavlink2.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 1, 0, 0)
    _statustext(conn, "Place vehicle level")
    _answer(conn, 1, "ack")                                    # MAVProxy's form
    _statustext(conn, "Place vehicle on its LEFT side")
    if case == "cancel":
        conn.mav.command_long_send(1, 1, mavlink2.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 0, 0, 0)
        why = "cancelled"
    else:
        if case == "moving":
            feeder.accel_g, feeder.moving = POSE_G["on its LEFT side"], True
            why = "board moved"
        else:
            why = "not on its LEFT side"                        # still level
        time.sleep(0.3)
        _answer(conn, 2, "command")                             # MAV_CMD_ACCELCAL_VEHICLE_POS
    texts, final = [], None
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and (final is None or "Calibration FAILED" not in texts):
        msg = conn.recv_match(type=["STATUSTEXT", "COMMAND_ACK"], blocking=True, timeout=0.2)
        if msg is not None and msg.get_type() == "STATUSTEXT":
            texts.append(msg.text)
        elif msg is not None and msg.command == mavlink2.MAV_CMD_PREFLIGHT_CALIBRATION and \
                msg.result != mavlink2.MAV_RESULT_IN_PROGRESS:
            final = msg.result
    print(f"\n{case}: {texts}")
    assert final == mavlink2.MAV_RESULT_FAILED
    assert any(why in text for text in texts) and texts[-1] == "Calibration FAILED"
    conn.mav.param_request_read_send(1, 1, b"CAL_AX_BIAS", -1)
    assert conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=3).param_value == before
    time.sleep(1.2)                       # a change would be saved within 1 s
    assert not (tmp_path / "params.yaml").exists()
    assert "Calibration FAILED" in gw.stderr()
    conn.close()


@needs_mavproxy
@pytest.mark.slow(seconds=20)
def test_mavproxy_ahrstrim_levels_a_tilted_board_and_is_refused_while_it_moves(start, pose_feeder, tmp_path):
    import math
    roll, pitch = math.radians(4.0), math.radians(-3.0)
    tilted = (math.sin(pitch), -math.sin(roll) * math.cos(pitch), -math.cos(roll) * math.cos(pitch))
    feeder = pose_feeder(true_board()[0].calibration("4g"), tilted)
    port, check_port = free_port(), free_port()
    check = mavutil.mavlink_connection(f"udpin:127.0.0.1:{check_port}", dialect="common")
    proxy = MavProxy([f"--master=udpin:127.0.0.1:{port}", "--streamrate=-1"], tmp_path / "proxy")

    def attitude_deg() -> tuple[float, float]:
        msg = None
        while (latest := check.recv_match(type="ATTITUDE", blocking=msg is None, timeout=1)) is not None:
            msg = latest
        assert msg is not None
        return math.degrees(msg.roll), math.degrees(msg.pitch)

    try:
        proxy.wait_for(r"Waiting for heartbeat", 15)
        start("run", "--source", feeder.source, "--out", f"udpout:127.0.0.1:{port}",
              "--out", f"udpout:127.0.0.1:{check_port}")
        proxy.wait_for(r"Received \d+ parameters", 25)
        until(lambda: abs(attitude_deg()[0] - 4.0) < 0.5, 10, "the tilted board never read its tilt")
        feeder.moving = True
        time.sleep(0.3)
        since = len(proxy.lines)
        proxy.command("ahrstrim")
        proxy.wait_for(r"level horizon refused: board moved", 10, since)
        feeder.moving = False
        time.sleep(0.5)
        since = len(proxy.lines)
        proxy.command("ahrstrim")
        done = proxy.wait_for(r"Trim OK: roll ([-\d.]+) pitch ([-\d.]+)", 10, since)
        assert (float(done.group(1)), float(done.group(2))) == pytest.approx((4.0, -3.0), abs=0.3)
        levelled = until(lambda: (lambda a: a if max(map(abs, a)) < 0.25 else None)(attitude_deg()), 15,
                         "the board did not read level after ahrstrim")
        print(f"\nahrstrim: {done.group(0)}; ATTITUDE now roll {levelled[0]:+.2f} pitch {levelled[1]:+.2f} deg")
        values = saved_params(tmp_path / "params.yaml")
        assert (values["MNT_TRIM_ROLL"], values["MNT_TRIM_PITCH"]) == pytest.approx((4.0, -3.0), abs=0.3)
    finally:
        check.close()
        proxy.close()


def test_an_accel_calibration_left_unanswered_times_out_and_changes_nothing(tmp_path, monkeypatch):
    """The gateway in this process (so its 60 s wait can be made short), on a real UDP link."""
    import numpy as np
    from pymavlink.dialects.v20 import common as mavlink2

    from gateway import config
    from gateway.framing import encode_protocol1
    from gateway.mavlink import accel_calibration
    from gateway.mavlink.endpoints import open_endpoint
    from gateway.mavlink.service import build_service
    from gateway.pipeline import build_pipeline
    monkeypatch.setattr(accel_calibration, "ANSWER_TIMEOUT_S", 0.5)
    shipped, _ = true_board()
    port = free_port()
    endpoint = open_endpoint(f"udpout:127.0.0.1:{port}")
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="common", source_system=255,
                                      source_component=190)
    pipeline = build_pipeline(config.load_config(None, {}), shipped.calibration("4g"), [endpoint])
    service = build_service(pipeline, [endpoint], str(tmp_path / "params.yaml"))
    level = shipped.calibration("4g").counts_from_body(np.array([[0.0, 0.0, -1.0]]), np.zeros((1, 3)))[0]
    frame = encode_protocol1(level.tolist())
    try:
        pipeline.feed(frame * 10)     # the link heartbeats; the ground station answers to it
        assert conn.wait_heartbeat(timeout=5)
        conn.mav.command_long_send(1, 1, mavlink2.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 0, 1, 0, 0)
        texts: list[str] = []
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and "Calibration FAILED" not in texts:
            pipeline.feed(frame * 10)
            service.poll()
            while (msg := conn.recv_match(type="STATUSTEXT", blocking=False)) is not None:
                texts.append(msg.text)
            time.sleep(0.02)
        assert texts[0] == "Place vehicle level and press any key."
        assert texts[-2:] == ["no answer in 0.5 s", "Calibration FAILED"]
        assert service.params.find("CAL_AX_BIAS")[1].get() == shipped.accel["4g"][0].bias_v
        service.close()
        assert not (tmp_path / "params.yaml").exists()
    finally:
        conn.close()
        endpoint.close()


def test_mavsdk_component_metadata_downloads_both_files_and_finds_every_parameter(start, ground_station):
    """MAVSDK's ComponentMetadata plugin: COMPONENT_METADATA, then its MAVFTP client reads the general
    metadata and the parameter metadata it points to, and parses them."""
    import json

    from mavsdk.plugins.component_metadata import ComponentMetadata, ComponentMetadataError, MetadataType
    port = free_port()
    sdk = ground_station(port)
    start("run", "--out", f"udpout:127.0.0.1:{port}")
    system = sdk.first_autopilot(10.0)
    names = {p.name for p in Param(system).get_all_params().float_params}
    metadata = ComponentMetadata(system)
    t0 = time.monotonic()
    metadata.request_component(1)

    def parameter_metadata():
        try:
            return metadata.get_metadata(1, MetadataType.PARAMETER)
        except ComponentMetadataError:
            return None

    data = until(parameter_metadata, 10, "MAVSDK got no parameter metadata")
    elapsed_s = time.monotonic() - t0
    document = json.loads(data.json_metadata)
    print(f"\nMAVSDK ComponentMetadata: parameter metadata ({len(data.json_metadata)} B) "
          f"{elapsed_s * 1000:.0f} ms after the request")
    described = {p["name"]: p for p in document["parameters"]}
    assert set(described) == names and len(names) > 30
    assert described["MNT_AXES"]["values"][2] == {"value": 213, "description": "body x, y, z = board y, x, z"}
