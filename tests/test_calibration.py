"""Board files and calibration: the shipped boards' values (docs/conventions.md §4), mounting, and the fast
path against the matrix form."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fusion.boards import BoardError, load_board

VOLTS_PER_COUNT = 3.3 / 4096
ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("board, rng, axis, bias_v, k", [
    ("ts1", "1.5g", 0, 1.82, 1.21), ("ts1", "6g", 2, 1.81, 4.88), ("ts1", "2g", 1, 1.90, 1.79),
    ("ts2", "4g", 0, 1.83, 3.28), ("ts2", "4g", 2, 1.88, 3.24), ("ts2", "1.5g", 1, 1.84, 1.22),
])
def test_accelerometer_reproduces_table_6_6(board, rng, axis, bias_v, k):
    cal = load_board(board).calibration(rng)
    counts = [2048] * 6
    counts[axis] = 2500
    # by hand: volts = counts * 3.3 / 4096, g = k * (volts - bias)
    assert cal.apply(counts)[axis] == pytest.approx(k * (2500 * VOLTS_PER_COUNT - bias_v), abs=1e-12)


@pytest.mark.parametrize("board, axis, bias_v, k", [
    ("ts1", 0, 1.42, 133.30), ("ts1", 2, 1.53, 130.80),
    ("ts2", 0, 1.56, 1284.0), ("ts2", 1, 1.547, 1304.4), ("ts2", 2, 1.575, 1231.0),
])
def test_gyro_reproduces_table_6_6(board, axis, bias_v, k):
    cal = load_board(board).calibration("4g")
    counts = [1900] * 6
    assert cal.apply(counts)[3 + axis] == pytest.approx(k * (1900 * VOLTS_PER_COUNT - bias_v), abs=1e-9)


def test_level_board_at_rest_reads_minus_one_g_on_z():
    cal = load_board("ts2").calibration("4g")
    counts = cal.counts_from_body(np.array([[0.0, 0.0, -1.0]]), np.zeros((1, 3)))[0]
    ax, ay, az, wx, wy, wz = cal.apply(counts)
    # one count is 0.8 mV, ~2.6 mg at 4 g and ~1 °/s on the TS2 gyros
    assert az == pytest.approx(-1.0, abs=0.003)
    assert abs(ax) < 0.003 and abs(ay) < 0.003
    assert max(abs(wx), abs(wy), abs(wz)) < 1.1


def test_a_level_trim_makes_the_tilted_board_read_level_on_the_fast_path_and_the_reference():
    import dataclasses
    import math

    from fusion.frames import accel_tilt_rad
    board = load_board("ts2")
    roll, pitch = math.radians(4.0), math.radians(-2.5)
    tilted_g = np.array([[math.sin(pitch), -math.sin(roll) * math.cos(pitch), -math.cos(roll) * math.cos(pitch)]])
    counts = board.calibration("4g").counts_from_body(tilted_g, np.zeros((1, 3)))
    assert np.degrees(accel_tilt_rad(*board.calibration("4g").apply(counts[0])[:3])) == pytest.approx(
        (4.0, -2.5), abs=0.3)
    trimmed = dataclasses.replace(board, level_trim_deg=(4.0, -2.5)).calibration("4g")
    sample = trimmed.apply(counts[0].tolist())
    assert np.degrees(accel_tilt_rad(*sample[:3])) == pytest.approx((0.0, 0.0), abs=0.3)
    many = np.random.default_rng(2).integers(0, 4096, (50, 6))
    np.testing.assert_allclose([trimmed.apply(c) for c in many.tolist()], trimmed.apply_reference(many), atol=1e-12)


def test_fast_path_matches_matrix_reference_with_mounting(tmp_path):
    text = ROOT.joinpath("config", "ts1.yaml").read_text().replace(
        "mounting: {x: +x, y: +y, z: +z}", "mounting: {x: -y, y: +x, z: -z}")
    path = tmp_path / "rotated.yaml"
    path.write_text(text)
    cal = load_board(str(path)).calibration("2g")
    counts = np.random.default_rng(1).integers(0, 4096, (200, 6))
    fast = np.array([cal.apply(c) for c in counts.tolist()])
    np.testing.assert_allclose(fast, cal.apply_reference(counts), atol=1e-12)
    # body x is minus board y: same magnitude, opposite sign
    plain = load_board("ts1").calibration("2g")
    assert fast[0][0] == pytest.approx(-plain.apply(counts[0].tolist())[1])
    assert fast[0][3] == pytest.approx(-plain.apply(counts[0].tolist())[4])


def test_inverse_calibration_round_trips_within_a_count():
    cal = load_board("ts2").calibration("6g")
    accel = np.array([[0.3, -0.5, -0.9]])
    rate = np.array([[100.0, -40.0, 5.0]])
    back = cal.apply(cal.counts_from_body(accel, rate)[0].tolist())
    np.testing.assert_allclose(back[:3], accel[0], atol=4.91 * VOLTS_PER_COUNT)
    np.testing.assert_allclose(back[3:], rate[0], atol=1304.4 * VOLTS_PER_COUNT)


def test_shipped_boards_name_their_source():
    for name in ("ts1", "ts2"):
        board = load_board(name)
        assert "Table 6.6" in board.source
        assert set(board.accel) == {"1.5g", "2g", "4g", "6g"}


@pytest.mark.parametrize("text, message", [
    ("name: X\nsource: s\naccel: {4g: {x: {bias_v: 1, k_g_per_v: 1}}}\ngyro: {}\n", "axis y, z missing"),
    ("name: X\nsource: s\naccel: {3g: {}}\ngyro: {}\n", "'3g' is not one of"),
    ("name: X\naccel: {}\n", "key 'source' missing"),
    ("name: [\n", "not valid YAML"),
    ("name: X\nsource: s\nadc_bits: -1\naccel: {4g: {x: {bias_v: 1, k_g_per_v: 1}, y: {bias_v: 1, k_g_per_v: 1}, "
     "z: {bias_v: 1, k_g_per_v: 1}}}\ngyro: {x: {bias_v: 1, k_dps_per_v: 1}, y: {bias_v: 1, k_dps_per_v: 1}, "
     "z: {bias_v: 1, k_dps_per_v: 1}}\n", "adc_bits: expected a whole number from 1 to 16, got -1"),
    ("name: X\nsource: s\naccel: {4g: {x: {bias_v: 1, k_g_per_v: 0}, y: {bias_v: 1, k_g_per_v: 1}, "
     "z: {bias_v: 1, k_g_per_v: 1}}}\ngyro: {}\n", r"accel\.4g\.x\.k_g_per_v: expected a number other than 0"),
    ("name: X\nsource: s\naccel: {4g: {x: {bias_v: one, k_g_per_v: 1}, y: {bias_v: 1, k_g_per_v: 1}, "
     "z: {bias_v: 1, k_g_per_v: 1}}}\ngyro: {}\n", r"accel\.4g\.x\.bias_v: expected a number, got 'one'"),
])
def test_bad_board_files_say_what_and_where(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(BoardError, match=message) as info:
        load_board(str(path))
    assert str(path) in str(info.value)


@pytest.mark.parametrize("old, new, message", [
    ("gyro_range_dps", "gyro_rang_dps",
     r"board file \S+: unknown key 'gyro_rang_dps' \(did you mean gyro_range_dps\?\)"),
    ("vref_v", "vref_vv", r"unknown key 'vref_vv' \(did you mean vref_v\?\)"),
    ("k_dps_per_v: 1284.0", "k_dps_per_v: 1284.0, k_dps_per_vv: 1",
     r"gyro\.x: unknown key 'k_dps_per_vv' \(did you mean k_dps_per_v\?\)"),
    ("  z: {bias_v: 1.575", "  w: {bias_v: 1}\n  z: {bias_v: 1.575", r"gyro: unknown key 'w'"),
    ("adc_bits: 12", "adc_bits: 12\nvref_v: 3.0", "line 10: key 'vref_v' given twice"),
    ("name: TS2", "name: [TS2]", r"name: expected the board's name, got \['TS2'\]"),
])
def test_board_file_typos_duplicates_and_wrong_types_are_refused(tmp_path, capsys, old, new, message):
    """The board file gets the config's treatment: `imu-gateway params --board b.yaml` says one line, exit 2."""
    from gateway import cli
    text = ROOT.joinpath("config", "ts2.yaml").read_text(encoding="utf-8")
    assert old in text
    path = tmp_path / "b.yaml"
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(BoardError, match=message):
        load_board(str(path))
    assert cli.main(["params", "--board", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"imu-gateway: error: board file {path}")


def test_a_latin1_board_file_names_the_line_and_asks_for_utf8(tmp_path):
    path = tmp_path / "l1.yaml"
    path.write_bytes(ROOT.joinpath("config", "ts2.yaml").read_text(encoding="utf-8").encode("latin-1"))
    with pytest.raises(BoardError, match=f"board file {path} line 2: byte 0xb1 where UTF-8 text was expected"):
        load_board(str(path))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(st.binary(max_size=400),
                 st.text(st.sampled_from("name:source acel4g{}[],xyz bias_vk_g_per_v\n-1.5 0 &*<!"), max_size=200)
                 .map(str.encode)))
def test_any_bytes_load_as_a_board_or_raise_a_board_error(tmp_path, data):
    path = tmp_path / "any.yaml"
    path.write_bytes(data)
    try:
        load_board(str(path))
    except BoardError as exc:
        assert "\n" not in str(exc)


def test_unknown_board_and_missing_range_are_clear(tmp_path):
    with pytest.raises(BoardError, match="unknown board 'ts9'"):
        load_board("ts9")
    text = ROOT.joinpath("config", "ts2.yaml").read_text()
    only_4g = "\n".join(line for line in text.splitlines()
                         if not line.lstrip().startswith(("1.5g:", "2g:", "6g:")))
    path = tmp_path / "only4g.yaml"
    path.write_text(only_4g)
    board = load_board(str(path))
    assert board.calibration("4g").accel_range == "4g"
    with pytest.raises(BoardError, match=r"range '2g' is not calibrated in this file \(it has: 4g\)"):
        board.calibration("2g")
