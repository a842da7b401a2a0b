"""The path a run follows: the mission file's own, or a plan an operator uploaded to the vehicle.

When a run starts, the service reads the vehicle's mission (MAV_MISSION_TYPE_MISSION and _FENCE; the vehicle
keeps it, this project's SITL as ArduPilot does: mission/mavlink/protocol.py). What it finds:

- nothing but home: the mission file's path. The service has written that path to the vehicle as waypoints
  (sampled within 0.1 m, mission.plan.items_from_path) so that ground stations draw it;
- those same waypoints: the mission file's path, exactly (the formula, not the polyline);
- anything else, an operator's plan: converted as ``asv-mission convert`` converts a .plan file
  (mission.plan.plan_from_items): waypoints, spline waypoints and loiters become a C2 spline about the path
  frame's origin, the first DO_CHANGE_SPEED becomes u_d, a loiter (NAV_LOITER_UNLIM, NAV_LOITER_TIME), a
  waypoint's hold time and NAV_RETURN_TO_LAUNCH the run's stops (autopilot/modes/following.py), every other
  item is named in a note; the hull, gains,
  estimator and [safety] stay the mission file's. A plan that leaves the mission's fence ([safety]
  max_range_m, or the range drawn about the file's own path) is refused.

Pure: items in, a mission out; PlanError (mission/plan.py) says what is wrong, naming the item.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

from mission.geodesy import geodetic_to_ned
from mission.mavlink.protocol import INVALID, INVALID_PARAM2, INVALID_PARAM5_X, Item
from mission.paths import PathError
from mission.plan import MAV_CMD_DO_CHANGE_SPEED, ItemError, items_from_path, plan_from_items, sample_path
from mission.schema import Mission, PathSpec, Start, fence_range

FILE_PATH = "the mission file's path"


@dataclass(frozen=True)
class RunStop:
    """A plan's stop (mission.plan.Stop) on the run's path: at theta, the item seq, its point (north, east [m]):
    "hold" station for seconds (inf: until resumed), or "return" home."""

    theta: float
    kind: str
    seconds: float
    seq: int
    point: tuple[float, float]


@dataclass(frozen=True)
class RunPlan:
    """A run's path. thetas: the path parameter of each of its waypoints, seqs: the mission item of each (for
    MISSION_CURRENT, MISSION_ITEM_REACHED and jumps); notes: what of an uploaded plan was not used; stops: where
    the boat holds station or goes home (NAV_LOITER_UNLIM, NAV_LOITER_TIME, a waypoint's hold time,
    NAV_RETURN_TO_LAUNCH)."""

    mission: Mission
    source: str
    thetas: tuple[float, ...]
    seqs: tuple[int, ...]
    notes: tuple[str, ...] = ()
    stops: tuple[RunStop, ...] = ()

    def seq_at(self, theta: float) -> int:
        """The item the boat is heading for at theta: the first waypoint ahead (the last one at the end)."""
        for th, seq in zip(self.thetas, self.seqs, strict=True):
            if th > theta + 1e-9:
                return seq
        return self.seqs[-1] if self.seqs else 0

    def theta_of(self, seq: int) -> float | None:
        """The path parameter of item seq, or of the first waypoint after it (a DO_ item names the next one)."""
        for th, s in zip(self.thetas, self.seqs, strict=True):
            if s >= seq:
                return th
        return None


def file_path_items(mission: Mission, origin: tuple[float, float, float]) -> tuple[list[Item], list[float]]:
    """The mission file's path as mission items about origin (lat, lon, alt of the path frame), and the theta of
    each waypoint (items 2.. after home and the speed)."""
    path = mission.path.path
    lo, hi = mission.theta_start(), mission.theta_end()
    items = items_from_path(path, lo, hi, origin, mission.u_d)
    thetas = sample_path(path, lo, hi, 0.8 * 0.1)
    if len(thetas) != len(items) - 2:  # the same sampling as items_from_path's, by construction
        raise AssertionError("file_path_items: the sampling changed between two calls")
    return items, thetas


def file_stops(mission: Mission, thetas: tuple[float, ...], seqs: tuple[int, ...]) -> tuple[RunStop, ...]:
    """The mission file's stops ([[stop]], a plan file's loiters and return) on a run's path: each the item of
    the first waypoint at or after its theta (the items are the spline's own or the service's dense ones)."""
    out = []
    for st in mission.stops:
        k = next((i for i, th in enumerate(thetas) if th >= st.theta - 1e-6), len(thetas) - 1)
        out.append(RunStop(st.theta, st.action, st.hold_s, seqs[k] if seqs else st.waypoint + 1,
                           mission.path.path.point(st.theta)))
    return tuple(out)


def file_plan(mission: Mission) -> RunPlan:
    """One-shot: the mission file's path, its waypoints (a spline's, numbered 1..N after home) the items."""
    knots = tuple(float(k) for k in getattr(mission.path.path, "knots", ()))
    seqs = tuple(range(1, len(knots) + 1))
    return RunPlan(mission, FILE_PATH, knots, seqs, stops=file_stops(mission, knots, seqs))


def file_path_plan(mission: Mission, origin: tuple[float, float, float]) -> RunPlan:
    items, thetas = file_path_items(mission, origin)
    seqs = tuple(it.seq for it in items[2:])
    return RunPlan(mission, FILE_PATH, tuple(thetas), seqs, stops=file_stops(mission, tuple(thetas), seqs))


def holds_file_path(items: list[Item] | tuple[Item, ...], own: list[Item]) -> bool:
    """Are the vehicle's items the file's path as the service wrote it (item 0, home, aside)? Compared by what
    shapes the path (the command, a waypoint's position, the speed): ArduPilot gives the other fields back as it
    keeps them (measured: a DO_CHANGE_SPEED's throttle -1 comes back 0)."""
    def key(it: Item) -> tuple:
        return (it.command, it.x, it.y) if it.command != MAV_CMD_DO_CHANGE_SPEED else (it.command, it.param2)

    return len(items) == len(own) and all(key(a) == key(b) for a, b in zip(items[1:], own[1:], strict=True))


def plan_from_vehicle(mission: Mission, items: list[Item] | tuple[Item, ...], fence: list[Item] | tuple[Item, ...],
                      origin: tuple[float, float, float]) -> RunPlan:
    """The vehicle's mission as the run's path, about origin (lat, lon, alt) of the path frame; ItemError
    (with its MAV_MISSION_RESULT) for a plan that cannot be followed."""
    plan = plan_from_items(items, "the vehicle's mission", fence)
    lat0, lon0, _ = origin
    pts = [geodetic_to_ned(la, lo, lat0, lon0) for la, lo, _ in plan.waypoints]
    limit = fence_range(mission)
    for seq, (n, e) in zip(plan.seqs, pts, strict=True):
        dist = math.hypot(n, e)
        if dist > limit:
            raise ItemError(f"item {seq} is {dist / 1000:.1f} km from the path frame's origin, outside the mission's "
                            f"fence ({limit:.0f} m, [safety] max_range_m)", INVALID_PARAM5_X)
    from mission.shapes import SplinePath

    try:
        shape = SplinePath(pts)
    except PathError as exc:
        raise ItemError(f"the vehicle's mission: no path through its waypoints: {exc}", INVALID) from None
    u_d = plan.speed if plan.speed is not None else mission.u_d
    refusal = mission.speed_refusal(u_d)
    if refusal is not None:
        raise ItemError(f"the vehicle's mission: DO_CHANGE_SPEED {u_d:g} m/s: {refusal}", INVALID_PARAM2)
    (n0, e0), (n1, e1) = pts[0], pts[1]
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(pts))
    safety = mission.safety
    if safety.max_range_m is None:  # the water stays the mission file's; a geofence may narrow it
        fence_range_m, _ = plan.fence.range_about(lat0, lon0)
        safety = dataclasses.replace(safety, max_range_m=min(limit, fence_range_m or math.inf))
    if mission.safety.max_speed_mps is not None and u_d >= mission.safety.max_speed_mps:
        raise ItemError(f"the vehicle's mission: DO_CHANGE_SPEED {u_d:g} m/s is not below [safety] max_speed_mps "
                        f"({mission.safety.max_speed_mps:g} m/s)", INVALID)
    run = dataclasses.replace(mission.run, duration_s=max(mission.run.duration_s,
                                                           math.ceil(1.1 * length / u_d / 10.0) * 10.0))
    planned = dataclasses.replace(
        mission, path=PathSpec(shape, None, 0.0, shape.theta_range[1]), u_d=u_d, run=run, safety=safety,
        start=Start(x=n0, y=e0, psi=math.atan2(e1 - e0, n1 - n0), u=u_d), notes=plan.notes, stops=(),
    )
    stops = tuple(RunStop(float(shape.knots[st.index]), st.kind, st.seconds, st.seq, pts[st.index])
                  for st in plan.stops)
    return RunPlan(planned, f"the vehicle's mission ({len(pts)} waypoints)", tuple(shape.knots), plan.seqs,
                   plan.notes, stops)
