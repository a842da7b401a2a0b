"""Local NED [m] <-> geodetic (WGS-84 latitude, longitude [deg]) about an origin.

A local tangent-plane (equirectangular) map with the WGS-84 radii of
curvature at the origin's latitude:

    lat = lat0 + x / (M + h0),   lon = lon0 + y / ((N + h0) cos lat0)

M is the meridian radius and N the prime-vertical radius. This is the
approximation ArduPilot itself uses for location offsets (longitude scaled by
cos(lat)), so positions agree with a real boat's. Against the exact
tangent-plane (ENU) projection of the ellipsoid, the difference grows as
d^2 tan|lat0| / (2 R). Measured by ``tests/test_geodesy.py``: 0.37 m at
2 km and 9.2 m at 10 km at 46.45 N; 0.75 m and 18.8 m at 65 N; under 1 cm at
the equator. That is fine for a harbour run of a few hundred metres (under
2.5 cm at 500 m). Issue 5 may swap in a full geodesy library.
"""

from __future__ import annotations

import math

WGS84_A = 6378137.0  # semi-major axis [m]
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


def radii(lat_deg: float) -> tuple[float, float]:
    """(M, N): meridian and prime-vertical radii of curvature [m] at a latitude."""
    s = math.sin(math.radians(lat_deg))
    w = math.sqrt(1.0 - WGS84_E2 * s * s)
    return WGS84_A * (1.0 - WGS84_E2) / w**3, WGS84_A / w


def ned_to_geodetic(x: float, y: float, lat0: float, lon0: float, h0: float = 0.0) -> tuple[float, float]:
    """North x, east y [m] from (lat0, lon0) [deg] -> (lat, lon) [deg]."""
    M, N = radii(lat0)
    lat = lat0 + math.degrees(x / (M + h0))
    lon = lon0 + math.degrees(y / ((N + h0) * math.cos(math.radians(lat0))))
    return lat, lon


def geodetic_to_ned(lat: float, lon: float, lat0: float, lon0: float, h0: float = 0.0) -> tuple[float, float]:
    """(lat, lon) [deg] -> north, east [m] from (lat0, lon0); inverse of :func:`ned_to_geodetic`."""
    M, N = radii(lat0)
    dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
    return math.radians(lat - lat0) * (M + h0), math.radians(dlon) * (N + h0) * math.cos(math.radians(lat0))
