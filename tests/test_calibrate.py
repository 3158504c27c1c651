"""Calibration tools: simulated bench sessions with known constants, through the library and the CLI."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

import gateway.cli
from fusion.boards import CHANNELS, BoardError, load_board, read_board_data, write_board_data
from fusion.calibration import (
    CalibrationError,
    RigAccelProblem,
    RigGyroProblem,
    fit_potentiometer,
    fit_sensitivity_bias,
    fit_six_position,
    rig_reference_deg,
)
from tests.calibration_sim import (
    RATE_HZ,
    REPORT_MARKS_DEG,
    common_bias_board,
    rig_recording,
    six_pose_recordings,
    still_recording,
)
from tests.filetools import write_raw, write_report_text
from tests.support import SCIENCE_GROUP

pytestmark = SCIENCE_GROUP

ROOT = Path(__file__).resolve().parents[1]
TS1_4G = load_board("ts1").calibration("4g")
BIAS_TOLERANCE_V = 0.005
K_TOLERANCE = 0.01
# which rig rotation turns each axis (docs/conventions.md §3): pitch for ax/wy, roll for ay/wx, yaw for wz
ROTATION = {"ax": "y", "az": "y", "wy": "y", "ay": "x", "wx": "x", "wz": "z"}


def run_cli(*argv: str) -> int:
    """``imu-gateway ARGV`` as main() runs it (errors → status 2)."""
    return gateway.cli.main(list(argv))


def rig_volts(axis: str, reference: str = "wz", seed: int = 1):
    rec = rig_recording(TS1_4G, ROTATION[axis], reference, seed=seed)
    return rec, rec.counts * TS1_4G.volts_per_count


@pytest.mark.slow(seconds=2)
def test_potentiometer_fit_from_marks_recovers_the_reports_instrument():
    rec, volts = rig_volts("ax")
    pot = fit_potentiometer(volts[:, CHANNELS.index("wz")], RATE_HZ, list(REPORT_MARKS_DEG))
    assert pot.deg_per_v == pytest.approx(69.5, rel=0.005)
    assert pot.offset_deg == pytest.approx(-54.3, abs=0.3)
    with pytest.raises(CalibrationError, match="holds still 9 times but 3 marks"):
        fit_potentiometer(volts[:, CHANNELS.index("wz")], RATE_HZ, [0.0, 30.0, 60.0])


@pytest.mark.slow(seconds=1)
@pytest.mark.parametrize("axis", ["ax", "ay", "az"])
def test_rig_recovers_accelerometer_bias_and_k(axis):
    rec, volts = rig_volts(axis)
    pot = fit_potentiometer(volts[:, CHANNELS.index("wz")], RATE_HZ, list(REPORT_MARKS_DEG))
    reference = rig_reference_deg(volts[:, CHANNELS.index("wz")], pot)
    channel = CHANNELS.index(axis)
    problem = RigAccelProblem(volts[:, channel], reference, axis)
    fit = problem.fit()
    true_bias, true_k = TS1_4G.bias_v[channel], TS1_4G.k[channel]
    assert abs(fit.bias_v - true_bias) < BIAS_TOLERANCE_V
    assert fit.k == pytest.approx(true_k, rel=K_TOLERANCE)
    # the reported residual is the fitted constants' own, and a minimum: no worse than the true
    # constants' (the noise is the floor), clearly better than a 5 % error in k or 20 mV in bias
    assert fit.rms_error_deg == pytest.approx(problem.rms_deg(fit.bias_v, fit.k))
    assert fit.rms_error_deg <= problem.rms_deg(true_bias, true_k) + 1e-6
    assert problem.rms_deg(true_bias, 1.05 * true_k) > 1.2 * fit.rms_error_deg
    assert problem.rms_deg(true_bias + 0.02, true_k) > 1.2 * fit.rms_error_deg


@pytest.mark.parametrize("axis, table_k", [("wx", 133.30), ("wy", 130.00), ("wz", 130.80)])
def test_rig_recovers_gyro_bias_and_k_over_windows(axis, table_k):
    reference_channel = "ax" if axis == "wz" else "wz"
    rec, volts = rig_volts(axis, reference_channel)
    reference = rig_reference_deg(volts[:, CHANNELS.index(reference_channel)],
                                  fit_potentiometer(volts[:, CHANNELS.index(reference_channel)], RATE_HZ,
                                                    list(REPORT_MARKS_DEG)))
    channel = CHANNELS.index(axis)
    fit = RigGyroProblem(volts[:, channel], rec.t_s, reference, axis).fit()
    assert abs(fit.bias_v - TS1_4G.bias_v[channel]) < BIAS_TOLERANCE_V
    assert fit.k == pytest.approx(table_k, rel=K_TOLERANCE)
    assert len(fit.windows) >= 5 and 0 < fit.k_sd < 0.05 * fit.k


def test_rig_turned_the_other_way_asks_for_reverse():
    rec, volts = rig_volts("ax")
    pot_volts = volts[:, CHANNELS.index("wz")]
    pot = fit_potentiometer(pot_volts, RATE_HZ, list(REPORT_MARKS_DEG))
    with pytest.raises(CalibrationError, match="--reverse"):
        RigAccelProblem(volts[:, 0], rig_reference_deg(pot_volts, pot, reverse=True), "ax").fit()
    with pytest.raises(CalibrationError, match="--reverse"):
        RigGyroProblem(volts[:, 4], rec.t_s, rig_reference_deg(pot_volts, pot, reverse=True), "wy").fit()


def test_sensitivity_variation_recovers_table_6_5_biases():
    table_6_5_ts1 = (1.846, 1.832, 1.819)
    board = common_bias_board(table_6_5_ts1, (1.02, 0.97, 1.01))
    means = {}
    for seed, rng in enumerate(board.accel):
        rec = still_recording(board.calibration(rng), (0.35, -0.4, -0.85), seed=seed)
        means[rng] = (rec.counts * TS1_4G.volts_per_count)[:, :3].mean(axis=0)
    fit = fit_sensitivity_bias(means)
    np.testing.assert_allclose(fit.bias_v, table_6_5_ts1, atol=BIAS_TOLERANCE_V)
    # the slope is gravity along each axis, scaled by the sensitivity's departure from the datasheet
    np.testing.assert_allclose(fit.gravity_g, np.array([0.35, -0.4, -0.85]) * (1.02, 0.97, 1.01), atol=0.01)


@pytest.mark.parametrize("accel_range", ["1.5g", "2g", "4g", "6g"])
def test_still_board_with_ts1_constants_reproduces_its_table_6_6_row(accel_range):
    cal = load_board("ts1").calibration(accel_range)
    recordings = six_pose_recordings(cal, seed=3)
    fit = fit_six_position([r.counts * cal.volts_per_count for r in recordings])
    np.testing.assert_allclose(fit.bias_v, cal.bias_v[:3], atol=BIAS_TOLERANCE_V)
    np.testing.assert_allclose(fit.k, cal.k[:3], rtol=K_TOLERANCE)
    np.testing.assert_allclose(fit.gyro_bias_v, (1.42, 1.51, 1.53), atol=BIAS_TOLERANCE_V)
    assert sorted(str(p) for p in fit.poses) == ["x down", "x up", "y down", "y up", "z down", "z up"]
    assert fit.cross_axis_g_per_v is None


def test_tumble_fits_cross_axis_terms_only_when_tilted_poses_determine_them():
    six = six_pose_recordings(TS1_4G, seed=5)
    repeated = fit_six_position([r.counts * TS1_4G.volts_per_count for r in six + six[:3]])
    assert repeated.cross_axis_g_per_v is None
    half = 0.5 ** 0.5
    tilted = [still_recording(TS1_4G, g, seed=20 + i)
              for i, g in enumerate([(half, half, 0.0), (0.0, half, -half), (half, 0.0, -half)])]
    fit = fit_six_position([r.counts * TS1_4G.volts_per_count for r in six + tilted])
    np.testing.assert_allclose(fit.k, TS1_4G.k[:3], rtol=K_TOLERANCE)
    # the simulated board has none
    assert np.abs(fit.cross_axis_g_per_v).max() < 0.01 * TS1_4G.k[:3].min()


def test_tumble_names_the_missing_pose():
    recordings = [r for r in six_pose_recordings(TS1_4G, seed=2)
                  if not np.isclose(r.counts[:, 2].mean() * TS1_4G.volts_per_count, 1.82 + 1 / 3.34, atol=0.05)]
    recordings.append(recordings[0])
    with pytest.raises(CalibrationError, match="no recording with z up"):
        fit_six_position([r.counts * TS1_4G.volts_per_count for r in recordings])


# --- board files -----------------------------------------------------------------------------


def test_board_files_keep_and_check_their_calibration_log(tmp_path):
    data, _ = read_board_data("ts2")
    data["calibration_log"] = [{"method": "static", "date": "2026-01-01T00:00:00Z"}]
    data["gyro"]["x"]["rms_error_deg"] = 0.5
    path = str(tmp_path / "b.yaml")
    write_board_data(path, data)
    board = load_board(path)
    assert board.calibration_log[0]["method"] == "static"
    assert board.gyro[0].k == 1284.0
    data["calibration_log"] = "yesterday"
    with pytest.raises(BoardError, match="calibration_log: expected a list"):
        write_board_data(path, data)
    # the refused write left the good file in place
    assert load_board(path).calibration_log[0]["method"] == "static"


# --- the CLI on files ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """A session's recordings as files: rig raw and text, six poses raw, still at each range raw."""
    tmp_path = tmp_path_factory.mktemp("bench")
    rec = rig_recording(TS1_4G, "y", "wz", seed=7)
    write_raw(str(tmp_path / "pitch.bin"), rec.counts)
    write_report_text(str(tmp_path / "pitch.txt"), rec.t_s, rec.counts * TS1_4G.volts_per_count)
    for i, pose in enumerate(six_pose_recordings(TS1_4G, seed=8)):
        write_raw(str(tmp_path / f"pose{i}.bin"), pose.counts)
    board = common_bias_board((1.846, 1.832, 1.819), (1.0, 1.0, 1.0))
    for seed, rng in enumerate(board.accel):
        write_raw(str(tmp_path / f"still_{rng}.bin"),
                  still_recording(board.calibration(rng), (0.3, 0.3, -0.9), seed=seed).counts)
    return tmp_path


