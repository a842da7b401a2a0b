"""Local NED <-> geodetic as ArduPilot computes it: round trip, ArduPilot's own numbers, and the error
against an exact ellipsoidal solution."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mission.geodesy import geodetic_to_ned, ned_to_geodetic

WGS84_A = 6378137.0  # semi-major axis [m]
WGS84_E2 = (1.0 / 298.257223563) * (2.0 - 1.0 / 298.257223563)


def _ecef(lat: float, lon: float) -> tuple[float, float, float]:
    la, lo = math.radians(lat), math.radians(lon)
    n = WGS84_A / math.sqrt(1 - WGS84_E2 * math.sin(la) ** 2)
    return n * math.cos(la) * math.cos(lo), n * math.cos(la) * math.sin(lo), n * (1 - WGS84_E2) * math.sin(la)


def _exact_ned(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
    """North/east of the exact ECEF offset projected on the origin's tangent plane."""
    x, y, z = _ecef(lat, lon)
    x0, y0, z0 = _ecef(lat0, lon0)
    dx, dy, dz = x - x0, y - y0, z - z0
    la, lo = math.radians(lat0), math.radians(lon0)
    n = -math.sin(la) * math.cos(lo) * dx - math.sin(la) * math.sin(lo) * dy + math.cos(la) * dz
    e = -math.sin(lo) * dx + math.cos(lo) * dy
    return n, e


@given(x=st.floats(-5000, 5000), y=st.floats(-5000, 5000), lat0=st.floats(-70, 70), lon0=st.floats(-179, 179))
def test_round_trip(x: float, y: float, lat0: float, lon0: float) -> None:
    lat, lon = ned_to_geodetic(x, y, lat0, lon0)
    back = geodetic_to_ned(lat, lon, lat0, lon0)
    assert back == (pytest.approx(x, abs=1e-6), pytest.approx(y, abs=1e-6))


def test_ardupilots_own_numbers() -> None:
    """Location::get_distance_NE: 1e-7 degree of latitude is LOCATION_SCALING_FACTOR metres; longitude is
    scaled by the cosine of the mean latitude; 1e-7 degree of longitude at 46.45 N is 7.67 mm."""
    assert geodetic_to_ned(46.45 + 1e-7, 6.55, 46.45, 6.55)[0] == pytest.approx(0.011131884502145034, rel=1e-6)
    n, e = geodetic_to_ned(46.46, 6.56, 46.45, 6.55)
    assert n == pytest.approx(1e5 * 0.011131884502145034, rel=1e-9)
    assert e == pytest.approx(1e5 * 0.011131884502145034 * math.cos(math.radians(46.455)), rel=1e-9)
    assert geodetic_to_ned(46.45, 6.55 + 1e-7, 46.45, 6.55)[1] == pytest.approx(7.67e-3, abs=1e-5)
    assert geodetic_to_ned(0.0, 179.9, 0.0, -179.9)[1] == pytest.approx(-0.2e7 * 0.011131884502145034)  # wraps


@pytest.mark.parametrize("distance", [500.0, 2000.0, 10000.0])
@pytest.mark.parametrize("lat0", [0.0, 46.45, 65.0])
def test_error_against_the_exact_ellipsoid(distance: float, lat0: float) -> None:
    """ArduPilot's sphere against the exact tangent-plane projection of WGS-84: the radii's ratio (0.67 % of a
    north-south distance at the equator, 0.18 % of an east-west one at 46 N, 0.28 % at 65 N) plus the map's curvature term d^2 tan|lat0| / (2R)."""
    worst = 0.0
    for k in range(16):
        a = 2 * math.pi * k / 16
        x, y = distance * math.cos(a), distance * math.sin(a)
        lat, lon = ned_to_geodetic(x, y, lat0, 6.55)
        n, e = _exact_ned(lat, lon, lat0, 6.55)
        worst = max(worst, math.hypot(n - x, e - y))
    ratio = {0.0: 0.0068, 46.45: 0.0019, 65.0: 0.0029}[lat0]  # |6378100 m / (M or N) - 1|, the larger
    bound = ratio * distance + 0.6 * distance**2 * (math.tan(math.radians(abs(lat0))) + 0.1) / 6.37e6 + 1e-3
    assert worst < bound
