"""Board files and calibration: Table 6.6 values, mounting, and the fast path against the matrix form."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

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
