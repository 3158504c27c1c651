"""The gateway with its web view, and Debian's headless Chromium (through selenium) to open the page."""

from __future__ import annotations

import os
import shutil
import tempfile
import urllib.request
from pathlib import Path
from typing import Any, Sequence

from harness.process import Gateway, wait_for

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
# the flags this machine's Chromium needs: no sandbox as root, no network of its own, a fresh profile
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--enable-unsafe-swiftshader",
                  # WebGL runs in software here: a small window and no multisampling take a third off the
                  # CPU an open page costs (about one core); the tests check what is drawn, not its edges
                  "--window-size=640,480", "--webgl-antialiasing-mode=none")


class WebGateway(Gateway):
    """``imu-gateway run --source sim:SCENARIO --web``, back once its page is served (unless ``web`` is False)."""

    def __init__(self, home: Path, web_port: int, out_port: int, scenario: str = "hover",
                 web: bool = True, extra: Sequence[str] = ()) -> None:
        home.mkdir(parents=True, exist_ok=True)
        self.url = f"http://127.0.0.1:{web_port}/"
        super().__init__(["run", "--source", f"sim:{scenario}", "--out", f"udpout:127.0.0.1:{out_port}",
                          *(["--web", f"127.0.0.1:{web_port}"] if web else []), *extra], home)
        if web:
            try:
                wait_for(self._serving, 30, f"the web view at {self.url}")
            except BaseException:
                self.stop()
                raise

    def _serving(self) -> bool:
        assert self.proc.poll() is None, self.stderr()
        try:
            with urllib.request.urlopen(self.url, timeout=1) as reply:
                return bool(reply.status == 200)
        except OSError:
            return False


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
