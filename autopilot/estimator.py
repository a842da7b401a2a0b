"""State estimation: the measured state filtered through the nominal model before any law sees it.

The paper's laws assume the exact state. A real boat measures it with noise, and the laws amplify that
noise: the Levant differentiator (16) differentiates alpha, which holds y_e / Delta through psi_d, and the
yaw law (28) multiplies r by m33 k2; with RTK-grade noise and the paper's gains the yaw moment chatters
by several N m (README, "How real the simulated boat is"). So the laws, the differentiator and every
sign() term run on this filter's estimate, never on a raw measurement.

The filter is a Kalman filter on the nominal model (1)-(2) of ``[vessel]``, with the observer's d_hat
and the commands that acted as its input (the prediction is :class:`autopilot.predictor.Predictor`'s),
and the steady-state gain of each channel (x, y, psi, u, v, r) taken on its own:

    prediction  s- = the nominal model from the last estimate over the interval h
    correction  s  = s- + K_i (measured_i - s-_i)      (psi: the wrapped difference)

K_i is the steady-state gain of a random walk with per-step process variance q_i and measurement
variance R_i = sigma_i^2 (the ``[estimator]`` noise levels, the autopilot's own: it never reads the
vessel's ``[sensors]``): P- = q/2 + sqrt(q^2/4 + q R), K = P- / (P- + R). The process noise of the
velocities is the model's acceleration error (``accel_sigma_mps2``, ``yaw_accel_sigma_radps2``) over h;
that of the position and heading is the velocity estimate's own error plus an unmodelled drift
(``drift_sigma_mps``, ``yaw_drift_sigma_radps``: a current, a gyro bias) over h. A noise level of 0 gives
K = 1: that channel passes through unchanged, so an ideal input reaches the laws exactly as measured.

Pure: no I/O, scalar floats.
"""

from __future__ import annotations

import math

from autopilot.angles import wrap
from mission.schema import Estimator, Vessel

State = tuple[float, float, float, float, float, float]  # (x, y [m], psi [rad], u, v [m/s], r [rad/s])


def steady_state_gain(q: float, R: float) -> tuple[float, float]:
    """(K, P+) of the scalar random walk x_k+1 = x_k + w (var q), z = x + n (var R), in steady state."""
    if R <= 0.0:
        return 1.0, 0.0
    if q <= 0.0:
        return 0.0, 0.0
    p_minus = 0.5 * q + math.sqrt(0.25 * q * q + q * R)
    K = p_minus / (p_minus + R)
    return K, (1.0 - K) * p_minus


def velocity_gains(h: float, m: float, d: float, q_nu: float, q_a: float, R: float) -> tuple[float, float, float]:
    """(K_nu, K_a, P+_nu) of one velocity channel nu with its disturbance acceleration a = d_i / m_i as a
    second state, in steady state: nu_k+1 = (1 - h d/m) nu_k + h a_k + w_nu, a_k+1 = a_k + w_a, z = nu + n,
    with var w_nu = q_nu, var w_a = q_a, var n = R. The Riccati recursion, iterated to its fixed point."""
    if R <= 0.0:
        return 1.0, 0.0, 0.0
    f = 1.0 - h * d / m
    p11, p12, p22 = R, 0.0, R
    K1 = K2 = 0.0
    for _ in range(20000):
        # predict: P- = A P A' + Q, A = [[f, h], [0, 1]]
        m11 = f * f * p11 + 2.0 * f * h * p12 + h * h * p22 + q_nu
        m12 = f * p12 + h * p22
        m22 = p22 + q_a
        s = m11 + R
        K1n, K2n = m11 / s, m12 / s
        p11, p12, p22 = (1.0 - K1n) * m11, (1.0 - K1n) * m12, m22 - K2n * m12
        if abs(K1n - K1) < 1e-12 and abs(K2n - K2) < 1e-12:
            K1, K2 = K1n, K2n
            break
        K1, K2 = K1n, K2n
    return K1, K2, p11


class StateEstimator:
    """Fixed-gain Kalman correction per channel; the caller supplies the model's prediction."""

    __slots__ = ("_K", "_h", "a", "active", "cfg", "d", "m")

    def __init__(self, est: Estimator, vessel: Vessel) -> None:
        self.cfg = est
        self.m = (vessel.m11, vessel.m22, vessel.m33)
        self.d = (vessel.d11, vessel.d22, vessel.d33)
        self.active = bool(est.position_sigma_m or est.heading_sigma_rad or est.velocity_sigma_mps
                           or est.yaw_rate_sigma_radps)
        self.a = [0.0, 0.0, 0.0]  # the filter's own disturbance estimate per axis, as a force [N, N, N m]
        self._h = -1.0
        self._K: tuple[float, ...] = (1.0,) * 9

    def gains(self, h: float) -> tuple[float, ...]:
        """Nine gains for an interval of h [s] (cached while h repeats): x, y, psi, u, v, r, then the
        disturbance gains of u, v, r."""
        if h == self._h:
            return self._K
        c = self.cfg
        out_nu, out_a, P = [], [], []
        for i, (sig, acc, jerk) in enumerate((
            (c.velocity_sigma_mps, c.accel_sigma_mps2, c.jerk_sigma_mps3),
            (c.velocity_sigma_mps, c.accel_sigma_mps2, c.jerk_sigma_mps3),
            (c.yaw_rate_sigma_radps, c.yaw_accel_sigma_radps2, c.yaw_jerk_sigma_radps3),
        )):
            K_nu, K_a, P_nu = velocity_gains(h, self.m[i], self.d[i], (acc * h) ** 2, (jerk * h) ** 2, sig ** 2)
            out_nu.append(K_nu)
            out_a.append(K_a * self.m[i])  # as a force: a = d / m
            P.append(P_nu)
        K_p, _ = steady_state_gain(h * h * (P[0] + c.drift_sigma_mps ** 2), c.position_sigma_m ** 2)
        K_psi, _ = steady_state_gain(h * h * (P[2] + c.yaw_drift_sigma_radps ** 2), c.heading_sigma_rad ** 2)
        self._h, self._K = h, (K_p, K_p, K_psi, *out_nu, *out_a)
        return self._K

    def correct(self, predicted: State, measured: State, h: float) -> State:
        """The estimate at the measurement's time: the prediction corrected towards the measurement; the
        filter's disturbance estimate moves with the velocity innovations."""
        K = self.gains(h)
        innov = [m - p for p, m in zip(predicted, measured, strict=True)]
        innov[2] = wrap(innov[2])
        a = self.a
        for i in range(3):
            a[i] += K[6 + i] * innov[3 + i]
        x = [p + k * e for p, k, e in zip(predicted, K, innov, strict=False)]
        return (x[0], x[1], wrap(x[2]), x[3], x[4], x[5])