@pytest.mark.slow(seconds=5)
def test_cli_calibrates_a_board_and_replay_accepts_it(bench, tmp_path, capsys):
    out = str(tmp_path / "mine.yaml")
    assert run_cli("calibrate", "rig", str(bench / "pitch.bin"), "--reference-channel", "wz", "--axis", "ax",
                   "--range", "2g", "--board", "ts1", "--board-out", out, "--marks=" + ",".join(
                       f"{m:g}" for m in REPORT_MARKS_DEG), "--surface", str(tmp_path / "ax.png")) == 0
    assert run_cli("calibrate", "rig", str(bench / "pitch.txt"), "--reference-channel", "wz", "--axis", "wy",
                   "--board-out", out) == 0
    assert run_cli("calibrate", "static", *(str(bench / f"pose{i}.bin") for i in range(6)),
                   "--range", "4g", "--board-out", out) == 0
    printed = capsys.readouterr().out
    assert "k (g/V)" in printed and "RMS error (g)" in printed and "sigma k (deg/s/V)" in printed
    board = load_board(out)
    # rig at 2g: the recording was made at 4g, so the 4g constants are what it recovers
    assert abs(board.accel["2g"][0].bias_v - 1.82) < BIAS_TOLERANCE_V
    assert board.accel["2g"][0].k == pytest.approx(3.22, rel=K_TOLERANCE)
    assert board.gyro[1].k == pytest.approx(130.0, rel=K_TOLERANCE)
    for i, (bias, k) in enumerate(((1.82, 3.22), (1.87, 3.58), (1.82, 3.34))):
        assert abs(board.accel["4g"][i].bias_v - bias) < BIAS_TOLERANCE_V
        assert board.accel["4g"][i].k == pytest.approx(k, rel=K_TOLERANCE)
    # what it did not calibrate is kept
    assert board.accel["6g"][2].k == 4.88 and board.gyro[0].k == 133.30
    assert [e["method"] for e in board.calibration_log] == ["rig", "rig", "static"]
    assert board.calibration_log[0]["recordings"] == [str(bench / "pitch.bin")]
    written = yaml.safe_load(open(out))
    # the 4g x entry was last written by the static run: its residual is that run's, as logged
    assert written["accel"]["4g"]["x"]["rms_error_g"] == board.calibration_log[2]["rms_error_g"][0]
    assert "rms_error_deg" not in written["accel"]["4g"]["x"]
    assert (tmp_path / "ax.png").stat().st_size > 0
    # the gateway runs on it
    assert run_cli("replay", str(bench / "pose0.bin"), "--board", out, "--accel-range", "4g", "--speed", "0",
                   "--out", f"tlog:{tmp_path / 'x.tlog'}", "-q") == 0


