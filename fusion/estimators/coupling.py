"""The thrust coupling measured where the gyro is good, and how much of it the tilt correction takes out.

A rotorcraft accelerates by tilting its thrust: a share ``κ`` of the tilt's ``tan · g`` shows as
horizontal acceleration, so the accelerometer shows the tilt at only ``1 − κ`` of its size and a
correction onto it settles on ``(1 − κ)`` × the tilt. The accelerometer alone cannot tell ``κ`` from
the estimate's own error that follows the tilt (the regression in
:meth:`fusion.estimators.helicopter.Helicopter._regress_coupling` reads both; it only shrinks the gain).
The gyro can: over :data:`COUPLING_BAND_HZ` its integrated tilt is good to a fraction of a degree,
whatever the bias. So ``κ`` is regressed there, the force and the tilt both taken in the gyro's own
frame (the estimate's, less every correction made since the start): in the estimate's frame the
correction, once it takes ``κ`` out, would make the very correlation it measures.

Taking ``κ · tan(tilt)`` out of the horizontal force (g) and dividing by ``1 − κ`` makes the tilt
measurement unbiased, but multiplies the force's other accelerations by ``1 / (1 − κ)``. The share
``λ`` of ``κ`` taken out is the one that minimises the measurement's error variance,
``λ = 1 − V_n / (κ (1 − κ) V_t)`` (docs/estimator.md, "Thrust coupling"), with ``V_t`` the tilt's
variance and ``V_n`` the force's left after taking ``κ · tan(tilt)`` out, both below
:data:`COUPLING_SLOW_HZ`, where the tilt correction acts; and it shrinks by ``κ² / (κ² + σ_κ²)``,
``σ_κ`` the regression's standard error (:data:`COUPLING_DOF`), so that a hand's chance correlations
are not taken out.
"""

from __future__ import annotations

import math

from fusion.frames import RAD_PER_DEG as _RAD

COUPLING_BAND_HZ = (0.2, 2.0)   # the regression's band (1st-order high-pass, two 1st-order low-passes): above, rotor
                                # vibration; below, the gyro's bias integrated
COUPLING_SLOW_HZ = 0.2          # V_t and V_n through two 1st-order low-passes at this corner …
COUPLING_WINDOW_S = 10.0        # … and every mean and variance over this long
COUPLING_DOF = 10.0             # the band's independent samples per window, for κ's standard error
COUPLING_START_S = 3.0          # nothing regressed before this (the first levelling's corrections are in-band)
COUPLING_RAMP_S = 5.0           # the share taken out grows from 0 at the start to all of it at this time
COUPLING_MAX = 0.7              # κ stays within this (1 / (1 − κ) multiplies the force's other accelerations)
_TILT_EPS_RAD2 = _RAD * _RAD    # (1°)²: no band-limited tilt, no regression


