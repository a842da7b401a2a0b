"""The vehicle's mission store, as ArduPilot keeps one: a ground station uploads a plan (the MAVLink mission
protocol, mission/mavlink/protocol.py), whole and checked as the autopilot will check it when a run starts, so
the ground station hears a refusal at once; item 0 is home, where the boat started."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from mission.geodesy import geodetic_to_ned, ned_to_geodetic
from mission.mavlink.protocol import INVALID, INVALID_PARAM2, INVALID_PARAM5_X, Item, MissionStore, Refusal
from mission.plan import MAV_CMD_NAV_WAYPOINT, ItemError, plan_from_items
from mission.schema import Mission, fence_range
from sitl.mavlink_io import MissionIn, VehicleLink

if TYPE_CHECKING:
    from sitl.runner import Vehicle


class StoreOutbox:
    """The mission store's messages, on the link each peer was last heard on."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle

    def _link(self, peer: tuple[int, int]) -> VehicleLink:
        v = self.vehicle
        return v.seen.get(peer) or v.gcs or v.autopilot

    def mission_count(self, peer: tuple[int, int], count: int, mission_type: int) -> None:
        self._link(peer).mission_count(peer, count, mission_type)

    def mission_request(self, peer: tuple[int, int], seq: int, mission_type: int) -> None:
        self._link(peer).mission_request(peer, seq, mission_type)

    def mission_item(self, peer: tuple[int, int], item: Item) -> None:
        self._link(peer).mission_item(peer, item)

    def mission_ack(self, peer: tuple[int, int], result: int, mission_type: int) -> None:
        self._link(peer).mission_ack(peer, result, mission_type)

    def mission_request_list(self, peer: tuple[int, int], mission_type: int) -> None:  # a client's; not the store's
        raise NotImplementedError


def open_store(vehicle: Vehicle) -> MissionStore:
    """The vehicle's store: its messages through StoreOutbox, home from its mission, uploads checked."""
    m = vehicle.mission
    return MissionStore(StoreOutbox(vehicle), lambda: home_item(m), vehicle._event, lambda items: check_plan(m, items))


def home_item(mission: Mission) -> Item:
    """Item 0 of the mission: home, where the boat started (ArduPilot's home is where it booted)."""
    o, s0 = mission.origin, mission.start
    lat, lon = ned_to_geodetic(s0.x, s0.y, o.lat, o.lon)
    return Item(0, 0, MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), o.alt)


def check_plan(mission: Mission, items: tuple[Item, ...]) -> Refusal | None:
    """An upload this boat's autopilot could follow, checked as the autopilot checks it when a run starts
    (mission.plan.plan_from_items; the mission's fence)."""
    try:
        plan = plan_from_items(items, "upload")
    except ItemError as exc:
        return Refusal(exc.result, str(exc))
    if plan.speed is not None:
        refusal = mission.speed_refusal(plan.speed)
        if refusal is not None:
            return Refusal(INVALID_PARAM2, f"DO_CHANGE_SPEED {plan.speed:g} m/s: {refusal}")
    o = mission.origin
    limit = fence_range(mission)
    for seq, (lat, lon, _) in zip(plan.seqs, plan.waypoints, strict=True):
        dist = math.hypot(*geodetic_to_ned(lat, lon, o.lat, o.lon))
        if dist > limit:
            return Refusal(INVALID_PARAM5_X, f"item {seq} is {dist / 1000:.1f} km from the mission's origin, "
                                             f"outside its fence ({limit:.0f} m, [safety] max_range_m)")
    try:
        from mission.shapes import SplinePath

        SplinePath([geodetic_to_ned(lat, lon, o.lat, o.lon) for lat, lon, _ in plan.waypoints])
    except ValueError as exc:
        return Refusal(INVALID, f"no path through its waypoints: {exc}")
    return None


def handle_mission(v: Vehicle, link: VehicleLink, rec: MissionIn, now: float) -> None:
    """One mission-protocol message to the store. MISSION_SET_CURRENT also goes on to this SITL's autopilot,
    which keeps the current item of the run."""
    st = v.store
    if rec.kind == "count":
        st.count(rec.peer, rec.n, rec.mission_type, now)
    elif rec.kind == "item" and rec.item is not None:
        st.item(rec.peer, rec.item, now)
    elif rec.kind == "request_list":
        st.request_list(rec.peer, rec.mission_type)
    elif rec.kind == "request":
        st.request(rec.peer, rec.n, rec.mission_type)
    elif rec.kind == "ack":
        st.cancel(rec.peer, rec.mission_type)  # a client's ACK: the end of a download, or an upload given up
    elif rec.kind == "clear_all":
        st.clear_all(rec.peer, rec.mission_type)
    elif rec.kind == "set_current":
        st.set_current(rec.n)
        if v.delegates_operator_commands and link is not v.autopilot and rec.raw:
            v.autopilot.forward(rec.raw)
