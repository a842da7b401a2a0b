"""SITL personality ``ardupilot-rover``: the simulated boat behaves as ArduPilot Rover documents.

What it does (docs/design.md §4; ArduPilot Rover's documentation), and no more:

- HEARTBEAT: MAV_TYPE_SURFACE_BOAT, autopilot ARDUPILOTMEGA, custom_mode the
  Rover mode number (MANUAL 0, HOLD 4, GUIDED 15; it boots in HOLD), armed
  bit in base_mode.
- Modes by MAV_CMD_DO_SET_MODE (param2) or SET_MODE; arming by
  MAV_CMD_COMPONENT_ARM_DISARM; each answered by COMMAND_ACK.
- Streams: LOCAL_POSITION_NED, ATTITUDE, GLOBAL_POSITION_INT, SYS_STATUS,
  GPS_RAW_INT and VFR_HUD at 1 Hz on every link until
  MAV_CMD_SET_MESSAGE_INTERVAL asks otherwise. A rate at or above
  SCHED_LOOP_RATE (default 50 Hz, as ArduPilot's) is refused, not capped:
  MAV_RESULT_DENIED and "Requested rate for message ID N too fast. Increase
  SCHED_LOOP_RATE", as measured on ArduRover 4.6.2 (which took 40 Hz and
  refused 50 at its default loop rate). No stream goes faster than the
  physics steps (the mission's rate, at most 50 Hz). SYS_STATUS reports
  the pre-arm check present and passing. EKF_STATUS_REPORT (1 Hz) reports a
  fix, or, for the first ``--ekf-fix-after`` seconds, ArduPilot's flags before
  its EKF uses GPS (constant-position mode, no absolute position), when
  GUIDED refuses to arm and MANUAL arms. GPS_GLOBAL_ORIGIN and HOME_POSITION on
  MAV_CMD_REQUEST_MESSAGE (both are the mission's [origin]). No ODOMETRY.
- MANUAL: throttle and steering from the RC channels (ch3, ch1), which are
  neutral (no transmitter) unless overridden. RC_CHANNELS_OVERRIDE and
  MANUAL_CONTROL (y steering, z throttle, -1000..1000) count only from
  SYSID_MYGCS, and an override lapses RC_OVERRIDE_TIME seconds after the
  last one. Overrides are taken in any mode (as ArduPilot does) but only
  MANUAL drives from them. They are read as the firmware reads them: the
  throttle in whole percent and the steering in centidegrees, truncated
  toward zero (RC_Channel::pwm_to_angle_dz_trim); a MANUAL_CONTROL axis
  becomes the pulse min + (max - min) (axis + 1000) / 2000, as
  GCS_MAVLINK::manual_override makes it.
- GUIDED: SET_POSITION_TARGET_LOCAL_NED with velocity + yaw rate
  (type_mask 1511; MAV_FRAME_LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED or
  BODY_OFFSET_NED, others ignored): the target speed is the velocity's
  length, driven astern if vx < 0 in any of those frames, as Rover 4.6
  reads it (so a north-east velocity heading south backs the boat); simple speed and turn-rate loops
  (:class:`InnerLoops`) make throttle and steering. A target older than
  3 s stops the boat, as Rover's guided mode does.
- HOLD: throttle and steering zero (a boat in Rover's HOLD stops its motors).
- LOITER, RTL, SMART_RTL (and MAV_CMD_NAV_RETURN_TO_LAUNCH, which is RTL):
  taken as modes, with no navigation of their own: the motors stop, as in
  HOLD. The firmware drives its own loiter and return; the autopilot, seeing
  the boat put in them, puts it back in MANUAL and does them with its laws.
- Output: throttle slew-limited (MOT_SLEWRATE, the mission's [actuator]
  slew_per_s); then, for a skid-steer [actuator], Rover's mixer
  left = thr + str, right = thr - str, rescaled when |thr| + |str| > 1
  (MOT_STR_THR_MIX 0.5: proportionally), the steering turned about while
  the throttle is negative, as the firmware's mixer does (in GUIDED the
  stand-in loops steer through it as they mean); the thrusters' curves give the
  forces. For a "scale" [actuator], throttle and steering scale to tau_u,
  tau_r directly. Every servo pulse goes out truncated toward trim, as the
  firmware's SRV_Channel::pwm_from_angle puts it out
  (mission.mavlink.ardupilot.servo_outputs).
- GCS failsafe: with FS_GCS_ENABLE, once a heartbeat, RC_CHANNELS_OVERRIDE or
  MANUAL_CONTROL from SYSID_MYGCS has been seen, none for FS_GCS_TIMEOUT
  seconds while armed -> HOLD (the overrides count: ArduPilot PR 9664).

Timers (RC_OVERRIDE_TIME, the GUIDED timeout, FS_GCS_TIMEOUT) count in
vehicle time, so they scale with --speedup. Real time only: ArduPilot has no
lockstep with its ground station.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from mission.mavlink.ardupilot import (
    RC_IGNORE,
    RC_RELEASE,
    ROVER_GUIDED,
    ROVER_HOLD,
    ROVER_LOITER,
    ROVER_LOOP_HZ,
    ROVER_MANUAL,
    ROVER_RTL,
    ROVER_SMART_RTL,
    TYPE_MASK_VELOCITY_YAW_RATE,
    rover_mode_name,
    rover_reads,
    servo_outputs,
)
from mission.runs.record import CsvRecord
from mission.runs.sink import ViewSink
from mission.schema import Actuator, Mission
from sitl.mavlink_io import (
    EKF_FLAGS_FIX,
    EKF_FLAGS_NO_GPS,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_FAILED,
    CommandIn,
    ControlsIn,
    HeartbeatIn,
    ManualControlIn,
    MissionIn,
    RcOverrideIn,
    RelayIn,
    SetModeIn,
    TimesyncIn,
    VehicleLink,
    VelocityTargetIn,
)
from sitl.routing import DO_CHANGE_SPEED, DO_SET_MISSION_CURRENT, MISSION_START, NAV_RETURN_TO_LAUNCH
from sitl.runner import Vehicle, VehicleConfig
from sitl.streams import LinkStreams

MANUAL, HOLD, GUIDED = ROVER_MANUAL, ROVER_HOLD, ROVER_GUIDED
AUTO = 10
MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED, MISSION_STATE_ACTIVE = 1, 2, 3
MODES = (MANUAL, HOLD, AUTO, GUIDED, ROVER_LOITER, ROVER_RTL, ROVER_SMART_RTL)  # the ones this personality has
STREAMS_DEFAULT_S = 1.0  # Rover's streams default to 1 Hz
GUIDED_TIMEOUT_S = 3.0
GUIDED_FRAMES = (1, 7, 8, 9)  # MAV_FRAME_LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED: what Rover takes
PWM_MIN_US, PWM_MAX_US = 800, 2200  # an override outside this is not a pulse width
PARAM_DEFAULTS = {
    "SYSID_MYGCS": 255.0,
    "RC_OVERRIDE_TIME": 3.0,  # [s]
    "FS_GCS_ENABLE": 1.0,  # ArduPilot ships 0; this SITL runs as a boat should be set up (docs/real-boat.md)
    "FS_GCS_TIMEOUT": 5.0,  # [s]
    "SCHED_LOOP_RATE": 50.0,  # [Hz] Rover's main loop (ArduPilot's default): streams at or above it are refused
}


def parse_param(text: str) -> tuple[str, float]:
    """NAME=VALUE for --param; ValueError naming the problem."""
    name, sep, value = text.partition("=")
    name = name.strip().upper()
    if not sep or name not in PARAM_DEFAULTS:
        raise ValueError(f"expected NAME=VALUE with NAME one of {', '.join(PARAM_DEFAULTS)}, got {text!r}")
    try:
        x = float(value)
    except ValueError:
        raise ValueError(f"{name}: not a number: {value!r}") from None
    if not math.isfinite(x) or x < 0:
        raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
    if name == "SYSID_MYGCS" and not (1 <= x <= 255 and x == int(x)):
        raise ValueError(f"SYSID_MYGCS: must be an integer in 1..255, got {value!r}")
    if name == "SCHED_LOOP_RATE" and not 1 <= x <= 2000:
        raise ValueError(f"SCHED_LOOP_RATE: must be in 1..2000 Hz, got {value!r}")
    return name, x


def thrust(actuator: Actuator, c: float) -> float:
    """One thruster's thrust [N] for its command c in [-1, 1]: the plant's own curve."""
    c = max(-1.0, min(1.0, c))
    if c >= 0.0:
        return actuator.forward_max_N * c**actuator.exponent
    return -actuator.reverse_max_N * (-c) ** actuator.exponent


def forces(actuator: Actuator, throttle: float, steering: float) -> tuple[float, float]:
    """What the boat's outputs make of (throttle, steering) as its servos put them out
    (mission.mavlink.ardupilot.servo_outputs): (tau_u [N], tau_r [N m]). For a skid-steer boat, the thrusters'
    mean and half difference: left = throttle + steering, right = throttle - steering."""
    if actuator.kind == "skid-steer":
        left, right = throttle + steering, throttle - steering
        t_l, t_r = thrust(actuator, left), thrust(actuator, right)
        return t_l + t_r, actuator.half_beam_m * (t_l - t_r)
    assert actuator.tau_u_full_N is not None and actuator.tau_r_full_Nm is not None
    throttle, steering = max(-1.0, min(1.0, throttle)), max(-1.0, min(1.0, steering))
    return throttle * actuator.tau_u_full_N, steering * actuator.tau_r_full_Nm


@dataclass
class InnerLoops:
    """GUIDED's speed and turn-rate loops: feed-forward plus PI, outputs in [-1, 1].

    throttle = ff_u * speed + kp_u e_u + ki_u int(e_u); steering = ff_r * rate +
    kp_r e_r + ki_r int(e_r); the integrators stop while an output saturates.
    Rover's are ATC_SPEED_* and ATC_STR_RAT_*; these gains suit the mission's
    vessel ([vessel], [actuator]) and are set from it (:meth:`for_mission`).
    """

    ff_u: float
    kp_u: float
    ki_u: float
    ff_r: float
    kp_r: float
    ki_r: float
    i_u: float = 0.0
    i_r: float = 0.0

    @classmethod
    def for_mission(cls, mission: Mission) -> InnerLoops:
        v = mission.vessel
        u_full, r_full = forces(mission.actuator, 1.0, 0.0)[0], forces(mission.actuator, 0.0, 1.0)[1]
        # feed-forward: the damping at the target; P: 4 m11 N per m/s and 20 m33 N m per rad/s of error
        # (closed-loop bandwidths about 4 and 20 rad/s, well inside the 50 Hz loop)
        return cls(ff_u=v.d11 / u_full, kp_u=4.0 * v.m11 / u_full, ki_u=2.0 * v.m11 / u_full,
                   ff_r=v.d33 / r_full, kp_r=20.0 * v.m33 / r_full, ki_r=20.0 * v.m33 / r_full)

    def reset(self) -> None:
        self.i_u = self.i_r = 0.0

    def step(self, speed: float, rate: float, u: float, r: float, dt: float) -> tuple[float, float]:
        e_u, e_r = speed - u, rate - r
        thr = self.ff_u * speed + self.kp_u * e_u + self.ki_u * self.i_u
        strg = self.ff_r * rate + self.kp_r * e_r + self.ki_r * self.i_r
        if abs(thr) < 1.0:
            self.i_u += e_u * dt
        if abs(strg) < 1.0:
            self.i_r += e_r * dt
        return max(-1.0, min(1.0, thr)), max(-1.0, min(1.0, strg))


class RoverVehicle(Vehicle):
    """The boat with ArduPilot Rover's face (see the module docstring)."""

    def __init__(
        self,
        mission: Mission,
        cfg: VehicleConfig,
        autopilot: VehicleLink,
        gcs: VehicleLink | None = None,
        truth: CsvRecord | None = None,
        log: Callable[[str], None] = print,
        clock: Callable[[], float] | None = None,
        view: ViewSink | None = None,
        params: dict[str, float] | None = None,
        ekf_fix_after_s: float = 0.0,
    ) -> None:
        """ekf_fix_after_s [s of vehicle time]: as ArduPilot's EKF does for its first 10-20 s, report no GPS
        (EKF_STATUS_REPORT constant-position mode) until then, and refuse to arm in GUIDED ("Arm: AHRS: not
        using configured AHRS type"); MANUAL arms all the same, as ArduPilot's does (measured, 4.6.2)."""
        if cfg.lockstep:
            raise ValueError("the ardupilot-rover personality runs in real time only")
        self.params = {**PARAM_DEFAULTS, **(params or {})}
        self.ekf_fix_after_s = ekf_fix_after_s
        self.min_interval_s = 1.0 / (ROVER_LOOP_HZ * cfg.speedup)
        kwargs = {} if clock is None else {"clock": clock}
        super().__init__(mission, cfg, autopilot, gcs, truth, log, view=view, **kwargs)
        self.mode = HOLD
        self.actuator = mission.actuator
        self.rc = {1: 0, 3: 0}  # overridden PWM of ch1 (steering), ch3 (throttle); 0 = not overridden
        self.rc_t = -math.inf  # vehicle time of the last accepted override [s]
        self.guided = (0.0, 0.0)  # target speed [m/s], turn rate [rad/s]
        self.guided_t = -math.inf
        self.inner = InnerLoops.for_mission(mission)
        self.throttle_out = 0.0  # after the slew limit
        self.gcs_seen_t: float | None = None  # vehicle time of the last heartbeat from SYSID_MYGCS
        self.ignored: dict[int, int] = {}  # overrides dropped, by sender sysid
        self.override_lapsed = True
        self.bad_pwm = 0
        self.param_table = {**self.params, **self.param_table}  # Rover's own first, settable; then the mission's
        self.param_names = list(self.param_table)

    reports_prearm = True
    delegates_operator_commands = False  # Rover runs its own: MISSION_START is AUTO, DO_PAUSE_CONTINUE unsupported
    forwards_broadcast_commands = True  # a command to component 0 is answered here and passed on (measured)
    obeys_anyone = True  # ArduPilot's default SYSID_ENFORCE 0: any ground station's commands and uploads

    def ekf_flags(self) -> int:
        return EKF_FLAGS_FIX if self.t >= self.ekf_fix_after_s else EKF_FLAGS_NO_GPS

    def _may_arm(self, link: VehicleLink, c: CommandIn) -> bool:
        """ArduPilot arms on a command from any ground station (RC overrides count only from SYSID_MYGCS)."""
        self.commander = (c.source_system, c.source_component)
        return True

    def _settable(self, name: str) -> bool:
        return name in PARAM_DEFAULTS

    def _too_fast(self, msg_id: float, interval_us: float) -> bool:
        """ArduPilot refuses a stream at or above its main loop rate (in vehicle time), and says why."""
        if interval_us <= 0 or 1e6 / interval_us < self.params["SCHED_LOOP_RATE"] - 1e-9:  # vehicle time
            return False
        self._event(f"Requested rate for message ID {int(msg_id)} too fast. Increase SCHED_LOOP_RATE", "WARNING")
        return True

    def _set_param(self, name: str, value: float) -> None:
        """PARAM_SET of one of Rover's parameters, with --param's checks; a bad value is refused and said."""
        try:
            _, x = parse_param(f"{name}={value!r}")
        except ValueError as exc:
            self._event(f"PARAM_SET refused: {exc}"[:50], "WARNING")
            return
        self.params[name] = self.param_table[name] = x

    @property
    def t(self) -> float:
        return self.k * self.dt

    # ------------------------------------------------------------ the face

    def _default_intervals(self, link: VehicleLink) -> dict[str, float]:
        s = STREAMS_DEFAULT_S / self.cfg.speedup
        return {"LOCAL_POSITION_NED": s, "ATTITUDE": s, "GLOBAL_POSITION_INT": s, "SYS_STATUS": s, "GPS_RAW_INT": s,
                "VFR_HUD": s, "EKF_STATUS_REPORT": s, "MISSION_CURRENT": s}

    def _new_interval_due(self, streams: LinkStreams, name: str, now: float) -> float:
        """ArduPilot acknowledges a new interval at once but sends the stream next when its old bucket was due
        (ArduRover 4.6.2, measured: ATTITUDE and LOCAL_POSITION_NED at 1 Hz, asked for 50 Hz 0.5 s after a
        send, went on at 50 Hz from the next 1 Hz send, 0.5 s after the ACK); a stream that was off starts at
        once."""
        return streams.due.get(name, now)

    def _send_named(self, link: VehicleLink, name: str) -> None:
        """MISSION_CURRENT is Rover's own (its current item; the companion's progress is the companion's)."""
        if name == "MISSION_CURRENT":
            total = max(0, len(self.store.items()) - 1)
            state = MISSION_STATE_NO_MISSION if total == 0 else (
                MISSION_STATE_ACTIVE if self.mode == AUTO else MISSION_STATE_NOT_STARTED)
            link.send_mission_current(self.store.current, total, state)
            return
        super()._send_named(link, name)

    def _send_heartbeat(self, link: VehicleLink) -> None:
        link.send_heartbeat(self.armed, self.mode, MAV_AUTOPILOT_ARDUPILOTMEGA)

    def _send_state(self) -> None:
        """No ODOMETRY. The streams go out here, right after a step, as Rover sends them from its main
        loop: every message of one loop carries the same state, and a 50 Hz stream carries every step. The
        state is what [sensors] reports (sitl/sensors.py)."""
        self._measure()
        self._streams(self.clock(), slack=0.5 * self.dt / self.cfg.speedup)

    def _periodic(self, now: float) -> None:
        """Between steps: heartbeats only (the streams go out with the steps)."""
        self._heartbeats(now)
        self.next_due = self.next_heartbeat

    def _set_mode(self, mode: int, why: str) -> bool:
        if mode not in MODES:
            return False
        if mode == AUTO and len(self.store.items()) < 2:  # ArduRover 4.6.2's words, measured
            self._event("No Mission. Can't set AUTO.", "WARNING")
            self._event("Flight mode change failed", "WARNING")
            return False
        if mode != self.mode:
            self.mode = mode
            self.inner.reset()
            self._event(f"mode {rover_mode_name(mode)} ({why})")
            for link in self.links:
                self._send_heartbeat(link)
        return True

    def _handle(self, link: VehicleLink, rec: object, now: float) -> bool:
        mygcs = int(self.params["SYSID_MYGCS"])
        if isinstance(rec, (RcOverrideIn, ManualControlIn)):
            if rec.source_system != mygcs:
                n = self.ignored.get(rec.source_system, 0)
                self.ignored[rec.source_system] = n + 1
                if n == 0:
                    self._event(f"RC override from sysid {rec.source_system} ignored: not {mygcs}", "WARNING")
                return False
            self._override(rec)
            self.gcs_seen_t = self.t  # an override from SYSID_MYGCS counts as its ground station (ArduPilot PR 9664)
        elif isinstance(rec, VelocityTargetIn):
            if self.mode == GUIDED and rec.type_mask == TYPE_MASK_VELOCITY_YAW_RATE and rec.frame in GUIDED_FRAMES:
                # as GCS_MAVLINK_Rover::handle_set_position_target_local_ned: the speed is the velocity's length,
                # its direction the sign of vx, in whatever frame (in MAV_FRAME_LOCAL_NED vx is north: a boat
                # heading south is sent astern), and the yaw rate the turn rate
                speed = math.hypot(rec.vx, rec.vy)
                self.guided = (-speed if rec.vx < 0.0 else speed, rec.yaw_rate)
                self.guided_t = self.t
        elif isinstance(rec, SetModeIn):
            self._set_mode(rec.custom_mode, f"SET_MODE from sysid {rec.source_system}")
        elif isinstance(rec, HeartbeatIn):
            if rec.source_system == mygcs:
                self.gcs_seen_t = self.t
            return super()._handle(link, rec, now)  # routing: the heartbeat goes on to the other links
        elif isinstance(rec, ControlsIn):
            return False  # HIL_ACTUATOR_CONTROLS means nothing to ArduPilot
        elif isinstance(rec, TimesyncIn):
            return super()._handle(link, rec, now)  # ArduPilot answers TIMESYNC requests with its boot time
        elif isinstance(rec, CommandIn):
            self.seen[(rec.source_system, rec.source_component)] = link
            if self.router.route_command(link, rec):
                return False  # another component's
            ok: bool | None = None
            if rec.command == MAV_CMD_DO_SET_MODE:
                mode = rec.params[1]
                ok = math.isfinite(mode) and self._set_mode(int(mode), f"command from sysid {rec.source_system}")
            elif rec.command == NAV_RETURN_TO_LAUNCH:  # Rover: RTL (GCS_MAVLINK_Rover), as MAVSDK's
                ok = self._set_mode(ROVER_RTL, f"NAV_RETURN_TO_LAUNCH from sysid {rec.source_system}")
            elif rec.command == MISSION_START:  # Rover: AUTO, which needs a mission
                ok = self._set_mode(AUTO, f"MISSION_START from sysid {rec.source_system}")
            elif rec.command == DO_SET_MISSION_CURRENT:
                ok = math.isfinite(rec.params[0]) and self.store.set_current(int(rec.params[0]))
            elif rec.command == DO_CHANGE_SPEED:  # measured, ArduRover 4.6.2: refused in MANUAL, GUIDED and HOLD
                ok = self.mode == AUTO and math.isfinite(rec.params[1]) and rec.params[1] > 0
            elif rec.command == MAV_CMD_COMPONENT_ARM_DISARM:
                if rec.params[0] >= 0.5 and self.mode == GUIDED and self.ekf_flags() != EKF_FLAGS_FIX:
                    self._event("Arm: AHRS: not using configured AHRS type", "CRITICAL")
                    ok = False
                self.throttle_out = 0.0
            if ok is not None:
                link.send_ack(rec.command, MAV_RESULT_ACCEPTED if ok else MAV_RESULT_FAILED,
                              rec.source_system, rec.source_component)
                return False
            self._command(link, rec, now)  # arming, streams, messages (DO_PAUSE_CONTINUE: unsupported, as Rover)
            return False
        elif isinstance(rec, MissionIn):
            if rec.kind == "set_current":
                self.seen[rec.peer] = link
                self.store.set_current(rec.n)
                return False
            return super()._handle(link, rec, now)
        elif isinstance(rec, RelayIn):
            return super()._handle(link, rec, now)
        return False

    def _override(self, rec: RcOverrideIn | ManualControlIn) -> None:
        if isinstance(rec, RcOverrideIn):
            for ch in (1, 3):
                value = rec.channels[ch - 1]
                if value == RC_IGNORE:
                    continue
                if value != RC_RELEASE and not PWM_MIN_US <= value <= PWM_MAX_US:
                    self.bad_pwm += 1
                    if self.bad_pwm == 1:
                        self._event(f"RC ch{ch} = {value} us ignored: not {PWM_MIN_US}-{PWM_MAX_US}", "WARNING")
                    continue
                self.rc[ch] = 0 if value == RC_RELEASE else value
        else:  # MANUAL_CONTROL: y steering, z throttle, mapped onto the channels' ranges
            self.rc[1] = self.actuator.steering.manual_control_pulse(max(-1000, min(1000, rec.y)))
            self.rc[3] = self.actuator.throttle.manual_control_pulse(max(-1000, min(1000, rec.z)))
        self.rc_t = self.t
        if self.override_lapsed and (self.rc[1] or self.rc[3]):
            self.override_lapsed = False

    # ------------------------------------------------------------ watchdogs

    def _watchdog(self, now: float) -> None:
        t = self.t
        if not self.override_lapsed and t - self.rc_t > self.params["RC_OVERRIDE_TIME"]:
            self.override_lapsed = True
            self.rc = {1: 0, 3: 0}
            self._event(f"RC override lapsed after {self.params['RC_OVERRIDE_TIME']:g} s", "WARNING")
        if self.mode == GUIDED and self.guided != (0.0, 0.0) and t - self.guided_t > GUIDED_TIMEOUT_S:
            self.guided = (0.0, 0.0)
            self._event("target not received last 3 s, stopping", "WARNING")
        if (self.params["FS_GCS_ENABLE"] and self.armed and self.gcs_seen_t is not None
                and self.mode != HOLD and t - self.gcs_seen_t > self.params["FS_GCS_TIMEOUT"]):
            self._set_mode(HOLD, f"GCS failsafe, {self.params['FS_GCS_TIMEOUT']:g} s")

    # ------------------------------------------------------------ the boat

    def _applied(self, now: float) -> tuple[float, float, bool]:
        """(tau_u, tau_r, commanded) from the mode, the slew limit and the outputs."""
        throttle = steering = 0.0
        commanded = False
        if self.armed:
            if self.mode == MANUAL:
                a = self.actuator
                # as the firmware reads them (a channel not overridden is at its trim: 0)
                throttle, steering = rover_reads(a, self.rc[3] or a.throttle.trim, self.rc[1] or a.steering.trim)
                commanded = bool(self.rc[1] or self.rc[3])
            elif self.mode == GUIDED:
                s = self.sim.state
                speed, rate = self.guided
                throttle, steering = self.inner.step(speed, rate, s.u, s.r, self.dt)
                commanded = self.t - self.guided_t <= GUIDED_TIMEOUT_S
        slew = self.actuator.slew_per_s
        if slew > 0.0:
            step = slew * self.dt
            throttle = max(self.throttle_out - step, min(self.throttle_out + step, throttle))
        self.throttle_out = throttle
        if self.mode == GUIDED and throttle < 0.0 and self.actuator.kind == "skid-steer":
            # the mixer turns the steering about astern; the stand-in for Rover's own loops steers as it means
            steering = -steering
        # through Rover's mixer, the servo pulses as the firmware puts them out (ardupilot.servo_outputs)
        tau_u, tau_r = forces(self.actuator, *servo_outputs(self.actuator, throttle, steering))
        return tau_u, tau_r, commanded

