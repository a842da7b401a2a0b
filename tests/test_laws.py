"""Heading (20)-(28) and surge (36)-(40) laws: hand-derived values, compensators, anti-windup."""

from __future__ import annotations

import math

import pytest

from autopilot.baselines import DSCHeading, PIDHeading, PISurge
from autopilot.heading import FiniteTimeHeading
from autopilot.surge import ITSMSurge

M = (25.8, 33.8, 2.76)
D33 = 1.9
GAINS = dict(k1=0.05, k2=120.0, s1=0.5, s2=1.0, gamma=0.8, rho1=10.0, rho2=10.0, l1=200.0, l2=4000.0)


def test_heading_first_tick_hand_values() -> None:
    """psi = 0.3, psi_d = 0.1, psi_d_dot = 0.05, r = 0.2, u = 2, v = 0.1, d_hat_r = 0.5, h = 0.02."""
    law = FiniteTimeHeading(M, D33, **GAINS)
    tau_r, z1, z2, alpha, beta1, beta1_dot = law.step(0.3, 0.2, 0.1, 0.05, 2.0, 0.1, 0.5, 0.02)
    assert z1 == pytest.approx(0.2)
    # (22): alpha = -0.05*0.2 + 0.05 - 0.5*0.2**0.8; 0.2**0.8 = 0.275946
    assert alpha == pytest.approx(-0.01 + 0.05 - 0.5 * 0.2759459, abs=1e-6)
    # first tick: the filter starts on its input, beta1 = alpha, beta1_dot = 0
    assert (beta1, beta1_dot) == (alpha, 0.0)
    assert z2 == pytest.approx(0.2 - alpha)
    # (28) with the pole-matched k2: (1 - exp(-2.4)) / 0.02 = 45.46410
    k2 = 45.46410
    expected = (
        -(25.8 - 33.8) * 2.0 * 0.1  # -(m11 - m22) u v = +1.6
        + 1.9 * 0.2  # + d33 r
        - 0.5  # - d_hat_r
        - 2.76 * 0.2  # - m33 z1
        - 2.76 * k2 * z2  # - m33 k2 z2
        - 2.76 * 1.0 * z2**0.8  # - m33 s2 sig^gamma(varpi2), varpi2 = z2 > 0
    )
    assert tau_r == pytest.approx(expected, rel=1e-5)


def test_heading_wraps_the_error_across_north() -> None:
    law = FiniteTimeHeading(M, D33, **GAINS)
    _, z1, *_ = law.step(math.radians(359.0), 0.0, math.radians(1.0), 0.0, 2.0, 0.0, 0.0, 0.02)
    assert z1 == pytest.approx(math.radians(-2.0))


def test_implicit_compensators_stay_on_zero_and_explicit_ones_chatter() -> None:
    """(23)-(24) with rho = 10: a filter error below rho keeps zeta exactly 0 implicitly."""
    imp = FiniteTimeHeading(M, D33, **GAINS, implicit=True)
    exp = FiniteTimeHeading(M, D33, **GAINS, implicit=False)
    zetas_imp, zetas_exp = [], []
    for k in range(200):
        t = k * 0.02
        psi_d = 0.5 * math.sin(0.5 * t)
        for law, out in ((imp, zetas_imp), (exp, zetas_exp)):
            law.step(0.0, 0.0, psi_d, 0.25 * math.cos(0.5 * t), 2.0, 0.0, 0.0, 0.02)
            out.append((law.zeta1, law.zeta2))
    assert all(z == (0.0, 0.0) for z in zetas_imp)
    assert max(abs(z[0]) for z in zetas_exp[100:]) > 0.05  # of order h rho1 = 0.2


def test_dsc_has_no_compensation_and_linear_terms() -> None:
    law = DSCHeading(M, D33, k1=0.05, k2=120.0, s1=0.5, s2=1.0, T_f=0.05)
    tau_r, _, z2, alpha, beta1, beta1_dot = law.step(0.3, 0.2, 0.1, 0.05, 2.0, 0.1, 0.5, 0.02)
    assert alpha == pytest.approx(-0.05 * 0.2 + 0.05 - 0.5 * 0.2)  # exponent 1
    assert (beta1, beta1_dot) == (pytest.approx(alpha), pytest.approx(0.0))
    k_in = (1 - math.exp(-121.0 * 0.02)) / 0.02
    expected = 1.6 + 1.9 * 0.2 - 0.5 - 2.76 * 0.2 - 2.76 * k_in * z2
    assert tau_r == pytest.approx(expected, rel=1e-9)


