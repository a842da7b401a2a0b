"""The vessel model (1)-(2), its RK4 integrator, and the environment."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mission.expr import Formula
from mission.schema import Current, Disturbance, Gust, Vessel
from sitl.environment import Environment, GaussMarkovGust
from sitl.vessel import VesselSim, VesselState, derivatives

P = Vessel()
PAPER_D = Disturbance(
    d_u=Formula.parse("2*sin(0.5*t + 0.3*pi)", "t"),
    d_v=Formula.parse("2*cos(0.5*t + 0.1*pi)", "t"),
    d_r=Formula.parse("2*cos(0.5*t + 0.2*pi)", "t"),
)


def test_derivatives_hand_values() -> None:
    # psi = 90 deg (east), u = 2, v = 1, r = 0.5, tau = (10, 1), d = (1, 2, 3)
    dx, dy, dpsi, du, dv, dr = derivatives(P, (0, 0, math.pi / 2, 2.0, 1.0, 0.5), 10.0, 1.0, (1.0, 2.0, 3.0))
    assert (dx, dy, dpsi) == (pytest.approx(-1.0), pytest.approx(2.0), 0.5)
    assert du == pytest.approx((33.8 * 1.0 * 0.5 - 0.72 * 2.0 + 10.0 + 1.0) / 25.8)
    assert dv == pytest.approx((-25.8 * 2.0 * 0.5 - 0.86 * 1.0 + 2.0) / 33.8)
    assert dr == pytest.approx(((25.8 - 33.8) * 2.0 * 1.0 - 1.9 * 0.5 + 1.0 + 3.0) / 2.76)


def test_rk4_matches_a_tight_reference_solution() -> None:
    env = Environment(PAPER_D, P)
    start = (0.0, 0.0, 0.3, 2.0, 0.2, 0.1)
    sim = VesselSim(P, env, VesselState(*start))

    def tau(t: float) -> tuple[float, float]:
        k = math.floor(t / 0.02 + 1e-9)  # zero-order hold at 50 Hz
        tk = k * 0.02
        return 1.44 + 2.0 * math.sin(0.4 * tk), 0.5 * math.cos(0.9 * tk)

    for k in range(250):
        sim.advance(*tau(k * 0.02), 0.02)
    ref = np.array(start)
    for k in range(250):  # integrate the held interval exactly, one at a time
        tu, tr = tau(k * 0.02)
        sol = solve_ivp(
            lambda t, s, tu=tu, tr=tr: derivatives(P, tuple(s), tu, tr, env(t, s[2])),
            (k * 0.02, (k + 1) * 0.02), ref, rtol=1e-11, atol=1e-12, method="DOP853",
        )
        ref = sol.y[:, -1]
    assert np.allclose(sim.state.as_tuple(), ref, atol=1e-8)
    assert sim.t == pytest.approx(5.0)


def test_substep_never_exceeds_2ms() -> None:
    calls: list[float] = []

    class Spy(Environment):
        def __call__(self, t: float, psi: float) -> tuple[float, float, float]:
            calls.append(t)
            return (0.0, 0.0, 0.0)

    sim = VesselSim(P, Spy(Disturbance(), P), VesselState(0, 0, 0, 2, 0, 0))
    sim.advance(0.0, 0.0, 0.05)  # 20 Hz: 25 sub-steps of 2 ms
    steps = sorted(set(round(t, 12) for t in calls))
    assert max(np.diff(steps)) <= 0.001 + 1e-12  # midpoints: half a 2 ms sub-step apart
    assert steps[-1] == pytest.approx(0.05)
    with pytest.raises(ValueError, match="max_substep_s"):
        VesselSim(P, Spy(Disturbance(), P), VesselState(0, 0, 0, 2, 0, 0), max_substep_s=0.01)


def test_actuator_limits_are_physical() -> None:
    sim = VesselSim(P, Environment(Disturbance(), P), VesselState(0, 0, 0, 2, 0, 0))
    sim.advance(1e6, -1e6, 0.02)
    assert sim.tau_applied == (P.tau_u_max, -P.tau_r_max)


def test_runs_repeat_exactly() -> None:
    d = Disturbance(gust=Gust(sigma_u=1.0, sigma_v=0.5, sigma_r=0.2, tau_s=2.0, seed=7))
    states = []
    for _ in range(2):
        sim = VesselSim(P, Environment(d, P), VesselState(0, 0, 0, 2, 0, 0))
        for k in range(100):
            sim.advance(1.44, 0.1 * math.sin(k * 0.1), 0.01)
        states.append(sim.state.as_tuple())
    assert states[0] == states[1]


def test_gust_statistics_and_seed() -> None:
    g = GaussMarkovGust((2.0, 1.0, 0.5), tau_s=1.0, seed=3)
    samples = np.array([g(k * 0.05) for k in range(40000)])  # 2000 s
    assert samples.std(axis=0) == pytest.approx([2.0, 1.0, 0.5], rel=0.15)
    # correlation at lag tau_s is exp(-1)
    lag = 20
    x = samples[:, 0]
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)
    assert GaussMarkovGust((1, 1, 1), 1.0, seed=3)(12.34) == GaussMarkovGust((1, 1, 1), 1.0, seed=3)(12.34)
    assert GaussMarkovGust((1, 1, 1), 1.0, seed=3)(12.34) != GaussMarkovGust((1, 1, 1), 1.0, seed=4)(12.34)


def test_constant_current_carries_a_drifting_boat() -> None:
    d = Disturbance(current=Current(north=0.0, east=0.5))
    sim = VesselSim(P, Environment(d, P), VesselState(0, 0, 0, 0.001, 0, 0))
    for _ in range(4000):  # 400 s: several sway time constants (m22 / d22 = 39 s)
        sim.advance(0.0, 0.0, 0.1)
    s = sim.state
    east_speed = s.u * math.sin(s.psi) + s.v * math.cos(s.psi)
    assert east_speed == pytest.approx(0.5, abs=0.01)
