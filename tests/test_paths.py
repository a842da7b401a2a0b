"""Formula paths: derivatives, path angle, curvature and the closest point, against geometry."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission.paths import FormulaPath, PathError

CIRCLE = FormulaPath.from_text("30*cos(theta/30)", "30*sin(theta/30)")  # radius 30 m, unit speed
PAPER = FormulaPath.from_text("10*sin(0.1*theta) + theta", "theta")


@settings(max_examples=60, deadline=None)
@given(theta=st.floats(0.0, 300.0))
def test_paper_path_derivatives_against_finite_differences(theta: float) -> None:
    x, y, dx, dy, ddx, ddy = PAPER.eval(theta)
    h = 1e-4
    xp, yp = PAPER.point(theta + h)
    xm, ym = PAPER.point(theta - h)
    assert (dx, dy) == (pytest.approx((xp - xm) / (2 * h), abs=1e-7), pytest.approx((yp - ym) / (2 * h), abs=1e-7))
    assert ddx == pytest.approx((xp - 2 * x + xm) / h**2, abs=1e-4)
    assert ddy == pytest.approx((yp - 2 * y + ym) / h**2, abs=1e-4)


@given(theta=st.floats(0.0, 200.0))
def test_circle_geometry(theta: float) -> None:
    # counter-clockwise in (north, east) coordinates: the tangent leads the radius by 90 deg
    assert CIRCLE.curvature(theta) == pytest.approx(1.0 / 30.0)
    phi = theta / 30.0
    assert math.cos(CIRCLE.psi_F(theta) - (phi + math.pi / 2)) == pytest.approx(1.0)


def test_closest_theta_on_a_circle() -> None:
    # the point (0, 60) is closest to the circle at angle pi/2 -> theta = 15 pi
    assert CIRCLE.closest_theta(0.0, 60.0, 0.0, 60.0) == pytest.approx(15 * math.pi, abs=1e-6)


def test_degenerate_and_domain_errors() -> None:
    still = FormulaPath.from_text("1", "2")
    with pytest.raises(PathError, match="degenerate"):
        still.curvature(0.0)
    with pytest.raises(PathError, match="cannot be evaluated at theta=-1"):
        FormulaPath.from_text("sqrt(theta)", "theta").eval(-1.0)
    with pytest.raises(PathError, match="search range is empty"):
        PAPER.closest_theta(0.0, 0.0, 5.0, 5.0)


def test_a_paths_searches_are_kept_for_the_same_paths_next_load(monkeypatch: pytest.MonkeyPatch) -> None:
    """A campaign loads its mission once a run, and each load searched the start's closest point four
    times and surveyed the path again (78 ms of a 0.1 s run). The results are kept per path table, whose numbers
    give its eval to the bit: the same path loaded again evaluates it almost never; another path, afresh."""
    from mission import paths
    from mission.load import load

    calls = [0]
    raw = FormulaPath.eval

    def counted(self: FormulaPath, theta: float) -> tuple:
        calls[0] += 1
        return raw(self, theta)

    monkeypatch.setattr(FormulaPath, "eval", counted)
    monkeypatch.setattr(paths, "_SURVEYS", {})
    first = load("paper")
    n_first, calls[0] = calls[0], 0
    again = load("paper", ["sensors.preset=rtk", "sensors.seed=9"])  # a campaign's next run: other seeds
    n_again, calls[0] = calls[0], 0
    other = load("paper", ['path.x="10*sin(0.1*theta) + 1.01*theta"'])
    assert n_first > 10_000 and n_again < 10 and calls[0] > 10_000, (n_first, n_again, calls[0])
    assert again.theta_start() == first.theta_start() and again.theta_end() == first.theta_end()
    assert other.theta_end() != first.theta_end()