def test_cli_sensitivity_writes_all_four_ranges(bench, tmp_path, capsys):
    out = str(tmp_path / "mine.yaml")
    shutil.copy(ROOT / "config" / "ts2.yaml", out)
    assert run_cli("calibrate", "sensitivity", *(str(bench / f"still_{r}.bin") for r in ("1.5g", "2g", "4g", "6g")),
                   "--board-out", out) == 0
    board = load_board(out)
    for rng in ("1.5g", "2g", "4g", "6g"):
        for axis, bias in zip(range(3), (1.846, 1.832, 1.819), strict=False):
            assert abs(board.accel[rng][axis].bias_v - bias) < BIAS_TOLERANCE_V
    # k is the datasheet's (the method gives none)
    assert board.accel["4g"][0].k == pytest.approx(1 / 0.3, rel=1e-5)
    assert board.name == "TS2" and board.gyro[0].k == 1284.0
    assert "g along axis" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (("rig", "pitch.bin", "--reference-channel", "wz", "--axis", "wz"), "is the reference channel"),
    (("rig", "pitch.bin", "--reference-channel", "wz", "--axis", "ax"), "pass --range"),
    (("rig", "pitch.bin", "--reference-channel", "wz", "--axis", "ax", "--range", "4g", "--marks=0,30"),
     "holds still 9 times but 2 marks"),
    (("rig", "pitch.bin", "--reference-channel", "wz", "--axis", "ax", "--range", "4g", "--reverse"),
     "the rig turned the other way round"),
    (("static", "pose0.bin", "pose1.bin", "--range", "4g"), "needs six still recordings"),
    (("sensitivity", "still_2g.bin", "still_4g.bin"), "name their ranges with --ranges"),
])
def test_cli_errors_say_what_to_do(bench, tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(bench)
    out = tmp_path / "mine.yaml"
    assert run_cli("calibrate", *argv, "--board-out", str(out)) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_calibrate_reads_the_captures_run_record_writes(bench, tmp_path):
    """Captures carry their range in the header: the tumble needs no --range."""
    from gateway.files.capture import CaptureHeader
    from tests.support import write_capture
    header = CaptureHeader("ts1", "4g", 1, None, 510.0, 1_800_000_000.0)
    poses = []
    for i in range(6):
        data = (bench / f"pose{i}.bin").read_bytes()
        chunks = [(k / 510 * 10, data[k * 120:(k + 1) * 120]) for k in range(len(data) // 120 + 1)]
        poses.append(str(write_capture(tmp_path / f"pose{i}.imucap", chunks, header)))
    out = str(tmp_path / "mine.yaml")
    assert run_cli("calibrate", "static", *poses, "--board", "ts1", "--board-out", out) == 0
    board = load_board(out)
    for i, (bias, k) in enumerate(((1.82, 3.22), (1.87, 3.58), (1.82, 3.34))):
        assert abs(board.accel["4g"][i].bias_v - bias) < BIAS_TOLERANCE_V
        assert board.accel["4g"][i].k == pytest.approx(k, rel=K_TOLERANCE)
