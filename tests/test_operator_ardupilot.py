"""The operator's service against real ArduPilot Rover SITL (the ardurover binary; this project's vessel as its
JSON physics): a plan uploaded to ArduPilot with MAVProxy is followed in MANUAL and in GUIDED, MAVProxy's ``mode
hold`` pauses it, ``mode auto`` resumes it, ``mode loiter`` holds station and ``rtl`` returns home; and ArduPilot's GCS failsafe, which the MANUAL profile's overrides
keep quiet, is made to fire by the service. Skipped, saying why, without the binary."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from conftest import Service
from test_ardupilot_sitl import ARDUROVER
from test_operator import HARBOUR6, STANDBY, MavProxy, wait_until

from tools.run import free_udp_port

INTERRUPTED = 130  # the service stopped by Ctrl-C (Service.stop): asv-run's exit for an interrupted run

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(ARDUROVER is None, reason="no ArduPilot SITL binary: set ARDUPILOT_SITL to an ardurover "
                                                 "built with ./waf configure --board sitl && ./waf rover"),
]
HOLD, AUTO = 4, 10


@pytest.mark.parametrize("profile", ["ardupilot-rover", "ardupilot-rover-guided"])
def test_a_plan_mavproxy_uploads_to_ardupilot_is_followed_paused_by_hold_and_resumed_by_auto(
        tmp_path: Path, profile: str) -> None:
    gcs_port, fwd_port = free_udp_port(), free_udp_port()
    svc = Service(tmp_path, "blueboat", "--vehicle", profile, "--ardupilot", str(ARDUROVER), speedup=2.0,
                  gcs_port=gcs_port, station_port=fwd_port)
    mp = MavProxy(tmp_path, gcs_port, fwd_port)
    st = svc.gcs
    drive = 0 if profile == "ardupilot-rover" else 15
    try:
        wait_until(lambda: st.service_state() == STANDBY, 90.0, "the service's heartbeat through ArduPilot")
        mp.wait("Detected vehicle 1:1", 30.0)
        svc.wait_log("for ground stations to draw", 60.0)  # ArduPilot's store is up: the service wrote its path
        mark = mp.type(f"wp load {HARBOUR6}")
        mp.wait("Got MISSION_ACK: TYPE_MISSION: ACCEPTED", 30.0, mark)
        # ArduPilot's pre-arm checks and its EKF's fix take 20-40 s after boot: a start before is refused
        deadline = time.monotonic() + 120.0
        while True:
            since = time.monotonic()
            mp.type("mode auto")
            try:
                st.wait_text("started", 15.0, since)
                break
            except AssertionError:
                assert time.monotonic() < deadline, svc.autopilot_log()[-3000:]
                time.sleep(3.0)
        assert "the vehicle's mission (6 waypoints)" in svc.autopilot_log()
        wait_until(lambda: st.vehicle_mode() == drive, 10.0, "ArduPilot in the profile's mode")
        started = time.monotonic()  # then on the path: its cross-track under 0.3 m for 4 s (was a fixed 25 s)
        wait_until(lambda: time.monotonic() > started + 8.0 and len(st.navs) > 8
                   and max(abs(x) for _, x in st.navs[-8:]) < 0.3, 40.0, "the boat on the path")
        since = time.monotonic()
        mp.type("mode hold")
        st.wait_text("paused", 10.0, since)
        time.sleep(4.0)
        assert st.vehicle_mode() == HOLD  # the pause holds
        since = time.monotonic()
        mp.type("mode auto")
        st.wait_text("resumed", 20.0, since)
        rejoined = time.monotonic()
        wait_until(lambda: st.vehicle_mode() == drive, 10.0, "ArduPilot back in the profile's mode")
        time.sleep(16.0)
        after = [abs(x) for t, x in st.navs if t > rejoined + 12.0]  # the service's own NAV_CONTROLLER_OUTPUT
        assert after and max(after) < 0.5, (max(after) if after else None)
        since = time.monotonic()
        mp.type("mode loiter")
        if profile == "ardupilot-rover":  # held with this autopilot's laws, ArduPilot put back in MANUAL
            st.wait_text("holding station", 10.0, since)
            wait_until(lambda: st.vehicle_mode() == drive, 10.0, "ArduPilot back in MANUAL, holding")
            time.sleep(3.0)
            since = time.monotonic()
            mp.type("rtl")
            st.wait_text("returning home", 10.0, since)
            wait_until(lambda: st.vehicle_mode() == drive, 10.0, "ArduPilot back in MANUAL, returning")
        else:  # GUIDED cannot hold: ArduPilot's own LOITER has the boat
            st.wait_text("operator took over: the boat is now in LOITER", 10.0, since)
    finally:
        mp.close()
        code = svc.stop()
    assert code == INTERRUPTED, svc.autopilot_log()[-3000:]
    runs = svc.runs()  # the plan's, and in MANUAL the return home's
    assert len(runs) == (2 if profile == "ardupilot-rover" else 1) and (runs[0] / "plan.waypoints").exists()


def test_when_the_ground_station_goes_quiet_in_manual_the_service_makes_the_failsafe_fire(tmp_path: Path) -> None:
    """Measured: in the MANUAL profile the overrides the service sends under SYSID_MYGCS keep ArduPilot's GCS
    failsafe quiet (ArduPilot PR 9664: no HOLD in 25 s after the station went silent, with the service's own
    timeout off); the service's own fires --gcs-timeout after the station's last heartbeat: by default it holds
    station with its own laws, the boat left in MANUAL ([failsafe] gcs_lost = "hold"), and with "drift" it puts
    the boat in HOLD (ArduPilot's FS_ACTION 2)."""
    svc = Service(tmp_path, "blueboat", "--vehicle", "ardupilot-rover", "--ardupilot", str(ARDUROVER),
                  "--gcs-timeout", "5", speedup=1.0)
    st = svc.gcs
    try:
        wait_until(lambda: st.service_state() == STANDBY, 90.0, "the service's heartbeat through ArduPilot")
        deadline = time.monotonic() + 120.0
        while True:
            since = time.monotonic()
            st.command(300)  # MISSION_START to ArduPilot: AUTO
            try:
                st.wait_text("started", 10.0, since)
                break
            except AssertionError:
                assert time.monotonic() < deadline, svc.autopilot_log()[-3000:]
                time.sleep(3.0)
        time.sleep(6.0)
        st.beating = False
        quiet = time.monotonic()
        try:
            st.wait_text("failsafe: no ground station heard", 12.0, quiet)
        except AssertionError as exc:  # CI once saw the run lose the vehicle's state first: keep what it said
            said = [line for line in svc.autopilot_log().splitlines() if "Field Elevation" not in line]
            raise AssertionError(f"{exc}\nthe autopilot's log:\n" + "\n".join(said[-40:])) from None
        st.wait_text("holding station", 5.0, quiet)
        time.sleep(3.0)
        assert st.vehicle_mode() == 0 and st.service_state() == 4, (st.vehicle_mode(), st.service_state())
        assert time.monotonic() - quiet < 15.0
    finally:
        code = svc.stop()
    assert code == INTERRUPTED
