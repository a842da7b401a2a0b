"""Local NED [m] <-> geodetic (latitude, longitude [deg]) about an origin, as ArduPilot computes it.

ArduPilot's own location math (``Location::offset`` and ``Location::get_distance_NE`` in its AP_Common),
which makes the frame of its LOCAL_POSITION_NED, places its simulated GPS about home in SITL, and steers
its own waypoints: a sphere of radius 6378100 m, longitude scaled by the cosine of the mean latitude ::

    north = (lat - lat0) * F,   east = (lon - lon0) * F * max(cos((lat + lat0) / 2), 0.01)

with F = 0.011131884502145034 m per 1e-7 degree (``LOCATION_SCALING_FACTOR``). The project uses it
everywhere a latitude meets a metre (the EKF origin's offset, GLOBAL_POSITION_INT, plan files, the
personality's GPS) so that the mission's frame is the boat's own: a position from LOCAL_POSITION_NED plus
the origin's offset and the same position from GLOBAL_POSITION_INT agree to the millimetre.

Why ArduPilot's sphere and not the ellipsoid: the EKF origin's offset from the mission's origin is turned
into metres by both sides, and any other radius places it elsewhere than the firmware does (by N / 6378100 m
- 1 = 0.18 % at 46.45 deg N with the WGS-84 radii), which puts the boat to one side of its path all mission
long (measured against the real firmware: docs/real-boat.md).

Against the exact tangent-plane projection of the WGS-84 ellipsoid, a sphere is off by the ratio of the
radii of curvature: 0.67 % of a north-south distance at the equator (3.3 m at 500 m); at 46 deg N 0.14 %
north-south and 0.18 % east-west; 0.28 % east-west at 65 deg N (``tests/test_geodesy.py``). A real boat's
ArduPilot makes the same error, so its map and this project's agree; a survey-grade frame would need its
own geodesy throughout.
"""

from __future__ import annotations

import math

LOCATION_SCALING_FACTOR = 0.011131884502145034  # [m] per 1e-7 degree: ArduPilot's sphere of 6378100 m


def sitl_home(lat: float, lon: float) -> tuple[int, int]:
    """The 1e-7 degree grid point ArduPilot SITL takes for home when given :func:`sitl_home_text` (lat, lon)
    [deg]: the nearest one."""
    return round(lat * 1e7), round(lon * 1e7)


def sitl_home_text(lat: float, lon: float) -> str:
    """lat, lon [deg] for ArduPilot SITL's ``--home``, which keeps ``int32(strtod(text) * 1e7)``, truncating:
    given half a step above the nearest grid point, it lands on that point whatever the decimal rounding
    (``46.4500001`` as such keeps 464500000)."""
    n_lat, n_lon = sitl_home(lat, lon)
    return f"{(n_lat + math.copysign(0.5, n_lat)) * 1e-7:.8f},{(n_lon + math.copysign(0.5, n_lon)) * 1e-7:.8f}"


def longitude_scale(lat_deg: float) -> float:
    """Metres of longitude per metre of latitude at lat_deg [deg] (ArduPilot's ``longitude_scale``)."""
    return max(math.cos(math.radians(lat_deg)), 0.01)


def ned_to_geodetic(x: float, y: float, lat0: float, lon0: float) -> tuple[float, float]:
    """North x, east y [m] from (lat0, lon0) [deg] -> (lat, lon) [deg] (ArduPilot's ``Location::offset``)."""
    dlat = x / LOCATION_SCALING_FACTOR * 1e-7
    dlon = y / LOCATION_SCALING_FACTOR * 1e-7 / longitude_scale(lat0 + 0.5 * dlat)
    return lat0 + dlat, (lon0 + dlon + 180.0) % 360.0 - 180.0


def geodetic_to_ned(lat: float, lon: float, lat0: float, lon0: float) -> tuple[float, float]:
    """(lat, lon) [deg] -> north, east [m] from (lat0, lon0) (ArduPilot's ``Location::get_distance_NE``);
    the inverse of :func:`ned_to_geodetic`."""
    dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
    return ((lat - lat0) * 1e7 * LOCATION_SCALING_FACTOR,
            dlon * 1e7 * LOCATION_SCALING_FACTOR * longitude_scale(0.5 * (lat + lat0)))
