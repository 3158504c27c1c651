"""The default estimator's two detectors: is the board still, and is it flying (docs/estimator.md)?

Each is a small object stepped once per sample by :class:`fusion.estimators.helicopter.Helicopter`.
"""

from __future__ import annotations

import math
from typing import Sequence

from fusion.filters import butterworth_lowpass

STILL_LOWPASS_HZ = 1.0          # corner of each of the two 1st-order low-passes on gyro and accelerometer for stillness
STILL_ACCEL_G = 0.02            # a still board's low-passed accelerometer stays this close to where it came to rest
STILL_MAGNITUDE_G = 0.05        # … and its magnitude this close to 1 g
STILL_GUARD_S = 0.25            # the last samples of a still period, left out of its bias mean
THRUST_SHORT_S = 0.3            # flight detection: averaging time of the force's motion in body axes and NED …
THRUST_TAU_S = 2.0              # … and of the gravity share of that motion
THRUST_SHARE = 0.125            # at this gravity share or less: in flight (none at twice it)
THRUST_RATE_RADS = 0.1          # body rate (rad/s) under which the force's turning says nothing (the share tends to 1)
FLIGHT_LOWPASS_HZ = 0.075       # in flight, the NED force's low-pass: VQF's 3 s time constant (√2 / (2π · 3 s))
FLIGHT_STEP_S = 0.01            # the flight detector and its low-pass step this often, on the mean force since
                                # (a boxcar: at 510 Hz its nulls at 102 and 204 Hz take the rotor vibration out)


class StillDetector:
    """Is the board still, and what is its mean gyro over the still period (°/s)?

    Gyro and accelerometer are low-passed (two 1st-order stages, so rotor
    vibration on the pad does not look like motion); the board is still
    while every low-passed channel stays within a band around where it came
    to rest and |f| is near 1 g. The bias mean is taken in blocks of
    :data:`STILL_GUARD_S` and leaves the newest block out.
    """

    def __init__(self) -> None:
        self.lp = [0.0] * 6
        self._lp1 = [0.0] * 6
        self.anchor = [0.0] * 6
        self.still_for_s = 0.0
        self._sums = [0.0] * 4          # gyro x y z, samples: complete blocks except the newest
        self._pending = [0.0] * 4       # the newest complete block
        self._block = [0.0] * 4         # filling now
        self._block_s = 0.0
        self._c = 0.0
        self._dt_s = 0.0

    def start(self, sample: Sequence[float]) -> None:
        self.lp = list(sample)
        self._lp1 = list(sample)
        self.anchor = list(sample)

    def update(self, sample: Sequence[float], dt_s: float, rate_band_dps: float) -> bool:
        if dt_s != self._dt_s:
            self._dt_s = dt_s
            self._c = 1.0 - math.exp(-2.0 * math.pi * STILL_LOWPASS_HZ * dt_s)
        c, lp, lp1, anchor = self._c, self.lp, self._lp1, self.anchor
        # the six channels written out, not looped over: 3.1 → 2.6 µs a sample (the same arithmetic)
        a0, a1, a2, g0, g1, g2 = sample
        f0 = lp1[0] = lp1[0] + c * (a0 - lp1[0])
        f1 = lp1[1] = lp1[1] + c * (a1 - lp1[1])
        f2 = lp1[2] = lp1[2] + c * (a2 - lp1[2])
        f3 = lp1[3] = lp1[3] + c * (g0 - lp1[3])
        f4 = lp1[4] = lp1[4] + c * (g1 - lp1[4])
        f5 = lp1[5] = lp1[5] + c * (g2 - lp1[5])
        lp[0] += c * (f0 - lp[0])
        lp[1] += c * (f1 - lp[1])
        lp[2] += c * (f2 - lp[2])
        lp[3] += c * (f3 - lp[3])
        lp[4] += c * (f4 - lp[4])
        lp[5] += c * (f5 - lp[5])
        band = STILL_ACCEL_G
        still = (abs(math.sqrt(lp[0] * lp[0] + lp[1] * lp[1] + lp[2] * lp[2]) - 1.0) < STILL_MAGNITUDE_G
                 and -band < lp[0] - anchor[0] < band and -band < lp[1] - anchor[1] < band
                 and -band < lp[2] - anchor[2] < band
                 and -rate_band_dps < lp[3] - anchor[3] < rate_band_dps
                 and -rate_band_dps < lp[4] - anchor[4] < rate_band_dps
                 and -rate_band_dps < lp[5] - anchor[5] < rate_band_dps)
        if not still:
            self.anchor = lp[:]
            self.still_for_s = 0.0
            self._sums, self._pending, self._block, self._block_s = [0.0] * 4, [0.0] * 4, [0.0] * 4, 0.0
            return False
        self.still_for_s += dt_s
        block = self._block
        block[0] += sample[3]
        block[1] += sample[4]
        block[2] += sample[5]
        block[3] += 1.0
        self._block_s += dt_s
        if self._block_s >= STILL_GUARD_S:
            self._sums = [a + b for a, b in zip(self._sums, self._pending, strict=True)]
            self._pending, self._block, self._block_s = block, [0.0] * 4, 0.0
        return True

    def mean_gyro_dps(self) -> tuple[float, float, float] | None:
        """Mean gyro of the still period less its newest block; None before one block is complete."""
        s = self._sums
        if not s[3]:
            return None
        return s[0] / s[3], s[1] / s[3], s[2] / s[3]


