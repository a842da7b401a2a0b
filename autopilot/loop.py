"""The autopilot's run loop: connect, prepare, arm, steer at a fixed rate, fail safe, hand back.

Sequence: wait for the vehicle's HEARTBEAT; on an ArduPilot boat (the
profile, autopilot/vehicle.py) request the telemetry streams
(MAV_CMD_SET_MESSAGE_INTERVAL, since Rover's default is 1 Hz); wait for a
first state (nothing is armed that the autopilot cannot see); on ArduPilot
switch to the profile's mode (MAV_CMD_DO_SET_MODE, checked
by COMMAND_ACK and then by the heartbeat's custom_mode); arm
(MAV_CMD_COMPONENT_ARM_DISARM, checked by COMMAND_ACK and, on ArduPilot, by
the heartbeat's armed bit; retried); then steer:

- lockstep: answer every new state (ODOMETRY) with the command computed on
  it, stamped with that state's time_usec;
- real time: tick against absolute deadlines 1 / (rate * speedup) apart and
  run the controller on the latest state; a late tick is counted as an
  overrun and the schedule moves on rather than catching up.

Failsafe: when no new state has arrived for ``stale_s`` of wall time the
loop commands zero thrust and says so; when states return it resumes on the
path (the controller restarts its observer across the gap). If no state
arrives for ``lost_s``, the vehicle is declared lost: zero command, disarm
request, exit code EXIT_LINK_LOST.

Divergence (autopilot/divergence.py, the same rules as asv-sim): a
non-finite state or command, u <= 0 once under way, or a path error past
``[run] max_cross_track_m`` ends the run with EXIT_DIVERGED (3), handing
back. Safety (autopilot/safety.py): outside the fence, the run ends
(EXIT_FENCE); above the speed limit, forward thrust is withheld. Operator
takeover: once steering, a heartbeat with another mode than the profile's,
or disarmed, means someone else is in charge: the autopilot stops
commanding at once (it only hands the RC channels back), says so, and
exits EXIT_TAKEN_OVER without touching mode or arming.

End: at the end of the path (theta >= [path] theta_max) or of the
duration (vehicle time), and on a fence breach, a lost link or Ctrl-C, the
loop hands back: zero command, RC channels released, HOLD (ArduPilot),
disarm.

The link is passed in (anything with the :class:`autopilot.link.AutopilotLink`
methods), and so is the clock, so tests can drive the loop directly.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from autopilot.clock import MAX_AGE_S, VehicleClock
from autopilot.controller import PathFollowingController
from autopilot.divergence import Divergence
from autopilot.link import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_CMD_SET_MESSAGE_INTERVAL,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    AckIn,
    HeartbeatIn,
    Inbound,
    NavIn,
    ReadyIn,
    StateIn,
    TextIn,
    TimesyncIn,
)
from autopilot.safety import Safety
from autopilot.vehicle import PROFILES, Output, Profile, StateAssembler, output_for
from mission.flags import ViewSink
from mission.paths import PathError
from mission.record import Record
from mission.schema import Mission
from mission.wire import ROVER_LOOP_HZ, from_usec, rover_mode_name

EXIT_OK, EXIT_FAILED, EXIT_DIVERGED, EXIT_NO_VEHICLE, EXIT_LINK_LOST, EXIT_FENCE, EXIT_TAKEN_OVER = 0, 1, 3, 4, 5, 6, 7
EXIT_INTERRUPTED = 130
STATUS_S = 0.5  # [s] wall time between status reports (asv-run's live status line)
STREAM_STEPS = (1.0, 0.8, 0.5, 0.4, 0.25, 0.2)  # fractions of the control rate tried for a refused stream
ARM_RETRY_S = 2.0  # [s] between arming attempts while the boat refuses
RATE_SAMPLES = 11  # states whose timestamps give the delivered state rate (their mean rate)
# A state is believed only if it could be the vehicle's next one (issue: a forged ODOMETRY stamped far ahead
# made every genuine state look old; one 20 m off moved the path error). Against the last state believed:
CLOCK_SLACK_S = 0.5  # [s] its stamp may run this far ahead of twice the wall time since (times the speedup)
MAX_SPEED_MPS = 20.0  # [m/s] no boat this autopilot steers moves faster: a farther jump is not a state
POSITION_SLACK_M = 2.0  # [m] plus this, for position noise and a GNSS fix's jumps
RESUME_M = 5.0  # [m] a first state farther than this from the mission's [start] resumes at the nearest path point
TIMESYNC_S = 0.5  # [s] between TIMESYNC requests (wall time; lockstep: vehicle time)
TIMESYNC_FAST_S, TIMESYNC_FIRST = 0.05, 5  # the first few answers come quicker
NAV_REPORT_S = 0.25  # [s] vehicle time between navigation reports to this project's SITL (for ground stations)
RECORD_COLUMNS = (
    "time_usec", "t", "wall", "x", "y", "psi", "u", "v", "r", "theta", "x_e", "y_e", "psi_d", "psi_F",
    "alpha", "beta1", "tau_u", "tau_r", "d_hat_u", "d_hat_v", "d_hat_r", "period", "compute", "failsafe",
    "age",
)  # age [s]: how far the state was carried forward (its measured age plus the output delay)


class Link(Protocol):
    def wait(self, timeout: float) -> bool: ...
    def poll(self) -> list[Inbound]: ...
    def send_heartbeat(self) -> None: ...
    def send_timesync(self, ts1_ns: int) -> None: ...
    def send_nav_report(self, psi_d: float, psi_F: float, dist_m: float, y_e: float, speed_error: float,
                        seq: int, total: int) -> None: ...
    def send_controls(self, time_usec: int, surge: float, yaw: float, armed: bool, lockstep: bool) -> None: ...
    def send_arm(self, arm: bool) -> None: ...
    def send_set_mode(self, custom_mode: int) -> None: ...
    def send_message_interval(self, name: str, interval_us: float) -> None: ...
    def send_request_message(self, name: str) -> None: ...
    def send_rc_override(self, steering_pwm: int, throttle_pwm: int) -> None: ...
    def send_rc_release(self) -> None: ...
    def send_manual_control(self, steering: float, throttle: float) -> None: ...
    def send_velocity_yaw_rate(self, time_usec: int, vn: float, ve: float, yaw_rate: float) -> None: ...


@dataclass
class LoopConfig:
    """Timing in wall seconds; rate [Hz] and duration [s] in vehicle time."""

    rate_hz: float
    lockstep: bool = True
    speedup: float = 1.0
    duration_s: float | None = None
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
    ready_timeout_s: float = 120.0  # ArduPilot: wait this long for the pre-arm checks, retrying the arm [s]
    min_state_hz: float = 10.0  # ArduPilot: below this state rate (vehicle time) the run does not start [Hz]


class Stop(Exception):  # noqa: N818 - control flow that ends the run, not always an error
    """Raised inside the loop to end it with an exit code and a message."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


