"""Holding station and returning home (autopilot/station.py, autopilot/modes/holding.py, returning.py): the law on
its own against this project's vessel model, and the service on the SITL pair in a 0.3 m/s current, judged by
the vehicle's truth."""

from __future__ import annotations

import csv
import math
import re
import time
from pathlib import Path

import pytest
from conftest import Service

from mission.load import load
from tools.harness.holds import hold

MISSION_START, DO_PAUSE_CONTINUE, NAV_RETURN_TO_LAUNCH = 300, 193, 20
STANDBY = 3  # MAV_STATE


def p95(xs: list[float]) -> float:
    return sorted(xs)[int(0.95 * (len(xs) - 1))]


@pytest.mark.parametrize(("name", "u0"), [("paper", 0.0), ("paper", 2.0), ("blueboat", 0.0), ("blueboat", 1.5)])
def test_the_law_holds_both_hulls_within_half_a_metre_in_a_current_without_chattering(name: str, u0: float) -> None:
    """In 0.3 m/s of current, at rest or arriving at speed (a pause): p95 within 0.5 m, four times closer than
    ArduPilot's LOITER measured in docs/performance.md (1.91 m), and far fewer ahead/astern reversals than its
    17 a minute: the paper's hull about 10 (its own body-fixed d_u = 2 sin(0.5 t + 0.3 pi) N pushes it ahead and
    astern every 12.6 s), the blueboat, weathervaned into the current, none."""
    held = hold(name, [], 0.3, u0, 180.0)
    dist, reversals, keeper = held.distances, held.reversals, held.keeper
    assert p95(dist) <= 0.5, (p95(dist), max(dist))
    assert reversals / 2.0 < 17.0 / 1.5, reversals  # a minute, over the last two
    if name == "blueboat":
        assert reversals == 0 and keeper.ahead
        assert abs(math.atan2(keeper.D_e, keeper.D_n)) < 0.3  # the water flows north, and pushes the boat so
        assert abs(abs(keeper.psi_d) - math.pi) < 0.3  # the bow into it, south


def test_a_service_in_a_current_holds_where_it_paused_then_returns_home_and_holds_there(tmp_path: Path) -> None:
    """The operator's pause (the default [failsafe] pause = "hold") and NAV_RETURN_TO_LAUNCH, on the SITL pair,
    in a 0.3 m/s current with the harbour mission's gusts: held within 1 m of where it paused (p95, from 15 s
    after the pause: the boat, paused at 2 m/s, brakes first), back within 3 m of home, and held there.
    Measured in the vehicle's truth."""
    svc = Service(tmp_path, "harbour", "--set", "disturbance.current.north=0.3", speedup=4.0)
    st = svc.gcs
    try:
        svc.wait(lambda: st.service_state() == STANDBY, 60.0, "the service in standby")
        since = time.monotonic()
        st.command(MISSION_START)
        assert st.wait_ack(MISSION_START, 20.0, since) == 0
        st.wait_text("started", 20.0, since)
        time.sleep(6.0)  # 24 s of vehicle time, under way on the path
        since = time.monotonic()
        st.command(DO_PAUSE_CONTINUE, 0)
        assert st.wait_ack(DO_PAUSE_CONTINUE, 10.0, since) == 0
        st.wait_text("holding station", 10.0, since)
        time.sleep(12.0)  # 48 s of vehicle time held
        since = time.monotonic()
        st.command(NAV_RETURN_TO_LAUNCH)
        assert st.wait_ack(NAV_RETURN_TO_LAUNCH, 10.0, since) == 0
        st.wait_text("returning home", 10.0, since)
        st.wait_text("home reached", 60.0, since)
        time.sleep(8.0)  # 32 s of vehicle time held at home
    finally:
        svc.stop()
    log = svc.autopilot_log()
    (paused,) = re.findall(r"paused \(DO_PAUSE_CONTINUE 0\): holding station at (-?[\d.]+) m N, (-?[\d.]+) m E", log)
    (home,) = re.findall(r"home set where the boat is: (-?[\d.]+) m N, (-?[\d.]+) m E", log)
    (at_home,) = re.findall(r"holding station \(home reached\): at (-?[\d.]+) m N, (-?[\d.]+) m E", log)
    assert at_home == home, (at_home, home)
    with (svc.out / "truth.csv").open() as f:
        truth = [(int(r["time_usec"]) * 1e-6, float(r["x"]), float(r["y"]), r["armed"]) for r in csv.DictReader(f)]
    px, py = map(float, paused)
    t_pause = next(t for t, x, y, _ in truth if t > 5.0 and math.hypot(x - px, y - py) < 0.3)
    held = [math.hypot(x - px, y - py) for t, x, y, _ in truth if t_pause + 15.0 < t < t_pause + 45.0]
    assert len(held) > 1000 and p95(held) <= 1.0, (p95(held), max(held))
    hx, hy = map(float, home)
    t_back = next(t for t, x, y, _ in truth if t > t_pause + 45.0 and math.hypot(x - hx, y - hy) < 3.0)
    armed = [row for row in truth if row[0] > t_back and row[3] == "1"]
    at = [math.hypot(x - hx, y - hy) for t, x, y, _ in armed if t > t_back + 12.0]
    assert len(at) > 500 and max(at) <= 3.0 and p95(at) <= 1.0, (p95(at), max(at))


def test_a_plans_loiters_and_return_are_stops_and_a_bad_hold_time_is_refused_by_the_vehicle() -> None:
    """Uploads: NAV_LOITER_TIME, NAV_LOITER_UNLIM, a waypoint's hold time and NAV_RETURN_TO_LAUNCH become the
    run's stops (autopilot/plans.py); a hold time that is NaN, negative or over a day is refused by the SITL
    vehicle's upload check and the service alike, naming the item and param1."""
    from autopilot.plans import plan_from_vehicle
    from mission.geodesy import ned_to_geodetic
    from mission.mavlink.protocol import INVALID_PARAM1, Item
    from mission.plan import ItemError
    from sitl.plans import check_plan

    m = load("harbour")
    o = m.origin

    def item(seq: int, command: int, north: float, p1: float = 0.0) -> Item:
        lat, lon = ned_to_geodetic(north, 5.0, o.lat, o.lon)
        return Item(seq, 3, command, 0, 1, p1, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), 0.0)

    items = [item(0, 16, 0.0), item(1, 16, 10.0, 3.0), item(2, 19, 30.0, 20.0), item(3, 17, 50.0), item(4, 16, 70.0),
             item(5, 20, 0.0)]
    assert check_plan(m, tuple(items)) is None
    plan = plan_from_vehicle(m, items, [], (o.lat, o.lon, o.alt))
    assert [(s.seq, s.kind, s.seconds) for s in plan.stops] == [(1, "hold", 3.0), (2, "hold", 20.0),
                                                                (3, "hold", math.inf), (5, "return", 0.0)]
    assert plan.stops[1].point == pytest.approx((30.0, 5.0), abs=0.05)
    for bad in (math.nan, -1.0, 1e9):
        broken = [*items[:2], item(2, 19, 30.0, bad), *items[3:]]
        refusal = check_plan(m, tuple(broken))
        assert refusal is not None and refusal.result == INVALID_PARAM1 and "item 2" in refusal.why, refusal
        with pytest.raises(ItemError, match=r"item 2: MAV_CMD 19 \(NAV_LOITER_TIME\) hold time \(param1\)"):
            plan_from_vehicle(m, broken, [], (o.lat, o.lon, o.alt))
