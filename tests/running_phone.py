"""A phone in the hand of a runner, or swung in the hand of a walker: rigid-body kinematics, no estimator's model.

The hand hangs from a two-segment arm on a torso that runs on a slowly turning heading, bounces at the
step rate, leans and sways; the upper arm swings about the shoulder at the stride rate, the elbow flexes
with it, the wrist wobbles and rings after each footfall. The hand's position is differentiated twice
(centripetal, tangential, bounce), each footfall adds a sharp zero-mean impact through the body, and the
orientation is differentiated once for the body rates. Simulated 4× faster than the output rate and
averaged down, as an IMU's own filter does. Unlike ``fusion.trials.swinging_arm_trial`` (one swing plane,
a still start), the phone turns about all three axes and the motion may start at the first sample.
"""

from __future__ import annotations

import numpy as np

from fusion.frames import axis_rotations, dcm_body_to_ned
from fusion.recordings import ReferenceTrial
from fusion.sim import G_MS2, fade_in

_RAD = np.pi / 180.0


def _wander(rng: np.random.Generator, t: np.ndarray, rms: float, max_hz: float, tones: int = 5) -> np.ndarray:
    freq, phase, amp = rng.uniform(0.02, max_hz, tones), rng.uniform(0, 2 * np.pi, tones), rng.normal(0, 1, tones)
    x = (amp[:, None] * np.sin(2 * np.pi * freq[:, None] * t[None, :] + phase[:, None])).sum(axis=0)
    return x * rms / np.sqrt((amp ** 2).sum() / 2)


def running_phone_trial(rate_hz: float, seed: int, seconds: float = 40.0, style: str = "running",
                        still_s: float = 0.0) -> ReferenceTrial:
    """``style`` running (2.6–3 steps/s, elbow bent, 2–3.5 g impacts) or swinging (a walker's straight arm,
    ±35–70°); ``still_s`` of hanging still first (0: moving from the first sample). Gyro bias within
    ±2 °/s, accelerometer noise 0.01 g, gyro noise 0.5 °/s."""
    rng = np.random.default_rng(seed)
    sub = 4
    fs = rate_hz * sub
    n = int(round(seconds * fs))
    t = np.arange(n) / fs
    dt = 1.0 / fs
    env, _ = fade_in(t, still_s, 1.5)
    if style == "running":
        step_hz, swing_deg, elbow_deg = rng.uniform(2.6, 3.0), rng.uniform(25, 40), rng.uniform(70, 100)
        elbow_amp_deg, bounce_m, impact_g = rng.uniform(10, 25), rng.uniform(0.03, 0.05), rng.uniform(2.0, 3.5)
        lean_deg = 5.0
    else:
        step_hz, swing_deg, elbow_deg = rng.uniform(1.6, 2.0), rng.uniform(35, 70), rng.uniform(0, 15)
        elbow_amp_deg, bounce_m, impact_g = rng.uniform(2, 8), rng.uniform(0.02, 0.04), rng.uniform(0.5, 1.2)
        lean_deg = 2.0
    stride = np.pi * step_hz * t + rng.uniform(0, 2 * np.pi)     # one stride is two steps
    speed_ms = rng.uniform(2.5, 4.0) if style == "running" else rng.uniform(1.0, 1.6)
    # torso: heading wanders, leans forward, sways; the body bounces at the step rate
    heading = _wander(rng, t, 30 * _RAD, 0.1) * env + rng.uniform(-np.pi, np.pi)
    lean = (lean_deg * _RAD + 2 * _RAD * np.sin(2 * stride)) * env
    torso = axis_rotations(2, heading) @ axis_rotations(1, -lean) @ axis_rotations(0, 4 * _RAD * np.sin(stride) * env)
    forward = np.stack([np.cos(heading), np.sin(heading), np.zeros(n)], axis=1)
    position = np.cumsum(speed_ms * env[:, None] * forward, axis=0) * dt
    position[:, 2] = -bounce_m * env * np.cos(2 * stride)
    # shoulder → upper arm (swing, abduction) → forearm (elbow flexion) → hand; torso axes x fwd, y right, z down
    shoulder = np.einsum("nij,j->ni", torso, np.array([0.0, 0.2, -0.45]))
    upper = torso @ axis_rotations(1, swing_deg * _RAD * np.sin(stride) * env) @ axis_rotations(
        0, -(8 * _RAD + 4 * _RAD * np.sin(stride + 1.0)) * env)
    fore = upper @ axis_rotations(1, (elbow_deg + elbow_amp_deg * np.sin(stride + 0.5)) * _RAD * env)
    hand = (position + shoulder + np.einsum("nij,j->ni", upper, np.array([0.0, 0.0, 0.30]))
            + np.einsum("nij,j->ni", fore, np.array([0.0, 0.0, 0.35])))
    # the wrist: a slow wobble, and a 6–9 Hz ringing after each footfall
    step_phase = (t * step_hz + rng.uniform()) % 1.0
    since_s = step_phase / step_hz
    ring = np.exp(-since_s / 0.06) * np.sin(2 * np.pi * rng.uniform(6, 9) * since_s) * env
    wrist = [_wander(rng, t, 10 * _RAD, 0.5) * env + rng.uniform(2, 6) * _RAD * ring * rng.choice([-1, 1])
             for _ in range(3)]
    mount = dcm_body_to_ned(*(np.full(1, a) for a in rng.uniform(-np.pi, np.pi, 3) * (1.0, 0.5, 1.0)))[0]
    body_to_ned = fore @ axis_rotations(0, wrist[0]) @ axis_rotations(1, wrist[1]) @ axis_rotations(2, wrist[2]) @ mount
    accel_ms2 = np.gradient(np.gradient(hand, dt, axis=0), dt, axis=0)
    # footfalls: a sharp up-and-braking pulse, its mean removed (the runner neither takes off nor stops)
    pulse = np.exp(-0.5 * ((step_phase - 0.5) / (0.025 * step_hz)) ** 2)
    pulse = env * impact_g * G_MS2 * (pulse - pulse.mean()) / pulse.max()
    accel_ms2[:, 2] -= pulse
    accel_ms2 -= 0.3 * pulse[:, None] * forward
    f_ned = accel_ms2 / G_MS2 - np.array([0.0, 0.0, 1.0])
    # body rates: Ω = Rᵀ Ṙ, its skew part
    w = np.einsum("nji,njk->nik", body_to_ned, np.gradient(body_to_ned, dt, axis=0))
    rates_rads = 0.5 * np.stack([w[:, 2, 1] - w[:, 1, 2], w[:, 0, 2] - w[:, 2, 0], w[:, 1, 0] - w[:, 0, 1]], axis=1)
    accel_g = np.einsum("nji,nj->ni", body_to_ned, f_ned)
    k = n // sub

    def down_sampled(x: np.ndarray) -> np.ndarray:
        return x[:k * sub].reshape(k, sub, *x.shape[1:]).mean(axis=1)

    accel_g = down_sampled(accel_g) + rng.normal(0.0, 0.01, (k, 3))
    gyro_dps = down_sampled(rates_rads) / _RAD + rng.uniform(-2.0, 2.0, 3) + rng.normal(0.0, 0.5, (k, 3))
    truth = body_to_ned[sub // 2:k * sub:sub]
    t_out = np.arange(k) / rate_hz
    yaw = np.degrees(np.arctan2(truth[:, 1, 0], truth[:, 0, 0]))
    return ReferenceTrial(f"{style} phone {rate_hz:g} Hz seed {seed}", rate_hz, t_out, accel_g, gyro_dps,
                          truth[:, 2, :], yaw, t_out >= still_s + 2.0, still_s)
