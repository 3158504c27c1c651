"""The sample clock: counter gaps leave gaps in time; live, it follows a drifting oscillator."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.clock import SampleClock

RATE = 510.0


def test_times_are_index_over_rate_without_counter():
    clock = SampleClock(RATE)
    times = [clock.stamp(None)[0] for _ in range(1021)]
    assert times[0] == 0.0
    assert times[510] == pytest.approx(1.0)
    assert times[1020] == pytest.approx(2.0)


def test_counter_gaps_leave_a_gap_in_time_and_dt():
    clock = SampleClock(RATE)
    clock.stamp(250)
    t1, dt1 = clock.stamp(251)
    t2, dt2 = clock.stamp(3)          # 252..255, 0..2 lost: 8 steps across the wrap
    assert dt1 == pytest.approx(1 / RATE)
    assert dt2 == pytest.approx(8 / RATE)
    assert t2 == pytest.approx(9 / RATE)
    assert clock.index == 9


def test_replay_times_are_reproducible():
    def run():
        clock = SampleClock(RATE)
        return [clock.stamp(k % 256) for k in range(0, 5000, 3)]
    assert run() == run()


def test_live_clock_tracks_a_fast_oscillator_with_jitter():
    """The IMU runs 0.5 % fast and arrivals jitter by ±15 ms: time stays with the arrivals."""
    true_period = 1 / (RATE * 1.005)
    rng = np.random.default_rng(0)
    clock = SampleClock(RATE, track_arrivals=True)
    n = int(60 * RATE)
    errors = []
    last_t = -1.0
    for k in range(n):
        arrival = 0.05 + k * true_period + rng.uniform(0, 0.03)
        t, dt = clock.stamp(k % 256, arrival)
        assert t > last_t and dt > 0     # time never runs backwards
        last_t = t
        if k > 30 * RATE:
            errors.append(t - k * true_period)
    errors = np.array(errors)
    # the nominal clock would be 0.3 s behind after a minute; tracked, only the mean latency remains
    assert abs(errors.mean()) < 0.03
    assert errors.std() < 0.005
    assert clock.rate_hz == pytest.approx(RATE * 1.005, rel=5e-4)


def test_live_clock_bridges_an_outage_longer_than_a_counter_wrap():
    clock = SampleClock(RATE, track_arrivals=True)
    for k in range(1000):
        clock.stamp(k % 256, k / RATE)
    # 3 s of silence: the counter wrapped several times, the arrival time tells how far
    k = 1000 + int(3 * RATE)
    t, _ = clock.stamp(k % 256, k / RATE)
    assert t == pytest.approx(k / RATE, abs=0.01)


def test_rate_must_be_positive():
    with pytest.raises(ValueError, match="positive"):
        SampleClock(0)


def test_bursty_arrivals_move_the_time_stamps_not_the_integration_step():
    """Bluetooth delivers frames in bursts; the estimator must still integrate whole sample periods."""
    clock = SampleClock(RATE, track_arrivals=True)
    steps = []
    for k in range(5100):
        burst_arrival = (k // 51) * 51 / RATE + 0.03     # 51 frames at once every 100 ms
        steps.append(clock.stamp(k % 256, burst_arrival)[1])
    assert max(steps) == pytest.approx(min(steps[1:]), rel=0.01)
    assert np.mean(steps[1:]) == pytest.approx(1 / RATE, rel=0.01)