def test_surge_hand_values_and_integral() -> None:
    law = ITSMSurge(25.8, 33.8, 0.72, c=0.05, gamma1=0.8, eps1=2.5, eps2=0.01, gamma2=0.8, tau_u_max=200.0)
    # first tick: S_u = 0 by construction (z_u(0) subtracted)
    tau_u, z_u, S_u = law.step(1.8, 0.1, 0.2, 2.0, 0.0, 0.3, 0.02)
    sig_z = -(0.2**0.8)
    assert (z_u, S_u) == (pytest.approx(-0.2), 0.0)
    assert tau_u == pytest.approx(25.8 * (-0.05 * sig_z) - 33.8 * 0.1 * 0.2 + 0.72 * 1.8 - 0.3)
    assert law.integral == pytest.approx(0.02 * sig_z)
    # second tick, same speed: S_u = c * integral
    tau_u2, _, S_u2 = law.step(1.8, 0.1, 0.2, 2.0, 0.0, 0.3, 0.02)
    assert S_u2 == pytest.approx(0.05 * 0.02 * sig_z)
    sig_S = -(abs(S_u2) ** 0.8)
    assert tau_u2 == pytest.approx(
        25.8 * (-2.5 * S_u2 - 0.01 * sig_S - 0.05 * sig_z) - 33.8 * 0.02 + 0.72 * 1.8 - 0.3
    )


def _surge_from(u: float, law: ITSMSurge, seconds: float, h: float = 0.02) -> float:
    """The paper hull's surge, m11 u_dot = tau_u - d11 u, under law toward u_d = 2 m/s: u after seconds."""
    for _ in range(round(seconds / h)):
        tau_u, _, _ = law.step(u, 0.0, 0.0, 2.0, 0.0, 0.0, h)
        u += h * (tau_u - 0.72 * u) / 25.8
    return u


def test_surge_reach_closes_a_resumes_speed_error_by_the_reaching_law() -> None:
    """A resume (reach(): z_u(0) = 0) gets the slowed boat back to u_d in seconds; the paper's z_u(0) keeps S_u on
    the surface, where the error closes at rate c: still 0.9 of 1.5 m/s after 10 s."""
    gains = dict(c=0.05, gamma1=0.8, eps1=2.5, eps2=0.01, gamma2=0.8, tau_u_max=200.0)
    paper = ITSMSurge(25.8, 33.8, 0.72, **gains)
    resumed = ITSMSurge(25.8, 33.8, 0.72, **gains)
    resumed.reach()
    assert abs(_surge_from(0.5, resumed, 5.0) - 2.0) < 0.05
    assert abs(_surge_from(0.5, paper, 10.0) - 2.0) > 0.5


def test_surge_anti_windup_freezes_the_integral_while_saturated() -> None:
    law = ITSMSurge(25.8, 33.8, 0.72, c=0.05, gamma1=0.8, eps1=2.5, eps2=0.01, gamma2=0.8, tau_u_max=5.0)
    law.step(2.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.02)  # start at z_u = 0
    # far too slow: tau_u wants to be large and positive, the integrand sig(z_u) is negative
    for _ in range(100):
        tau_u, _, _ = law.step(0.5, 0.0, 0.0, 2.0, 0.0, 0.0, 0.02)
        assert tau_u == 5.0
    assert law.integral == 0.0
    # back in range, it integrates again
    tau_u, _, _ = law.step(2.02, 0.0, 0.0, 2.0, 0.0, 0.0, 0.02)
    assert abs(tau_u) < 5.0
    assert law.integral != 0.0


def test_pid_and_pi_anti_windup() -> None:
    pid = PIDHeading(Kp=800.0, Ki=40.0, Kd=100.0, tau_r_max=10.0)
    for _ in range(50):
        pid.step(0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 0.02)  # e = 1 rad: saturated
    assert pid.integral == 0.0
    tau_r, *_ = pid.step(0.0, 0.1, 0.001, 0.0, 2.0, 0.0, 0.0, 0.02)
    assert tau_r == pytest.approx(800.0 * 0.001 - 100.0 * 0.1)
    pi = PISurge(Kp=300.0, Ki=50.0, tau_u_max=10.0)
    for _ in range(50):
        assert pi.step(0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.02)[0] == 10.0
    assert pi.integral == 0.0
