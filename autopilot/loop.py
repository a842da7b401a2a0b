"""The autopilot process: its loop's schedule, what it knows of the boat, and the mode machine it runs.

The process is a mode machine (autopilot/modes/, a class per mode, as ArduPilot Rover's Rover/mode_*.cpp):

    standby -> preparing -> following <-> paused -> handed back -> standby

:meth:`Autopilot.set_mode` is the one place that calls exit() on the old mode and enter() on the new one; the
supervisor's failsafes (autopilot/supervisor.py) and the operator's requests (autopilot/operator.py) only ask
for modes. One-shot (``asv-autopilot MISSION``) starts a run as soon as the vehicle is there and exits when it
is handed back, with the run's exit code; a service (``--standby``) goes back to standby and waits for the
next start until it is stopped.

The schedule (this module's own work):

- real time: ticks against absolute deadlines 1 / (rate * speedup) apart; a late tick is counted as an overrun
  and the schedule moves on rather than catching up; every mode is updated once a tick;
- lockstep (this project's SITL): a mode that answers the vehicle's states (following, paused) is updated on
  every new state, whose answer the vehicle waits for; the other modes tick on the wall clock at the rate.

What it knows of the boat comes in through :meth:`Autopilot.pump`: the newest believed state (a state is
believed only if it could be the vehicle's next one: CLOCK_SLACK_S, MAX_SPEED_MPS), its age (TIMESYNC,
autopilot/clock.py), the vehicle's heartbeat, pre-arm report, navigation filter and texts, the acknowledgements
the handshakes wait for (autopilot/handshake.py), the mission protocol's answers, and the ground station's
heartbeat and commands.

The link is passed in (anything with the :class:`autopilot.mavlink_io.AutopilotLink` methods), and so is the clock,
so tests can drive the process directly.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autopilot.clock import MAX_AGE_S, VehicleClock
from autopilot.controller import PathFollowingController
from autopilot.divergence import Divergence
from autopilot.exits import (  # noqa: F401 - the exit codes are the loop's, re-exported for its callers
    EXIT_DIVERGED,
    EXIT_FAILED,
    EXIT_FENCE,
    EXIT_INTERRUPTED,
    EXIT_LINK_LOST,
    EXIT_NO_VEHICLE,
    EXIT_OK,
    EXIT_TAKEN_OVER,
    Stop,
)
from autopilot.gain_policy import guided_refusal, inner_loop_gains
from autopilot.mavlink_io import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    AckIn,
    AttitudeIn,
    CommandIn,
    GcsHeartbeatIn,
    GlobalPositionIn,
    HeartbeatIn,
    LocalPositionIn,
    MissionCurrentIn,
    MissionIn,
    NavIn,
    OriginIn,
    ReadyIn,
    SetCurrentIn,
    StateIn,
    TextIn,
    TimesyncIn,
)
from autopilot.modes import MODES, Mode
from autopilot.operator import Operator
from autopilot.plans import RunPlan
from autopilot.run import Run, open_tick_record, period_stats, write_run_files
from autopilot.safety import Safety
from autopilot.supervisor import Supervisor
from autopilot.surge import ITSMSurge
from autopilot.vehicle import PROFILES, Profile, StateAssembler, output_for
from mission.mavlink.ardupilot import rover_mode_name
from mission.mavlink.logs import TlogWriter
from mission.mavlink.protocol import Download, Upload
from mission.mavlink.wire import from_usec
from mission.runs.flags import ViewSink
from mission.runs.record import CsvRecord, new_run_folder
from mission.schema import Mission

STATUS_S = 0.5  # [s] wall time between status reports (asv-run's live status line)
# A state is believed only if it could be the vehicle's next one (issue: a forged ODOMETRY stamped far ahead
# made every genuine state look old; one 20 m off moved the path error). Against the last state believed:
CLOCK_SLACK_S = 0.5  # [s] its stamp may run this far ahead of twice the wall time since (times the speedup)
MAX_SPEED_MPS = 20.0  # [m/s] no boat this autopilot steers moves faster: a farther jump is not a state
POSITION_SLACK_M = 2.0  # [m] plus this, for position noise and a GNSS fix's jumps
# ... and within the outer gate, the boat's next state is where its velocity took it (an EKF's innovation gate):
JUMP_ACCEL_MPS2 = 5.0  # [m/s^2] give or take this much acceleration (plus POSITION_SLACK_M)
CONFIRM_STATES = 3  # states that agree with each other make a jump believed, once the believed stream stopped
TIMESYNC_S = 0.5  # [s] between TIMESYNC requests (wall time; lockstep: vehicle time)
TIMESYNC_FAST_S, TIMESYNC_FIRST = 0.05, 5  # the first few answers come quicker
ACKS_KEPT = 64  # COMMAND_ACKs remembered for the handshakes that wait for one
ASSEMBLED = (LocalPositionIn, GlobalPositionIn, AttitudeIn, OriginIn)  # ArduPilot's pieces of a state


@dataclass
class LoopConfig:
    """Timing in wall seconds; rate [Hz] and duration [s] in vehicle time."""

    rate_hz: float
    lockstep: bool = True
    speedup: float = 1.0
    duration_s: float | None = None  # None: each run's mission's [run] duration_s
    connect_timeout_s: float = 30.0
    stale_s: float = 0.25
    lost_s: float = 3.0
    arm_retries: int = 5
    arm_timeout_s: float = 1.0
    heartbeat_s: float = 1.0
    spin_s: float = 0.0002  # real time: spin this long before each tick instead of sleeping (timer precision)
    position: str = "local"  # ArduPilot: "local" (LOCAL_POSITION_NED) or "global" (GLOBAL_POSITION_INT)
    origin: str = "auto"  # ArduPilot: the path frame's origin, "auto", "mission", "ekf" or "home"
    command: str = "rc"  # ArduPilot MANUAL: "rc" (RC_CHANNELS_OVERRIDE) or "manual-control" (MANUAL_CONTROL)
    max_yaw_rate: float = 1.0  # ArduPilot GUIDED: the yaw-rate target's bound [rad/s]
    allow_unstable_hull: bool = False  # ArduPilot GUIDED: fly a hull autopilot.gain_policy.guided_refusal refuses
    ready_timeout_s: float = 120.0  # ArduPilot: wait this long for the pre-arm checks, retrying the arm [s]
    min_state_hz: float = 10.0  # ArduPilot: below this state rate (vehicle time) the run does not start [Hz]
    standby: bool = False  # a service: wait for starts, go back to standby after each run
    runs: Path | None = None  # a service's folder of run folders
    gcs_sysid: int = 255  # whose commands are obeyed (unsigned); any sender when the link is signed
    gcs_timeout_s: float = 5.0  # [s] no ground-station heartbeat this long while running: the GCS failsafe


class Autopilot:
    def __init__(
        self,
        mission: Mission,
        link: Any,
        cfg: LoopConfig,
        recorder: CsvRecord | None = None,
        log: Callable[[str], None] = print,
        clock: Callable[[], float] = time.monotonic,
        view: ViewSink | None = None,
        profile: Profile = PROFILES["sitl"],
        status: Callable[[dict[str, object]], None] | None = None,
        controller_kind: str | None = None,
        tlog: TlogWriter | None = None,
        view_for_run: Callable[[Path, Mission], ViewSink | None] | None = None,
        mission_text: str | None = None,
    ) -> None:
        self.mission = mission  # the mission file's
        self.link = link
        self.cfg = cfg
        self.log = log
        self.clock = clock
        self.profile = profile
        self.recorder, self.tlog, self.view = recorder, tlog, view  # one-shot: the process's files
        self.view_for_run = view_for_run  # a service: a view per run folder
        self.mission_text = mission_text
        self.controller_kind = controller_kind
        self.status_hook = status  # called with status() every STATUS_S of wall time
        self.assembler: StateAssembler | None = None
        if profile.telemetry == "ardupilot":
            origin = cfg.origin
            if origin == "auto":
                origin = "mission" if mission.origin_given else "ekf"
            self.assembler = StateAssembler(cfg.position, origin, (mission.origin.lat, mission.origin.lon))
        # what it knows of the boat
        self.latest: StateIn | None = None
        self.latest_wall = -math.inf
        self.states_seen = 0
        self.implausible = 0  # states ignored as not the vehicle's next one (see CLOCK_SLACK_S)
        self.limit_cycles = 0  # the limit-cycle guard's alarms, over every run (autopilot/supervisor.py)
        self.jumps = 0  # states held as not following the believed stream (see JUMP_ACCEL_MPS2)
        self.candidates: list[StateIn] = []  # the last ones, consistent with each other
        self.foreign_said: set[tuple[int, int]] = set()
        self.vehicle_hb: HeartbeatIn | None = None
        self.vehicle_wall = -math.inf  # wall time of its last heartbeat
        self.heartbeats = 0
        self.ready: ReadyIn | None = None  # the vehicle's pre-arm report (SYS_STATUS), when it gives one
        self.nav: NavIn | None = None  # the vehicle's navigation filter's report (EKF_STATUS_REPORT), if any
        self.last_text = ""  # the vehicle's last STATUSTEXT (why it refused to arm, say)
        self.text_repeats = 0
        self.acks: deque[tuple[int, AckIn]] = deque(maxlen=ACKS_KEPT)
        self.acks_seen = 0
        self.vclock = VehicleClock(cfg.lockstep, cfg.speedup)  # each state's age (TIMESYNC)
        self.next_timesync = -math.inf
        self.timesyncs_sent = 0
        self.age_said = False
        self.state_hz: float | None = None  # the delivered state rate [Hz of vehicle time], ArduPilot
        self.armed = False
        self.expected_mode: int | None = None  # the ArduPilot mode this autopilot set last (operator.py)
        self.transfer: Download | Upload | None = None  # the mission protocol's transfer in progress
        # the machine
        self.modes: dict[str, Mode] = {cls.name: cls(self) for cls in MODES}
        self.mode: Mode = self.modes["standby"]
        self.supervisor = Supervisor(self)
        self.operator = Operator(self)
        self.run: Run | None = None
        self.runs = 0
        self.last_run: Run | None = None
        self.failsafe = False  # stale state: zero thrust until states return
        self.steering = False  # True from the first command of a run: the heartbeat is then watched for takeover
        self.exit_code: int | None = None
        self.stop_requested = 0  # a signal number, set from a handler
        self.ended_by = ""  # why the last run ended, in words (loop.json, asv-run's summary)
        self.ticks = self.resent = 0  # over all runs
        self.next_heartbeat = self.next_status = -math.inf

    # ------------------------------------------------------------ plumbing

    def say(self, text: str, level: str = "INFO", operator: bool = False) -> None:
        """The log and the view; with operator, a STATUSTEXT for the ground station too (the transitions)."""
        self.log(f"asv-autopilot: {text}")
        view = self.run.view if self.run is not None else self.view
        if view is not None:
            view.event(from_usec(self.latest.time_usec) if self.latest is not None else 0.0, text, level)
        if operator:
            try:
                self.link.send_statustext(text, "WARNING" if level == "WARN" else level)
            except OSError:
                pass  # a ground station that cannot hear us changes nothing here

    def _heartbeat(self, now: float) -> None:
        """1 Hz of vehicle time (a sped-up SITL's GCS failsafe counts vehicle time)."""
        if now >= self.next_heartbeat:
            self.link.send_heartbeat(self.mode.active)
            self.next_heartbeat = now + self.cfg.heartbeat_s / (1.0 if self.cfg.lockstep else self.cfg.speedup)

    def acks_since(self, mark: int) -> list[AckIn]:
        return [ack for n, ack in self.acks if n > mark]

    def prearm_ok(self) -> bool:
        return self.ready is None or not self.ready.reports_prearm or self.ready.prearm_ok

    def nav_ok(self) -> bool:
        return self.nav is None or self.nav.ok

    def not_ready(self) -> str:
        """What the boat still waits for, in words."""
        if not self.prearm_ok():
            return "the vehicle's pre-arm checks"
        nav = self.nav
        return "" if nav is None or nav.ok else \
            f"the vehicle's EKF ({nav.missing()}; EKF_STATUS_REPORT flags {nav.flags:#x})"

    # ------------------------------------------------------------ inbound

    def pump(self, timeout: float) -> None:
        """Wait up to timeout for input and take in all there is."""
        self.link.wait(timeout)
        now = self.clock()
        assembler = self.assembler
        for raw, waited in self.link.poll_timed():
            # when it arrived, by the kernel's stamp: a loop the machine stalled reads late, and a state taken as
            # arrived when read is older than its age says (the state's age and the clock's answers use this)
            run = self.run
            if run is not None and waited > run.max_state_wait_s:
                run.max_state_wait_s = waited
            arrived = now - waited
            rec: object = raw
            if assembler is not None and isinstance(raw, ASSEMBLED):
                rec = assembler.feed(raw)
                if rec is None:
                    continue
            if isinstance(rec, StateIn):
                self._state(rec, arrived)
            elif isinstance(rec, HeartbeatIn):
                self._vehicle_heartbeat(rec, now)
            elif isinstance(rec, AckIn):
                self.acks_seen += 1
                self.acks.append((self.acks_seen, rec))
            elif isinstance(rec, ReadyIn):
                self.ready = rec
            elif isinstance(rec, NavIn):
                self._nav(rec)
            elif isinstance(rec, TimesyncIn):
                latest = self.latest
                self.vclock.reply(rec.tc1, rec.ts1, arrived, latest.time_usec if latest is not None else None,
                                  self.latest_wall)
            elif isinstance(rec, TextIn):
                self._text(rec)
            elif isinstance(rec, GcsHeartbeatIn):
                self.supervisor.gcs_heard(rec, now)
            elif isinstance(rec, CommandIn):
                self.operator.command(rec)
            elif isinstance(rec, SetCurrentIn):
                self.operator.set_current(rec)
            elif isinstance(rec, MissionIn):
                self._mission(rec, now)
            elif isinstance(rec, MissionCurrentIn):
                self.operator.mission_current(rec)
        foreign = getattr(self.link, "foreign", None)
        if foreign and len(foreign) > len(self.foreign_said):
            for who in foreign:
                if who not in self.foreign_said:
                    self.foreign_said.add(who)
                    vid = getattr(self.link, "vehicle", None) or ("?", "?")
                    self.say(f"ignoring {who[0]}:{who[1]}: state and acks are believed from the vehicle "
                             f"({vid[0]}:{vid[1]}) only", "WARN")

    def _state(self, rec: StateIn, now: float) -> None:
        latest = self.latest
        if latest is None or rec.time_usec > latest.time_usec:
            why = self._implausible(rec, now)
            if why is not None:
                self.implausible += 1
                if self.implausible == 1:
                    self.say(f"state ignored: {why}; such states are counted, not believed", "WARN")
                return
            if latest is not None and not self._consistent(latest, rec):
                self._candidate(rec, now)
                return
            self._believe(rec, now)
            return
        run = self.run
        if (self.cfg.lockstep and run is not None and rec.time_usec == latest.time_usec == run.last_used_usec
                and rec == latest and run.last_out is not None):
            # the vehicle sent this state again: our answer to it was lost; answer it again at once rather than
            # stall until the stale-state failsafe
            run.resent += 1
            self.resent += 1
            run.output.send(self.link, *run.last_out)

    def _believe(self, rec: StateIn, now: float) -> None:
        self.latest = rec
        self.latest_wall = now
        self.states_seen += 1
        if self.states_seen == 1:  # ask for the vehicle's clock before the first command needs it
            self.ask_clock(now, rec.time_usec)

    def _implausible(self, rec: StateIn, now: float) -> str | None:
        """Why rec cannot be the vehicle's next state after the last one believed, or None if it can."""
        last = self.latest
        if last is None:
            return None
        dt = (rec.time_usec - last.time_usec) * 1e-6
        wall = max(0.0, now - self.latest_wall)
        ahead = 2.0 * wall * max(1.0, self.cfg.speedup) + CLOCK_SLACK_S
        if dt > ahead:
            return (f"stamped {dt:.3f} s after the last state, {wall:.3f} s of wall time later (more than "
                    f"{ahead:.3f} s: not the vehicle's clock)")
        jump = math.hypot(rec.x - last.x, rec.y - last.y)
        if not jump <= MAX_SPEED_MPS * dt + POSITION_SLACK_M:
            return f"{jump:.1f} m from the last state in {dt:.3f} s (faster than {MAX_SPEED_MPS:g} m/s)"
        return None

    @staticmethod
    def _consistent(last: StateIn, rec: StateIn) -> bool:
        """Could rec follow last, as the boat moves? Its position within POSITION_SLACK_M plus half of JUMP_ACCEL_MPS2
        dt^2 of where last's velocity would have taken it (the innovation an EKF gates on)."""
        dt = (rec.time_usec - last.time_usec) * 1e-6
        c, s = math.cos(last.psi), math.sin(last.psi)
        px = last.x + (last.u * c - last.v * s) * dt
        py = last.y + (last.u * s + last.v * c) * dt
        return math.hypot(rec.x - px, rec.y - py) <= POSITION_SLACK_M + 0.5 * JUMP_ACCEL_MPS2 * dt * dt

    def _candidate(self, rec: StateIn, now: float) -> None:
        """A state that cannot follow the believed one: held, with those consistent with it, as a stream of its
        own. It is believed only once CONFIRM_STATES of them agree and the believed stream has been quiet for the
        stale timeout (a real jump: an EKF's reset, a GNSS fix that moved); one forged state, or ten, while the
        boat's own states go on, is never steered on."""
        cand = self.candidates
        if cand and (self._consistent(cand[-1], rec) and rec.time_usec > cand[-1].time_usec):
            cand.append(rec)
        else:
            cand[:] = [rec]
            self.jumps += 1
            if self.jumps == 1:
                self.say(f"state held: {math.hypot(rec.x - self.latest.x, rec.y - self.latest.y):.1f} m from where "
                         "the believed stream puts the boat; believed only if the states after it agree and the "
                         "believed stream stops", "WARN")
        if len(cand) >= CONFIRM_STATES and now - self.latest_wall > self.cfg.stale_s:
            self.say(f"the boat's state jumped: {len(cand)} states agree and the old stream stopped; believing "
                     "the new one", "WARN", operator=True)
            self.latest = None  # the jump is believed whole: its states stand for themselves
            for c in cand:
                self._believe(c, now)
            cand.clear()

    def _vehicle_heartbeat(self, hb: HeartbeatIn, now: float) -> None:
        first = self.vehicle_hb is None
        if first or now - self.vehicle_wall > self.cfg.lost_s:
            self.say(f"vehicle {hb.source_system}:{hb.source_component} {'found' if first else 'back'} "
                     f"(MAV_TYPE {hb.mav_type})")
            if hb.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA and self.profile.drive_mode is None:
                self.say("warning: the vehicle is ArduPilot, which sends no ODOMETRY and takes no "
                         "HIL_ACTUATOR_CONTROLS: did you mean --vehicle ardupilot-rover?", "WARN")
        previous = self.vehicle_hb
        self.vehicle_hb = hb
        self.vehicle_wall = now
        self.heartbeats += 1
        self.operator.vehicle_heartbeat(hb, previous)

    def _nav(self, rec: NavIn) -> None:
        if self.armed and self.nav is not None and self.nav.ok and not rec.ok:
            self.say(f"the vehicle's EKF lost its fix ({rec.missing()}; EKF_STATUS_REPORT flags {rec.flags:#x}): "
                     "the state may no longer be the boat's", "WARN")
        elif self.armed and self.nav is not None and not self.nav.ok and rec.ok:
            self.say("the vehicle's EKF has its fix again")
        self.nav = rec

    def _text(self, rec: TextIn) -> None:
        if rec.text == self.last_text:  # ArduPilot repeats some twice a second ("Field Elevation Set")
            self.text_repeats += 1
            return
        if self.text_repeats:
            self.say(f"vehicle said that {self.text_repeats} more time{'s' if self.text_repeats > 1 else ''}")
            self.text_repeats = 0
        self.last_text = rec.text
        self.say(f"vehicle says: {rec.text}")

    def _mission(self, rec: MissionIn, now: float) -> None:
        t = self.transfer
        peer = self.link.vehicle or (1, 1)
        if t is None:
            return
        if isinstance(t, Download):
            if rec.kind == "count":
                t.on_count(peer, rec.n, rec.mission_type, now)
            elif rec.kind == "item" and rec.item is not None:
                t.on_item(peer, rec.item, now)
            elif rec.kind == "ack":
                t.on_ack(peer, rec.n, rec.mission_type, now)
        elif rec.kind == "request":
            t.on_request(peer, rec.n, rec.mission_type, now)
        elif rec.kind == "ack":
            t.on_ack(peer, rec.n, rec.mission_type, now)

    def forget_vehicle(self) -> None:
        """The vehicle was silent for the lost timeout: what comes next may be a rebooted one (a new clock, new
        stream rates, maybe a new EKF origin). Its next state is believed afresh."""
        self.latest, self.latest_wall = None, -math.inf
        self.candidates.clear()
        self.vclock = VehicleClock(self.cfg.lockstep, self.cfg.speedup)
        self.next_timesync, self.timesyncs_sent, self.age_said = -math.inf, 0, False
        self.ready, self.nav, self.state_hz = None, None, None
        if self.assembler is not None:
            a = self.assembler
            self.assembler = StateAssembler(a.position, a.origin, a.origins["mission"])

    # ------------------------------------------------------------ the clock

    def ask_clock(self, now: float, answering_usec: int) -> None:
        """A TIMESYNC request (autopilot/clock.py), sent while answering the state stamped answering_usec."""
        self.link.send_timesync(self.vclock.request(now, answering_usec))
        self.timesyncs_sent += 1

    def age(self, s: StateIn, t: float, now: float) -> float:
        """How old s is now [s], by the vehicle's clock (autopilot/clock.py); asks for the clock on the way: in
        lockstep before the answer to s, so the vehicle, frozen until it, answers with the time s waits at.
        Unknown (no answer yet, or a vehicle that gives none): 0, said once after 5 requests."""
        vc = self.vclock
        due_at = t if self.cfg.lockstep else now
        if due_at >= self.next_timesync:
            self.ask_clock(now, s.time_usec)
            fast = vc.answers < TIMESYNC_FIRST  # a few at once first: the shortest round trip wins
            self.next_timesync = due_at + (TIMESYNC_FAST_S if fast and not self.cfg.lockstep else TIMESYNC_S)
        age = vc.age(s.time_usec, self.latest_wall if s is self.latest else now, now)
        if age is None and vc.unbelieved and not self.age_said:
            self.age_said = True
            self.say(f"the vehicle's clock gives states over {MAX_AGE_S:g} s old (a clock at another rate than "
                     "ours?): not believed, the age is taken as 0; set [estimator] state_age_s if it is known",
                     "WARN")
        if age is None:
            unknown = self.mission.estimator.state_age_s is None  # [estimator] state_age_s replaces it
            if self.timesyncs_sent > TIMESYNC_FIRST and not self.age_said and unknown:
                self.age_said = True
                self.say(f"the vehicle answers no TIMESYNC ({self.timesyncs_sent} asked): the age of its states is "
                         "taken as 0; set [estimator] state_age_s if it is known", "WARN")
            return 0.0
        return age

    # ------------------------------------------------------------ runs

    def set_mode(self, name: str, why: str, **kw: Any) -> None:
        """Leave the current mode and enter another: the one place modes change (Rover::set_mode)."""
        old = self.mode
        old.exit()
        self.mode = self.modes[name]
        self.next_heartbeat = -math.inf  # the ground station sees the new MAV_STATE at once
        self.mode.enter(why, **kw)
        if old is not self.mode and self.cfg.standby:
            self.log(f"asv-autopilot: mode {old.name} -> {self.mode.name}")

    def frame_origin(self) -> tuple[float, float, float]:
        """lat, lon [deg], alt [m] of the path's NED frame: the mission's origin, or the boat's EKF origin or home
        (ArduPilot: --origin), once known."""
        o = self.mission.origin
        if self.assembler is not None:
            known = self.assembler.frame_origin()
            if known is not None:
                return (known[0], known[1], o.alt)
        return (o.lat, o.lon, o.alt)

    def new_run(self, plan: RunPlan, items: Any = None) -> Run:
        """The run's laws, outputs, checks and files; in a service, a run folder of its own."""
        m, cfg, profile = plan.mission, self.cfg, self.profile
        inner = inner_loop_gains(m.controller, m.vessel, m.u_d) if profile.vehicle_inner_loops else None
        if inner is not None:  # the boat closes the yaw-rate loop: a heading gain for its loop, not ours
            plan = dataclasses.replace(plan, mission=dataclasses.replace(m, controller=inner[0]))
            m = plan.mission
            self.say(f"{profile.name}: the boat's own yaw-rate loop steers: a heading gain for its loop ({inner[1]})")
        stability = m.vessel.straight_line_stability(m.u_d)
        unstable = guided_refusal(m.vessel, m.u_d) if profile.vehicle_inner_loops else None
        if unstable is not None:  # not refused (self.refusal): --allow-unstable-hull
            self.say(f"warning: {profile.name}: flown as told (--allow-unstable-hull), though {unstable}")
        elif profile.vehicle_inner_loops and stability < 0.0:
            self.say(f"warning: {profile.name}: this hull is directionally unstable at u_d {m.u_d:g} m/s "
                     f"(d22 d33 + m11 (m11 - m22) u_d^2 = {stability:.3g} < 0), slowly (a straight run departs "
                     f"at {m.vessel.divergence_rate(m.u_d):.2f} 1/s): the boat's own yaw-rate loop holds it on "
                     "the laws' soft heading gain; where it may, fly MANUAL (--vehicle ardupilot-rover)")
        self.runs += 1
        ctrl = PathFollowingController(m, kind=self.controller_kind, rate_hz=cfg.rate_hz,
                                       vehicle_inner_loops=profile.vehicle_inner_loops)
        ctrl.warm()  # before arming: no early tick stalls on the filter's gains
        output = output_for(profile, m.vessel, m.actuator, m.u_d, cfg.lockstep, cfg.command, cfg.max_yaw_rate)
        run = Run(self.runs, plan, ctrl, output, Safety(m, self.duration(m)),
                  Divergence(m.run.max_cross_track_m, open_loop=bool(m.maneuvers)))
        if cfg.runs is None:  # one-shot: the process's files
            run.record, run.tlog, run.view, run.owns_files = self.recorder, self.tlog, self.view, False
        else:
            try:
                run.folder = new_run_folder(cfg.runs, f"{self.runs:03d}-{m.name}")
                write_run_files(run.folder, self.mission_text, items)
                run.record = open_tick_record(run.folder / "autopilot.csv")
                run.tlog = TlogWriter(run.folder / "autopilot.tlog")
                self.link.tlog = run.tlog
                run.view = self.view_for_run(run.folder, m) if self.view_for_run is not None else None
            except OSError as exc:  # a full disk must not stop the boat from being steered: said, then run on
                self.say(f"cannot write the run folder under {cfg.runs}: {exc}; running without one", "WARN")
        self.run = run
        self.steering = False
        return run

    def refusal(self, mission: Mission) -> str | None:
        """Why this profile does not start a run of ``mission`` (GUIDED on a hull its own yaw-rate loop cannot
        hold: autopilot.gain_policy.guided_refusal, unless --allow-unstable-hull); None where it may."""
        if not self.profile.vehicle_inner_loops or self.cfg.allow_unstable_hull:
            return None
        why = guided_refusal(mission.vessel, mission.u_d)
        return None if why is None else f"{self.profile.name}: {why}; --allow-unstable-hull flies it anyway"

    def duration(self, mission: Mission) -> float:
        """A run's length [s of vehicle time]: --duration, or its mission's [run] duration_s."""
        return self.cfg.duration_s if self.cfg.duration_s is not None else mission.run.duration_s

    def end_run(self, code: int, why: str) -> None:
        """After the hand-back: the run's files closed; a service goes back to standby, one-shot exits."""
        self._close_run(code, why)
        if self.cfg.standby and not self.stop_requested:
            self.set_mode("standby", why)
        else:
            self.exit_code = code

    def _close_run(self, code: int, why: str) -> None:
        run = self.run
        self.ended_by = why
        self.steering = False
        self.failsafe = False
        if run is not None:
            run.code, run.ended_by = code, why
            self.ticks += run.ticks
            run.close(self.stats(code), lambda s: self.say(s, "WARN"))
            self.link.tlog = self.tlog
            self.last_run = run
            self.run = None

    def restart(self, why: str, first_item: int | None) -> None:
        """A start while following: this run ends where it is (zero thrust, the boat stays armed and in its mode)
        and the next one is prepared at once, on the vehicle's plan as it is now."""
        self.zero()
        self.say("started again: reading the plan once more", operator=True)
        self._close_run(EXIT_OK, f"started again ({why})")
        self.set_mode("preparing", f"started: {why}", first_item=first_item)

    def hand_back(self, code: int, why: str) -> None:
        """Stop steering and hand the boat back (autopilot/modes/handed_back.py), once."""
        if self.mode.name == "handed back":
            return
        self.set_mode("handed back", why, code=code)

    def stats(self, code: int) -> dict[str, object]:
        run = self.run or self.last_run
        stats = run.loop_stats() if run is not None else period_stats([], 0)
        return {"exit_code": code, "ended_by": self.ended_by, "ticks": (run.ticks if run else 0),
                "lockstep": self.cfg.lockstep, "vehicle": self.profile.name, "max_yaw_rate": self.cfg.max_yaw_rate,
                "rejected": getattr(self.link, "rejected", 0), "implausible_states": self.implausible,
                "resent_states": self.resent, "foreign": sum(getattr(self.link, "foreign", {}).values()), **stats}

    def zero(self) -> None:
        """No thrust, no turn (a stale state, a pause, the hand-back)."""
        run = self.run
        if run is None:
            return
        run.last_out = None  # after a zero, a resent state gets no older command again
        run.output.zero(self.link, self.latest.time_usec if self.latest is not None else 0, self.armed)

    def rejoin(self, near: float | None) -> None:
        """A fresh start of the laws at the path point nearest the boat: near the parameter ``near`` (a resume:
        within the boat's distance plus 20 m of arc of where it paused), or anywhere on the run's range."""
        run, s = self.run, self.latest
        if run is None or s is None:
            return
        m = run.mission
        path = m.path.path
        lo, hi = m.theta_search_range()
        if near is not None:
            px, py, dx, dy, _, _ = path.eval(near)
            window = (math.hypot(s.x - px, s.y - py) + 20.0) / max(math.hypot(dx, dy), 1e-9)
            lo, hi = max(lo, near - window), min(hi, near + window)
        theta = path.closest_theta(s.x, s.y, lo, hi)
        run.rewinds_before = run.rewinds
        run.controller = PathFollowingController(m, kind=self.controller_kind, rate_hz=self.cfg.rate_hz,
                                                 vehicle_inner_loops=self.profile.vehicle_inner_loops)
        if near is not None and isinstance(run.controller.surge, ITSMSurge):
            run.controller.surge.reach()  # back up to speed by (39), not on (37)'s slow surface
        run.placed(theta)
        run.divergence = Divergence(m.run.max_cross_track_m, open_loop=bool(m.maneuvers))  # from rest again
        self.zero()
        run.controller.warm()  # after the zero: the safe gains' restart comes mid-run, on a swinging boat
        x, y = path.point(theta)
        self.say(f"rejoining the path at theta = {theta:.2f}, {math.hypot(x - s.x, y - s.y):.1f} m away")

    # ------------------------------------------------------------ status

    def status(self, now: float) -> dict[str, object]:
        """What a live status line shows: vehicle time [s], y_e [m], u [m/s], phase, state age [s], counts."""
        s, run = self.latest, self.run or self.last_run
        mode = self.vehicle_hb.custom_mode if self.vehicle_hb is not None else None
        dg = run.controller.diag if run is not None else None
        phase = {"following": "steering", "preparing": "starting", "handed back": "ended"}.get(self.mode.name,
                                                                                            self.mode.name)
        if self.exit_code is not None:
            phase = "ended"
        elif self.failsafe:
            phase = "failsafe"
        return {
            "t": from_usec(s.time_usec) if s is not None else None,
            "y_e": dg.y_e if dg is not None and run is not None and run.ticks else None,
            "u": s.u if s is not None else None, "theta": dg.theta if dg is not None else None,
            "phase": phase, "mode": rover_mode_name(mode) if mode is not None and self.profile.drive_mode is not None
            else None, "state_age": now - self.latest_wall if math.isfinite(self.latest_wall) else None,
            "ticks": self.ticks + (self.run.ticks if self.run is not None else 0),
            "overruns": run.overruns if run is not None else 0, "run": run.number if run is not None else 0,
        }

    def _report(self, now: float) -> None:
        if self.status_hook is not None and now >= self.next_status:
            self.next_status = now + STATUS_S
            self.status_hook(self.status(now))

    # ------------------------------------------------------------ the schedule

    def _periodic(self, now: float) -> None:
        self._heartbeat(now)
        self._report(now)
        if self.transfer is not None and not self.transfer.done:
            self.transfer.tick(now)
        self.supervisor.tick(now)

    def _interrupt(self) -> None:
        """Ctrl-C or SIGTERM: a run is handed back first; then the process exits."""
        if self.run is not None and self.mode.name != "handed back":
            self.say("interrupted: handing back", "WARN", operator=True)
            self.hand_back(EXIT_INTERRUPTED, "interrupted: handing back")
        elif self.mode.name != "handed back":
            self.exit_code = EXIT_INTERRUPTED

    def loop(self) -> int:
        """Run the machine until it exits; returns the exit code. An error of the autopilot's own (a bug) is
        logged with its traceback and hands the boat back; a service then stands by again."""
        self.set_mode("standby", "started")
        while True:
            try:
                return self._loop()
            except Exception as exc:  # the boat is handed back whatever went wrong here
                import traceback

                self.log(f"asv-autopilot: internal error: {exc!r}\n{traceback.format_exc()}")
                if self.mode.name == "handed back" or self.run is None:
                    if self.run is not None:
                        self._close_run(EXIT_FAILED, f"internal error: {exc!r}")
                    if not self.cfg.standby:
                        return EXIT_FAILED
                    self.set_mode("standby", f"internal error: {exc!r}")
                else:
                    self.hand_back(EXIT_FAILED, f"internal error: {exc!r}")

    def _loop(self) -> int:
        clock = self.clock
        period = 1.0 / (self.cfg.rate_hz * (1.0 if self.cfg.lockstep else self.cfg.speedup))
        next_tick = clock()
        last_tick = math.nan
        spin = self.cfg.spin_s
        while self.exit_code is None:
            if self.stop_requested:
                self._interrupt()
                if self.exit_code is not None:
                    break
            if self.cfg.lockstep and self.mode.answers_states:  # a tick per new state, which the vehicle waits for
                now = clock()
                timeout = self.cfg.stale_s - (now - self.latest_wall)
                self.pump(timeout if timeout > 0.0 else self.cfg.stale_s)
                now = clock()
                self._periodic(now)
                self.mode.update(now, 0.0)
                next_tick = now
                continue
            now = clock()
            if self.mode.updates_on_input:  # a handshake goes on as soon as the vehicle answers, not at the next tick
                self.pump(max(0.0, next_tick - now))
                now = clock()
                self._periodic(now)
                mode = self.mode
                mode.update(now, 0.0)
                if self.mode is not mode:
                    next_tick = now  # the next mode's first tick at once (the first command, as soon as armed)
                elif now >= next_tick:
                    next_tick = now + period
                continue
            while now < next_tick - spin:  # sleep in select, taking input in, until just before the tick
                self.pump(next_tick - spin - now)
                now = clock()
            while now < next_tick:  # then spin: select's wake-up is late by up to the timer slack
                self.pump(0.0)
                now = clock()
            run = self.run
            if now > next_tick + period:  # missed at least one whole tick
                if run is not None and self.mode.name == "following":
                    run.overruns += 1
                next_tick = now
            measured = now - last_tick
            if run is not None and self.mode.name == "following" and math.isfinite(measured):
                run.periods.append(measured)
            last_tick = now
            next_tick += period
            self._periodic(now)
            self.mode.update(now, measured if math.isfinite(measured) else 0.0)
        if self.status_hook is not None:  # the last word, whatever the reporting interval
            self.status_hook(self.status(self.clock()))
        return self.exit_code

    def loop_stats(self) -> dict[str, float | int | None]:
        run = self.run or self.last_run
        return run.loop_stats() if run is not None else period_stats([], 0)

    def loop_stats_text(self) -> str:
        st = self.loop_stats()
        run = self.run or self.last_run
        def ms(key: str) -> str:
            v = st[key]
            return "-" if v is None else f"{v * 1e3:.3f}"

        text = (f"loop: period p50 {ms('period_p50')} ms, p99 {ms('period_p99')} ms, max {ms('period_max')} ms, "
                f"{st['overruns']} overruns in {run.ticks if run else 0} ticks")
        if run is not None and not self.cfg.lockstep:
            text += (f"; {run.held_ticks} ticks found no new state (the last command stood), states waited up to "
                     f"{run.max_state_wait_s * 1e3:.1f} ms in the socket, {run.late_states} states over "
                     f"{MAX_AGE_S:g} s old held, {run.rewinds} found the vehicle's clock behind the last "
                     "command's time (its time retaken)")
        return text

