"""The default estimator's two detectors: is the board still, and is it flying (docs/estimator.md)?

Each is a small object stepped once per sample by :class:`fusion.estimators.helicopter.Helicopter`.
"""

from __future__ import annotations

import math
from typing import Sequence

from fusion.filters import NedLowpass

STILL_LOWPASS_HZ = 1.0          # corner of each of the two 1st-order low-passes on gyro and accelerometer for stillness
STILL_ACCEL_G = 0.02            # a still board's low-passed accelerometer stays this close to where it came to rest
STILL_MAGNITUDE_G = 0.05        # … and its magnitude this close to 1 g
STILL_GUARD_S = 0.25            # the last samples of a still period, left out of its bias mean
STILL_MEAN_S = 1.0              # the bias mean weighs the still period's blocks by their age with this time constant:
                                # a gyro's offset moves with vibration and temperature (on BROAD's vibration-motor
                                # trial it shifts by 0.3 °/s while the board lies still), so the recent seconds count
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
    :data:`STILL_GUARD_S`, leaves the newest block out and weighs the older
    ones down with their age (:data:`STILL_MEAN_S`).
    """

    def __init__(self) -> None:
        self.lp: tuple[float, ...] = (0.0,) * 6
        self._lp1: tuple[float, ...] = (0.0,) * 6
        self.anchor: tuple[float, ...] = (0.0,) * 6
        self.still_for_s = 0.0
        self._sums = [0.0] * 4          # gyro x y z, samples: complete blocks except the newest, weighed by age
        self._pending = [0.0] * 4       # the newest complete block
        self._block = [0.0] * 4         # filling now
        self._block_s = 0.0
        self._counting = False          # a still period's sums hold something
        self._c = 0.0
        self._dt_s = 0.0

    def start(self, sample: Sequence[float]) -> None:
        self.lp = self._lp1 = self.anchor = tuple(sample)

    def update(self, sample: Sequence[float], dt_s: float, rate_band_dps: float) -> bool:
        if dt_s != self._dt_s:
            self._dt_s = dt_s
            self._c = 1.0 - math.exp(-2.0 * math.pi * STILL_LOWPASS_HZ * dt_s)
        c = self._c
        # the six channels written out, not looped over (the same arithmetic)
        a0, a1, a2, g0, g1, g2 = sample
        p0, p1, p2, p3, p4, p5 = self._lp1
        f0 = p0 + c * (a0 - p0)
        f1 = p1 + c * (a1 - p1)
        f2 = p2 + c * (a2 - p2)
        f3 = p3 + c * (g0 - p3)
        f4 = p4 + c * (g1 - p4)
        f5 = p5 + c * (g2 - p5)
        self._lp1 = (f0, f1, f2, f3, f4, f5)
        l0, l1, l2, l3, l4, l5 = self.lp
        l0 += c * (f0 - l0)
        l1 += c * (f1 - l1)
        l2 += c * (f2 - l2)
        l3 += c * (f3 - l3)
        l4 += c * (f4 - l4)
        l5 += c * (f5 - l5)
        lp = self.lp = (l0, l1, l2, l3, l4, l5)
        n0, n1, n2, n3, n4, n5 = self.anchor
        band = STILL_ACCEL_G
        still = (-rate_band_dps < l3 - n3 < rate_band_dps and -rate_band_dps < l4 - n4 < rate_band_dps
                 and -rate_band_dps < l5 - n5 < rate_band_dps
                 and -band < l0 - n0 < band and -band < l1 - n1 < band and -band < l2 - n2 < band
                 and abs(math.sqrt(l0 * l0 + l1 * l1 + l2 * l2) - 1.0) < STILL_MAGNITUDE_G)
        if not still:
            self.anchor = lp
            if self._counting:
                self.still_for_s = 0.0
                self._sums, self._pending, self._block, self._block_s = [0.0] * 4, [0.0] * 4, [0.0] * 4, 0.0
                self._counting = False
            return False
        self._counting = True
        self.still_for_s += dt_s
        block = self._block
        block[0] += g0
        block[1] += g1
        block[2] += g2
        block[3] += 1.0
        self._block_s += dt_s
        if self._block_s >= STILL_GUARD_S:
            age = math.exp(-self._block_s / STILL_MEAN_S)     # once per block: the older blocks weigh less
            self._sums = [age * a + b for a, b in zip(self._sums, self._pending, strict=True)]
            self._pending, self._block, self._block_s = block, [0.0] * 4, 0.0
        return True

    def mean_gyro_dps(self) -> tuple[float, float, float] | None:
        """Mean gyro of the still period less its newest block, its recent seconds weighing most; None before one block
        is complete."""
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
        self._lowpass = NedLowpass()
        self._ned: tuple[float, ...] = (0.0,) * 6    # m_N: 1st stage N, E, D, 2nd stage N, E, D
        self._body = (0.0, 0.0, 0.0)    # m_B at the last step
        self._span_s = 0.0
        self._c = 0.0

    def start(self, sample: Sequence[float], span_s: float) -> None:
        """Steady for 1 g straight up in NED (the first sample's tilt), the body's force as it reads."""
        self._coefficients(span_s)
        self._lowpass.settle()
        f = math.sqrt(sample[0] * sample[0] + sample[1] * sample[1] + sample[2] * sample[2])
        self._ned = (0.0, 0.0, -f, 0.0, 0.0, -f)
        self._body = (sample[0], sample[1], sample[2])

    def _coefficients(self, span_s: float) -> None:
        self._span_s = span_s
        self._lowpass.design(FLIGHT_LOWPASS_HZ, span_s)
        self._c = 1.0 - math.exp(-2.0 * math.pi * STILL_LOWPASS_HZ * span_s)
        # a body rate of THRUST_RATE_RADS turns 1 g by this much per step: slower motion says nothing
        self._eps = (THRUST_RATE_RADS * span_s) ** 2
        self._short_a = span_s / (THRUST_SHORT_S + span_s)
        self._tau_a = span_s / (THRUST_TAU_S + span_s)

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
        # the low-pass's state and m_N (1st stage N, E, D, then 2nd), turned with the corrections since
        # (v += e × v, e = (ex, ey, 0))
        self._lowpass.turn(ex, ey)
        n, e, d, n2, e2, d2 = self._ned
        m0, m1, m2 = n + ey * d, e - ex * d, d + ex * e - ey * n
        qn, qe, qd = n2 + ey * d2, e2 - ex * d2, d2 + ex * e2 - ey * n2
        self.force_ned = self._lowpass.step(fn, fe, fd)
        c = self._c
        m0 += c * (fn - m0)
        m1 += c * (fe - m1)
        m2 += c * (fd - m2)
        m3 = qn + c * (m0 - qn)
        m4 = qe + c * (m1 - qe)
        m5 = qd + c * (m2 - qd)
        self._ned = (m0, m1, m2, m3, m4, m5)
        mx, my, mz = body_lp[0], body_lp[1], body_lp[2]
        px, py, pz = self._body
        self._body = (mx, my, mz)
        if t_s < 1.0 / STILL_LOWPASS_HZ:
            return      # the low-passes' start transient (they start on one vibrating sample) is no motion
        body = (mx - px) * (mx - px) + (my - py) * (my - py) + (mz - pz) * (mz - pz)
        ned = (m3 - qn) * (m3 - qn) + (m4 - qe) * (m4 - qe) + (m5 - qd) * (m5 - qd)
        eps = self._eps
        a = self._short_a
        body_motion = self._body_motion = self._body_motion + a * (body - self._body_motion)
        ned_motion = self._ned_motion = self._ned_motion + a * (ned - self._ned_motion)
        # a running mean until THRUST_TAU_S: a flight joined mid-air is told from its first seconds
        elapsed_s = t_s - 1.0 / STILL_LOWPASS_HZ
        a = span_s / (elapsed_s + span_s) if elapsed_s < THRUST_TAU_S else self._tau_a
        share = self._share = self._share + a * ((body_motion + eps) / (body_motion + ned_motion + eps) - self._share)
        if share <= THRUST_SHARE:
            self.airborne = True
        elif still or share >= 4.0 * THRUST_SHARE:
            self.airborne = False
        # once airborne, the rotorcraft flies until it is still or its force plainly follows gravity: a
        # stretch of gentle manoeuvres (drag's turning in the body then weighs as much as the tilt's) is
        # no landing
        if self.airborne:
            self.weight = 1.0
        else:
            weight = 2.0 - share * (1.0 / THRUST_SHARE)
            self.weight = 1.0 if weight >= 1.0 else weight if weight > 0.0 else 0.0
