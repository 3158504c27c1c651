"""The web view (`--web`): in Debian's headless Chromium against a gateway flying the simulator, and on the wire.

The browser tests skip with the reason where Chromium, chromedriver or
selenium is missing; `.ci/run` installs them and sets IMU_GATEWAY_REQUIRE_BROWSER=1,
which turns that skip into a failure.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import struct
import subprocess
import sys
import termios
import threading
import time
import urllib.error
import urllib.request
import zipfile
from itertools import pairwise
from pathlib import Path
from statistics import mean

import pytest

from fusion.sim import SCENARIOS, FlightSimulator
from gateway import cli
from gateway.framing import DecoderStats
from gateway.links.sim import encode_block
from gateway.web import web_address
from harness import warm
from harness.listeners import AttitudeListener, angle_error_deg
from harness.process import ROOT, free_port, wait_for
from harness.web import WebGateway, browser_missing, close_browser, number, open_browser, read_page, sample_page

ARTIFACTS = Path(__file__).parent / "artifacts"


# one Chromium for the page tests: they run on one worker (tests starting Chromium side by side
# rendered WebGL in software several times over)
BROWSER_GROUP = pytest.mark.xdist_group("browser")


@pytest.fixture(scope="module")
def chromium():
    reason = browser_missing()
    if reason is not None:
        if os.environ.get("IMU_GATEWAY_REQUIRE_BROWSER"):
            pytest.fail(f"browser tests required here but {reason}")
        print(f"web view browser tests skipped: {reason}")
        pytest.skip(reason)
    driver = open_browser()
    yield driver
    close_browser(driver)


@pytest.fixture
def browser(chromium):
    """The shared Chromium, left on a blank page after the test (a live page goes on drawing)."""
    yield chromium
    chromium.get("about:blank")


@pytest.fixture(scope="module")
def hover(tmp_path_factory):
    """One gateway on sim:hover (rotor vibration) for the page tests, and its MAVLink output heard."""
    out_port = free_port(socket.SOCK_DGRAM)
    with AttitudeListener(out_port) as mav, \
            WebGateway(tmp_path_factory.mktemp("hover"), free_port(socket.SOCK_STREAM), out_port, "hover") as gateway:
        yield gateway, mav


@pytest.fixture
def hover_page(chromium, hover):
    """The shared Chromium on the hover gateway's page: kept open from the test before if it left this
    page as it found it (a load and its wait for data cost seconds of a busy machine, the page drawing
    all along), opened afresh otherwise."""
    gateway, mav = hover
    if chromium.current_url == gateway.url:
        wait_for(lambda: _showing_data(chromium), 20, "the page to show data at the link's rate")
    else:
        _open_page(chromium, gateway.url)
    return chromium, gateway, mav


def _showing_data(browser) -> dict[str, str] | None:
    state = read_page(browser)
    if (number(state["link-rate"]) or 0) > 400 and number(state["fused-roll"]) is not None:
        return state
    return None


def _open_page(browser, url: str) -> dict[str, str]:
    browser.get(url)
    return wait_for(lambda: _showing_data(browser), 20, "the page to show data at the link's rate")


@pytest.mark.slow
@BROWSER_GROUP
def test_readouts_agree_with_the_mavlink_attitude_sent_at_the_same_moment(hover_page):
    browser, gateway, mav = hover_page
    state = read_page(browser)
    assert state["estimator-name"] == "helicopter"
    assert state["connection"] == "connected"
    for state in sample_page(browser, 8, 0.25):
        t_ms = float(state["sample-time"]) * 1000
        sent = wait_for(lambda t_ms=t_ms: mav.at(t_ms), 3, f"ATTITUDE around IMU time {t_ms:.0f} ms")
        shown = [float(state[f"fused-{axis}"]) for axis in ("roll", "pitch", "yaw")]
        # the page shows 0.1°; the messages around that instant are interpolated
        assert max(angle_error_deg(a, b) for a, b in zip(shown, sent, strict=True)) <= 1.0, (state, sent)
    # the page's own count of events over its last 5 s
    wait_for(lambda: 25 <= (number(read_page(browser)["update-rate"]) or 0) <= 50, 10,
             "an update rate of 25-50 events/s")


@pytest.mark.slow
@BROWSER_GROUP
def test_the_two_models_differ_under_rotor_vibration(hover_page):
    browser, _, _ = hover_page
    fused, raw, models_apart = [], [], 0
    for state in sample_page(browser, 25, 0.1):
        fused.append(float(state["fused-roll"]))
        raw.append(float(state["raw-roll"]))
        drawn = [[float(v) for v in state[key].split()] for key in ("fusedModel", "rawModel")]
        models_apart += max(angle_error_deg(a, b) for a, b in zip(drawn[0][:2], drawn[1][:2], strict=True)) > 2.0
    jumps = [mean(abs(b - a) for a, b in pairwise(x)) for x in (fused, raw)]
    # 0.5 g at 40 Hz and 0.3 g at 200 Hz throw the accelerometer's angles around; the filter holds
    assert jumps[1] > 5 * jumps[0], jumps
    assert models_apart >= 19   # of 25 readings
    # drawn by three.js in WebGL, not the page's fallback note
    assert browser.execute_script("return document.querySelectorAll('.scene .note').length") == 0
    drawn_bytes = browser.execute_script("return document.getElementById('model-raw').toDataURL().length")
    assert drawn_bytes > 10_000, "the right-hand model's canvas is blank"
    ARTIFACTS.mkdir(exist_ok=True)
    browser.save_screenshot(str(ARTIFACTS / "web-view-hover.png"))


@pytest.mark.slow
@BROWSER_GROUP
def test_the_right_hand_slot_runs_another_estimator_for_this_page_only(hover_page):
    from selenium.webdriver.support.ui import Select

    browser, gateway, mav = hover_page
    Select(browser.find_element("id", "right-estimator")).select_by_value("complementary")
    wait_for(lambda: "complementary" in read_page(browser)["right-label"], 5, "the right-hand label")
    wait_for(lambda: number(read_page(browser)["raw-roll"]) is not None, 10, "the compared estimator's roll")
    assert browser.current_url.endswith("?right=complementary")
    time.sleep(2)  # the new estimator settles
    raw = [float(state["raw-roll"]) for state in sample_page(browser, 15, 0.1)]
    # a filter, unlike the accelerometer alone, is smooth under the vibration
    assert mean(abs(b - a) for a, b in pairwise(raw)) < 2.0, raw
    # the gateway still publishes its configured estimator
    state = read_page(browser)
    t_ms = float(state["sample-time"]) * 1000
    sent = wait_for(lambda: mav.at(t_ms), 3, "ATTITUDE")
    assert angle_error_deg(float(state["fused-roll"]), sent[0]) <= 1.0
    assert "complementary" in gateway.stderr()


@pytest.mark.slow
@BROWSER_GROUP
def test_the_page_reconnects_when_the_gateway_restarts(browser, tmp_path):
    web_port, out_port = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
    with WebGateway(tmp_path / "first", web_port, out_port, "aggressive"):
        _open_page(browser, f"http://127.0.0.1:{web_port}/")
        wait_for(lambda: float(read_page(browser)["sample-time"]) > 4, 10, "4 s of flight on the page")
    wait_for(lambda: "reconnecting" in read_page(browser)["connection"], 10, "the page to see the gateway gone")
    with WebGateway(tmp_path / "second", web_port, out_port, "aggressive"):
        # the new gateway's clock starts again: its first seconds on the same page, without a reload
        wait_for(lambda: _showing_data(browser) and read_page(browser)["connection"] == "connected"
                 and float(read_page(browser)["sample-time"]) < 4, 15,
                 "data from the new gateway")
        first = float(read_page(browser)["sample-time"])
        wait_for(lambda: float(read_page(browser)["sample-time"]) > first + 1, 5, "the page to go on updating")
        assert read_page(browser)["connection"] == "connected"
        ARTIFACTS.mkdir(exist_ok=True)
        assert browser.save_screenshot(str(ARTIFACTS / "web-view-after-restart.png"))
        shutil.copy(ARTIFACTS / "web-view-after-restart.png", tmp_path / "web-view.png")


def _queued_bytes(sock: socket.socket) -> int:
    return int(struct.unpack("i", fcntl.ioctl(sock, termios.FIONREAD, b"\0\0\0\0"))[0])


def _count_events(url: str, seconds: float, counts: list[int]) -> None:
    with urllib.request.urlopen(url, timeout=5) as stream:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if stream.readline().startswith(b"data:"):
                counts[0] += 1


@pytest.mark.slow(seconds=13)
def test_a_stuck_page_does_not_slow_the_live_loop(tmp_path):
    read_s = 4  # how long another page reads while one is stuck
    web_port, out_port = free_port(socket.SOCK_STREAM), free_port(socket.SOCK_DGRAM)
    with AttitudeListener(out_port) as mav, WebGateway(tmp_path, web_port, out_port, "flight"):
        time.sleep(1)
        start = time.monotonic()
        time.sleep(5)  # also 6 s of history, more than the stuck page's socket buffers hold
        before_hz = mav.rate_hz(start, time.monotonic())
        stuck = socket.socket()
        stuck.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stuck.connect(("127.0.0.1", web_port))
        stuck.sendall(b"GET /events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")  # and never reads
        try:
            time.sleep(1)
            queued = wait_for(lambda: (lambda q: q if q > 0 and q == _queued_bytes(stuck) else 0)(
                _queued_bytes(stuck)), 5, "the stuck page's buffer to fill", every_s=0.5)
            counts = [0]
            reader = threading.Thread(target=_count_events,
                                      args=(f"http://127.0.0.1:{web_port}/events", read_s, counts))
            start = time.monotonic()
            reader.start()
            time.sleep(read_s + 1)
            during_hz = mav.rate_hz(start, time.monotonic())
            reader.join(5)
            assert _queued_bytes(stuck) == queued, "the stuck page was still being served"
        finally:
            stuck.close()
    print(f"ATTITUDE {before_hz:.1f}/s before, {during_hz:.1f}/s with a stuck page; "
          f"another page got {counts[0] / read_s:.1f} events/s meanwhile")
    # more than 50/s before is a gateway catching up on a slow start (this machine has two cores
    # for the whole suite): the stuck page is judged against the rate ATTITUDE is configured at
    assert before_hz >= 47
    assert during_hz >= 0.95 * min(before_hz, 50.0)
    assert counts[0] >= 25 * read_s * 0.8, "a stuck page held the others back"


def _events(url: str, seconds: float) -> list[tuple[str, dict]]:
    """The (event name, JSON data) a page would receive in ``seconds``."""
    got, name = [], "message"
    with urllib.request.urlopen(url, timeout=5) as stream:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            line = stream.readline().decode().rstrip("\n")
            if line.startswith("event: "):
                name = line[7:]
            elif line.startswith("data: "):
                got.append((name, json.loads(line[6:])))
                name = "message"
    return got


@pytest.mark.slow
def test_replay_web_shows_a_recording_and_nothing_on_the_page_writes(tmp_path):
    sim = FlightSimulator(SCENARIOS["flight"], _calibration(), 510.0, 0)
    recording = tmp_path / "flight.bin"
    recording.write_bytes(encode_block(sim.next_block(510 * 20)))
    web_port = free_port(socket.SOCK_STREAM)
    env = {**os.environ, "HOME": str(tmp_path), "XDG_CONFIG_HOME": str(tmp_path / ".config")}
    process = warm.popen(["replay", str(recording), "--speed", "2", "--web", str(web_port), "--out",
                          f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}"],
                         cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{web_port}"
    try:
        wait_for(lambda: _answers(base + "/"), 30, "the replay's web view")
        events = _events(base + "/events?right=gyro-only", 2)
        assert events[0][0] == "hello" and events[0][1]["source"] == f"raw:{recording}"
        points = [p for name, data in events[1:] for p in data["points"]]
        # twice real time: twice the points per wall second, still in at most 50 events a second
        assert len(points) > 2 * 30 * 2 * 0.6, len(points)
        assert len(events) - 1 <= 50 * 2 + 5
        assert "gyro-only" in points[-1]["est"] and "accel-only" in points[-1]["est"]
        for method in ("POST", "PUT", "DELETE"):
            with pytest.raises(urllib.error.HTTPError) as refused:
                urllib.request.urlopen(urllib.request.Request(base + "/events", method=method, data=b"x"))
            assert refused.value.code == 501
        with pytest.raises(urllib.error.HTTPError) as unknown:
            urllib.request.urlopen(base + "/events?right=nonsense")
        assert unknown.value.code == 400
        with pytest.raises(urllib.error.HTTPError) as missing:
            urllib.request.urlopen(base + "/static/../pyproject.toml")
        assert missing.value.code == 404
    finally:
        process.terminate()
        process.wait(10)


def _answers(url: str) -> bool:
    try:
        with urllib.request.urlopen(url, timeout=1):
            return True
    except OSError:
        return False


def _calibration():
    from fusion.boards import load_board
    return load_board("ts2").calibration("4g")


def test_web_addresses_listen_on_loopback_unless_a_host_is_named():
    assert web_address("8080") == ("127.0.0.1", 8080)
    assert web_address("0.0.0.0:8080") == ("0.0.0.0", 8080)
    assert web_address("127.0.0.1:0") == ("127.0.0.1", 0)
    with pytest.raises(Exception, match="HOST:PORT"):
        web_address("localhost")


def test_a_busy_web_port_is_a_clear_error(tmp_path, capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        status = cli.main(["run", "--source", "sim:still", "--out", f"udpout:127.0.0.1:{free_port(socket.SOCK_DGRAM)}",
                           "--params-file", str(tmp_path / "p.yaml"), "--web", str(port)])
    assert status == 2
    assert f"--web 127.0.0.1:{port}: cannot listen" in capsys.readouterr().err


def test_a_tlog_replay_refuses_web(tmp_path, capsys):
    tlog = tmp_path / "flight.tlog"
    tlog.write_bytes(b"\0" * 16)
    assert cli.main(["replay", str(tlog), "--web", "8080"]) == 2
    assert "a tlog is re-sent as it is" in capsys.readouterr().err


@pytest.mark.slow
def test_the_wheel_ships_the_page_and_not_the_harness(tmp_path):
    source = tmp_path / "src"
    for name in ("gateway", "fusion", "tools", "config", "harness", "bench", "tests"):
        shutil.copytree(ROOT / name, source / name, symlinks=True,
                        ignore=shutil.ignore_patterns("__pycache__", "artifacts"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    # with the backend `pip install .` builds it with (pyproject's setuptools, here from the test extra),
    # without the isolated build environment pip would install it into first (3 s of CPU)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w",
                    str(tmp_path / "dist"), str(source)], check=True, capture_output=True)
    (wheel,) = (tmp_path / "dist").glob("imu_gateway-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for shipped in ("index.html", "app.js", "style.css", "vendor/three/three.module.js",
                    "vendor/three/three.core.js", "vendor/three/LICENSE"):
        assert f"gateway/web/static/{shipped}" in names
    # the harness, the benchmarks and the tests stay in the repository
    assert not [n for n in names if n.split("/")[0] in ("harness", "bench", "tests")]


def _tapped_pipeline():
    """The gateway's pipeline (TS2 at 4 g, default config) with the web view's tap on it."""
    from fusion.boards import load_board
    from gateway.config import load_config
    from gateway.pipeline import build_pipeline
    from gateway.web.tap import WebTap

    cfg = load_config(None, {"board": "ts2", "accel_range": "4g"})
    calibration = load_board("ts2").calibration("4g")
    pipeline = build_pipeline(cfg, calibration, None)
    tap = WebTap(pipeline, cfg.rate_hz, cfg.estimator)
    pipeline.add_tap(tap.on_sample)
    return cfg, calibration, pipeline, tap


@pytest.mark.slow(seconds=2)
def test_the_tap_keeps_30_s_at_30_points_a_second_with_the_vibration_the_simulator_put_in():
    cfg, calibration, pipeline, tap = _tapped_pipeline()
    sim = FlightSimulator(SCENARIOS["hover"], calibration, cfg.rate_hz, 0)
    tap.watch("complementary")
    for _ in range(40):
        pipeline.feed(encode_block(sim.next_block(int(cfg.rate_hz))))
    points = [p for _, p in tap.points]
    assert len(points) == 30 * 30
    assert points[-1]["t"] - points[0]["t"] == pytest.approx(30 - 1 / 30, abs=0.05)
    assert set(points[-1]["est"]) == {"accel-only", "complementary"}
    # 0.5 g at 40 Hz and 0.3 g at 200 Hz on every axis: RMS sqrt((0.5² + 0.3²) / 2) g
    assert points[-1]["vib"] == pytest.approx([0.412] * 3, abs=0.03)
    tap.unwatch("complementary")
    pipeline.feed(encode_block(sim.next_block(int(cfg.rate_hz))))
    assert set(tap.points[-1][1]["est"]) == {"accel-only"}
    assert tap.points_after(tap.seq - 3) == [p for _, p in list(tap.points)[-3:]]


def test_vqf_is_in_the_compare_with_list_and_runs_beside_the_configured_estimator():
    from fusion.estimators import ESTIMATORS

    assert "vqf" in ESTIMATORS            # the page's list is ESTIMATORS (gateway/web/view.py)
    cfg, calibration, pipeline, tap = _tapped_pipeline()
    tap.watch("vqf")
    sim = FlightSimulator(SCENARIOS["bench"], calibration, cfg.rate_hz, 0)
    for _ in range(3):
        pipeline.feed(encode_block(sim.next_block(int(cfg.rate_hz))))
    latest = tap.points[-1][1]
    assert set(latest["est"]) == {"accel-only", "vqf"}
    # on a level still start VQF agrees with the configured estimator
    assert latest["est"]["vqf"][:2] == pytest.approx(latest["fused"][:2], abs=2.0)


@pytest.mark.slow
def test_link_health_says_where_the_flight_is_recorded(tmp_path):
    capture = tmp_path / "flight.imucap"
    web_port = free_port(socket.SOCK_STREAM)
    with WebGateway(tmp_path, web_port, free_port(socket.SOCK_DGRAM), "flight", extra=["--record", str(capture)]):
        events = _events(f"http://127.0.0.1:{web_port}/events", 2.5)
    health = [data["health"] for name, data in events if "health" in data][-1]
    assert health["recording"]["path"] == str(capture) and not health["recording"]["failed"]
    assert 400 < health["frames_per_s"] < 620
    assert health["dropped"] == 0 and health["error_total"] == 0
    every_kind = set(DecoderStats().as_dict()) - {"frames", "dropped", "garbage_bytes"}
    assert {"truncated", "bad_escape", "bad_length", "variant_mismatch", "bad_text"} <= every_kind
    assert set(health["errors"]) == every_kind
