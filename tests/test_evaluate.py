"""``imu-gateway evaluate``: the table users read, on simulated truth and on a rig recording."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from fusion.boards import load_board
from fusion.calibration import REPORT_POTENTIOMETER, smooth
from gateway.simulator import SCENARIOS, FlightSimulator, encode_block
from tools import evaluate as evaluate_tool

RATE_HZ = 510.0


def run_evaluate(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    evaluate_tool.register(parser.add_subparsers(), "score estimators against a reference")
    args = parser.parse_args(["evaluate", *argv])
    return args.func(args)


def table_rows(text: str) -> dict[str, list[str]]:
    return {line.split()[0]: line.split()[1:] for line in text.splitlines() if line and line.split()[0] in
            ("helicopter", "angular-kalman", "complementary", "accel-only", "gyro-only", "fusion-ahrs")}


def test_simulated_scenario_prints_rms_per_axis_and_cost(capsys):
    assert run_evaluate("--scenario", "bench", "--seconds", "8", "--seed", "3",
                        "--estimators", "helicopter,angular-kalman,gyro-only") == 0
    rows = table_rows(capsys.readouterr().out)
    assert set(rows) == {"helicopter", "angular-kalman", "gyro-only"}
    for values in rows.values():
        assert len(values) == 7          # roll pitch yaw °, p q r °/s, µs per sample
        assert all(float(v) >= 0 for v in values)
    assert float(rows["gyro-only"][0]) > float(rows["helicopter"][0])


def test_unknown_estimator_is_a_user_error():
    with pytest.raises(evaluate_tool.UserError, match="madgwick-ish"):
        run_evaluate("--estimators", "madgwick-ish")


def write_rig_recording(path, seconds: float) -> np.ndarray:
    """A bench flight whose ax channel carries a potentiometer on the roll axis, as raw protocol-1 bytes."""
    cal = load_board("ts2").calibration("4g")
    block = FlightSimulator(SCENARIOS["bench"], cal, RATE_HZ, seed=11).next_block(int(seconds * RATE_HZ))
    roll_deg = np.degrees(block.euler_rad[:, 0])
    pot_volts = (roll_deg - REPORT_POTENTIOMETER.offset_deg) / REPORT_POTENTIOMETER.deg_per_v
    counts = block.counts.copy()
    counts[:, 0] = np.rint(pot_volts / cal.volts_per_count)
    path.write_bytes(encode_block(block._replace(counts=counts)))
    return roll_deg


def test_recording_is_scored_against_its_potentiometer(tmp_path, capsys):
    recording = tmp_path / "rig.bin"
    write_rig_recording(recording, seconds=12.0)
    assert run_evaluate(str(recording), "--reference-channel", "ax", "--reference-axis", "roll",
                        "--estimators", "angular-kalman,gyro-only") == 0
    rows = table_rows(capsys.readouterr().out)
    # roll is scored against the potentiometer; pitch and yaw have no reference
    assert float(rows["angular-kalman"][0]) < 1.0
    assert rows["angular-kalman"][1:3] == ["-", "-"]
    assert float(rows["gyro-only"][0]) > 5 * float(rows["angular-kalman"][0])


def test_recording_needs_a_reference_channel(tmp_path):
    recording = tmp_path / "rig.bin"
    write_rig_recording(recording, seconds=1.0)
    with pytest.raises(evaluate_tool.UserError, match="--reference-channel"):
        run_evaluate(str(recording))


def test_reference_smoothing_is_a_centred_21_sample_average():
    ramp = np.arange(100.0)
    smoothed = smooth(ramp)
    assert np.allclose(smoothed[10:-10], ramp[10:-10])   # centred: a ramp is unchanged
    step = np.r_[np.zeros(50), np.ones(50)]
    assert smooth(step)[50] == pytest.approx(11 / 21)
    # the ends repeat the edge value: a constant stays constant to the last sample
    assert np.allclose(smooth(np.full(30, 2.5)), 2.5)


def test_peers_run_with_the_conventions_right(capsys):
    pytest.importorskip("imufusion")
    pytest.importorskip("ahrs")
    assert run_evaluate("--scenario", "bench", "--seconds", "6", "--estimators",
                        "fusion-ahrs,madgwick,mahony,ekf") == 0
    out = capsys.readouterr().out
    for name in ("fusion-ahrs", "madgwick", "mahony", "ekf"):
        line = next(line for line in out.splitlines() if line.startswith(name))
        roll, pitch = map(float, line.split()[1:3])
        assert roll < 2.0 and pitch < 2.0, line


def test_plot_writes_figures(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    assert run_evaluate("--scenario", "bench", "--seconds", "4", "--estimators", "helicopter",
                        "--plot", str(tmp_path)) == 0
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written == ["bench-seed-0-pitch.png", "bench-seed-0-roll.png", "bench-seed-0-yaw.png"]
    assert all((tmp_path / name).stat().st_size > 10_000 for name in written)
