"""LOS guidance (4), (12), (13): hand values, the Lyapunov property (15), psi_d_dot."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.guidance import LOSGuidance
from mission.paths import FormulaPath

PAPER = FormulaPath.from_text("10*sin(0.1*theta) + theta", "theta")
NORTH_LINE = FormulaPath.from_text("theta", "0")


def test_straight_line_hand_values() -> None:
    # path: the north axis; boat 5 m east of it at theta = 0, 3 m ahead, heading north
    g = LOSGuidance(NORTH_LINE.eval, Delta=10.0, k0=1.0, theta0=0.0)
    psi_d, psi_d_dot, x_e, y_e, psi_F, theta, u_tar = g.step(3.0, 5.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.1)
    assert (x_e, y_e, psi_F, theta) == (3.0, 5.0, 0.0, 0.0)
    assert psi_d == pytest.approx(-math.atan(0.5))  # (12) with beta = 0
    assert u_tar == pytest.approx(1.0 * 3.0 + 2.0)  # (13): k0 x_e + U cos(0)
    assert g.theta == pytest.approx(0.1 * 5.0)  # theta_dot = u_tar / |p'| = 5
    # psi_d_dot: only y_e moves (y_e_dot = 0 here: heading along the path, no sway)
    assert psi_d_dot == pytest.approx(0.0)


def test_sideslip_enters_through_tan_beta() -> None:
    g = LOSGuidance(NORTH_LINE.eval, Delta=10.0, k0=1.0, theta0=0.0)
    psi_d, *_ = g.step(0.0, 0.0, 0.0, 2.0, 0.5, 0.0, 0.0, 0.1)
    assert psi_d == pytest.approx(-math.atan(0.25))  # tan(beta) = v/u = 0.25


def _lyapunov_rate(path: FormulaPath, theta: float, x: float, y: float, psi: float, u: float, v: float, k0: float, Delta: float) -> tuple[float, float, float, float]:
    """V_dot of (15) computed from the geometry (not from the paper's formula)."""
    g = LOSGuidance(path.eval, Delta=Delta, k0=k0, theta0=theta)
    xd, yd, dx, dy, _, _ = path.eval(theta)
    _, _, x_e, y_e, _, _, u_tar = g.step(x, y, psi, u, v, 0.0, 0.0, 1e-3)
    speed = math.hypot(dx, dy)
    theta_dot = u_tar / speed
    xdot = u * math.cos(psi) - v * math.sin(psi)
    ydot = u * math.sin(psi) + v * math.cos(psi)
    # V = |R(-psi_F)(p - p_d)|^2 / 2 = |p - p_d|^2 / 2, so V_dot = (p - p_d) . (p_dot - p' theta_dot)
    vdot = (x - xd) * (xdot - dx * theta_dot) + (y - yd) * (ydot - dy * theta_dot)
    return vdot, x_e, y_e, u


@settings(max_examples=300, deadline=None)
@given(
    theta=st.floats(0.0, 300.0),
    off_n=st.floats(-40.0, 40.0),
    off_e=st.floats(-40.0, 40.0),
    u=st.floats(0.2, 4.0),
    v=st.floats(-2.0, 2.0),
    k0=st.floats(0.1, 3.0),
    Delta=st.floats(1.0, 30.0),
)
def test_los_lyapunov_rate_is_non_positive_on_the_desired_heading(
    theta: float, off_n: float, off_e: float, u: float, v: float, k0: float, Delta: float
) -> None:
    """Theorem 4.1: with psi = psi_d from (12) and u_tar from (13),
    V_dot = -k0 x_e^2 - u y_e^2 / sqrt(Delta^2 + (y_e + Delta tan beta)^2) <= 0."""
    x, y = PAPER.point(theta)
    x, y = x + off_n, y + off_e
    g = LOSGuidance(PAPER.eval, Delta=Delta, k0=k0, theta0=theta)
    psi_d, *_ = g.step(x, y, 0.0, u, v, 0.0, 0.0, 1e-3)
    vdot, x_e, y_e, _ = _lyapunov_rate(PAPER, theta, x, y, psi_d, u, v, k0, Delta)
    paper = -k0 * x_e**2 - u * y_e**2 / math.sqrt(Delta**2 + (y_e + Delta * v / u) ** 2)
    assert vdot <= 1e-9 * (1.0 + x_e**2 + y_e**2)
    assert vdot == pytest.approx(paper, rel=1e-7, abs=1e-9)


def _trajectory(t: float) -> tuple[float, float, float, float, float, float, float]:
    """A smooth pose near the paper's path with exact body velocities and accelerations.

    x, y, psi are analytic; u, v follow from (1) and u_dot, v_dot from
    differentiating u = c x_dot + s y_dot, v = -s x_dot + c y_dot.
    Returns (x, y, psi, u, v, u_dot, v_dot).
    """
    x, y = 40.0 + 2.0 * t + 0.5 * math.sin(t), 35.0 + 1.5 * t + 0.3 * math.cos(2 * t)
    xd, yd = 2.0 + 0.5 * math.cos(t), 1.5 - 0.6 * math.sin(2 * t)
    xdd, ydd = -0.5 * math.sin(t), -1.2 * math.cos(2 * t)
    psi, r = 0.6 + 0.2 * math.sin(t), 0.2 * math.cos(t)
    c, s = math.cos(psi), math.sin(psi)
    u, v = c * xd + s * yd, -s * xd + c * yd
    return x, y, psi, u, v, c * xdd + s * ydd + r * v, -s * xdd + c * ydd - r * u


def test_psi_d_dot_matches_numerical_derivative_along_the_model() -> None:
    """psi_d_dot (12) differentiated analytically against a central difference of psi_d(t)."""
    t0, theta0, h = 0.4, 41.0, 1e-6
    x, y, psi, u, v, u_dot, v_dot = _trajectory(t0)
    g = LOSGuidance(PAPER.eval, Delta=10.0, k0=1.0, theta0=theta0)
    _, psi_d_dot, *_ = g.step(x, y, psi, u, v, u_dot, v_dot, h)
    theta_dot = (g.theta - theta0) / h

    def psi_d(t: float) -> float:
        xs, ys, ps, us, vs, _, _ = _trajectory(t)
        theta = theta0 + theta_dot * (t - t0)  # O(dt^2) error cancels in a central difference
        return LOSGuidance(PAPER.eval, Delta=10.0, k0=1.0, theta0=theta).step(xs, ys, ps, us, vs, 0, 0, 0)[0]

    dt = 1e-4
    numeric = (psi_d(t0 + dt) - psi_d(t0 - dt)) / (2 * dt)
    assert abs(numeric) > 1e-2  # not trivially 0 = 0
    assert psi_d_dot == pytest.approx(numeric, rel=1e-5)