class FlightDetector:
    """Is the board flying (its force fixed in the body as it turns: a rotor's thrust)? And gravity in flight.

    Two NED low-passes of the specific force, stepped every :data:`FLIGHT_STEP_S` on the mean force since
    the last step, and turned with every tilt correction (``turn``, the NED rotation vector applied since):
    as if they ran in the gyro's own frame, so a correction closes no lagging loop through them and is
    never taken for motion.

    - ``force_ned``: the force through a 2nd-order low-pass at :data:`FLIGHT_LOWPASS_HZ` (VQF's 3 s): in
      flight the force is thrust, and only its long NED mean is gravity's.
    - ``weight``: 0 where the force follows gravity as the body turns, 1 where it stays fixed in the body.
      The force through the still detector's two low-passes, in body axes (m_B) and through the same two
      in NED (m_N): gravity holds m_N and turns m_B, thrust holds m_B and turns m_N. With B and N the
      means of |Δm_B|² and |Δm_N|² per step over :data:`THRUST_SHORT_S`, the gravity share B / (B + N),
      averaged over :data:`THRUST_TAU_S`, is ≈ 1 hand-held, 0.04–0.2 in rotorcraft flight, 0.3–0.7 where
      translation, centripetal force or vibration move both. The share's average, not the motion's,
      spans the seconds: a knock's gyro burst (the gyro turns, the force does not) weighs by its 0.45 s,
      not by its 400 °/s. ``airborne`` once the share is :data:`THRUST_SHARE` or less, until the board is
      still or the share is 4 × that; ``weight`` is 1 while airborne, else 0 at twice the threshold or
      more, linear between.
    """

    def __init__(self) -> None:
        self.sums = [0.0, 0.0, 0.0, 0.0, 0]     # force N, E, D (g), seconds, samples since the last step
        self.turn = [0.0, 0.0]                  # NED rotation vector (rad) of the corrections since
        self.force_ned = (0.0, 0.0, -1.0)
        self.weight = 0.0
        self.airborne = False
        self._share = 1.0
        self._body_motion = 0.0         # B and N (g² per step)
        self._ned_motion = 0.0
        self._lp = (0.0, 0.0, 0.0)
        self._lp_state = [0.0] * 6
        self._ned = [0.0] * 6           # m_N: 1st stage N, E, D, 2nd stage N, E, D
        self._body = (0.0, 0.0, 0.0)    # m_B at the last step
        self._span_s = 0.0
        self._c = 0.0

    def start(self, sample: Sequence[float], span_s: float) -> None:
        """Steady for 1 g straight up in NED (the first sample's tilt), the body's force as it reads."""
        self._coefficients(span_s)
        b0, _, a2 = self._lp
        self._lp_state = [0.0, 0.0, -(1.0 - b0), 0.0, 0.0, -(b0 - a2)]
        f = math.sqrt(sample[0] * sample[0] + sample[1] * sample[1] + sample[2] * sample[2])
        self._ned = [0.0, 0.0, -f, 0.0, 0.0, -f]
        self._body = (sample[0], sample[1], sample[2])

    def _coefficients(self, span_s: float) -> None:
        self._span_s = span_s
        self._lp = butterworth_lowpass(FLIGHT_LOWPASS_HZ, span_s)
        self._c = 1.0 - math.exp(-2.0 * math.pi * STILL_LOWPASS_HZ * span_s)

    def step(self, body_lp: Sequence[float], still: bool, t_s: float) -> None:
        """One step on the samples summed since the last; ``body_lp`` is the still detector's low-pass (m_B)."""
        sn, se, sd, span_s, count = self.sums
        self.sums = [0.0, 0.0, 0.0, 0.0, 0]
        if span_s != self._span_s:
            self._coefficients(span_s)
        inv = 1.0 / count
        fn, fe, fd = sn * inv, se * inv, sd * inv
        ex, ey = self.turn
        self.turn = [0.0, 0.0]
        st, m = self._lp_state, self._ned
        # turned with the corrections since (v += e × v, e = (ex, ey, 0))
        for v in (st, m):
            for i in (0, 3):
                n, e, d = v[i], v[i + 1], v[i + 2]
                v[i], v[i + 1], v[i + 2] = n + ey * d, e - ex * d, d + ex * e - ey * n
        # 2nd-order low-pass (transposed direct form II; state z1 N, E, D, then z2 N, E, D)
        b0, a1, a2 = self._lp
        gn, ge, gd = b0 * fn + st[0], b0 * fe + st[1], b0 * fd + st[2]
        st[0], st[1], st[2] = (2.0 * b0 * fn - a1 * gn + st[3], 2.0 * b0 * fe - a1 * ge + st[4],
                               2.0 * b0 * fd - a1 * gd + st[5])
        st[3], st[4], st[5] = b0 * fn - a2 * gn, b0 * fe - a2 * ge, b0 * fd - a2 * gd
        self.force_ned = (gn, ge, gd)
        c = self._c
        qn, qe, qd = m[3], m[4], m[5]
        m[0] += c * (fn - m[0])
        m[1] += c * (fe - m[1])
        m[2] += c * (fd - m[2])
        m[3] += c * (m[0] - qn)
        m[4] += c * (m[1] - qe)
        m[5] += c * (m[2] - qd)
        mx, my, mz = body_lp[0], body_lp[1], body_lp[2]
        px, py, pz = self._body
        self._body = (mx, my, mz)
        if t_s < 1.0 / STILL_LOWPASS_HZ:
            return      # the low-passes' start transient (they start on one vibrating sample) is no motion
        body = (mx - px) * (mx - px) + (my - py) * (my - py) + (mz - pz) * (mz - pz)
        ned = (m[3] - qn) * (m[3] - qn) + (m[4] - qe) * (m[4] - qe) + (m[5] - qd) * (m[5] - qd)
        # a body rate of THRUST_RATE_RADS turns 1 g by this much per step: slower motion says nothing
        eps = (THRUST_RATE_RADS * span_s) ** 2
        a = span_s / (THRUST_SHORT_S + span_s)
        self._body_motion += a * (body - self._body_motion)
        self._ned_motion += a * (ned - self._ned_motion)
        # a running mean until THRUST_TAU_S: a flight joined mid-air is told from its first seconds
        a = span_s / (min(THRUST_TAU_S, t_s - 1.0 / STILL_LOWPASS_HZ) + span_s)
        self._share += a * ((self._body_motion + eps) / (self._body_motion + self._ned_motion + eps) - self._share)
        share = self._share
        if share <= THRUST_SHARE:
            self.airborne = True
        elif still or share >= 4.0 * THRUST_SHARE:
            self.airborne = False
        # once airborne, the rotorcraft flies until it is still or its force plainly follows gravity: a
        # stretch of gentle manoeuvres (drag's turning in the body then weighs as much as the tilt's) is
        # no landing
        self.weight = 1.0 if self.airborne else min(1.0, max(0.0, 2.0 - share * (1.0 / THRUST_SHARE)))
