"""Local NED <-> geodetic: round trip, and the error bound against an exact ellipsoidal solution."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mission.geodesy import WGS84_A, WGS84_E2, geodetic_to_ned, ned_to_geodetic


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


@pytest.mark.parametrize("distance", [500.0, 2000.0, 10000.0])
@pytest.mark.parametrize("lat0", [0.0, 46.45, 65.0])
def test_error_bound_against_exact_ellipsoid(distance: float, lat0: float) -> None:
    """Equirectangular map vs the exact tangent-plane projection: error ~ d^2 tan|lat0| / (2R)."""
    worst = 0.0
    for k in range(16):
        a = 2 * math.pi * k / 16
        x, y = distance * math.cos(a), distance * math.sin(a)
        lat, lon = ned_to_geodetic(x, y, lat0, 6.55)
        n, e = _exact_ned(lat, lon, lat0, 6.55)
        worst = max(worst, math.hypot(n - x, e - y))
    bound = 0.6 * distance**2 * (math.tan(math.radians(abs(lat0))) + 0.1) / 6.37e6 + 1e-3
    assert worst < bound
    if distance == 500.0:
        assert worst < 0.05  # a harbour run: centimetres
