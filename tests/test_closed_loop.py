"""The paper's scenario, closed loop in one process: tracking targets, baselines, discretization.

These assert tracking behaviour (metrics), never time.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from autopilot.controller import PathFollowingController
from mission.load import load, loads
from tools.sim import DivergedError, simulate

PAPER = Path(__file__).resolve().parent.parent / "mission" / "examples" / "paper.toml"


@pytest.fixture(scope="module")
def paper():
    return load(PAPER)


@pytest.fixture(scope="module")
def ft_runs(paper):
    return {rate: simulate(paper, rate_hz=rate).metrics() for rate in (50.0, 100.0)}


@pytest.mark.slow
@pytest.mark.parametrize("rate", [50.0, 100.0])
def test_paper_scenario_converges(ft_runs, rate: float) -> None:
    m = ft_runs[rate]
    assert m["t_conv_ye"] is not None and m["t_conv_ye"] <= 40.0
    assert m["rms_ye"] <= 0.002
    for axis in "uvr":
        assert m[f"rms_d_err_{axis}"] <= 0.02
    assert m["t_conv_d"] is not None and m["t_conv_d"] <= 3.0
    assert m["chatter_tau_r"] <= 0.1
    assert m["steps"] == round(160.0 * rate)


@pytest.mark.slow
def test_actuator_limits_do_not_bind_on_the_paper_scenario(paper, ft_runs) -> None:
    for m in ft_runs.values():
        assert m["peak_tau_u"] < paper.vessel.tau_u_max
        assert m["peak_tau_r"] < paper.vessel.tau_r_max


@pytest.mark.slow
def test_ft_tracks_at_least_ten_times_better_than_dsc(paper, ft_runs) -> None:
    dsc = simulate(paper, rate_hz=50.0, kind="dsc").metrics()
    assert dsc["rms_ye"] >= 10.0 * ft_runs[50.0]["rms_ye"]
    assert dsc["t_conv_ye"] is not None  # the baseline works, it is just less precise


@pytest.mark.slow
def test_pid_baseline_stays_bounded(paper) -> None:
    m = simulate(paper, rate_hz=50.0, kind="pid").metrics()
    assert m["rms_ye"] < 1.0


@pytest.mark.slow
@pytest.mark.parametrize("rate", [50.0, 100.0])
def test_explicit_euler_fails_where_implicit_works(paper, ft_runs, rate: float) -> None:
    """docs/design.md §3: forward Euler of the sign()-based blocks diverges at 50 and 100 Hz."""
    with pytest.raises(DivergedError):
        simulate(paper, rate_hz=rate, discretization="explicit")
    assert ft_runs[rate]["rms_ye"] <= 0.002


def _yaw_loop(rate_hz: float, printed_gain: bool) -> list[float]:
    """The heading law (28) on the bare yaw dynamics m33 r_dot = -d33 r + tau_r, psi_d fixed.

    Sway is frozen (u = 2, v = 0), so psi_d_dot = 0 and nothing softens the
    inner loop: z2_{k+1} ~ (1 - k2 h) z2_k with the printed gain.
    Returns |z2| per tick.
    """
    from autopilot import heading

    class Printed(heading.FiniteTimeHeading):
        __slots__ = ()

        def k2_effective(self, h: float) -> float:
            return self.k2

    cls = Printed if printed_gain else heading.FiniteTimeHeading
    law = cls(
        (25.8, 33.8, 2.76), 1.9, k1=0.05, k2=120.0, s1=0.5, s2=1.0, gamma=0.8, rho1=10.0, rho2=10.0,
        l1=200.0, l2=4000.0,
    )
    h = 1.0 / rate_hz
    psi, r, out = 0.0, 0.0, []
    for _ in range(round(2.0 * rate_hz)):
        tau_r, _, z2, *_ = law.step(psi, r, 0.2, 0.0, 2.0, 0.0, 0.0, h)
        out.append(abs(z2))
        if not abs(z2) < 1e6:
            break
        # exact zero-order-hold step of m33 r_dot = -d33 r + tau_r
        a = 1.9 / 2.76
        r_next = r * math.exp(-a * h) + tau_r / 1.9 * (1.0 - math.exp(-a * h))
        psi += tau_r / 1.9 * h + (r - tau_r / 1.9) * (1.0 - math.exp(-a * h)) / a
        r = r_next
    return out


def test_printed_k2_is_unstable_at_50hz_and_the_pole_matched_one_is_not() -> None:
    """k2 h = 2.4 at 50 Hz: the printed inner-loop gain diverges on the bare yaw loop (docs/design.md §3)."""
    printed = _yaw_loop(50.0, printed_gain=True)
    matched = _yaw_loop(50.0, printed_gain=False)
    assert printed[-1] > 1e3 * printed[1]
    assert matched[-1] < 1e-3 and max(matched[5:]) < max(matched[:5])
    # at 200 Hz (k2 h = 0.6) the printed gain is stable too: the issue is sampling, not the law
    assert _yaw_loop(200.0, printed_gain=True)[-1] < 1e-3


def test_end_of_path_stops_the_run(paper) -> None:
    short = dataclasses.replace(paper, path=dataclasses.replace(paper.path, theta_max=20.0))
    result = simulate(short, rate_hz=50.0)
    assert result.ended_by == "end of path"
    assert result.rows[-1][0] < 160.0


def test_divergence_is_reported_not_crashed() -> None:
    text = PAPER.read_text().replace("tau_u_max = 200.0", "tau_u_max = 0.5")
    with pytest.raises(DivergedError, match="u="):
        simulate(loads(text, "weak.toml"), rate_hz=50.0, duration_s=60.0)


def test_repeated_or_reordered_timestamps_do_not_step_the_laws(paper) -> None:
    c = PathFollowingController(paper, rate_hz=50.0)
    first = c.step(0.0, 0.0, 25.0, 0.0, 2.0, 0.0, 0.0)
    second = c.step(0.02, 0.04, 25.0, -0.01, 2.0, 0.01, -0.1)
    theta = c.theta
    assert c.step(0.02, 5.0, 5.0, 1.0, 1.0, 1.0, 1.0) == second  # duplicate
    assert c.step(0.01, 5.0, 5.0, 1.0, 1.0, 1.0, 1.0) == second  # older
    assert c.theta == theta
    assert first != second


def test_a_long_gap_restarts_the_observer_not_the_boat(paper) -> None:
    c = PathFollowingController(paper, rate_hz=50.0)
    for k in range(10):
        c.step(k * 0.02, 0.0, 25.0, 0.0, 2.0, 0.0, 0.0)
    before = list(c.observer.d_hat)
    c.step(10.0, 0.0, 25.0, 0.0, 2.0, 0.0, 0.0)  # 10 s later
    assert c.diag.h == pytest.approx(0.02)  # the laws step with the nominal h, not 10 s
    assert c.observer.Pi == [0.0, 0.0, 0.0]  # momentum estimate restarted on the measurement
    assert c.observer.d_hat == before  # the estimate is kept, not integrated over 10 s
    # and the next tick steps the observer normally again
    c.step(10.02, 0.04, 25.0, 0.0, 2.0, 0.0, 0.0)
    assert c.observer.Pi != [0.0, 0.0, 0.0]
