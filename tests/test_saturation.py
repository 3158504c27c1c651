"""Railed channels: at the ADC's ends, or held flat past the sensor's rated range."""

from __future__ import annotations

import numpy as np

from fusion.boards import load_board
from fusion.saturation import ACCEL_MASK, GYRO_MASK, RailDetector


def _counts(cal, accel_g, rate_dps):
    return [int(c) for c in cal.counts_from_body(np.array([accel_g]), np.array([rate_dps]))[0]]


def test_level_still_board_is_not_railed():
    cal = load_board("ts2").calibration("4g")
    rails = RailDetector(cal)
    still = _counts(cal, (0.0, 0.0, -1.0), (0.0, 0.0, 0.0))
    assert [rails.check(still) for _ in range(10)] == [0] * 10
    assert rails.clip_counts == [0] * 6 and rails.episodes == 0


def test_adc_end_rails_at_once_and_counts_an_episode_per_run():
    cal = load_board("ts1").calibration("4g")
    rails = RailDetector(cal)
    railed = _counts(cal, (0.0, 0.0, -1.0), (0.0, 0.0, 5000.0))   # TS1 gyro z far past the ADC
    still = _counts(cal, (0.0, 0.0, -1.0), (0.0, 0.0, 0.0))
    masks = [rails.check(c) for c in [still, railed, railed, still, railed]]
    assert masks == [0, 1 << 5, 1 << 5, 0, 1 << 5]
    assert rails.clip_counts == [0, 0, 0, 0, 0, 3] and rails.episodes == 2


def test_accelerometer_flat_past_its_range_is_railed_but_a_moving_large_value_is_not():
    cal = load_board("ts2").calibration("4g")
    rails = RailDetector(cal)
    flat = _counts(cal, (3.99, 0.0, -1.0), (0.0, 0.0, 0.0))
    assert rails.check(flat) == 0            # no previous frame yet
    assert rails.check(flat) == 1            # held on one count past 95 % of 4 g
    rails2 = RailDetector(cal)
    moving = [_counts(cal, (3.9 + 0.02 * (i % 2) * 5, 0.0, -1.0), (0.0, 0.0, 0.0)) for i in range(6)]
    assert [rails2.check(c) & ACCEL_MASK for c in moving] == [0] * 6
    assert GYRO_MASK & rails.mask == 0


def test_mounting_maps_board_channels_to_body_bits():
    board = load_board("ts2")
    from dataclasses import replace
    swapped = replace(board, mounting=((1, 1), (0, 1), (2, 1)))     # body x ← board y
    cal = swapped.calibration("4g")
    rails = RailDetector(cal)
    counts = _counts(board.calibration("4g"), (0.0, 0.0, -1.0), (0.0, 0.0, 0.0))
    counts[1] = 4095                                                # board ay at the ADC's top
    assert rails.check(counts) == 1 << 0                            # → body x


def test_each_finished_episode_is_counted_and_logging_is_rate_limited(caplog):
    import logging
    cal = load_board("ts1").calibration("4g")
    rails = RailDetector(cal)
    railed = _counts(cal, (0.0, 0.0, -1.0), (0.0, 5000.0, 0.0))   # TS1 gyro y past the ADC
    still = _counts(cal, (0.0, 0.0, -1.0), (0.0, 0.0, 0.0))
    with caplog.at_level(logging.WARNING, logger="imu-gateway"):
        for _ in range(3):
            for c in [railed, railed, railed, still, still]:
                rails.check(c)
    assert rails.episodes == 3 and rails.clip_counts == [0, 0, 0, 0, 9, 0]
    lines = [r.getMessage() for r in caplog.records if "IMU railed" in r.getMessage()]
    # three episodes within ten seconds of frames: one log line, naming the channel and the run's length
    assert lines == ["IMU railed: gyro y (3 fr)"]
