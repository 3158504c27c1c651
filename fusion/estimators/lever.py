"""Where the sensor sits from the point the board turns about, and the force that puts into the accelerometer.

A board turned about a point ``r`` away from the sensor (a hand's grip, a wrist, an elbow) reads, on top of
gravity and the point's own acceleration, ``ω̇ × r + ω × (ω × r)``: at 200 °/s and 15 cm, 0.19 g of
centripetal pull, which stays fixed in the board while it turns and which a tilt correction in body axes
takes for a tilt (BROAD's hand-held trials put the sensor 6–17 cm from their pivots). Both terms are linear
in ``r``, so ``r`` is a least-squares regression of the force less gravity on the rotation
(docs/estimator.md, "Lever arm"). :class:`fusion.estimators.helicopter.Helicopter` feeds it in blocks of
:data:`LEVER_STEP_S` and takes the block's lever acceleration out of each sample of the next.
"""

from __future__ import annotations

import math

from fusion.boards import STANDARD_GRAVITY_MS2
from fusion.frames import RAD_PER_DEG as _RAD

LEVER_STEP_S = 0.01             # the lever's acceleration is taken out in blocks this long (from the last block's
                                # mean rates: a longer block lags a hand's quick turns) …
LEVER_REGRESS_EVERY = 4         # … and the regression steps every this many blocks (its band ends at 5 Hz)
LEVER_BAND_HZ = (0.5, 5.0)      # … band-passed to a hand's motion (1st-order high-pass, two 1st-order low-passes):
                                # below, the estimate's own tilt error and slow translation; above, rotor vibration,
                                # which shakes gyro and accelerometer at one frequency and would read as a lever
LEVER_S = 20.0                  # … averaged over this long
LEVER_RATE_DPS = 100.0          # … in full only where the RMS body rate over LEVER_RATE_WINDOW_S is this or more (a
LEVER_RATE_WINDOW_S = 0.5       # 4th-power knee): a hand's quick turns; a flight's manoeuvres (55–75 °/s) couple
                                # thrust and drag to the rotation, which would read as a lever along the thrust axis
LEVER_PRIOR_S4 = 1.0            # the regression's ridge, (rad/s²)²: what it needs of the band-passed rotation
LEVER_MAX_M = 0.5               # the lever stays within this (a hand-held board; a swung arm is longer, and partly not
                                # a fixed pivot)

_G = STANDARD_GRAVITY_MS2


