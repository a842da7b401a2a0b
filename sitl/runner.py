"""The vehicle process: the simulated boat behind a MAVLink face.

Lockstep: the boat steps by dt = 1 / rate only when the command answering
its current state (HIL_ACTUATOR_CONTROLS stamped with that state's
time_usec) arrives, so a run is deterministic and as fast as the wire
allows. An unanswered state is sent again every ``resend_s``. If no
command arrives for ``command_timeout_s`` while armed, the boat goes on
without the autopilot, in real time and with zero thrust, until commands
come back.

Real time: the boat steps against absolute wall-clock deadlines
(dt / speedup apart) and holds the last command. A command older than
``command_timeout_s`` of wall time, or a disarmed vehicle, means zero
thrust.

Both: HEARTBEAT at 1 Hz on every link; ODOMETRY every step to the
autopilot; GLOBAL_POSITION_INT, ATTITUDE, LOCAL_POSITION_NED (10 Hz),
GPS_RAW_INT, VFR_HUD, the autopilot's NAV_CONTROLLER_OUTPUT and
MISSION_CURRENT (5 Hz, relayed as the vehicle's own) and SYS_STATUS (1 Hz)
to the ground station, each changeable with MAV_CMD_SET_MESSAGE_INTERVAL on
its link. A parameter list (PARAM_REQUEST_LIST / _READ / _SET) shows the
mission's hull and gains, read-only (the mission file sets them), and a
personality's own parameters. Arming follows
MAV_CMD_COMPONENT_ARM_DISARM, answered with COMMAND_ACK.

Whom it obeys (docs/operator.md, "Whom the boat obeys"): only the autopilot's
system (``autopilot_sysid``) on the autopilot link arms it, and once armed
only the (sysid, compid) that armed it drives it; anyone may disarm it.
Every refusal is counted and said once. Events go out as
STATUSTEXT and to the process log. The truth (state, applied command,
true disturbance) can be written per step for evaluation.
"""

from __future__ import annotations

import dataclasses
import math
import select
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from mission.geodesy import geodetic_to_ned, ned_to_geodetic
from mission.mavlink.protocol import INVALID, INVALID_PARAM5_X, Item, MissionStore, Refusal
from mission.mavlink.wire import AUTOPILOT_SYSID, VEHICLE_COMPID, denormalize, to_usec
from mission.plan import MAV_CMD_NAV_WAYPOINT, ItemError, plan_from_items
from mission.runs.flags import ViewSink
from mission.runs.record import CsvRecord
from mission.schema import Mission, fence_range
from sitl.environment import Environment
from sitl.mavlink_io import (
    EKF_FLAGS_FIX,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    MSG_ID,
    CommandIn,
    ControlsIn,
    HeartbeatIn,
    MissionIn,
    NavReportIn,
    ParamRequestIn,
    RelayIn,
    TimesyncIn,
    VehicleLink,
)
from sitl.sensors import Measurement, SensorModel
from sitl.vessel import VesselSim, VesselState

TRUTH_COLUMNS = (
    "time_usec", "t", "wall", "x", "y", "psi", "u", "v", "r",
    "tau_u", "tau_r", "d_u", "d_v", "d_r", "armed", "commanded", "cmd_usec",
)  # cmd_usec: the stamp of the state the command in force answered (HIL_ACTUATOR_CONTROLS time_usec; 0: none)
GCS_DEFAULT_INTERVALS = {"GLOBAL_POSITION_INT": 0.1, "ATTITUDE": 0.1, "LOCAL_POSITION_NED": 0.1, "SYS_STATUS": 1.0,
                         "GPS_RAW_INT": 0.2, "VFR_HUD": 0.2, "NAV_CONTROLLER_OUTPUT": 0.2}
HEARTBEAT_S = 1.0
FIRST_COMMAND_GRACE_S = 3.0  # [s] lockstep: from arming to the autopilot's first command (its arm retries, 1 s each)
# the operator's commands that run a mission (MAV_CMD): this SITL's autopilot runs them, so the vehicle passes
# them on to it (docs/operator.md); the ardupilot-rover personality answers them as ArduPilot does
MISSION_START, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT = 300, 193, 178, 224
OPERATOR_COMMANDS = (MISSION_START, DO_PAUSE_CONTINUE, DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT)
MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER = 6, 18  # heartbeats a router passes on
MAV_RESULT_TEMPORARILY_REJECTED = 1