class CouplingCompensation:
    """``share`` (λκ): the share of the tan-tilt vector (times ``|f|``) to take out of the NED horizontal force.

    Stepped by the caller every few samples, before a still period, on the mean NED force since the last
    step, the estimate's body z axis in NED and the NED tilt corrections made since the last step.
    """

    def __init__(self) -> None:
        self.share = 0.0                # λκ (0 where nothing is taken out)
        self.taken = 0.0                # λ
        self.coupling = 0.0             # κ, from the band
        self._correction = [0.0, 0.0]   # every correction since the start, as a change of tan-tilt N, E
        self._band = [0.0] * 12         # gyro-frame force N, E and tilt N, E: two low-pass stages, the high-pass's
        self._slow = [0.0] * 8          # estimate-frame force N, E and tilt N, E: two COUPLING_SLOW_HZ stages
        self._mean = [0.0] * 4          # … and their means
        self._stats = [0.0] * 6         # band: covariance, tilt and force variance; slow: the same …
        self._weight = 0.0              # … and the share of a window they have seen (1 − e^(−t / window))
        self._step_s = 0.0

    def _design(self, step_s: float) -> None:
        self._step_s = step_s
        self._lp_c = 1.0 - math.exp(-2.0 * math.pi * COUPLING_BAND_HZ[1] * step_s)
        self._hp_c = 1.0 - math.exp(-2.0 * math.pi * COUPLING_BAND_HZ[0] * step_s)
        self._slow_c = 1.0 - math.exp(-2.0 * math.pi * COUPLING_SLOW_HZ * step_s)
        self._avg_c = step_s / (COUPLING_WINDOW_S + step_s)

    def step(self, step_s: float, force_g: tuple[float, float], body_z: tuple[float, float, float],
             turn: tuple[float, float], regress: bool, t_s: float) -> None:
        """One step: ``force_g`` (N, E), ``body_z`` (its NED components, the z one > 0), ``turn`` (the NED
        corrections about N, E since the last step, rad), and whether its data may be ``regress``-ed."""
        if step_s != self._step_s:
            self._design(step_s)
        zn, ze, zd = body_z
        tn, te = -zn / zd, -ze / zd
        # a correction e (about N, E) turns the body z axis by e × z: the tan-tilt by this much
        ex, ey = turn
        dz = ex * ze - ey * zn
        cor = self._correction
        cor[0] -= (ey * zd + tn * dz) / zd
        cor[1] += (ex * zd - te * dz) / zd
        fn, fe = force_g
        lc, hc = self._lp_c, self._hp_c
        band = self._band
        out = []
        for i, x in enumerate((fn - cor[0], fe - cor[1], tn - cor[0], te - cor[1])):
            j = 3 * i
            band[j] += lc * (x - band[j])
            band[j + 1] += lc * (band[j] - band[j + 1])
            band[j + 2] += hc * (band[j + 1] - band[j + 2])
            out.append(band[j + 1] - band[j + 2])
        sc = self._slow_c
        slow, mean = self._slow, self._mean
        for i, x in enumerate((fn, fe, tn, te)):
            j = 2 * i
            slow[j] += sc * (x - slow[j])
            slow[j + 1] += sc * (slow[j] - slow[j + 1])
        if not regress or t_s < COUPLING_START_S:
            return
        c = self._avg_c
        dev = []
        for i in range(4):
            mean[i] += c * (slow[2 * i + 1] - mean[i])
            dev.append(slow[2 * i + 1] - mean[i])
        st = self._stats
        st[0] += c * (out[0] * out[2] + out[1] * out[3] - st[0])
        st[1] += c * (out[2] * out[2] + out[3] * out[3] - st[1])
        st[2] += c * (out[0] * out[0] + out[1] * out[1] - st[2])
        st[3] += c * (dev[0] * dev[2] + dev[1] * dev[3] - st[3])
        st[4] += c * (dev[2] * dev[2] + dev[3] * dev[3] - st[4])
        st[5] += c * (dev[0] * dev[0] + dev[1] * dev[1] - st[5])
        self._weight += c * (1.0 - self._weight)
        band_var = st[1] + _TILT_EPS_RAD2
        kappa = st[0] / band_var
        kappa = 0.0 if kappa < 0.0 else COUPLING_MAX if kappa > COUPLING_MAX else kappa
        self.coupling = kappa
        if kappa == 0.0:
            self.share = self.taken = 0.0
            return
        cov, tilt_var, force_var = st[3], st[4], st[5]
        left = force_var - 2.0 * kappa * cov + kappa * kappa * tilt_var
        taken = 1.0 - left / (kappa * (1.0 - kappa) * tilt_var) if tilt_var > 0.0 else 0.0
        if taken <= 0.0:
            self.share = self.taken = 0.0
            return
        kappa_var = (st[2] - st[0] * st[0] / band_var) / (COUPLING_DOF * self._weight * band_var)
        taken *= kappa * kappa / (kappa * kappa + kappa_var)
        if t_s < COUPLING_RAMP_S:
            taken *= t_s / COUPLING_RAMP_S
        self.taken = taken
        self.share = taken * kappa
