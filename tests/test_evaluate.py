"""``imu-gateway evaluate``: the table users read, on simulated truth, BROAD recordings, reference CSVs and a rig."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from fusion.boards import load_board
from fusion.calibration import REPORT_POTENTIOMETER, smooth
from fusion.recordings import read_broad
from fusion.sim import SCENARIOS, FlightSimulator
from gateway.links.sim import encode_block
from harness.process import ROOT
from tests.support import SCIENCE_GROUP
from tools import evaluate as evaluate_tool

pytestmark = SCIENCE_GROUP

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
        assert len(values) == 4          # inclination, roll, pitch °, µs per sample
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


@pytest.mark.slow(seconds=1)
def test_recording_is_scored_against_its_potentiometer(tmp_path, capsys):
    recording = tmp_path / "rig.bin"
    write_rig_recording(recording, seconds=12.0)
    assert run_evaluate(str(recording), "--reference-channel", "ax", "--reference-axis", "roll",
                        "--estimators", "angular-kalman,gyro-only") == 0
    rows = table_rows(capsys.readouterr().out)
    # roll is scored against the potentiometer, the rig's other axis as level
    assert float(rows["angular-kalman"][1]) < 1.0
    assert float(rows["gyro-only"][1]) > 5 * float(rows["angular-kalman"][1])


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


@pytest.mark.slow(seconds=2)
def test_peers_run_with_the_conventions_right(capsys):
    pytest.importorskip("imufusion")
    pytest.importorskip("ahrs")
    assert run_evaluate("--scenario", "bench", "--seconds", "6", "--estimators",
                        "fusion-ahrs,madgwick,mahony,ekf") == 0
    out = capsys.readouterr().out
    for name in ("fusion-ahrs", "madgwick", "mahony", "ekf"):
        line = next(line for line in out.splitlines() if line.startswith(name))
        roll, pitch = map(float, line.split()[2:4])
        assert roll < 2.0 and pitch < 2.0, line


@pytest.mark.slow(seconds=2)
def test_plot_writes_figures(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    assert run_evaluate("--scenario", "bench", "--seconds", "4", "--estimators", "helicopter",
                        "--plot", str(tmp_path)) == 0
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written == ["bench-510-hz-seed-0.png"]


EXCERPT = Path(__file__).parent / "data" / "broad_06_excerpt.mat"


def test_broad_recording_is_read_in_body_frd_and_cited(capsys):
    """The excerpt's still second: accelerometer and optical tilt agree, so the axis conversion is right."""
    trial = read_broad(EXCERPT)
    from tests.support import still_tilt_check_deg
    assert still_tilt_check_deg(trial) < 2.0
    assert trial.accel_g[:100, 2].mean() == pytest.approx(-1.0, abs=0.05)   # level at rest: az = −1 g
    assert 1.0 < trial.still_s < 2.0 and trial.scored.sum() > 500
    assert run_evaluate(str(EXCERPT), "--estimators", "helicopter,accel-only") == 0
    out = capsys.readouterr().out
    assert "doi:10.3390/data6070072" in out
    rows = table_rows(out)
    assert float(rows["helicopter"][0]) < float(rows["accel-only"][0])


def test_ts1_gyro_rails_on_fast_rotation(capsys):
    assert run_evaluate(str(EXCERPT), "--board", "ts1", "--estimators", "helicopter") == 0
    out = capsys.readouterr().out
    assert "railed:" in out and "episodes" in out


def write_reference_csv(path, trial, quaternion: bool) -> None:
    import math
    rows = ["t_s,ax_g,ay_g,az_g,wx_dps,wy_dps,wz_dps," + ("qw,qx,qy,qz" if quaternion else "roll_deg,pitch_deg")]
    from fusion.recordings import tilt_from_down
    tilt = tilt_from_down(trial.down_body)
    for i in range(len(trial.t_s)):
        roll, pitch = tilt[i]
        if quaternion:
            cr, sr, cp, sp = math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2)
            ref = [cr * cp, sr * cp, cr * sp, -sr * sp]
        else:
            ref = [math.degrees(roll), math.degrees(pitch)]
        rows.append(",".join(f"{v:.6f}" for v in [trial.t_s[i], *trial.accel_g[i], *trial.gyro_dps[i], *ref]))
    path.write_text("\n".join(rows) + "\n")


@pytest.mark.parametrize("quaternion", [True, False])
def test_reference_csv_scores_like_the_recording_it_holds(tmp_path, capsys, quaternion):
    trial = read_broad(EXCERPT)
    path = tmp_path / "bench.csv"
    write_reference_csv(path, trial, quaternion)
    assert run_evaluate(str(EXCERPT), str(path), "--estimators", "helicopter") == 0
    out = capsys.readouterr().out
    assert "bench" in out and "geometric mean" in out


def test_folders_are_read_and_bad_files_named(tmp_path):
    (tmp_path / "notes.csv").write_text("time,x\n1,2\n2,3\n")
    with pytest.raises(evaluate_tool.UserError, match="notes.csv"):
        run_evaluate(str(tmp_path))
    with pytest.raises(evaluate_tool.UserError, match="no such file"):
        run_evaluate(str(tmp_path / "missing.mat"))


def test_inclination_error_is_the_angle_between_gravity_directions_whatever_the_heading():
    from fusion.recordings import down_from_tilt, inclination_error_deg, tilt_from_down
    roll, pitch = np.radians([10.0, -170.0, 45.0]), np.radians([5.0, 30.0, -80.0])
    down = down_from_tilt(roll, pitch)
    assert np.allclose(np.linalg.norm(down, axis=1), 1.0)
    assert np.allclose(tilt_from_down(down), np.stack([roll, pitch], axis=1))
    assert np.allclose(inclination_error_deg(down, down), 0.0, atol=1e-6)
    # 3° more roll at level: 3° of inclination; upside down: 180°
    level = down_from_tilt(np.zeros(1), np.zeros(1))
    assert inclination_error_deg(level, down_from_tilt(np.radians([3.0]), np.zeros(1)))[0] == pytest.approx(3.0)
    assert inclination_error_deg(level, -level)[0] == pytest.approx(180.0)


FLIGHT = ROOT.parent / "shared" / "datasets" / "blackbird" / "clover_5mps_last91s.csv"


@pytest.mark.slow(seconds=1)
@pytest.mark.skipif(not FLIGHT.exists(), reason=f"{FLIGHT} not found (the shared development flight)")
def test_evaluate_reads_the_blackbird_flight_in_frd_and_scores_vqf_beside_the_default(capsys):
    from fusion.recordings import read_trials
    (trial,) = read_trials([str(FLIGHT)])
    assert len(trial.t_s) == 9100 and trial.rate_hz == pytest.approx(100.0)
    assert trial.still_s == 0.0 and not trial.scored[:500].any() and trial.scored[500:].all()
    # a quadrotor's accelerometer sees thrust, not gravity: a median 29° from true down (its README)
    direction = -trial.accel_g / np.linalg.norm(trial.accel_g, axis=1, keepdims=True)
    assert 25.0 < np.median(np.degrees(np.arccos(np.sum(direction * trial.down_body, axis=1)))) < 33.0
    assert run_evaluate(str(FLIGHT), "--estimators", "vqf") == 0
    out = capsys.readouterr().out
    assert "clover_5mps_last91s (9100 samples at 100 Hz" in out and "Blackbird" in out
    row = next(line for line in out.splitlines() if line.startswith("vqf "))
    assert float(row.split()[1]) < 4.0          # VQF with its defaults: about 2.7°