class LeverArm:
    """The lever ``r_m`` (body FRD, m) and the acceleration it gives the sensor over the last block (g).

    ``sums`` is filled by the caller, sample by sample: body rates p, q, r (rad/s, bias-corrected), the
    specific force less the estimate's gravity x, y, z (g), the number of samples and how many railed.
    """

    def __init__(self) -> None:
        self.sums = [0.0] * 8
        self.r_m = (0.0, 0.0, 0.0)
        self.accel_g = (0.0, 0.0, 0.0)
        self._started = False
        self._rates = (0.0, 0.0, 0.0)   # the last block's mean rates
        self._lp1 = [0.0] * 6           # rates and force through the two low-pass stages …
        self._lp2 = [0.0] * 6
        self._lp_rates = (0.0, 0.0, 0.0)  # … the last block's band-limited rates
        self._slow = [0.0] * 12         # the high-pass's low-passed inputs: the 9 regressors and the 3 forces
        self._normal = [0.0] * 6        # the normal equations' matrix (upper triangle: xx yy zz xy xz yz) …
        self._moment = [0.0] * 3        # … and right-hand side
        self._rate2 = 0.0               # mean square body rate over LEVER_RATE_WINDOW_S, (rad/s)²
        self._count = 0                 # blocks since the last regression step …
        self._railed = 0.0              # … and their railed samples
        self._step_s = 0.0

    def _design(self, step_s: float) -> None:
        self._step_s = step_s
        self._inv_step_s = 1.0 / step_s
        regress_s = LEVER_REGRESS_EVERY * step_s
        self._hp_c = 1.0 - math.exp(-2.0 * math.pi * LEVER_BAND_HZ[0] * regress_s)
        self._lp_c = 1.0 - math.exp(-2.0 * math.pi * LEVER_BAND_HZ[1] * step_s)
        self._k = regress_s / (LEVER_S + regress_s)
        self._rate_c = step_s / (LEVER_RATE_WINDOW_S + step_s)
        self._inv_gate_rads2 = 1.0 / (LEVER_RATE_DPS * _RAD) ** 2

    def step(self, step_s: float, learn: float) -> None:
        """One block: its lever acceleration (for the next block's samples), and the regression ``learn`` (0–1) of it.

        Not on blocks with a railed sample (the clipped rate is not the rotation).
        """
        s = self.sums
        if step_s != self._step_s:
            self._design(step_s)
        inv = 1.0 / s[6]
        p, q, r = s[0] * inv, s[1] * inv, s[2] * inv
        railed = s[7]
        force = (s[3] * inv * _G, s[4] * inv * _G, s[5] * inv * _G)
        self.sums = [0.0] * 8
        rates, self._rates = self._rates, (p, q, r)
        if not self._started:
            self._started = True
            self._lp1 = self._lp2 = [p, q, r, *force]
            self._lp_rates = (p, q, r)
            self._slow = list(_regressors(p, q, r, 0.0, 0.0, 0.0)) + list(force)
            return
        inv_step = self._inv_step_s
        w2 = p * p + q * q + r * r
        lx, ly, lz = self.r_m
        if lx or ly or lz:
            a = _regressors(p, q, r, (p - rates[0]) * inv_step, (q - rates[1]) * inv_step, (r - rates[2]) * inv_step)
            self.accel_g = ((a[0] * lx + a[1] * ly + a[2] * lz) * (1.0 / _G),
                            (a[3] * lx + a[4] * ly + a[5] * lz) * (1.0 / _G),
                            (a[6] * lx + a[7] * ly + a[8] * lz) * (1.0 / _G))
        self._rate2 += self._rate_c * (w2 - self._rate2)

        # the regression on the band: rates and force low-passed, the regressors from those, both high-passed
        c = self._lp_c
        lp1 = self._lp1 = [a + c * (x - a) for a, x in zip(self._lp1, (p, q, r, *force), strict=True)]
        lp2 = self._lp2 = [b + c * (a - b) for b, a in zip(self._lp2, lp1, strict=True)]
        v0, v1, v2, v3, v4, v5 = lp2
        b0, b1, b2 = self._lp_rates
        self._lp_rates = (v0, v1, v2)
        self._railed += railed
        self._count += 1
        if self._count < LEVER_REGRESS_EVERY:
            return
        self._count = 0
        railed, self._railed = self._railed, 0.0
        inputs = (*_regressors(v0, v1, v2, (v0 - b0) * inv_step, (v1 - b1) * inv_step, (v2 - b2) * inv_step),
                  v3, v4, v5)
        hc = self._hp_c
        slow = [x + hc * (i - x) for x, i in zip(self._slow, inputs, strict=True)]
        self._slow = slow
        h = [i - x for x, i in zip(slow, inputs, strict=True)]
        gate = self._rate2 * self._inv_gate_rads2
        gate *= gate
        k = self._k * learn * gate / (1.0 + gate)
        if railed or k <= 0.0:
            return
        a00, a01, a02, a10, a11, a12, a20, a21, a22, y0, y1, y2 = h
        m, b = self._normal, self._moment
        m[0] += k * (a00 * a00 + a10 * a10 + a20 * a20 - m[0])
        m[1] += k * (a01 * a01 + a11 * a11 + a21 * a21 - m[1])
        m[2] += k * (a02 * a02 + a12 * a12 + a22 * a22 - m[2])
        m[3] += k * (a00 * a01 + a10 * a11 + a20 * a21 - m[3])
        m[4] += k * (a00 * a02 + a10 * a12 + a20 * a22 - m[4])
        m[5] += k * (a01 * a02 + a11 * a12 + a21 * a22 - m[5])
        b[0] += k * (a00 * y0 + a10 * y1 + a20 * y2 - b[0])
        b[1] += k * (a01 * y0 + a11 * y1 + a21 * y2 - b[1])
        b[2] += k * (a02 * y0 + a12 * y1 + a22 * y2 - b[2])
        self.r_m = solve_ridge(m, b, LEVER_PRIOR_S4, LEVER_MAX_M)


def _regressors(p: float, q: float, r: float, dp: float, dq: float, dr: float) -> tuple[float, ...]:
    """The 3 × 3 matrix (row by row) that takes the lever to the sensor's acceleration: ω̇ × · + ω × (ω × ·)."""
    w2 = p * p + q * q + r * r
    return (p * p - w2, p * q - dr, p * r + dq,
            p * q + dr, q * q - w2, q * r - dp,
            p * r - dq, q * r + dp, r * r - w2)


def solve_ridge(m: list[float], b: list[float], ridge: float, limit: float) -> tuple[float, float, float]:
    """``(M + ridge I)⁻¹ b`` for a symmetric 3 × 3 ``M`` (upper triangle xx yy zz xy xz yz), its norm within ``limit``.

    Cramer's rule written out: numpy.linalg.solve costs ~10 µs on a 3 × 3, this ~1 µs
    (tests/test_estimators.py keeps numpy as the reference).
    """
    m00, m11, m22, m01, m02, m12 = m[0] + ridge, m[1] + ridge, m[2] + ridge, m[3], m[4], m[5]
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    inv_det = 1.0 / (m00 * c00 + m01 * c01 + m02 * c02)
    x = (c00 * b[0] + c01 * b[1] + c02 * b[2]) * inv_det
    y = (c01 * b[0] + c11 * b[1] + c12 * b[2]) * inv_det
    z = (c02 * b[0] + c12 * b[1] + c22 * b[2]) * inv_det
    norm = math.sqrt(x * x + y * y + z * z)
    if norm > limit:
        x, y, z = x * limit / norm, y * limit / norm, z * limit / norm
    return x, y, z