@dataclass
class VehicleConfig:
    """rate_hz [Hz] physics step; speedup (real time only); timeouts in wall seconds."""

    rate_hz: float
    lockstep: bool = True
    speedup: float = 1.0
    command_timeout_s: float = 0.5
    resend_s: float = 0.05
    exit_on_disarm: bool = False
    duration_s: float | None = None  # stop at this vehicle time; None: run until stopped
    autopilot_sysid: int = AUTOPILOT_SYSID  # the only system that may arm and drive (on the autopilot link)


def open_truth_record(path: str | Path) -> CsvRecord:
    """The per-step truth record (TRUTH_COLUMNS), written as CSV at close."""
    return CsvRecord(path, TRUTH_COLUMNS)


@dataclass
class _Streams:
    """Per-link message intervals [s], kept in message-id order, and next due times (wall clock)."""

    interval: dict[str, float]
    due: dict[str, float] = field(default_factory=dict)


class _StoreOutbox:
    """The mission store's messages (mission/mavlink/protocol.py), on the link each peer was last heard on."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle

    def _link(self, peer: tuple[int, int]) -> VehicleLink:
        v = self.vehicle
        return v.seen.get(peer) or v.gcs or v.autopilot

    def mission_count(self, peer: tuple[int, int], count: int, mission_type: int) -> None:
        self._link(peer).send_mission_count(peer, count, mission_type)

    def mission_request(self, peer: tuple[int, int], seq: int, mission_type: int) -> None:
        self._link(peer).send_mission_request(peer, seq, mission_type)

    def mission_item(self, peer: tuple[int, int], item: Item) -> None:
        self._link(peer).send_mission_item(peer, item)

    def mission_ack(self, peer: tuple[int, int], result: int, mission_type: int) -> None:
        self._link(peer).send_mission_ack(peer, result, mission_type)

    def mission_request_list(self, peer: tuple[int, int], mission_type: int) -> None:  # a client's; not the store's
        raise NotImplementedError


class Vehicle:
    """Runs the boat; ``run()`` returns when stopped, disarmed (if asked) or at the duration."""

    def __init__(
        self,
        mission: Mission,
        cfg: VehicleConfig,
        autopilot: VehicleLink,
        gcs: VehicleLink | None = None,
        truth: CsvRecord | None = None,
        log: Callable[[str], None] = print,
        clock: Callable[[], float] = time.monotonic,
        view: ViewSink | None = None,
    ) -> None:
        self.mission = mission
        self.view = view  # see mission/runs/view.py
        self.cfg = cfg
        self.links = [autopilot] + ([gcs] if gcs is not None else [])
        self.autopilot = autopilot
        self.gcs = gcs
        autopilot.name = "autopilot link"
        if gcs is not None:
            gcs.name = "gcs link"
        self.commander: tuple[int, int] | None = None  # (sysid, compid) that armed the boat: it alone drives
        self.refused: dict[tuple[str, str, int, int], int] = {}  # (what, link, sysid, compid) -> count
        self.truth = truth
        self.log = log
        self.clock = clock
        s0 = mission.start
        self.sim = VesselSim(
            mission.plant, Environment(mission.disturbance, mission.plant),
            VesselState(s0.x, s0.y, s0.psi, s0.u, s0.v, s0.r), mission.run.max_substep_s,
        )
        self.dt = 1.0 / cfg.rate_hz
        self.sensors = SensorModel(mission.sensors)  # [sensors]: what ODOMETRY reports (sitl/sensors.py)
        self.measured: Measurement | None = None  # the last measurement sent to the autopilot
        self.step_wall: float | None = None  # wall time of the last step (TIMESYNC answers)
        self.awaiting: int | None = None  # lockstep: the stamp of the state whose answer steps the boat
        self.k = 0
        self.armed = False
        self.was_armed = False
        self.cmd = (0.0, 0.0)  # normalized surge, yaw of the last command
        self.cmd_armed = False
        self.cmd_usec = 0  # the state stamp the last command answered (its time_usec)
        self.commanded_since_arm = False  # lockstep: the autopilot has steered since the boat was armed
        self.last_cmd_wall = -math.inf
        self.timed_out = False
        self.streams = {id(link): _Streams(dict(sorted(self._default_intervals(link).items(), key=_by_msg_id)))
                        for link in self.links}
        self.next_heartbeat = -math.inf
        self.next_due = -math.inf  # the earliest wall time a heartbeat or stream is due
        self.stop_requested = False
        self.nav: NavReportIn | None = None  # the autopilot's last navigation report
        self.param_table = mission_params(mission)
        self.param_names = list(self.param_table)
        # a router's table: the link each (sysid, compid) was last heard on (ArduPilot's MAVLink routing)
        self.seen: dict[tuple[int, int], VehicleLink] = {}
        self.store = MissionStore(_StoreOutbox(self), self._home_item, self._event, self._check_plan)
        self.delegated: dict[int, tuple[VehicleLink, tuple[int, int]]] = {}  # command -> who asked, on which link

    # ------------------------------------------------------------ personality hooks

    delegates_operator_commands = True  # the autopilot runs missions (the personality: its own modes)
    forwards_broadcast_commands = False  # ArduPilot handles a command to component 0 and passes it on too

    def _too_fast(self, msg_id: float, interval_us: float) -> bool:
        """A stream request this vehicle refuses for its rate (none here: it caps at min_interval_s)."""
        return False

    def _settable(self, name: str) -> bool:
        """Parameters a ground station may change (none here: the mission file sets them)."""
        return False

    def _set_param(self, name: str, value: float) -> None:
        self.param_table[name] = value

    min_interval_s = 0.001  # the fastest a stream may be asked for [s]
    reports_prearm = False  # SYS_STATUS: a pre-arm check (ArduPilot has one)

    def ekf_flags(self) -> int:
        """EKF_STATUS_REPORT's flags, where the vehicle sends it: a filter with its fix."""
        return EKF_FLAGS_FIX

    def _default_intervals(self, link: VehicleLink) -> dict[str, float]:
        """The streams a link gets before anyone asks (name -> interval [s])."""
        return dict(GCS_DEFAULT_INTERVALS) if link is self.gcs else {}

    def _send_heartbeat(self, link: VehicleLink) -> None:
        link.send_heartbeat(self.armed)

    def _watchdog(self, now: float) -> None:
        """Real time, before each step: the command timeout."""
        stale = now - self.last_cmd_wall > self.cfg.command_timeout_s
        if stale and self.armed and not self.timed_out:
            self.timed_out = True
            self._event(f"no command for {self.cfg.command_timeout_s:g} s: zero thrust", "WARNING")

    # ------------------------------------------------------------ the boat

    @property
    def time_usec(self) -> int:
        return to_usec(self.k * self.dt)

    def _clock_ns(self, now: float) -> int:
        """The vehicle's time now [ns], for TIMESYNC: the last step's time, plus (in real time) the vehicle time
        since it was taken, up to one step."""
        t = self.k * self.dt
        if not self.cfg.lockstep and self.step_wall is not None:
            t += min(self.dt, max(0.0, (now - self.step_wall) * self.cfg.speedup))
        return round(t * 1e9)

    def _applied(self, now: float) -> tuple[float, float, bool]:
        """(tau_u, tau_r, commanded): zero when disarmed or when the command is stale."""
        fresh = now - self.last_cmd_wall <= self.cfg.command_timeout_s
        if self.armed and self.cmd_armed and fresh:
            v = self.mission.vessel
            return denormalize(self.cmd[0], v.tau_u_max), denormalize(self.cmd[1], v.tau_r_max), True
        return 0.0, 0.0, False

    def _step(self, now: float) -> None:
        """Advance one step, send the new state, then record the truth of the step (off the critical path)."""
        tau_u, tau_r, commanded = self._applied(now)
        s = self.sim.state
        usec, t = self.time_usec, self.k * self.dt
        self.sim.advance(tau_u, tau_r, self.dt)
        self.k += 1
        self.step_wall = now
        if not self.sim.state.is_finite():
            raise FloatingPointError(f"vessel state is not finite at t={self.k * self.dt:.3f} s")
        self._send_state()
        self.sim.prepare(self.dt)  # while the autopilot computes, not after its answer arrives
        d = self.sim.d_start  # the true disturbance at the start of the step, as integrated
        if self.view is not None:
            m = self.measured
            self.view.vessel_tick(t, d[0], d[1], d[2], None if self.sensors.ideal or m is None else
                                  (s.x, s.y, t + self.dt - m.t, self.sensors.dropped))
        if self.truth is not None:
            self.truth.write((
                usec, t, now, s.x, s.y, s.psi, s.u, s.v, s.r,
                tau_u, tau_r, d[0], d[1], d[2], self.armed, commanded, self.cmd_usec if commanded else 0,
            ))

    def _send_state(self) -> None:
        """ODOMETRY of the measurement released now ([sensors]; the true state with ideal sensors), stamped
        with its sample time. None released (the output rate, a dropout, latency at the start): nothing is
        sent, and in lockstep the boat steps on with the command held."""
        m = self._measure()
        if m is None:
            self.awaiting = None
            return
        self.awaiting = to_usec(m.t)
        self.autopilot.send_odometry(self.awaiting, m.x, m.y, m.psi, m.u, m.v, m.r)

    def _measure(self) -> Measurement | None:
        """Offer the true state now to [sensors]; the measurement released now (kept as ``measured``), if any."""
        self.sensors.sample(self.k * self.dt, self.sim.state.as_tuple())
        m = self.sensors.released(self.k * self.dt)
        if m is not None:
            self.measured = m
        return m

    def _resend_state(self) -> None:
        """The unanswered measurement again (lockstep); nothing if none is awaiting an answer."""
        m = self.measured
        if m is not None and self.awaiting is not None:
            self.autopilot.send_odometry(self.awaiting, m.x, m.y, m.psi, m.u, m.v, m.r)

    # ------------------------------------------------------------ the face

    def _event(self, text: str, level: str = "INFO") -> None:
        """One event: the log, the view, and a STATUSTEXT of that severity (INFO, NOTICE, WARNING, ...)."""
        self.log(f"asv-sitl: {text}")
        if self.view is not None:
            self.view.event(self.k * self.dt, f"vehicle: {text}", "WARN" if level == "WARNING" else level)
        for link in self.links:
            link.send_statustext(text, level)

    def _handle(self, link: VehicleLink, rec: object, now: float) -> bool:
        """Handle one inbound record; True if it answers the current state (lockstep)."""
        if isinstance(rec, ControlsIn):
            who = (rec.source_system, rec.source_component)
            if link is not self.autopilot or rec.source_system != self.cfg.autopilot_sysid or (
                    self.commander is not None and who != self.commander):
                self._refuse("actuator commands", link, who)
                return False
            self.last_cmd_wall = now
            self.cmd = (rec.surge, rec.yaw)
            self.cmd_armed = rec.armed
            self.cmd_usec = rec.time_usec
            self.commanded_since_arm = self.commanded_since_arm or (self.armed and rec.armed)
            if self.timed_out:
                self.timed_out = False
                self._event("commands resumed")
            return self.awaiting is not None and rec.time_usec == self.awaiting
        if isinstance(rec, TimesyncIn):
            if rec.tc1 == 0 and rec.ts1 >= 0:  # a request: our clock now (frozen in lockstep while awaiting)
                link.send_timesync(self._clock_ns(now), rec.ts1)
            return False
        if isinstance(rec, CommandIn):
            self.seen[(rec.source_system, rec.source_component)] = link
            if not self._route_command(link, rec):
                self._command(link, rec, now)
        elif isinstance(rec, MissionIn):
            self.seen[rec.peer] = link
            self._mission(link, rec, now)
        elif isinstance(rec, HeartbeatIn):
            self._heard(link, rec)
        elif isinstance(rec, RelayIn):
            self.seen[rec.source] = link
            self._relay(link, rec)
        elif isinstance(rec, NavReportIn):
            if link is self.autopilot:
                self.nav = rec
        elif isinstance(rec, ParamRequestIn):
            self._param(link, rec)
        return False

    # ------------------------------------------------------------ missions and routing

    def _home_item(self) -> Item:
        """Item 0 of the mission: home, where the boat started (ArduPilot's home is where it booted)."""
        o, s0 = self.mission.origin, self.mission.start
        lat, lon = ned_to_geodetic(s0.x, s0.y, o.lat, o.lon)
        return Item(0, 0, MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), o.alt)

    def _check_plan(self, items: tuple[Item, ...]) -> Refusal | None:
        """An upload this boat's autopilot could follow, checked as the autopilot checks it when a run starts
        (mission.plan.plan_from_items; the mission's fence), so that the ground station hears a refusal at once."""
        try:
            plan = plan_from_items(items, "upload")
        except ItemError as exc:
            return Refusal(exc.result, str(exc))
        o = self.mission.origin
        limit = fence_range(self.mission)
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

    def _mission(self, link: VehicleLink, rec: MissionIn, now: float) -> None:
        st = self.store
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
            self._set_current(link, rec)

    def _set_current(self, link: VehicleLink, rec: MissionIn) -> None:
        """MISSION_SET_CURRENT: where along the path the autopilot is (this SITL's autopilot keeps the current
        item: passed on to it)."""
        self.store.set_current(rec.n)
        if self.delegates_operator_commands and link is not self.autopilot and rec.raw:
            self.autopilot.forward(rec.raw)

    def _companion(self) -> tuple[int, int] | None:
        """The autopilot's (sysid, compid) on the autopilot link, once heard."""
        for who, link in self.seen.items():
            if link is self.autopilot and who[0] == self.cfg.autopilot_sysid:
                return who
        return None

    def _heard(self, link: VehicleLink, hb: HeartbeatIn) -> None:
        """A heartbeat: learn where its sender is; a ground station's or a companion's goes on to the other links
        (ArduPilot passes heartbeats on: the companion hears the ground station, which sees the companion)."""
        self.seen[(hb.source_system, hb.source_component)] = link
        if hb.mav_type in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER) and hb.raw:
            for other in self.links:
                if other is not link:
                    other.forward(hb.raw)

    def _relay(self, link: VehicleLink, rec: RelayIn) -> None:
        """Pass a message for someone else on: an ACK to whoever was heard where it is going (the autopilot's ACK
        of a command this vehicle passed on goes out as this vehicle's own, since the ground station asked this
        vehicle), a STATUSTEXT or MISSION_ITEM_REACHED to every other link (this SITL's autopilot's texts as this
        vehicle's own: it runs the vehicle's missions)."""
        if rec.msg_type == "COMMAND_ACK" and rec.target is not None:
            asked = self.delegated.get(rec.command or -1)
            if asked is not None and asked[1] == rec.target and link is self.autopilot:
                del self.delegated[rec.command or -1]
                asked[0].send_ack(rec.command or 0, rec.result or 0, *rec.target)
                return
            out = self.seen.get(rec.target)
            if out is not None and out is not link:
                out.forward(rec.raw)
            return
        own = rec.text is not None and self.delegates_operator_commands and link is self.autopilot
        for other in self.links:
            if other is not link:
                if own and rec.text is not None:  # the autopilot's words as this vehicle's: ground stations show
                    other.send_statustext_chunk(*rec.text)  # their vehicle's (MAVProxy shows only those, measured)
                else:
                    other.forward(rec.raw)

    def _route_command(self, link: VehicleLink, c: CommandIn) -> bool:
        """True if the command is not this vehicle's to answer: for another component of this system (passed on
        to where it was heard), or an operator's mission command, which this SITL's autopilot runs (passed on to
        it; its answer comes back as this vehicle's)."""
        if c.target_component not in (0, VEHICLE_COMPID):
            out = self.seen.get((self.autopilot.sysid, c.target_component))
            if out is not None and out is not link and c.raw:
                out.forward(c.raw)
            return True
        if self.forwards_broadcast_commands and c.target_component == 0 and c.raw:
            for who, out in self.seen.items():  # ArduPilot: handled here, and passed on to the other components
                if who[0] == self.autopilot.sysid and who[1] != VEHICLE_COMPID and out is not link:
                    out.forward(c.raw)
                    break
        if not (self.delegates_operator_commands and c.command in OPERATOR_COMMANDS):
            return False
        if link is self.autopilot:
            return False
        if self._companion() is None or not c.raw:
            link.send_ack(c.command, MAV_RESULT_TEMPORARILY_REJECTED, c.source_system, c.source_component)
            self._event("no autopilot is connected to run the mission", "WARNING")
            return True
        self.delegated[c.command] = (link, (c.source_system, c.source_component))
        self.autopilot.forward(c.raw)
        return True

    def _param(self, link: VehicleLink, rec: ParamRequestIn) -> None:
        """PARAM_REQUEST_LIST: every parameter; _READ: one by name or index; _SET: set if settable, then echo."""
        names, table = self.param_names, self.param_table
        if rec.name is None and rec.index < 0:
            for i, name in enumerate(names):
                link.send_param(name, table[name], len(names), i)
            return
        if rec.name is None:
            if rec.index < len(names):
                link.send_param(names[rec.index], table[names[rec.index]], len(names), rec.index)
            return
        if rec.name not in table:
            if rec.value is not None:
                self._event(f"PARAM_SET {rec.name[:16]}: no such parameter", "WARNING")
            return
        if rec.value is not None:
            if self._settable(rec.name):
                self._set_param(rec.name, rec.value)
                self._event(f"{rec.name} is {table[rec.name]:g}", "NOTICE")
            else:
                self._event(f"{rec.name} is read-only: the mission file sets it", "WARNING")
        link.send_param(rec.name, table[rec.name], len(names), names.index(rec.name))

    def _refuse(self, what: str, link: VehicleLink, who: tuple[int, int]) -> None:
        """Count a refused input; say it once per (what, link, sender) in the event log."""
        key = (what, link.name, *who)
        n = self.refused.get(key, 0)
        self.refused[key] = n + 1
        if n == 0:
            armer = f"{self.commander[0]}:{self.commander[1]}" if self.commander else f"{self.cfg.autopilot_sysid}:*"
            self._event(f"{what} from {who[0]}:{who[1]} on the {link.name} refused: only the autopilot "
                        f"({armer} on the autopilot link) drives this boat", "WARNING")

    def refused_text(self) -> str:
        """The refusals, in words, for the exit line."""
        if not self.refused:
            return "no input refused"
        return ", ".join(f"{n} {what} from {sysid}:{compid} on the {name} refused"
                         for (what, name, sysid, compid), n in self.refused.items())

    def _may_arm(self, link: VehicleLink, c: CommandIn) -> bool:
        """The trust model (docs/operator.md, "Whom the boat obeys"): only the autopilot's system, on the autopilot
        link, arms; once armed, only the (sysid, compid) that armed it. Anyone may disarm."""
        who = (c.source_system, c.source_component)
        if link is not self.autopilot or c.source_system != self.cfg.autopilot_sysid or (
                self.armed and self.commander is not None and who != self.commander):
            self._refuse("arming", link, who)
            return False
        self.commander = who
        return True

    def _command(self, link: VehicleLink, c: CommandIn, now: float) -> None:
        if c.command == MAV_CMD_COMPONENT_ARM_DISARM:
            arm = c.params[0] >= 0.5
            if arm and not self._may_arm(link, c):
                link.send_ack(c.command, MAV_RESULT_DENIED, c.source_system, c.source_component)
                return
            if arm != self.armed:
                self.armed = arm
                self.was_armed |= arm
                if arm:
                    self.last_cmd_wall = now  # the command timeout counts from arming
                    self.commanded_since_arm = False
                by = "" if (c.source_system, c.source_component) == self.commander else \
                    f" by {c.source_system}:{c.source_component} on the {link.name}"
                self._event(("armed" if arm else "disarmed") + by)
            link.send_ack(c.command, MAV_RESULT_ACCEPTED, c.source_system, c.source_component)
            self._send_heartbeat(link)
        elif c.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            name = _name_of(c.params[0])
            interval_us = c.params[1]
            streams = self.streams[id(link)]
            if name is None or name == "HEARTBEAT" or not math.isfinite(interval_us) or self._too_fast(
                    c.params[0], interval_us):
                link.send_ack(c.command, MAV_RESULT_DENIED, c.source_system, c.source_component)
                return
            if interval_us < 0:
                streams.interval.pop(name, None)
            elif interval_us == 0:
                default = self._default_intervals(link).get(name)
                if default is None:
                    streams.interval.pop(name, None)
                else:
                    streams.interval[name] = default
            else:
                # the interval is in vehicle time (as ArduPilot reads it); streams are scheduled in wall time
                streams.interval[name] = max(interval_us * 1e-6 / self.cfg.speedup, self.min_interval_s)
            # ArduPilot keeps streams of one interval in one bucket, sent together: a stream joins the bucket of
            # another at its interval (ArduRover 4.6.2, measured: ATTITUDE then LOCAL_POSITION_NED, one stamp)
            mates = [n for n, i in streams.interval.items() if n != name and i == streams.interval.get(name)]
            streams.due[name] = streams.due.get(mates[0], now) if mates else self._new_interval_due(streams, name, now)
            streams.interval = dict(sorted(streams.interval.items(), key=_by_msg_id))  # a bucket goes out in id order
            self.next_due = now  # the loops look at the new interval at once
            link.send_ack(c.command, MAV_RESULT_ACCEPTED, c.source_system, c.source_component)
        elif c.command == MAV_CMD_REQUEST_MESSAGE:
            name = _name_of(c.params[0])
            if name is None:
                link.send_ack(c.command, MAV_RESULT_DENIED, c.source_system, c.source_component)
                return
            link.send_ack(c.command, MAV_RESULT_ACCEPTED, c.source_system, c.source_component)
            self._send_named(link, name)
        else:
            link.send_ack(c.command, MAV_RESULT_UNSUPPORTED, c.source_system, c.source_component)

    def _new_interval_due(self, streams: _Streams, name: str, now: float) -> float:
        """When a stream whose interval just changed next goes out: at once (the ardupilot-rover personality: at
        its old next send, as ArduPilot does)."""
        return now

    def _send_named(self, link: VehicleLink, name: str) -> None:
        """One named message; the state in it is what the vessel reports ([sensors]: the last measurement,
        stamped with its sample time), the true state with ideal sensors."""
        s: VesselState | Measurement = self.sim.state
        ms = round(self.k * self.dt * 1000) & 0xFFFFFFFF
        if not self.sensors.ideal and self.measured is not None:
            s = self.measured
            ms = round(self.measured.t * 1000) & 0xFFFFFFFF
        c, sn = math.cos(s.psi), math.sin(s.psi)
        vn, ve = s.u * c - s.v * sn, s.u * sn + s.v * c
        if name == "GLOBAL_POSITION_INT":
            o = self.mission.origin
            lat, lon = ned_to_geodetic(s.x, s.y, o.lat, o.lon)
            link.send_global_position(ms, lat, lon, o.alt, vn, ve, s.psi)
        elif name == "ATTITUDE":
            link.send_attitude(ms, s.psi, s.r)
        elif name == "LOCAL_POSITION_NED":
            link.send_local_position(ms, s.x, s.y, vn, ve)
        elif name == "SYS_STATUS":
            link.send_sys_status(self.reports_prearm)
        elif name == "EKF_STATUS_REPORT":
            link.send_ekf_status(self.ekf_flags())
        elif name == "ODOMETRY":
            usec = to_usec(s.t) if isinstance(s, Measurement) else self.time_usec
            link.send_odometry(usec, s.x, s.y, s.psi, s.u, s.v, s.r)
        elif name == "HEARTBEAT":
            self._send_heartbeat(link)
        elif name == "GPS_RAW_INT":
            o = self.mission.origin
            lat, lon = ned_to_geodetic(s.x, s.y, o.lat, o.lon)
            link.send_gps_raw(self.time_usec, lat, lon, o.alt, math.hypot(vn, ve), math.atan2(ve, vn))
        elif name == "VFR_HUD":
            tau_u = self._applied(self.clock())[0]
            link.send_vfr_hud(math.hypot(vn, ve), s.psi, 100.0 * tau_u / self.mission.vessel.tau_u_max)
        elif name in ("NAV_CONTROLLER_OUTPUT", "MISSION_CURRENT"):
            if self.nav is not None:
                link.send_nav_report(self.nav)
        elif name in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
            o = self.mission.origin
            link.send_origin("ekf" if name == "GPS_GLOBAL_ORIGIN" else "home", o.lat, o.lon, o.alt)

    def _periodic(self, now: float) -> None:
        """Send the heartbeats and streams due by now; set self.next_due."""
        self._heartbeats(now)
        self.next_due = min(self.next_heartbeat, self._streams(now))

    def _heartbeats(self, now: float) -> None:
        if now >= self.next_heartbeat:
            for link in self.links:
                self._send_heartbeat(link)
            self.next_heartbeat = now + HEARTBEAT_S

    def _streams(self, now: float, slack: float = 0.0) -> float:
        """Send every stream due by now + slack; returns the earliest next due time."""
        nxt = math.inf
        for link in self.links:
            st = self.streams[id(link)]
            for name, interval in st.interval.items():  # in message-id order
                due = st.due.get(name, now)
                if now + slack >= due:
                    self._send_named(link, name)
                    due = max(due + interval, now)
                    st.due[name] = due
                nxt = min(nxt, due)
        return nxt

    def _poll(self, timeout: float, now_fn: Callable[[], float]) -> tuple[bool, float]:
        """Wait up to timeout for input on any link, handle it; (answered, now)."""
        if len(self.links) == 1:
            self.autopilot.wait(timeout)
        else:
            select.select(self.links, [], [], max(0.0, timeout))
        now = now_fn()
        answered = False
        for link in self.links:
            for rec in link.poll():
                answered |= self._handle(link, rec, now)
        if self.store.receiving is not None:
            self.store.tick(now)
        return answered, now

    def _done(self) -> bool:
        if self.stop_requested:
            return True
        if self.cfg.exit_on_disarm and self.was_armed and not self.armed:
            return True
        d = self.cfg.duration_s
        return d is not None and self.k * self.dt >= d - 1e-9

    # ------------------------------------------------------------ loops

    def run(self) -> int:
        """Run until done; returns the number of steps taken (k)."""
        self._event(f"vehicle up: {self.mission.name}, {'lockstep' if self.cfg.lockstep else 'real time'}, "
                    f"{self.cfg.rate_hz:g} Hz")
        if self.cfg.lockstep:
            self._run_lockstep()
        else:
            self._run_realtime()
        return self.k

    def _run_lockstep(self) -> None:
        clock = self.clock
        now = clock()
        self._send_state()
        self.sim.prepare(self.dt)
        last_sent = now
        self._periodic(now)
        free_run_next = math.inf
        while not self._done():
            if self.awaiting is None and not self.timed_out:  # nothing to answer: step on, command held
                self._step(now)
                last_sent = now
                continue
            timeout = min(self.cfg.resend_s - (now - last_sent), self.next_due - now, free_run_next - now)
            answered, now = self._poll(timeout, clock)
            if answered:
                self._step(now)
                last_sent = now
                free_run_next = math.inf
            else:
                # the autopilot gone: before its first command after arming the boat waits longer (a lost
                # acknowledgement of the arming costs the autopilot a second's retry; measured at 5 % loss:
                # the boat had free-run 24 zero-thrust steps meanwhile), not for ever (an autopilot that
                # died right after arming)
                limit_s = self.cfg.command_timeout_s if self.commanded_since_arm else \
                    max(self.cfg.command_timeout_s, FIRST_COMMAND_GRACE_S)
                stale = self.armed and now - self.last_cmd_wall > limit_s
                if stale and not self.timed_out:
                    self.timed_out = True
                    self._event(f"no command for {self.cfg.command_timeout_s:g} s: zero thrust", "WARNING")
                    free_run_next = now
                if self.timed_out and now >= free_run_next:
                    # the autopilot is gone: the boat goes on in real time with zero thrust
                    self._step(now)
                    last_sent = now
                    free_run_next = now + self.dt
                elif now - last_sent >= self.cfg.resend_s:
                    self._resend_state()
                    last_sent = now
            if now >= self.next_due:
                self._periodic(now)

    def _run_realtime(self) -> None:
        clock = self.clock
        period = self.dt / self.cfg.speedup
        now = clock()
        next_step = now
        self._periodic(now)
        while not self._done():
            _, now = self._poll(min(next_step, self.next_due) - now, clock)
            if now >= next_step:
                self._watchdog(now)
                self._step(now)
                next_step += period
                if now > next_step + period:  # fell behind by more than a step: do not try to catch up
                    next_step = now + period
            if now >= self.next_due:
                self._periodic(now)


def mission_params(mission: Mission) -> dict[str, float]:
    """The mission's hull, speed and gains as MAVLink parameters (names of at most 16 characters), e.g.
    ASV_M11, ASV_U_D, FT_K2, OBS_MU1, LOS_DELTA."""
    c = mission.controller
    out: dict[str, float] = {"ASV_U_D": mission.u_d}
    for prefix, obj in (("ASV", mission.vessel), ("LOS", c.guidance), ("OBS", c.observer), ("FT", c.ft),
                        ("DSC", c.dsc), ("PID", c.pid)):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                out[f"{prefix}_{f.name.upper()}"[:16]] = float(value)
    return out


def _by_msg_id(item: tuple[str, float]) -> int:
    return MSG_ID.get(item[0], 1 << 24)


def _name_of(msg_id: float) -> str | None:
    if not math.isfinite(msg_id):
        return None
    for name, mid in MSG_ID.items():
        if mid == int(msg_id):
            return name
    return None
