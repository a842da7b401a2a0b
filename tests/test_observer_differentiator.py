"""Observer (8)-(10) and Levant differentiator (16): finite-time recovery, implicit vs explicit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.differentiator import LevantDifferentiator
from autopilot.observer import DisturbanceObserver
from mission.expr import Formula
from mission.schema import Disturbance, Vessel
from sitl.environment import Environment
from sitl.vessel import VesselSim, VesselState

P = Vessel()
PAPER_D = Disturbance(
    d_u=Formula.parse("2*sin(0.5*t + 0.3*pi)", "t"),
    d_v=Formula.parse("2*cos(0.5*t + 0.1*pi)", "t"),
    d_r=Formula.parse("2*cos(0.5*t + 0.2*pi)", "t"),
)


def run_observer(rate_hz: float, implicit: bool, duration: float = 12.0) -> tuple[np.ndarray, np.ndarray]:
    """The observer on a vessel driven open-loop by smooth commands; returns (t, |d - d_hat|)."""
    sim = VesselSim(P, Environment(PAPER_D, P), VesselState(0, 0, 0, 2.0, 0, 0))
    obs = DisturbanceObserver((P.m11, P.m22, P.m33), (P.d11, P.d22, P.d33), 20.0, 6.0, implicit)
    h = 1.0 / rate_hz
    tau = (0.0, 0.0)
    ts, errs = [], []
    for k in range(round(duration * rate_hz)):
        t = k * h
        s = sim.state
        d_hat = obs.step(s.u, s.v, s.r, tau[0], tau[1], h)
        d = sim.disturbance()
        ts.append(t)
        errs.append([abs(d[i] - d_hat[i]) for i in range(3)])
        tau = (1.44 + 3.0 * math.sin(0.3 * t), 0.8 * math.sin(0.7 * t))
        sim.advance(*tau, h)
    return np.array(ts), np.array(errs)


@pytest.mark.parametrize("rate_hz", [50.0, 100.0])
def test_observer_recovers_the_disturbance_in_finite_time(rate_hz: float) -> None:
    t, err = run_observer(rate_hz, implicit=True)
    inside = np.all(err < 0.1, axis=1)
    # t_conv_d: from some time on, inside the 0.1 N band for good; within 3 s
    first_for_good = t[np.flatnonzero(~inside)[-1] + 1]
    assert first_for_good <= 3.0
    # and accurate afterwards: the error is O(h), not O(1)
    late = t > 6.0
    assert np.sqrt(np.mean(err[late] ** 2)) < 0.2 / rate_hz * 10


def test_explicit_observer_is_much_worse_at_50hz() -> None:
    _, err_imp = run_observer(50.0, implicit=True)
    _, err_exp = run_observer(50.0, implicit=False)
    late = slice(len(err_imp) // 2, None)
    rms_imp = np.sqrt(np.mean(err_imp[late] ** 2))
    rms_exp = np.sqrt(np.mean(err_exp[late] ** 2))
    assert rms_exp > 20 * rms_imp  # measured ratio is far larger; docs/design.md §3


def _undisturbed_residual(rate_hz: float) -> float:
    obs = DisturbanceObserver((P.m11, P.m22, P.m33), (P.d11, P.d22, P.d33), 20.0, 6.0)
    sim = VesselSim(P, Environment(Disturbance(), P), VesselState(0, 0, 0, 2.0, 0.1, 0.05))
    tau = (1.0, 0.2)
    h = 1.0 / rate_hz
    for _ in range(round(4.0 * rate_hz)):
        s = sim.state
        d_hat = obs.step(s.u, s.v, s.r, *tau, h)
        sim.advance(*tau, h)
    return max(abs(x) for x in d_hat)


def test_observer_with_no_disturbance_reports_only_its_integration_error() -> None:
    """With d = 0 the estimate is the trapezoid-rule error of integrating f(nu): small, O(h)."""
    r50, r100 = _undisturbed_residual(50.0), _undisturbed_residual(100.0)
    assert r50 < 0.02
    assert r100 < 0.6 * r50


def run_differentiator(rate_hz: float, implicit: bool, duration: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    diff = LevantDifferentiator(200.0, 4000.0, implicit)
    h = 1.0 / rate_hz
    ts, errs = [], []
    for k in range(round(duration * rate_hz)):
        t = k * h
        beta1, beta1_dot = diff.step(math.sin(2 * t) + 0.5, h)
        ts.append(t)
        errs.append((beta1 - (math.sin(2 * t) + 0.5), beta1_dot - 2 * math.cos(2 * t)))
    return np.array(ts), np.array(errs)


@pytest.mark.parametrize("rate_hz", [50.0, 100.0, 200.0])
def test_differentiator_recovers_the_derivative(rate_hz: float) -> None:
    t, err = run_differentiator(rate_hz, implicit=True)
    late = t > 1.0
    # the output tracks the signal, and its slope the signal's derivative (amplitude 2)
    assert np.max(np.abs(err[late, 0])) < 0.01
    assert np.max(np.abs(err[late, 1])) < 0.05 * 200.0 / rate_hz


def test_explicit_differentiator_chatters_where_implicit_does_not() -> None:
    _, err_imp = run_differentiator(1000.0, implicit=True)
    _, err_exp = run_differentiator(1000.0, implicit=False)
    late = slice(len(err_imp) // 2, None)
    assert np.max(np.abs(err_imp[late, 1])) < 0.05
    assert np.max(np.abs(err_exp[late, 1])) > 10 * np.max(np.abs(err_imp[late, 1]))
