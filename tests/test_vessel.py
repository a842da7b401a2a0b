"""The vessel model (1)-(2), its RK4 integrator, and the environment."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import sitl.vessel as vessel_module
from mission.expr import Formula
from mission.schema import Current, Disturbance, Gust, Plant, Vessel
from sitl.environment import Environment, GaussMarkovGust
from sitl.rk4 import _rhs, rk4_held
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

    class Spy(Environment):  # the times the integrator asks the disturbance for
        def time_part(self, ts: np.ndarray) -> np.ndarray:
            calls.extend(ts.tolist())
            return super().time_part(ts)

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


WILD = Plant(m11=33.5, m22=43.9, m33=3.6, d11=1.4, d22=1.7, d33=3.8, d11_q=1.0, d22_q=1.0, d33_q=0.5,
             tau_u_lag_s=0.1, tau_r_lag_s=0.05)
WILD_D = Disturbance(d_u=PAPER_D.d_u, d_v=PAPER_D.d_v, d_r=PAPER_D.d_r, current=Current(north=-0.1, east=0.2),
                     gust=Gust(sigma_u=1.0, sigma_v=0.5, sigma_r=0.2, tau_s=2.0, seed=7))


def test_the_compiled_rhs_is_the_reference_form_of_1_2() -> None:
    """The kernel's right-hand side (linear hull, no lag, no current) against derivatives(), and compiled
    against its own Python source with every extra term on."""
    hull = np.array([P.m11, P.m22, P.m33, P.d11, P.d22, P.d33, 0, 0, 0, 0, 0, 0, 0, 0, 0], dtype=float)
    s = (1.0, 2.0, 0.7, 1.9, -0.2, 0.15)
    got = _rhs(s[2], s[3], s[4], s[5], 0.0, 0.0, 10.0, -1.0, 0.5, -0.3, 0.2, hull)
    assert got[:6] == pytest.approx(derivatives(P, s, 10.0, -1.0, (0.5, -0.3, 0.2)), rel=1e-15)
    wild = np.array([WILD.m11, WILD.m22, WILD.m33, WILD.d11, WILD.d22, WILD.d33, 1.0, 1.0, 0.5, 0.1, 0.05,
                     WILD.d11, WILD.d22, -0.1, 0.2])
    args = (0.7, 1.9, -0.2, 0.15, 30.0, -2.0, 40.0, 1.0, 0.5, -0.3, 0.2, wild)
    assert _rhs(*args) == _rhs.py_func(*args)
    assert _rhs(*args)[6:] == ((40.0 - 30.0) / 0.1, (1.0 + 2.0) / 0.05)


def test_the_compiled_rk4_repeats_its_python_source_on_the_wildest_hull(monkeypatch: pytest.MonkeyPatch) -> None:
    """Quadratic damping, lags, a current and gusts, commands changing every period: the compiled kernel and
    its interpreted source give the same run (1e-12)."""

    def run() -> tuple[float, ...]:
        sim = VesselSim(WILD, Environment(WILD_D, WILD), VesselState(0, 0, 0.3, 1.5, 0.1, 0.0))
        for k in range(300):
            sim.advance(40.0 * math.sin(0.05 * k), 3.0 * math.cos(0.11 * k), 0.02)
        return (*sim.state.as_tuple(), *sim.tau_act)

    compiled = run()
    monkeypatch.setattr(vessel_module, "rk4_held", rk4_held.py_func)
    interpreted = run()
    assert compiled == pytest.approx(interpreted, rel=1e-12, abs=1e-12)
    assert all(math.isfinite(v) for v in compiled) and compiled[6] != 0.0  # the lag states moved


def test_disturbance_chunks_give_the_numbers_of_the_scalar_environment() -> None:
    """The time part evaluated for many periods at once is the scalar environment's, to the bit for these
    formulas and gusts; the current is added at the heading; a period that changes restarts the chunk."""
    env = Environment(WILD_D, WILD)
    no_current = Environment(Disturbance(d_u=PAPER_D.d_u, d_v=PAPER_D.d_v, d_r=PAPER_D.d_r, gust=WILD_D.gust), WILD)
    ts = np.linspace(0.0, 30.0, 3001)
    assert np.array_equal(no_current.time_part(ts), np.array([no_current(t, 0.0) for t in ts]))
    sim = VesselSim(WILD, env, VesselState(0, 0, 0.3, 1.5, 0.1, 0.0))
    dts = [0.02] * 40 + [0.013, 0.02, 0.011] * 5 + [0.02] * 40  # chunks grow, break, grow again
    one_at_a_time = VesselSim(WILD, env, VesselState(0, 0, 0.3, 1.5, 0.1, 0.0))
    one_at_a_time.CHUNK_TICKS = 1
    for k, dt in enumerate(dts):
        psi = sim.state.psi
        for s in (sim, one_at_a_time):
            s.advance(20.0, 0.5 * math.sin(0.2 * k), dt)
        assert sim.d_start == pytest.approx(env(sim.t - dt, psi), rel=1e-12, abs=1e-12)
    assert sim.state == one_at_a_time.state
    assert sim._grow > 8  # the chunk had grown again after the irregular periods


def test_a_formula_that_cannot_be_evaluated_is_nan_as_in_the_scalar_environment() -> None:
    env = Environment(Disturbance(d_u=Formula.parse("log(t - 1)", "t"), d_r=Formula.parse("1/(t - 2)", "t")), P)
    d = env.time_part(np.array([0.5, 1.5, 2.0, 3.0]))
    assert np.isnan(d[0]).all() and np.isnan(d[2]).all()  # log of a negative; 1/0
    assert d[1] == pytest.approx(env(1.5, 0.0)) and d[3] == pytest.approx(env(3.0, 0.0))
    assert all(math.isnan(v) for v in env(0.5, 0.0))
