"""Whom the vehicle hears where, and what it passes on: a router's table of the link each (sysid, compid) was
last heard on (ArduPilot's MAVLink routing), heartbeats passed between ground stations and the companion, the
acknowledgements and texts of others relayed, and the operator's mission commands handed to this SITL's
autopilot, which runs the vehicle's missions (docs/operator.md)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from mission.mavlink.wire import VEHICLE_COMPID
from sitl.mavlink_io import CommandIn, HeartbeatIn, RelayIn, VehicleLink

if TYPE_CHECKING:
    from sitl.runner import Vehicle, VehicleConfig

# the operator's commands that run a mission (MAV_CMD): this SITL's autopilot runs them, so the vehicle passes
# them on to it (docs/operator.md); the ardupilot-rover personality answers them as ArduPilot does
MISSION_START, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT = 300, 193, 178, 224
NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH, DO_SET_HOME = 17, 20, 179  # holding station and going home
OPERATOR_COMMANDS = (MISSION_START, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT, NAV_LOITER_UNLIM,
                     NAV_RETURN_TO_LAUNCH, DO_SET_HOME)
MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER = 6, 18  # heartbeats a router passes on
MAV_RESULT_TEMPORARILY_REJECTED = 1


class Router:
    """``seen``: the link each (sysid, compid) was last heard on; ``delegated``: the operator's commands passed
    to the autopilot, command -> (the link and the sender who asked), to answer as the vehicle's own."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.seen: dict[tuple[int, int], VehicleLink] = {}
        self.delegated: dict[int, tuple[VehicleLink, tuple[int, int]]] = {}

    def learn(self, who: tuple[int, int], link: VehicleLink) -> bool:
        """Where who was heard. False, and nothing learned, for a sender claiming this boat's own system (the
        autopilot's, 1:191, or the vehicle's) on another link than the autopilot's: a stranger posing as the
        service would take the operator's commands to it, and the vehicle's "no autopilot is connected"."""
        v = self.vehicle
        if who[0] == v.cfg.autopilot_sysid and link is not v.autopilot:
            return False
        self.seen[who] = link
        return True

    def companion(self) -> tuple[int, int] | None:
        """The autopilot's (sysid, compid) on the autopilot link, once heard."""
        v = self.vehicle
        for who, link in self.seen.items():
            if link is v.autopilot and who[0] == v.cfg.autopilot_sysid:
                return who
        return None

    def heard(self, link: VehicleLink, hb: HeartbeatIn) -> None:
        """A heartbeat: learn where its sender is; a ground station's or a companion's goes on to the other links
        (ArduPilot passes heartbeats on: the companion hears the ground station, which sees the companion)."""
        if hb.mav_type in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER) and hb.raw:
            for other in self.vehicle.links:
                if other is not link:
                    other.forward(hb.raw)

    def relay(self, link: VehicleLink, rec: RelayIn) -> None:
        """Pass a message for someone else on: an ACK to whoever was heard where it is going (the autopilot's ACK
        of a command this vehicle passed on goes out as this vehicle's own, since the ground station asked this
        vehicle), a STATUSTEXT or MISSION_ITEM_REACHED to every other link (this SITL's autopilot's texts as this
        vehicle's own: it runs the vehicle's missions)."""
        v = self.vehicle
        if rec.msg_type == "COMMAND_ACK" and rec.target is not None:
            asked = self.delegated.get(rec.command or -1)
            if asked is not None and asked[1] == rec.target and link is v.autopilot:
                del self.delegated[rec.command or -1]
                asked[0].send_ack(rec.command or 0, rec.result or 0, *rec.target)
                return
            out = self.seen.get(rec.target)
            if out is not None and out is not link:
                out.forward(rec.raw)
            return
        own = rec.text is not None and v.delegates_operator_commands and link is v.autopilot
        for other in v.links:
            if other is not link:
                if own and rec.text is not None:  # the autopilot's words as this vehicle's: ground stations show
                    other.send_statustext_chunk(*rec.text)  # their vehicle's (MAVProxy shows only those, measured)
                else:
                    other.forward(rec.raw)

    def route_command(self, link: VehicleLink, c: CommandIn) -> bool:
        """True if the command is not this vehicle's to answer: for another component of this system (passed on
        to where it was heard), or an operator's mission command, which this SITL's autopilot runs (passed on to
        it; its answer comes back as this vehicle's)."""
        v = self.vehicle
        if c.target_component not in (0, VEHICLE_COMPID):
            out = self.seen.get((v.autopilot.sysid, c.target_component))
            if out is not None and out is not link and c.raw:
                out.forward(c.raw)
            return True
        if v.forwards_broadcast_commands and c.target_component == 0 and c.raw:
            for who, out in self.seen.items():  # ArduPilot: handled here, and passed on to the other components
                if who[0] == v.autopilot.sysid and who[1] != VEHICLE_COMPID and out is not link:
                    out.forward(c.raw)
                    break
        if not (v.delegates_operator_commands and c.command in OPERATOR_COMMANDS):
            return False
        if link is v.autopilot:
            return False
        if self.companion() is None or not c.raw:
            link.send_ack(c.command, MAV_RESULT_TEMPORARILY_REJECTED, c.source_system, c.source_component)
            v._event("no autopilot is connected to run the mission", "WARNING")
            return True
        self.delegated[c.command] = (link, (c.source_system, c.source_component))
        v.autopilot.forward(c.raw)
        return True


def refusal_rule(cfg: VehicleConfig, commander: tuple[int, int] | None, who: tuple[int, int], operator: bool,
                 posing: bool) -> str:
    """The rule a refused input broke, in words (the vehicle says it once per kind, link and sender)."""
    if posing:
        return f"system {who[0]} is this boat's, heard on the autopilot link only"
    if operator:
        return (f"only the ground station (sysid {cfg.operator_sysid}) and the autopilot (sysid "
                f"{cfg.autopilot_sysid}) change what this boat does")
    armer = f"{commander[0]}:{commander[1]}" if commander else f"{cfg.autopilot_sysid}:*"
    return f"only the autopilot ({armer} on the autopilot link) drives this boat"


def refusals_text(refused: dict[tuple[str, str, int, int], int]) -> str:
    """The refusals counted by (what, link, sysid, compid), in words, for the vehicle's exit line."""
    if not refused:
        return "no input refused"
    return ", ".join(f"{n} {what} from {sysid}:{compid} on the {name} refused"
                     for (what, name, sysid, compid), n in refused.items())

