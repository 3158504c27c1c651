"""``imu-gateway export``: per-sample rows a spreadsheet or MATLAB reads (docs/recordings.md)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.boards import STANDARD_GRAVITY_MS2, load_board
from gateway.files.text import CSV_COLUMNS
from harness.device import flight
from tests.support import chunks_of, write_capture


@pytest.fixture
def capture(tmp_path):
    block = flight(1.0)
    return block, write_capture(tmp_path / "f.imucap", chunks_of(block))


def test_csv_rows_hold_time_counts_volts_si_values_and_attitude(capture, imu_gateway):
    block, path = capture
    out = imu_gateway("export", str(path), "--to", "csv", "-q")
    lines = out.splitlines()
    assert lines[0].split(",") == list(CSV_COLUMNS)
    rows = np.array([[float(x) for x in line.split(",")] for line in lines[1:]])
    assert len(rows) == len(block.t_s)
    col = {name: rows[:, i] for i, name in enumerate(CSV_COLUMNS)}
    np.testing.assert_allclose(col["t_s"], block.t_s, atol=1e-9)
    np.testing.assert_array_equal(rows[:, 1:7], block.counts)
    np.testing.assert_allclose(rows[:, 7:13], block.counts * 3.3 / 4096)
    calibrated = load_board("ts2").calibration("4g").apply_reference(block.counts)
    np.testing.assert_allclose(rows[:, 13:16], calibrated[:, :3] * STANDARD_GRAVITY_MS2, rtol=1e-9)
    np.testing.assert_allclose(rows[:, 16:19], np.radians(calibrated[:, 3:]), rtol=1e-9, atol=1e-12)
    # attitude: a simulated flight within ±30° roll and pitch, estimator converged after 0.5 s
    half = len(rows) // 2
    assert np.all(np.abs(col["roll_rad"][half:]) < math.radians(30))
    np.testing.assert_allclose(col["roll_rad"][half:], block.euler_rad[half:, 0], atol=math.radians(5))


def test_txt_is_the_report_layout_volts_time_and_an_unused_column(capture, imu_gateway, tmp_path):
    block, path = capture
    out_path = tmp_path / "f.txt"
    imu_gateway("export", str(path), "--to", "txt", "--output", str(out_path), "-q")
    # what the MATLAB scripts do: load the numbers, eight per row
    data = np.loadtxt(out_path)
    assert data.shape == (len(block.t_s), 8)
    np.testing.assert_allclose(data[:, :6], block.counts * 3.3 / 4096, atol=1e-6)
    np.testing.assert_allclose(data[:, 6], block.t_s, atol=1e-6)
    assert not data[:, 7].any()
    dt = (data[:, 6].max() - data[:, 6].min()) / len(data)
    assert dt == pytest.approx(1 / 510, rel=0.01)


def test_export_uses_the_board_and_range_asked_for(capture, imu_gateway):
    _, path = capture
    ts2 = imu_gateway("export", str(path), "--to", "csv", "-q").splitlines()[1].split(",")
    ts1 = imu_gateway("export", str(path), "--to", "csv", "--board", "ts1", "--accel-range", "2g",
                      "-q").splitlines()[1].split(",")
    assert ts1[:13] == ts2[:13] and ts1[13:19] != ts2[13:19]


def test_a_tlog_cannot_be_exported(tmp_path, capsys):
    from gateway import cli
    path = tmp_path / "f.tlog"
    path.write_bytes(b"\x00" * 8 + bytes([0xFD, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0, 0]))
    assert cli.main(["export", str(path), "--to", "csv"]) == 2
    assert "f.tlog: a tlog holds MAVLink messages" in capsys.readouterr().err
