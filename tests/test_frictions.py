"""The small frictions: a replay's web view outlives the replay, weak signing keys are warned about,
and the help, README and docs say what the code does."""

from __future__ import annotations

import logging
import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest

from fusion.estimators import DEFAULT_ESTIMATOR, ESTIMATORS, make_estimator
from fusion.estimators import summary as estimator_summary
from gateway.cli import build_parser
from gateway.mavlink.estimator_params import estimator_params
from gateway.mavlink.service import load_signing_key
from harness import warm
from harness.device import flight
from harness.process import ROOT, free_port
from tests.support import chunks_of, write_capture

README = (ROOT / "README.md").read_text(encoding="utf-8")


def _estimator_help(command: str) -> str:
    parser = build_parser(command)
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    return " ".join(next(a for a in sub._actions if a.dest == "estimator").help.split())


@pytest.mark.parametrize("command", ["run", "replay"])
def test_the_estimator_help_describes_each_estimator_by_its_own_class(command):
    text = _estimator_help(command)
    assert f"{DEFAULT_ESTIMATOR} (default): {estimator_summary(DEFAULT_ESTIMATOR)}" in text
    for name in ESTIMATORS:
        assert f"{name}" in text and estimator_summary(name) in text


def test_the_docs_list_exactly_the_helicopter_estimators_parameters_and_the_readme_counts_none():
    names = {p.name for p in estimator_params(make_estimator("helicopter"))}
    documented = set(re.findall(r"^\| `(EST_\w+)` \|", (ROOT / "docs" / "estimator.md").read_text(), re.M))
    assert documented == names
    counted = re.findall(r"\b(\w+) `EST_` parameters", README)
    numbers = {"one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8, "nine": 9}
    assert all(word not in numbers or numbers[word] == len(names) for word in counted), counted


@pytest.mark.parametrize("mode, content, warning", [
    (0o644, bytes(range(32)).hex() + "\n", "can be read by other users (mode 644): chmod 600"),
    (0o640, bytes(range(32)).hex() + "\n", "can be read by other users (mode 640)"),
    (0o600, "00" * 32 + "\n", "is all zeros: anyone can sign with it"),
    (0o600, None, None),
])
def test_a_signing_key_others_can_read_or_guess_is_warned_about(tmp_path, caplog, mode, content, warning):
    path = tmp_path / "mavlink.key"
    path.write_text(content if content is not None else os.urandom(32).hex())
    path.chmod(mode)
    with caplog.at_level(logging.WARNING, logger="imu-gateway"):
        assert len(load_signing_key(str(path))) == 32
    messages = [r.getMessage() for r in caplog.records]
    if warning is None:
        assert messages == []
    else:
        assert len(messages) == 1 and warning in messages[0] and str(path) in messages[0]


def test_the_readme_says_how_to_make_a_good_signing_key(tmp_path):
    command = re.search(r"^\(umask 077; (python3 -c .*) > mavlink\.key\)$", README, re.M)
    assert command, "README: the key-making command"
    out = subprocess.run(command.group(1).replace("python3", sys.executable, 1), shell=True, capture_output=True,
                         text=True, check=True).stdout
    path = tmp_path / "mavlink.key"
    path.write_text(out)
    path.chmod(0o600)
    assert any(load_signing_key(str(path)))


@pytest.mark.slow(seconds=4)
def test_a_replay_with_web_keeps_the_page_up_after_the_end_until_ctrl_c(tmp_path):
    capture = write_capture(tmp_path / "short.imucap", chunks_of(flight(0.5)))
    port = free_port(socket.SOCK_STREAM)
    env = {**os.environ, "HOME": str(tmp_path), "XDG_CONFIG_HOME": str(tmp_path / ".config")}
    proc = warm.popen(["replay", str(capture), "--speed", "0", "--web", str(port), "--out",
                       f"udpout:127.0.0.1:{free_port()}"], cwd=ROOT, env=env,
                      stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        said = ""
        while "until Ctrl-C" not in said:
            assert time.monotonic() < deadline and proc.poll() is None, said
            said += proc.stderr.readline()
        assert f"the web view stays at http://127.0.0.1:{port}/ until Ctrl-C" in said
        time.sleep(0.5)
        assert proc.poll() is None
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as page:
            assert page.status == 200
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err             # the replay had ended: Ctrl-C is how the page ends
        assert "interrupted" not in err and f"{capture}:" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()

