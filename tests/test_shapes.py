"""Standard path shapes: exact derivatives against finite differences, geometry, joints, degeneracy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import CubicSpline

from mission.paths import PathError
from mission.shapes import ArcPath, LemniscatePath, LinePath, LissajousPath, SegmentsPath, SplinePath

WAYPOINTS = [(0.0, 0.0), (40.0, 10.0), (60.0, 50.0), (30.0, 90.0), (-10.0, 100.0)]
SHAPES = {
    "line": LinePath(3.0, -2.0, math.radians(30), 50.0),
    "arc": ArcPath(0.0, 0.0, 25.0, 0.3, 2.0),
    "circle": ArcPath(10.0, 5.0, 20.0, 0.0, -2 * math.pi),
    "lemniscate": LemniscatePath(0.0, 0.0, 40.0),
    "lissajous": LissajousPath(0.0, 0.0, 30.0, 20.0, 1.0, 2.0, 0.5),
    "spline": SplinePath(WAYPOINTS),
}


def _in_range(shape, u: float) -> float:
    lo, hi = shape.theta_range or (0.0, 12.0)
    return lo + (hi - lo) * (0.02 + 0.96 * u)


@settings(max_examples=40, deadline=None)
@given(u=st.floats(0.0, 1.0))
@pytest.mark.parametrize("name", sorted(SHAPES))
def test_derivatives_match_finite_differences(name: str, u: float) -> None:
    shape = SHAPES[name]
    th = _in_range(shape, u)
    h = 1e-5
    x, y, dx, dy, ddx, ddy = shape.eval(th)
    xp, yp = shape.point(th + h)
    xm, ym = shape.point(th - h)
    assert dx == pytest.approx((xp - xm) / (2 * h), abs=1e-5) and dy == pytest.approx((yp - ym) / (2 * h), abs=1e-5)
    if name != "spline" or min(abs(th - k) for k in shape.knots) > 1e-3:  # a spline's p'' jumps nowhere, but kinks in FD
        assert ddx == pytest.approx((xp - 2 * x + xm) / h**2, abs=2e-3)
        assert ddy == pytest.approx((yp - 2 * y + ym) / h**2, abs=2e-3)


def test_arc_geometry() -> None:
    arc = SHAPES["arc"]
    assert arc.theta_range == (0.0, 50.0)
    for th in (0.0, 17.0, 50.0):
        x, y = arc.point(th)
        assert math.hypot(x, y) == pytest.approx(25.0)
        assert arc.curvature(th) == pytest.approx(1 / 25.0)  # clockwise: positive in NED
    assert SHAPES["circle"].curvature(3.0) == pytest.approx(-1 / 20.0)
    assert SHAPES["circle"].theta_range is None  # laps go on
    assert arc.length(0.0, 50.0) == pytest.approx(50.0, rel=1e-9)


def test_spline_passes_through_waypoints_and_is_c2() -> None:
    sp = SHAPES["spline"]
    for (n, e), s in zip(WAYPOINTS, sp.knots, strict=True):
        assert sp.point(s) == (pytest.approx(n), pytest.approx(e))
    for s in sp.knots[1:-1]:
        a, b = sp.eval(s - 1e-9), sp.eval(s + 1e-9)
        assert np.allclose(a, b, atol=1e-6)  # value, slope and curvature continuous
    ref = CubicSpline(sp.knots, np.array(WAYPOINTS), bc_type="natural")
    for th in np.linspace(0, sp.theta_range[1], 37):
        assert np.allclose(sp.eval(th)[:2], ref(th)) and np.allclose(sp.eval(th)[2:4], ref(th, 1))


def test_two_waypoints_make_a_straight_line() -> None:
    sp = SplinePath([(0.0, 0.0), (30.0, 40.0)])
    for th in (0.0, 20.0, 50.0):
        x, y, dx, dy, ddx, ddy = sp.eval(th)
        assert (x, y) == (pytest.approx(0.6 * th), pytest.approx(0.8 * th))
        assert (dx, dy, ddx, ddy) == (pytest.approx(0.6), pytest.approx(0.8), pytest.approx(0.0, abs=1e-12),
                                      pytest.approx(0.0, abs=1e-12))


def test_segments_join_with_a_continuous_tangent() -> None:
    # a line north, a quarter arc turning east (clockwise), a line east
    line1 = LinePath(0.0, 0.0, 0.0, 30.0)
    arc = ArcPath(30.0, 10.0, 10.0, -math.pi / 2, math.pi / 2)  # from (30, 0), heading north, to (40, 10)
    line2 = LinePath(40.0, 10.0, math.pi / 2, 30.0)
    path = SegmentsPath([line1, arc, line2])
    assert path.theta_range == pytest.approx((0.0, 60.0 + 5 * math.pi))
    assert path.point(30.0 + 5 * math.pi + 10.0) == (pytest.approx(40.0), pytest.approx(20.0))
    with pytest.raises(PathError, match="segment 2: the tangent jumps by 90 deg"):
        SegmentsPath([line1, LinePath(30.0, 0.0, math.pi / 2, 10.0)])
    with pytest.raises(PathError, match="segment 2 starts 5 m from where segment 1 ends"):
        SegmentsPath([line1, LinePath(35.0, 0.0, 0.0, 10.0)])
    with pytest.raises(PathError, match="needs a finite range"):
        SegmentsPath([line1, SHAPES["circle"]])


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: SplinePath([(0.0, 0.0)]), "at least 2 waypoints"),
        (lambda: SplinePath([(0.0, 0.0), (1.0, 1.0), (1.0, 1.0)]), "waypoints 1 and 2 coincide"),
        (lambda: SplinePath([(0.0, 0.0), (math.nan, 1.0)]), "must be finite"),
        (lambda: LinePath(0, 0, 0, 0), "length > 0"),
        (lambda: ArcPath(0, 0, -1, 0, 1), "radius > 0"),
        (lambda: LissajousPath(0, 0, 1, 1, 0, 1, 0), "A, B, a, b > 0"),
    ],
)
def test_bad_shapes_are_refused(make, message: str) -> None:
    with pytest.raises(PathError, match=message):
        make()


def test_survey_finds_degenerate_points_and_the_largest_curvature() -> None:
    cusp = LissajousPath(0.0, 0.0, 10.0, 10.0, 1.0, 1.0, 0.0)  # x = y = 10 sin t: p' = 0 at t = pi/2
    with pytest.raises(PathError, match="degenerate"):
        cusp.survey(0.0, math.pi, samples=3)
    min_speed, _, kappa = SHAPES["arc"].survey(0.0, 50.0)
    assert min_speed == pytest.approx(1.0) and kappa == pytest.approx(1 / 25.0)
