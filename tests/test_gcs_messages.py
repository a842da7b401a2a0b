"""The ground-station messages encode for any state the boat can be in: a field out of its MAVLink range
must never take the vehicle process down (found: reverse thrust in VFR_HUD's unsigned throttle)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.mavlink_io import AutopilotLink
from sitl.mavlink_io import VehicleLink
from tools.run import free_udp_port

finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
angle = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False)


@pytest.fixture(scope="module")
def links() -> Iterator[tuple[VehicleLink, AutopilotLink]]:
    v = VehicleLink(f"udpout:127.0.0.1:{free_udp_port()}")
    a = AutopilotLink(f"udpout:127.0.0.1:{free_udp_port()}")
    yield v, a
    v.close()
    a.close()


@settings(max_examples=300, deadline=None)
@given(speed=st.floats(min_value=0.0, max_value=1e4), psi=angle, throttle=finite, x=finite, y=finite)
def test_vehicle_streams_encode_for_any_state(links, speed: float, psi: float, throttle: float, x: float,
                                              y: float) -> None:
    v, _ = links
    v.send_vfr_hud(speed, psi, throttle)
    v.send_gps_raw(10**9, max(-90.0, min(90.0, x * 1e-4)), max(-180.0, min(180.0, y * 1e-4)), 0.0, speed, psi)
    v.send_sys_status()


@settings(max_examples=300, deadline=None)
@given(psi_d=angle, psi_F=angle, dist=st.floats(min_value=0.0, max_value=1e9), y_e=finite, err=finite,
       seq=st.integers(min_value=0, max_value=10**6))
def test_the_navigation_report_encodes_for_any_values(links, psi_d: float, psi_F: float, dist: float, y_e: float,
                                                      err: float, seq: int) -> None:
    _, a = links
    a.send_nav_report(psi_d, psi_F, dist, y_e, err, seq, seq + 1)
    assert math.isfinite(y_e)
