"""What the web view's tests and bench/web.py share: a gateway process, an ATTITUDE listener, a browser."""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from itertools import pairwise
from pathlib import Path
from typing import Any, Callable, Sequence

from pymavlink import mavutil

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
# the flags this machine's Chromium needs: no sandbox as root, no network of its own, a fresh profile
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--enable-unsafe-swiftshader",
                  # WebGL runs in software here: a small window and no multisampling take a third off the
                  # CPU an open page costs (about one core); the tests check what is drawn, not its edges
                  "--window-size=640,480", "--webgl-antialiasing-mode=none")


def free_port(kind: int = socket.SOCK_STREAM) -> int:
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


class Gateway:
    """``imu-gateway run --source sim:SCENARIO --web`` as a process, with its own HOME and params file."""

    def __init__(self, home: Path, web_port: int, out_port: int, scenario: str = "hover",
                 web: bool = True, extra: Sequence[str] = ()) -> None:
        self.home, self.web_port = home, web_port
        self.url = f"http://127.0.0.1:{web_port}/"
        self.args = [sys.executable, "-m", "gateway.cli", "run", "--source", f"sim:{scenario}",
                     "--out", f"udpout:127.0.0.1:{out_port}", "--params-file", str(home / "params.yaml"),
                     *(["--web", f"127.0.0.1:{web_port}"] if web else []), *extra]
        self.web = web
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> "Gateway":
        self.home.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "HOME": str(self.home), "XDG_CONFIG_HOME": str(self.home / ".config")}
        self.log = open(self.home / "gateway.log", "ab")
        self.process = subprocess.Popen(self.args, cwd=ROOT, env=env, stdout=self.log, stderr=subprocess.STDOUT)
        if self.web:
            wait_for(self._serving, 30, f"the web view at {self.url}")
        return self

    def _serving(self) -> bool:
        assert self.process is not None and self.process.poll() is None, self.log_text()
        try:
            with urllib.request.urlopen(self.url, timeout=1) as reply:
                return bool(reply.status == 200)
        except OSError:
            return False

    def log_text(self) -> str:
        return (self.home / "gateway.log").read_text(errors="replace")

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.log.close()

    def __enter__(self) -> "Gateway":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class AttitudeListener:
    """pymavlink on udpin:127.0.0.1:PORT, keeping every ATTITUDE as (arrival s, time_boot_ms, roll, pitch, yaw °)."""

    def __init__(self, port: int) -> None:
        self.connection = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
        self.messages: list[tuple[float, int, float, float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._listen, daemon=True)
        self._thread.start()

    def _listen(self) -> None:
        while not self._stop.is_set():
            msg = self.connection.recv_match(type="ATTITUDE", blocking=True, timeout=0.2)
            if msg is not None:
                self.messages.append((time.monotonic(), msg.time_boot_ms, math.degrees(msg.roll),
                                      math.degrees(msg.pitch), math.degrees(msg.yaw)))

    def rate_hz(self, start_s: float, end_s: float) -> float:
        """ATTITUDE messages per second that arrived between two monotonic times."""
        return sum(1 for m in list(self.messages) if start_s <= m[0] < end_s) / (end_s - start_s)

    def at(self, time_boot_ms: float) -> tuple[float, float, float] | None:
        """The attitude at IMU time ``time_boot_ms``, interpolated between the two messages around it."""
        messages = list(self.messages)
        for before, after in pairwise(messages):
            if before[1] <= time_boot_ms <= after[1] and after[1] - before[1] < 100:
                share = (time_boot_ms - before[1]) / max(after[1] - before[1], 1)
                roll, pitch, yaw = (b + share * _wrapped(a - b) for a, b in zip(after[2:], before[2:], strict=True))
                return roll, pitch, yaw
        return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.connection.close()

    def __enter__(self) -> "AttitudeListener":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _wrapped(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def angle_error_deg(a: float, b: float) -> float:
    return abs(_wrapped(a - b))


def browser_missing() -> str | None:
    """Why the browser tests cannot run here, or None."""
    for path in (CHROMIUM, CHROMEDRIVER):
        if not os.access(path, os.X_OK):
            return f"{path} not installed (apt-get install chromium chromium-driver)"
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium not installed (pip install -e '.[test]')"
    return None


def open_browser() -> Any:
    """Debian's headless Chromium through its chromedriver (selenium never downloads a browser here)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="imu-gateway-chromium-")
    options.add_argument(f"--user-data-dir={profile}")
    driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
    _profiles[id(driver)] = profile
    return driver


_profiles: dict[int, str] = {}


def close_browser(driver: Any) -> None:
    driver.quit()
    shutil.rmtree(_profiles.pop(id(driver)), ignore_errors=True)


# the readouts and the IMU time they belong to, read in one go (the page sets them together)
_READ_PAGE_FN = """
function readPage() {
  const ids = ['fused-roll', 'fused-pitch', 'fused-yaw', 'raw-roll', 'raw-pitch', 'raw-yaw', 'sample-time',
               'link-rate', 'estimator-name', 'connection', 'update-rate', 'right-label'];
  const out = {};
  for (const id of ids) out[id] = document.getElementById(id).textContent;
  out.fusedModel = document.getElementById('model-fused').dataset.attitude || '';
  out.rawModel = document.getElementById('model-raw').dataset.attitude || '';
  return out;
}
"""
READ_PAGE_JS = _READ_PAGE_FN + "return readPage();"
# ``count`` readings ``every_ms`` apart, taken by the page itself and returned in one reply
_SAMPLE_PAGE_JS = _READ_PAGE_FN + """
const [count, everyMs, done] = arguments;
const got = [];
const timer = setInterval(() => {
  got.push(readPage());
  if (got.length >= count) { clearInterval(timer); done(got); }
}, everyMs);
"""


def read_page(driver: Any) -> dict[str, str]:
    return dict(driver.execute_script(READ_PAGE_JS))


def sample_page(driver: Any, count: int, every_s: float) -> list[dict[str, str]]:
    """``count`` readings of the page ``every_s`` apart, timed by the page: one round trip to the
    driver instead of one per reading (each costs tens of ms of a busy machine's CPU)."""
    driver.set_script_timeout(count * every_s + 20)
    return [dict(state) for state in driver.execute_async_script(_SAMPLE_PAGE_JS, count, every_s * 1000)]


def number(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None