def Recorder(path: str | Path) -> Record:
    """The per-tick diagnostics record (RECORD_COLUMNS), written as CSV at close."""
    return Record(path, RECORD_COLUMNS)


class AutopilotLoop:
    def __init__(
        self,
        mission: Mission,
        controller: PathFollowingController,
        link: Link,
        cfg: LoopConfig,
        recorder: Record | None = None,
        log: Callable[[str], None] = print,
        clock: Callable[[], float] = time.monotonic,
        view: ViewSink | None = None,
        profile: Profile = PROFILES["sitl"],
        status: Callable[[dict[str, object]], None] | None = None,
    ) -> None:
        self.mission = mission
        self.profile = profile
        self.output: Output = output_for(profile, mission.vessel, mission.actuator, mission.u_d, cfg.lockstep,
                                         cfg.command, cfg.max_yaw_rate)
        self.assembler: StateAssembler | None = None
        if profile.telemetry == "ardupilot":
            origin = cfg.origin
            if origin == "auto":
                origin = "mission" if mission.origin_given else "ekf"
            self.assembler = StateAssembler(cfg.position, origin, (mission.origin.lat, mission.origin.lon))
        self.safety = Safety(mission, cfg.duration_s)
        self.divergence = Divergence(mission.run.max_cross_track_m, open_loop=bool(mission.maneuvers))
        self.ended_by = ""  # why the run ended, in words (loop.json, asv-run's summary)
        self.steering = False  # True from the first command on: the heartbeat is then watched for takeover
        self.vehicle_hb: HeartbeatIn | None = None
        self.view = view  # see mission/view.py
        self.ctrl = controller
        self.link = link
        self.cfg = cfg
        self.recorder = recorder
        self.log = log
        self.clock = clock
        self.stop_requested = 0  # a signal number, set from a handler
        self.latest: StateIn | None = None
        self.latest_wall = -math.inf
        self.last_used_usec = -1
        self.implausible = 0  # states ignored as not the vehicle's next one (see CLOCK_SLACK_S)
        self.foreign_said: set[tuple[int, int]] = set()
        self.resent = 0  # lockstep: states the vehicle sent again (our answer was lost), answered again
        self._last_out: tuple | None = None  # the last command's Output.send arguments, to answer a resend
        self.vclock = VehicleClock(cfg.lockstep, cfg.speedup)  # each state's age (TIMESYNC)
        self.next_timesync = -math.inf  # wall time (real time) or vehicle time (lockstep) of the next request
        self.timesyncs_sent = 0
        self.age_said = False
        self.failsafe = False
        self.armed = False
        self.ticks = 0
        self.overruns = 0
        self.periods: list[float] = []
        self.next_heartbeat = -math.inf
        self.tau = (0.0, 0.0)
        self.status_hook = status  # called with status() every STATUS_S of wall time while steering
        self.ready: ReadyIn | None = None  # the vehicle's pre-arm report (SYS_STATUS), when it gives one
        self.nav: NavIn | None = None  # the vehicle's navigation filter's report (EKF_STATUS_REPORT), if any
        self.last_text = ""  # the vehicle's last STATUSTEXT (why it refused to arm, say)
        self.text_repeats = 0  # how many times since it was said (a repeat is counted, not said again)
        self.states_seen = 0
        self.state_hz: float | None = None  # the delivered state rate [Hz of vehicle time], ArduPilot
        self.t0: float | None = None  # vehicle time of the first command [s]: the run's duration counts from it
        self.next_status = -math.inf
        self.next_nav_report = -math.inf  # vehicle time [s]
        path = mission.path
        self._path_end = path.path.point(path.theta_max) if path.theta_max is not None else None
        self._knots: list[float] = list(getattr(path.path, "knots", []))  # a waypoint path's waypoints

    # ------------------------------------------------------------ plumbing

    def _say(self, text: str, level: str = "INFO") -> None:
        self.log(f"asv-autopilot: {text}")
        if self.view is not None:
            t = from_usec(self.latest.time_usec) if self.latest is not None else 0.0
            self.view.event(t, text, level)

    def _heartbeat(self, now: float) -> None:
        """1 Hz of vehicle time (a sped-up SITL's GCS failsafe counts vehicle time)."""
        if now >= self.next_heartbeat:
            self.link.send_heartbeat()
            self.next_heartbeat = now + self.cfg.heartbeat_s / (1.0 if self.cfg.lockstep else self.cfg.speedup)

    def _pump(self, timeout: float) -> list[Inbound]:
        """Wait up to timeout for input; keep the newest state; return the other records."""
        if self.stop_requested:
            raise Stop(EXIT_INTERRUPTED, "interrupted")
        self.link.wait(timeout)
        others: list[Inbound] = []
        now = self.clock()
        assembler = self.assembler
        for raw in self.link.poll():
            rec: Inbound | None = raw
            if assembler is not None and not isinstance(raw, (HeartbeatIn, AckIn, TextIn, ReadyIn, TimesyncIn,
                                                                    NavIn)):
                rec = assembler.feed(raw)
                if rec is None:
                    continue
            if isinstance(rec, StateIn):
                latest = self.latest
                if latest is None or rec.time_usec > latest.time_usec:
                    why = self._implausible(rec, now)
                    if why is not None:
                        self.implausible += 1
                        if self.implausible == 1:
                            self._say(f"state ignored: {why}; such states are counted, not believed", "WARN")
                        continue
                    self.latest = rec
                    self.latest_wall = now
                    self.states_seen += 1
                    if self.states_seen == 1:  # ask for the vehicle's clock before the first command needs it
                        self._ask_clock(now, rec.time_usec)
                elif (self.cfg.lockstep and rec.time_usec == latest.time_usec == self.last_used_usec
                      and rec == latest and self._last_out is not None):
                    # the vehicle sent this state again: our answer to it was lost; answer it again at once
                    # rather than stall until the stale-state failsafe
                    self.resent += 1
                    self.output.send(self.link, *self._last_out)
            elif isinstance(rec, ReadyIn):
                self.ready = rec
            elif isinstance(rec, NavIn):
                if self.armed and self.nav is not None and self.nav.ok and not rec.ok:
                    self._say(f"the vehicle's EKF lost its fix ({rec.missing()}; EKF_STATUS_REPORT flags "
                              f"{rec.flags:#x}): the state may no longer be the boat's", "WARN")
                elif self.armed and self.nav is not None and not self.nav.ok and rec.ok:
                    self._say("the vehicle's EKF has its fix again")
                self.nav = rec
            elif isinstance(rec, TimesyncIn):
                latest = self.latest
                self.vclock.reply(rec.tc1, rec.ts1, now, latest.time_usec if latest is not None else None,
                                  self.latest_wall)
            elif isinstance(rec, TextIn):
                if rec.text == self.last_text:  # ArduPilot repeats some twice a second ("Field Elevation Set")
                    self.text_repeats += 1
                    continue
                if self.text_repeats:
                    self._say(f"vehicle said that {self.text_repeats} more time"
                              f"{'s' if self.text_repeats > 1 else ''}")
                    self.text_repeats = 0
                self.last_text = rec.text
                self._say(f"vehicle says: {rec.text}")
            elif isinstance(rec, HeartbeatIn):
                self.vehicle_hb = rec
                if self.steering:
                    self._watch(rec)
                others.append(rec)
            elif rec is not None:
                others.append(rec)
        foreign = getattr(self.link, "foreign", None)
        if foreign and len(foreign) > len(self.foreign_said):
            for who in foreign:
                if who not in self.foreign_said:
                    self.foreign_said.add(who)
                    vid = getattr(self.link, "vehicle", None) or ("?", "?")
                    self._say(f"ignoring {who[0]}:{who[1]}: state and acks are believed from the vehicle "
                              f"({vid[0]}:{vid[1]}) only", "WARN")
        return others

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

    def _watch(self, hb: HeartbeatIn) -> None:
        """Operator takeover: another mode, or disarmed, while the autopilot steers."""
        mode = self.profile.drive_mode
        if mode is not None and hb.custom_mode != mode:
            raise Stop(EXIT_TAKEN_OVER, f"operator took over: the boat is now in {rover_mode_name(hb.custom_mode)}; "
                                        "stopped commanding, staying out (restart to steer again)")
        if not hb.armed:
            raise Stop(EXIT_TAKEN_OVER, "the vehicle was disarmed by someone else; stopped commanding, staying out")

    # ------------------------------------------------------------ phases

    def connect(self) -> None:
        self._say("waiting for the vehicle's heartbeat")
        deadline = self.clock() + self.cfg.connect_timeout_s
        while True:
            now = self.clock()
            self._heartbeat(now)
            if now > deadline:
                raise Stop(EXIT_NO_VEHICLE, f"no vehicle heartbeat within {self.cfg.connect_timeout_s:g} s")
            for rec in self._pump(min(0.1, deadline - now)):
                if isinstance(rec, HeartbeatIn):
                    self._say(f"vehicle {rec.source_system}:{rec.source_component} found (MAV_TYPE {rec.mav_type})")
                    if rec.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA and self.profile.drive_mode is None:
                        self._say("warning: the vehicle is ArduPilot, which sends no ODOMETRY and takes no "
                                  "HIL_ACTUATOR_CONTROLS: did you mean --vehicle ardupilot-rover?", "WARN")
                    return

    def _command_ack(self, send: Callable[[], None], command: int, tries: int) -> int | None:
        """Send (COMMAND_LONG) until its COMMAND_ACK arrives; the MAV_RESULT, or None after tries."""
        for _attempt in range(tries):
            send()
            deadline = self.clock() + self.cfg.arm_timeout_s
            while self.clock() < deadline:
                self._heartbeat(self.clock())
                for rec in self._pump(deadline - self.clock()):
                    if isinstance(rec, AckIn) and rec.command == command:
                        return rec.result
        return None

    def _await_heartbeat(self, ok: Callable[[HeartbeatIn], bool], timeout: float) -> bool:
        """Wait until a vehicle heartbeat satisfies ok (the boat's own word on its mode and arming)."""
        deadline = self.clock() + timeout
        hb = self.vehicle_hb
        if hb is not None and ok(hb):
            return True
        self.vehicle_hb = None  # only a heartbeat that arrives from now on counts
        while self.clock() < deadline:
            self._heartbeat(self.clock())
            self._pump(min(0.1, deadline - self.clock()))
            hb = self.vehicle_hb
            if hb is not None and ok(hb):
                return True
        return False

    def prepare(self) -> None:
        """A first state before anything is armed; on ArduPilot, first the telemetry streams at the control
        rate and the origins the state needs."""
        assembler = self.assembler
        if assembler is None:
            self._await_state(lambda: f"no state (ODOMETRY) from the vehicle within "
                                      f"{self.cfg.connect_timeout_s:g} s; not arming it")
            return
        hb = self.vehicle_hb
        if hb is not None and hb.autopilot != MAV_AUTOPILOT_ARDUPILOTMEGA:
            self._say(f"warning: the vehicle's autopilot is MAV_AUTOPILOT {hb.autopilot}, not ArduPilot; "
                      f"--vehicle {self.profile.name} expects ArduPilot Rover", "WARN")
        names = ["LOCAL_POSITION_NED" if assembler.position == "local" else "GLOBAL_POSITION_INT", "ATTITUDE"]
        accepted = {name: self._negotiate(name) for name in names}

        def request_origins() -> None:
            for name in assembler.needs():
                self.link.send_request_message(name)

        self._await_state(lambda: f"no usable state within {self.cfg.connect_timeout_s:g} s: "
                                  f"waiting for {', '.join(assembler.needs() or names)}", request_origins)
        self._say(f"state from the vehicle ({assembler.position} position, path frame origin: {assembler.origin})")
        self._measure_state_rate(accepted)
        if self.mission.maneuvers:  # for asv-identify from the tlog alone: the pulses the boat's servos got
            hz = min(self.cfg.rate_hz, ROVER_LOOP_HZ)
            self.link.send_message_interval("SERVO_OUTPUT_RAW", 1e6 / hz)
            self._say(f"maneuvers: SERVO_OUTPUT_RAW asked for at {hz:g} Hz, for the tlog")
        self._await_ready()

    def _negotiate(self, name: str) -> float | None:
        """Ask for a stream at the control rate; where the boat refuses, the fastest rate it takes (it does not
        cap a request, it refuses it: MAV_RESULT_DENIED, "Increase SCHED_LOOP_RATE"). The rate [Hz of vehicle
        time] accepted, or None."""
        want = min(self.cfg.rate_hz, ROVER_LOOP_HZ)
        for hz in [want * k for k in STREAM_STEPS if want * k >= self.cfg.min_state_hz]:
            def request(n: str = name, h: float = hz) -> None:
                self.link.send_message_interval(n, 1e6 / h)  # in the vehicle's clock, as ArduPilot reads it

            result = self._command_ack(request, MAV_CMD_SET_MESSAGE_INTERVAL, self.cfg.arm_retries)
            if result == MAV_RESULT_ACCEPTED:
                if hz < want:
                    self._say(f"warning: the vehicle refused {name} at {want:g} Hz and took {hz:g} Hz: for the "
                              f"full rate raise its SCHED_LOOP_RATE (to {4 * want:g})", "WARN")
                return hz
            if result is None:
                self._say(f"warning: no answer to SET_MESSAGE_INTERVAL for {name}; its default rate "
                          "(SRn_* parameters) will do or not", "WARN")
                return None
        raise Stop(EXIT_FAILED, f"the vehicle refused {name} at every rate down to {self.cfg.min_state_hz:g} Hz "
                                f"(MAV_RESULT {result}), below which the laws cannot steer: raise its "
                                "SCHED_LOOP_RATE (e.g. 200); not arming it")

    def _measure_state_rate(self, accepted: dict[str, float | None]) -> None:
        """The delivered state rate, from the vehicle's own timestamps of RATE_SAMPLES new states (a few state
        periods: the boat coasts meanwhile, and the paper's hull is sensitive to a late start). A 50 Hz loop
        must never steer on 1 Hz state: fewer than RATE_SAMPLES states within RATE_SAMPLES periods at
        min_state_hz, or a slower rate, is a Stop naming the parameter to change. The stale-state timeout
        follows the measured rate."""
        window = RATE_SAMPLES / (self.cfg.min_state_hz * self.cfg.speedup)  # [s] wall
        stamps: list[int] = []
        seen, t0 = self.states_seen, self.clock()
        while len(stamps) < RATE_SAMPLES and self.clock() - t0 < window:
            self._heartbeat(self.clock())
            self._pump(0.005)
            if self.states_seen != seen and self.latest is not None:
                seen = self.states_seen
                stamps.append(self.latest.time_usec)
        span = stamps[-1] - stamps[0] if len(stamps) > 1 else 0
        hz = 1e6 * (len(stamps) - 1) / span if span > 0 else 0.0  # the mean rate: streams skip a step now and then
        if len(stamps) < RATE_SAMPLES:
            hz = min(hz, len(stamps) / max(window * self.cfg.speedup, 1e-9))
        self.state_hz = hz
        asked = ", ".join(f"{n} {'refused' if a is None else f'{a:g} Hz'}" for n, a in accepted.items())
        self._say(f"telemetry: state at {hz:.1f} Hz of vehicle time ({asked}); control at {self.cfg.rate_hz:g} Hz")
        if hz < self.cfg.min_state_hz:
            raise Stop(EXIT_FAILED, f"the vehicle's state comes at {hz:.1f} Hz, below the {self.cfg.min_state_hz:g} "
                                    "Hz the laws need: raise its SCHED_LOOP_RATE (e.g. 200) so that it accepts "
                                    "SET_MESSAGE_INTERVAL at the control rate, or its SRn_POSITION and SRn_EXTRA1 "
                                    "stream rates; not arming it")
        stale = 3.0 / (hz * self.cfg.speedup)  # three state periods of wall time
        if stale > self.cfg.stale_s:
            self._say(f"stale-state timeout {stale:.2f} s (three state periods), not {self.cfg.stale_s:g} s")
            self.cfg.stale_s = stale
            self.cfg.lost_s = max(self.cfg.lost_s, stale)

    def _await_ready(self) -> None:
        """Wait for the boat to be ready, with progress, up to ready_timeout_s: its pre-arm checks (SYS_STATUS
        MAV_SYS_STATUS_PREARM_CHECK; ArduPilot's pass some 20-40 s after boot) and, where it reports one, its
        navigation filter (EKF_STATUS_REPORT: an absolute horizontal position, not constant-position mode).
        The two are separate: ArduPilot Rover's pre-arm checks pass, and MANUAL arms, while its EKF waits for
        GPS and the AHRS is DCM (measured: 9 s of a run on that state, then the EKF took over). A vehicle that
        reports neither is armed at once (arm() still retries a refusal)."""
        deadline = self.clock() + min(3.0, self.cfg.ready_timeout_s)
        while self.ready is None and self.clock() < deadline:  # SYS_STATUS comes at 1 Hz
            self._heartbeat(self.clock())
            self._pump(0.1)

        def prearm_ok() -> bool:
            return self.ready is None or not self.ready.reports_prearm or self.ready.prearm_ok

        def nav_ok() -> bool:
            return self.nav is None or self.nav.ok

        if prearm_ok() and nav_ok():
            return
        start = self.clock()
        deadline = start + self.cfg.ready_timeout_s
        next_say = start
        while not (prearm_ok() and nav_ok()):
            now = self.clock()
            waiting = ("the vehicle's pre-arm checks" if not prearm_ok() else
                       f"the vehicle's EKF ({self.nav.missing()}; EKF_STATUS_REPORT flags "  # type: ignore[union-attr]
                       f"{self.nav.flags:#x})")  # type: ignore[union-attr]
            if now > deadline:
                raise Stop(EXIT_FAILED, f"waited {self.cfg.ready_timeout_s:g} s for {waiting} "
                                        f"(last word: {self.last_text or 'none'})")
            if now >= next_say:
                self._say(f"waiting for {waiting}: {now - start:.0f} s of {self.cfg.ready_timeout_s:g} s")
                next_say = now + 5.0
            self._heartbeat(now)
            self._pump(0.1)
        what = "pre-arm checks pass" if self.nav is None else "pre-arm checks pass and its EKF has a fix"
        self._say(f"the vehicle's {what} (after {self.clock() - start:.1f} s)")

    def _await_state(self, why_not: Callable[[], str], each_second: Callable[[], None] | None = None) -> None:
        """Pump until a first state, calling each_second once a second; Stop(EXIT_NO_VEHICLE, why_not())
        after connect_timeout_s: an armed boat the autopilot cannot see is a boat adrift."""
        deadline = self.clock() + self.cfg.connect_timeout_s
        next_call = -math.inf
        while self.latest is None:
            now = self.clock()
            if now > deadline:
                raise Stop(EXIT_NO_VEHICLE, why_not())
            if each_second is not None and now >= next_call:
                each_second()
                next_call = now + 1.0
            self._heartbeat(now)
            self._pump(min(0.1, deadline - now))

    def set_mode(self, mode: int, tries: int | None = None) -> bool:
        """MAV_CMD_DO_SET_MODE, then the heartbeat must show the mode."""
        tries = tries or self.cfg.arm_retries
        result = self._command_ack(lambda: self.link.send_set_mode(mode), MAV_CMD_DO_SET_MODE, tries)
        if result != MAV_RESULT_ACCEPTED:
            self._say(f"the vehicle refused {rover_mode_name(mode)} "
                      f"({'no answer' if result is None else f'MAV_RESULT {result}'})", "WARN")
            return False
        if not self._await_heartbeat(lambda hb: hb.custom_mode == mode, 3.0 * self.cfg.heartbeat_s):
            self._say(f"the vehicle acknowledged {rover_mode_name(mode)} but its heartbeat does not show it", "WARN")
            return False
        self._say(f"mode {rover_mode_name(mode)}")
        return True

    def arm(self, arm: bool = True) -> bool:
        """MAV_CMD_COMPONENT_ARM_DISARM, checked by its ACK and, on ArduPilot, by the heartbeat. A boat that
        refuses to arm (pre-arm checks still running: "Arm: Gyros inconsistent") is asked again every
        ARM_RETRY_S until ready_timeout_s; each refusal and the boat's reason are said."""
        what = "arm" if arm else "disarm"
        tries = self.cfg.arm_retries if arm else 2
        deadline = self.clock() + (self.cfg.ready_timeout_s if arm and self.profile.drive_mode is not None else 0.0)
        while True:
            result = self._command_ack(lambda: self.link.send_arm(arm), MAV_CMD_COMPONENT_ARM_DISARM, tries)
            if result is None:
                if arm:
                    raise Stop(EXIT_NO_VEHICLE, f"no answer to {what} after {tries} tries")
                self._say("no answer to disarm")
                return False
            if result == MAV_RESULT_ACCEPTED:
                break
            if not arm:
                self._say(f"the vehicle refused to disarm (MAV_RESULT {result})", "WARN")
                return False
            retry = result in (MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_FAILED) and self.clock() < deadline
            reason = f" ({self.last_text})" if self.last_text else ""
            if not retry:
                raise Stop(EXIT_FAILED, f"the vehicle refused to arm (MAV_RESULT {result}){reason}")
            self._say(f"the vehicle refused to arm (MAV_RESULT {result}){reason}; asking again in "
                      f"{ARM_RETRY_S:g} s, for up to {deadline - self.clock():.0f} s more", "WARN")
            wait_until = self.clock() + ARM_RETRY_S
            while self.clock() < wait_until:
                self._heartbeat(self.clock())
                self._pump(0.1)
        if self.profile.drive_mode is not None and not self._await_heartbeat(
                lambda hb: hb.armed == arm, 3.0 * self.cfg.heartbeat_s):
            if arm:
                raise Stop(EXIT_FAILED, "the vehicle acknowledged arming but its heartbeat does not show armed")
            self._say("the vehicle acknowledged disarming but its heartbeat still shows armed", "WARN")
            return False
        self.armed = arm
        self._say("armed" if arm else "disarmed")
        return True

    def _end_reason(self, s: StateIn) -> str | None:
        """The duration counts from the run's first command, not from the vehicle's boot (an ArduPilot boat's
        clock starts at power-up)."""
        d = self.cfg.duration_s
        t = from_usec(s.time_usec)
        t0 = self.t0 if self.t0 is not None else t
        if d is not None and t - t0 >= d - 1e-9:
            since = f", {t - t0:.2f} s after the first command" if t0 > 0.0 else ""
            return f"duration reached (t = {t:.2f} s{since})"
        theta_max = self.mission.path.theta_max
        if theta_max is not None and self.ctrl.theta >= theta_max:
            return f"end of path (theta = {self.ctrl.theta:.2f})"
        return None

    def _command(self, s: StateIn, now: float, period: float) -> None:
        """Run the controller on s and send the command stamped with s.time_usec."""
        t0 = self.clock()
        ctrl = self.ctrl
        t = from_usec(s.time_usec)
        if self.t0 is None:
            self.t0 = t
            self._place_on_path(s)
        why = self.divergence.state(t, s.x, s.y, s.psi, s.u, s.v, s.r)
        age = self._age(s, t, now)
        if why is None:
            try:
                tau_u, tau_r = ctrl.step(t, s.x, s.y, s.psi, s.u, s.v, s.r, age)
            except PathError as exc:
                why = f"at t={t:.3f} s: {exc}"
            else:
                why = self.divergence.step(t, ctrl.diag.x_e, ctrl.diag.y_e, tau_u, tau_r)
        if why is not None:
            raise Stop(EXIT_DIVERGED, f"run diverged: {why}")
        dg = ctrl.diag
        breach = self.safety.fence(s.x, s.y, dg.y_e)
        if breach is not None:
            raise Stop(EXIT_FENCE, f"{breach}: stopping and handing back")
        was_over = self.safety.overspeed
        over = self.safety.speed(s.u)
        if over != was_over:
            self._say(f"speed limit {self.safety.max_speed_mps:g} m/s exceeded: no forward thrust" if over
                      else "back under the speed limit", "WARN" if over else "INFO")
        self.steering = True
        applied = self.output.send(self.link, s, tau_u, tau_r, dg.beta1, over)
        self._last_out = (s, tau_u, tau_r, dg.beta1, over)
        if self.profile.name == "sitl" and t >= self.next_nav_report:
            self.next_nav_report = t + NAV_REPORT_S
            self._nav_report(s, dg.theta, dg.psi_d, dg.psi_F, dg.y_e)
        ctrl.set_applied(*applied)
        compute = self.clock() - t0
        self.tau = (tau_u, tau_r)
        self.last_used_usec = s.time_usec
        self.ticks += 1
        if self.view is not None:
            self.view.autopilot_tick((
                from_usec(s.time_usec), s.x, s.y, s.psi, s.u, s.v, s.r, dg.theta, dg.x_e, dg.y_e, dg.psi_d,
                dg.psi_F, dg.beta1, tau_u, tau_r, dg.d_hat_u, dg.d_hat_v, dg.d_hat_r, period, compute,
            ))
        if self.recorder is not None:
            # time_usec: the state's stamp (it joins the vehicle's truth); t: the laws' time, when the command acts
            # (autopilot/predictor.py), the stamp plus the age column
            self.recorder.write((
                s.time_usec, dg.t, now, s.x, s.y, s.psi, s.u, s.v, s.r, dg.theta, dg.x_e, dg.y_e,
                dg.psi_d, dg.psi_F, dg.alpha, dg.beta1, tau_u, tau_r, dg.d_hat_u, dg.d_hat_v, dg.d_hat_r,
                period, compute, 0, dg.age,
            ))

    def _ask_clock(self, now: float, answering_usec: int) -> None:
        """A TIMESYNC request (autopilot/clock.py), sent while answering the state stamped answering_usec."""
        self.link.send_timesync(self.vclock.request(now, answering_usec))
        self.timesyncs_sent += 1

    def _age(self, s: StateIn, t: float, now: float) -> float:
        """How old s is now [s], by the vehicle's clock (autopilot/clock.py); asks for the clock on the way: in
        lockstep before the answer to s, so the vehicle, frozen until it, answers with the time s waits at.
        Unknown (no answer yet, or a vehicle that gives none): 0, said once after 5 requests."""
        vc = self.vclock
        due_at = t if self.cfg.lockstep else now
        if due_at >= self.next_timesync:
            self._ask_clock(now, s.time_usec)
            fast = vc.answers < TIMESYNC_FIRST  # a few at once first: the shortest round trip wins
            self.next_timesync = due_at + (TIMESYNC_FAST_S if fast and not self.cfg.lockstep else TIMESYNC_S)
        age = vc.age(s.time_usec, self.latest_wall if s is self.latest else now, now)
        if age is None and vc.unbelieved and not self.age_said:
            self.age_said = True
            self._say(f"the vehicle's clock gives states over {MAX_AGE_S:g} s old (a clock at another rate than "
                      "ours?): not believed, the age is taken as 0; set [estimator] state_age_s if it is known",
                      "WARN")
        if age is None:
            unknown = self.mission.estimator.state_age_s is None  # [estimator] state_age_s replaces it
            if self.timesyncs_sent > TIMESYNC_FIRST and not self.age_said and unknown:
                self.age_said = True
                self._say(f"the vehicle answers no TIMESYNC ({self.timesyncs_sent} asked): the age of its states is "
                          "taken as 0; set [estimator] state_age_s if it is known", "WARN")
            return 0.0
        return age

    def _place_on_path(self, s: StateIn) -> None:
        """Where on the path the run starts. A boat at the mission's [start] starts where the mission says
        (theta0, or the point nearest the start). A boat elsewhere (an autopilot restarted mid-run, a real boat
        that is where it is) resumes at the path point nearest it (Mission.theta_search_range), and the fence's
        default range is drawn about that part of the path: restarting from the mission's start would put the
        boat tens of metres off the path and trip the fence on the first tick."""
        m = self.mission
        off = math.hypot(s.x - m.start.x, s.y - m.start.y)
        if off <= RESUME_M:
            return
        try:
            theta = m.path.path.closest_theta(s.x, s.y, *m.theta_search_range())
            px, py = m.path.path.point(theta)
        except PathError as exc:
            self._say(f"warning: the boat is {off:.1f} m from the mission's start, and no nearer path point was "
                      f"found ({exc}); starting from the mission's start", "WARN")
            return
        self.ctrl.guidance.theta = theta
        moved = dataclasses.replace(m, path=dataclasses.replace(m.path, theta0=theta),
                                    start=dataclasses.replace(m.start, x=s.x, y=s.y, psi=s.psi))
        self.safety = Safety(moved, self.cfg.duration_s)
        self._say(f"the boat is {off:.1f} m from the mission's start: resuming at the path point nearest it "
                  f"(theta = {theta:.2f}, {math.hypot(px - s.x, py - s.y):.1f} m away)")

    def _nav_report(self, s: StateIn, theta: float, psi_d: float, psi_F: float, y_e: float) -> None:
        end = self._path_end
        dist = math.hypot(end[0] - s.x, end[1] - s.y) if end is not None else 0.0
        knots = self._knots
        seq = sum(1 for k in knots if k <= theta) if knots else 0
        self.link.send_nav_report(psi_d, psi_F, dist, y_e, self.mission.u_d - s.u, seq, len(knots))

    def _zero(self) -> None:
        self._last_out = None  # after a zero, a resent state gets no older command again
        usec = self.latest.time_usec if self.latest is not None else 0
        self.output.zero(self.link, usec, self.armed)

    def _check_stale(self, now: float) -> None:
        age = now - self.latest_wall
        if age > self.cfg.lost_s:
            raise Stop(EXIT_LINK_LOST, f"vehicle lost: no state for {age:.1f} s")
        if age > self.cfg.stale_s:
            if not self.failsafe:
                self.failsafe = True
                self._say(f"failsafe: no vehicle state for {self.cfg.stale_s:g} s, commanding zero thrust", "WARN")
            self._zero()

    def status(self, now: float) -> dict[str, object]:
        """What a live status line shows: vehicle time [s], y_e [m], u [m/s], phase, state age [s], counts."""
        s, dg = self.latest, self.ctrl.diag
        mode = self.vehicle_hb.custom_mode if self.vehicle_hb is not None else None
        return {
            "t": from_usec(s.time_usec) if s is not None else None,
            "y_e": dg.y_e if self.ticks else None, "u": s.u if s is not None else None, "theta": dg.theta,
            "phase": "ended" if self.ended_by else (
                "failsafe" if self.failsafe else ("steering" if self.steering else "starting")),
            "mode": rover_mode_name(mode) if mode is not None and self.profile.drive_mode is not None else None,
            "state_age": now - self.latest_wall if math.isfinite(self.latest_wall) else None,
            "ticks": self.ticks, "overruns": self.overruns,
        }

    def _report(self, now: float) -> None:
        if self.status_hook is not None and now >= self.next_status:
            self.next_status = now + STATUS_S
            self.status_hook(self.status(now))

    def _resume_if_failsafe(self) -> None:
        if self.failsafe:
            self.failsafe = False
            self._say("vehicle state is back: resuming on the path")

    def steer(self) -> str:
        """Steer until the end; returns the reason it ended."""
        return self._lockstep() if self.cfg.lockstep else self._realtime()

    def _lockstep(self) -> str:
        clock = self.clock
        self.latest_wall = clock()
        while True:
            now = clock()
            timeout = self.cfg.stale_s - (now - self.latest_wall)
            if timeout <= 0.0:
                timeout = self.cfg.stale_s
            self._pump(timeout)
            now = clock()
            self._heartbeat(now)
            self._report(now)
            s = self.latest
            if s is not None and s.time_usec > self.last_used_usec:
                self._resume_if_failsafe()
                reason = self._end_reason(s)
                if reason is not None:
                    return reason
                self._command(s, now, 0.0)
            else:
                self._check_stale(now)

    def _realtime(self) -> str:
        clock = self.clock
        period = 1.0 / (self.cfg.rate_hz * self.cfg.speedup)
        self.latest_wall = clock()
        next_tick = clock()
        last_tick = math.nan
        spin = self.cfg.spin_s
        while True:
            now = clock()
            while now < next_tick - spin:  # sleep in select, handling input, until just before the tick
                self._pump(next_tick - spin - now)
                now = clock()
            while now < next_tick:  # then spin: select's wake-up is late by up to the timer slack
                self._pump(0.0)
                now = clock()
            if now > next_tick + period:  # missed at least one whole tick
                self.overruns += 1
                next_tick = now
            tick = now
            measured = tick - last_tick
            if math.isfinite(measured):
                self.periods.append(measured)
            last_tick = tick
            next_tick += period
            self._heartbeat(tick)
            self._report(tick)
            s = self.latest
            if s is not None and tick - self.latest_wall <= self.cfg.stale_s:
                self._resume_if_failsafe()
                reason = self._end_reason(s)
                if reason is not None:
                    return reason
                self._command(s, tick, measured if math.isfinite(measured) else 0.0)
            else:
                self._check_stale(tick)

    # ------------------------------------------------------------ all of it

    def run(self) -> int:
        """Connect, arm, steer, disarm. Returns the exit code."""
        try:
            self.connect()
            self.prepare()
            mode = self.profile.drive_mode
            if mode is not None and not self.set_mode(mode):
                raise Stop(EXIT_FAILED, f"could not switch the vehicle to {rover_mode_name(mode)}")
            self.arm(True)
            reason = self.steer()
            self._say(reason)
            code = EXIT_OK
        except Stop as stop:
            code = stop.code
            reason = stop.message
            self._say(stop.message if code != EXIT_INTERRUPTED else "interrupted: handing back",
                      "INFO" if code == EXIT_OK else "WARN")
        self.ended_by = reason
        self.hand_back(code)
        if self.status_hook is not None:  # the last word, whatever the reporting interval
            self.status_hook(self.status(self.clock()))
        if not self.cfg.lockstep and self.periods:
            self._say(self.loop_stats_text())
        return code

    def hand_back(self, code: int) -> None:
        """Zero, release the RC channels, HOLD, disarm; after a takeover only the release."""
        self.steering = False
        self.stop_requested = 0
        try:
            if code == EXIT_TAKEN_OVER:
                self.output.release(self.link)  # the operator is in charge: mode and arming stay theirs
                return
            self._zero()
            self.output.release(self.link)
            hold = self.profile.hold_mode
            if code == EXIT_LINK_LOST:  # nobody answers: say it once each, without waiting for an answer
                if hold is not None:
                    self.link.send_set_mode(hold)
                self.link.send_arm(False)
                self._say("vehicle lost: zero thrust, HOLD and disarm sent once, unanswered")
                return
            if hold is not None and self.vehicle_hb is not None:
                self.set_mode(hold, tries=2)
            if self.armed:
                self.arm(False)
        except (Stop, OSError) as exc:
            self._say(f"could not hand back cleanly: {exc}")

    def loop_stats(self) -> dict[str, float | int | None]:
        """Period percentiles [s] (None in lockstep, where there is no period) and the overrun count."""
        ps = sorted(self.periods)
        if not ps:
            return {"period_p50": None, "period_p99": None, "period_max": None, "overruns": self.overruns}
        return {
            "period_p50": ps[len(ps) // 2],
            "period_p99": ps[min(len(ps) - 1, int(0.99 * len(ps)))],
            "period_max": ps[-1],
            "overruns": self.overruns,
        }

    def loop_stats_text(self) -> str:
        st = self.loop_stats()
        return (f"loop: period p50 {st['period_p50'] * 1e3:.3f} ms, p99 {st['period_p99'] * 1e3:.3f} ms, "
                f"max {st['period_max'] * 1e3:.3f} ms, {st['overruns']} overruns in {self.ticks} ticks")
