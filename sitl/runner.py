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

import select
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mission.mavlink.protocol import DENIED as MAV_MISSION_DENIED
from mission.mavlink.wire import AUTOPILOT_SYSID, to_usec
from mission.runs.record import CsvRecord
from mission.runs.sink import ViewSink
from mission.schema import Mission
from sitl import plans, schedule
from sitl.boat import Boat
from sitl.mavlink_io import (
    EKF_FLAGS_FIX,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_REQUEST_MESSAGE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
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
from sitl.parameters import answer_param, mission_params
from sitl.routing import Router, refusal_rule, refusals_text
from sitl.streams import GCS_DEFAULT_INTERVALS, LinkStreams, Streams, name_of, send_message

TRUTH_COLUMNS = (
    "time_usec", "t", "wall", "x", "y", "psi", "u", "v", "r",
    "tau_u", "tau_r", "d_u", "d_v", "d_r", "armed", "commanded", "cmd_usec",
)  # cmd_usec: the stamp of the state the command in force answered (HIL_ACTUATOR_CONTROLS time_usec; 0: none)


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
    operator_sysid: int = 255  # the ground station obeyed besides it (as ArduPilot's SYSID_MYGCS with SYSID_ENFORCE)


def open_truth_record(path: str | Path) -> CsvRecord:
    """The per-step truth record (TRUTH_COLUMNS), written as CSV at close."""
    return CsvRecord(path, TRUTH_COLUMNS)


class Vehicle(Boat):
    """Runs the boat; ``run()`` returns when stopped, disarmed (if asked) or at the duration.

    Its parts: the physics stepping (sitl/boat.py, the base); the state it sends, the inbound dispatch and whom
    it obeys (here); the ground-station streams (sitl/streams.py); the parameters (sitl/parameters.py); the
    mission store (sitl/plans.py); the routing (sitl/routing.py); the schedules (sitl/schedule.py). A
    personality (sitl/rover.py) overrides the hooks below."""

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
        self.links = [autopilot] + ([gcs] if gcs is not None else [])
        self.autopilot = autopilot
        self.gcs = gcs
        autopilot.name = "autopilot link"
        if gcs is not None:
            gcs.name = "gcs link"
        self.commander: tuple[int, int] | None = None  # (sysid, compid) that armed the boat: it alone drives
        self.refused: dict[tuple[str, str, int, int], int] = {}  # (what, link, sysid, compid) -> count
        self.log = log
        Boat.__init__(self, mission, cfg, truth, view, clock)
        self.streams = Streams(self)  # heartbeats and streams, per link
        self.stop_requested = False
        self.nav: NavReportIn | None = None  # the autopilot's last navigation report
        self.param_table = mission_params(mission)
        self.param_names = list(self.param_table)
        self.router = Router(self)
        self.seen = self.router.seen  # the link each (sysid, compid) was last heard on
        self.store = plans.open_store(self)

    @property
    def next_due(self) -> float:
        """The earliest wall time a heartbeat or stream is due."""
        return self.streams.next_due

    @next_due.setter
    def next_due(self, t: float) -> None:
        self.streams.next_due = t

    @property
    def next_heartbeat(self) -> float:
        return self.streams.next_heartbeat

    # ------------------------------------------------------------ personality hooks

    delegates_operator_commands = True  # the autopilot runs missions (the personality: its own modes)
    obeys_anyone = False  # uploads, clears, arming, streams: the operator's and the autopilot's system only
    # (the personality: ArduPilot's default, SYSID_ENFORCE 0, obeys any ground station)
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

    # ------------------------------------------------------------ the state sent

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
            who = (rec.source_system, rec.source_component)
            if not self.router.learn(who, link):
                self._refuse("a command", link, who, posing=True)
                link.send_ack(rec.command, MAV_RESULT_DENIED, *who)
            elif not self.router.route_command(link, rec):
                if self._obeys(link, who):
                    self._command(link, rec, now)
                else:
                    self._refuse(f"MAV_CMD {rec.command}", link, who, operator=True)
                    link.send_ack(rec.command, MAV_RESULT_DENIED, *who)
        elif isinstance(rec, MissionIn):
            if not self.router.learn(rec.peer, link):
                self._refuse("a mission message", link, rec.peer, posing=True)
            elif rec.kind in ("count", "item", "clear_all", "set_current") and not self._obeys(link, rec.peer):
                self._refuse("mission changes", link, rec.peer, operator=True)  # reading it stays anyone's
                if rec.kind != "set_current":
                    link.mission_ack(rec.peer, MAV_MISSION_DENIED, rec.mission_type)
            else:
                plans.handle_mission(self, link, rec, now)
        elif isinstance(rec, HeartbeatIn):
            if not self.router.learn((rec.source_system, rec.source_component), link):
                self._refuse("heartbeats", link, (rec.source_system, rec.source_component), posing=True)
            else:
                self.router.heard(link, rec)
        elif isinstance(rec, RelayIn):
            if self.router.learn(rec.source, link):
                self.router.relay(link, rec)
        elif isinstance(rec, NavReportIn):
            if link is self.autopilot:
                self.nav = rec
        elif isinstance(rec, ParamRequestIn):
            answer_param(link, rec, self.param_names, self.param_table, self._settable, self._set_param, self._event)
        return False

    # ------------------------------------------------------------ whom it obeys

    def _obeys(self, link: VehicleLink, who: tuple[int, int]) -> bool:
        """Whether this sender may change what the boat does (uploads, clears, arming, streams): the operator's
        ground station and the autopilot's system, or anyone on a signed link (only signed packets get in)."""
        return (self.obeys_anyone or link.signed
                or who[0] in (self.cfg.operator_sysid, self.cfg.autopilot_sysid))

    def _refuse(self, what: str, link: VehicleLink, who: tuple[int, int], operator: bool = False,
                posing: bool = False) -> None:
        """Count a refused input; say it once per (what, link, sender) in the event log, with the rule broken."""
        key = (what, link.name, *who)
        n = self.refused.get(key, 0)
        self.refused[key] = n + 1
        if n == 0:
            rule = refusal_rule(self.cfg, self.commander, who, operator, posing)
            self._event(f"{what} from {who[0]}:{who[1]} on the {link.name} refused: {rule}", "WARNING")

    def refused_text(self) -> str:
        """The refusals, in words, for the exit line."""
        return refusals_text(self.refused)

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
            for out in self.links:  # every link hears the arming at once: the autopilot stops on a disarm that is
                self._send_heartbeat(out)  # not its own, before the boat coasts into a divergence or is gone
        elif c.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = self.streams.set_interval(link, c.params[0], c.params[1], now)
            link.send_ack(c.command, MAV_RESULT_ACCEPTED if ok else MAV_RESULT_DENIED, c.source_system,
                          c.source_component)
        elif c.command == MAV_CMD_REQUEST_MESSAGE:
            name = name_of(c.params[0])
            if name is None:
                link.send_ack(c.command, MAV_RESULT_DENIED, c.source_system, c.source_component)
                return
            link.send_ack(c.command, MAV_RESULT_ACCEPTED, c.source_system, c.source_component)
            self._send_named(link, name)
        else:
            link.send_ack(c.command, MAV_RESULT_UNSUPPORTED, c.source_system, c.source_component)

    def _new_interval_due(self, streams: LinkStreams, name: str, now: float) -> float:
        """When a stream whose interval just changed next goes out: at once (the ardupilot-rover personality: at
        its old next send, as ArduPilot does)."""
        return now

    def _send_named(self, link: VehicleLink, name: str) -> None:
        """One named message (sitl/streams.py: what the vessel reports)."""
        send_message(self, link, name)

    def _periodic(self, now: float) -> None:
        """Send the heartbeats and streams due by now; set self.next_due."""
        self._heartbeats(now)
        self.next_due = min(self.next_heartbeat, self._streams(now))

    def _heartbeats(self, now: float) -> None:
        self.streams.heartbeats(now)

    def _streams(self, now: float, slack: float = 0.0) -> float:
        """Send every stream due by now + slack; returns the earliest next due time."""
        return self.streams.send_due(now, slack)

    # ------------------------------------------------------------ the loops (sitl/schedule.py)

    def poll(self, timeout: float, now_fn: Callable[[], float]) -> tuple[bool, float]:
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

    def done(self) -> bool:
        if self.stop_requested:
            return True
        if self.cfg.exit_on_disarm and self.was_armed and not self.armed:
            return True
        d = self.cfg.duration_s
        return d is not None and self.k * self.dt >= d - 1e-9

    def run(self) -> int:
        """Run until done; returns the number of steps taken (k)."""
        self._event(f"vehicle up: {self.mission.name}, {'lockstep' if self.cfg.lockstep else 'real time'}, "
                    f"{self.cfg.rate_hz:g} Hz")
        if self.cfg.lockstep:
            schedule.run_lockstep(self)
        else:
            schedule.run_realtime(self)
        return self.k
