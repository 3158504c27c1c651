"""Configuration: shipped defaults ← file ← flags, and one clear line for every mistake."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.config import ConfigError, load_config, shipped_defaults
from gateway.mavlink.schedule import DEFAULT_RATES_HZ


def write(tmp_path, text):
    path = tmp_path / "gw.yaml"
    path.write_text(text)
    return str(path)


def test_defaults_are_the_simulator_to_qgroundcontrol():
    cfg = load_config(None, {})
    assert cfg.source is None
    assert cfg.outputs == ["udpout:127.0.0.1:14550"]
    assert (cfg.board, cfg.accel_range, cfg.rate_hz, cfg.protocol) == ("ts2", "4g", 510.0, 1)
    assert cfg.message_rates_hz["ATTITUDE"] == 50


def test_file_overrides_defaults_and_flags_override_file(tmp_path):
    path = write(tmp_path, "board: ts1\naccel_range: 2g\nrate_hz: 500\nmessage_rates_hz: {ATTITUDE: 25}\n"
                           "outputs: [udpin:127.0.0.1:14560]\n")
    cfg = load_config(path, {"accel_range": "6g", "outputs": None})
    assert cfg.board == "ts1" and cfg.rate_hz == 500 and cfg.accel_range == "6g"
    assert cfg.outputs == ["udpin:127.0.0.1:14560"]
    assert cfg.message_rates_hz["ATTITUDE"] == 25 and cfg.message_rates_hz["RAW_IMU"] == 10


@pytest.mark.parametrize("text, message", [
    ("rate_hz: [1,\n", "line 2: not valid YAML"),
    ("rate_hz: fast\n", "rate_hz: expected a number from 1 to 10000, got 'fast'"),
    ("sysid: 300\n", "sysid: expected a whole number from 1 to 255"),
    ("accel_range: 3g\n", "accel_range: expected one of 1.5g, 2g, 4g, 6g"),
    ("estimator: magic\n", "estimator: expected one of"),
    ("boards: ts1\n", "unknown key 'boards'"),
    ("message_rates_hz: {ATITUDE: 5}\n", r"message_rates_hz: unknown key 'ATITUDE' \(did you mean ATTITUDE\?\)"),
    ("message_rates_hz: {ATTITUDE: -1}\n", r"ATTITUDE \(Hz\): expected a number from 0 to 1000, got -1"),
    ("signing_unsigned_listeners: yes please\n", "signing_unsigned_listeners: expected true or false"),
    ("- a\n- b\n", "expected a mapping"),
    ("estimatr: helicopter\n", r"unknown key 'estimatr' \(did you mean estimator\?\)"),
    ("board: ts1\nrate_hz: 500\nboard: ts2\n", "line 3: key 'board' given twice"),
    ("message_rates_hz: {ATTITUDE: 5, ATTITUDE: 6}\n", "line 1: key 'ATTITUDE' given twice"),
])
def test_mistakes_name_the_file_and_key(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError, match=message) as info:
        load_config(path, {})
    assert path in str(info.value)


@pytest.mark.parametrize("encoding, found", [("latin-1", "line 2: byte 0xf3"), ("utf-16", "line 1: UTF-16 text")])
def test_a_file_not_in_utf8_is_one_line_naming_the_line(tmp_path, encoding, found):
    path = tmp_path / "gw.yaml"
    path.write_bytes("# ok\n# Calibración\nestimator: helicopter\n".encode(encoding))
    with pytest.raises(ConfigError, match=f"config file {path} {found} where UTF-8 text was expected"):
        load_config(str(path), {})


def test_a_utf8_file_with_a_bom_and_accents_loads(tmp_path):
    path = tmp_path / "gw.yaml"
    path.write_bytes("\ufeff# Calibración\nrate_hz: 500\n".encode("utf-8"))
    assert load_config(str(path), {}).rate_hz == 500


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.binary(max_size=300),
                 st.lists(st.sampled_from(["rate_hz: ", "board:", " ts1", "[", "{", "}", "- ", "\n", "\t", ":",
                                           "2024-13-40", "&a ", "*a", "<<: ", "!!binary ", "\xe9", "outputs:",
                                           "message_rates_hz:", "0x1f", ".nan", "'"]), max_size=30)
                 .map(lambda parts: "".join(parts).encode("utf-8", "surrogateescape"))))
def test_any_bytes_load_or_raise_a_config_error(tmp_path, data):
    path = tmp_path / "any.yaml"
    path.write_bytes(data)
    try:
        load_config(str(path), {})
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)


def test_flag_mistakes_say_command_line():
    with pytest.raises(ConfigError, match="command line: rate_hz"):
        load_config(None, {"rate_hz": -5.0})


def test_missing_file_is_reported():
    with pytest.raises(ConfigError, match="cannot read"):
        load_config("/nonexistent/gw.yaml", {})


def test_the_shipped_config_documents_every_message_rate_the_publisher_falls_back_to():
    assert shipped_defaults()["message_rates_hz"] == DEFAULT_RATES_HZ


def test_help_lists_every_command_with_its_summary(capsys):
    """``imu-gateway --help`` imports each command's module for its one-line summary: none may be missing."""
    from gateway import cli
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for command in ("run", "replay", "export", "inspect", "calibrate", "thdn", "evaluate", "params"):
        assert command in out
    assert "score estimators against a reference" in out
