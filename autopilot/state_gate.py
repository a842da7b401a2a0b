"""What the autopilot believes of the vehicle: its state (through a gate), its heartbeat, its readiness and its
words. ArduPilot keeps the same apart from its modes (ekf_check.cpp: is the state believable).

The gate. A state is believed only if it could be the vehicle's next one, against the last state believed:

- its stamp runs at most CLOCK_SLACK_S ahead of twice the wall time since (times the speed-up): a forged
  ODOMETRY stamped far ahead would make every genuine state look old;
- it lies within MAX_SPEED_MPS (plus POSITION_SLACK_M) of the last one: no boat this autopilot steers moves
  faster;
- and, within that outer gate, where the last state's velocity took it, give or take JUMP_ACCEL_MPS2 of
  acceleration (the innovation an EKF gates on). One that is not is held as a candidate, with those
  consistent with it; the candidates are believed once CONFIRM_STATES agree and the believed stream has been
  quiet for the stale timeout (an EKF's reset, a GNSS fix that moved). One forged state, or ten, while the
  boat's own states go on, is never steered on.

A gate never locks out a steady, self-consistent stream: a vehicle whose clock runs faster than the wall (a SITL
with --speedup the autopilot was not told of) stamps every state too far ahead of the last believed one, which
then never changes. FAST_CLOCK_STATES such states, each consistent with the one before, once the believed stream
is quiet for the stale timeout, give the clock's rate (vehicle seconds per wall second): the gate takes it as
the speed-up from then on, says so once, naming the cause, and believes the stream. A fast clock whose stream
is dense enough to pass the gate anyway (a state every few wall milliseconds) is measured from the believed
stream itself, over windows of CLOCK_MEASURE_S of wall time: two windows in a row that agree, each past
CLOCK_FAST_SHARE times the speed-up told, are said the same way (a process stalled once bunches its arrivals and
inflates one window, not two; not in lockstep, where the vehicle's clock is the autopilot's pace).

Also here: the vehicle's heartbeat (found, back, and its mode and arming as the operator's word,
autopilot/operator.py), its pre-arm report (SYS_STATUS), its navigation filter (EKF_STATUS_REPORT), its
STATUSTEXTs, and, on ArduPilot, the assembly of its state from its pieces (autopilot/vehicle.py) and the
path frame's origin.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from autopilot.mavlink_io import MAV_AUTOPILOT_ARDUPILOTMEGA, HeartbeatIn, NavIn, ReadyIn, StateIn, TextIn
from autopilot.vehicle import Profile, StateAssembler

CLOCK_SLACK_S = 0.5  # [s] a state's stamp may run this far ahead of twice the wall time since (times the speedup)
MAX_SPEED_MPS = 20.0  # [m/s] no boat this autopilot steers moves faster: a farther jump is not a state
POSITION_SLACK_M = 2.0  # [m] plus this, for position noise and a GNSS fix's jumps
JUMP_ACCEL_MPS2 = 5.0  # [m/s^2] give or take this much acceleration (plus POSITION_SLACK_M)
CONFIRM_STATES = 3  # states that agree with each other make a jump believed, once the believed stream stopped
FAST_CLOCK_STATES = 5  # stamped too far ahead, yet a steady stream of them: the vehicle's clock runs fast
CLOCK_MEASURE_S = 1.0  # [s] of wall time: the believed stream's clock is measured over windows this long
CLOCK_FAST_SHARE = 2.0  # a clock this many times the speed-up told, in two windows in a row that agree, is said

Say = Callable[..., None]


class StateGate:
    """The vehicle as believed. ``offer`` a state; read ``latest`` (the newest believed) and ``latest_wall`` (the
    wall time it arrived [s])."""

    def __init__(self, cfg: Any, profile: Profile, assembler: StateAssembler | None, say: Say,
                 first_state: Callable[[float, int], None]) -> None:
        self.cfg, self.profile, self.say = cfg, profile, say
        self.assembler = assembler  # ArduPilot: its pieces of a state, assembled in the path's frame
        self.first_state = first_state  # called with (wall time, stamp) on the first state believed
        # the state
        self.latest: StateIn | None = None
        self.latest_wall = -math.inf
        self.states_seen = 0
        self.implausible = 0  # states ignored as not the vehicle's next one (CLOCK_SLACK_S, MAX_SPEED_MPS)
        self.jumps = 0  # states held as not following the believed stream (JUMP_ACCEL_MPS2)
        self.candidates: list[StateIn] = []  # the last ones, consistent with each other
        self.fast: list[tuple[StateIn, float]] = []  # states stamped too far ahead, consistent, and their arrival
        self.clock_rate = 1.0  # the vehicle's clock in wall seconds' worth, measured when it runs fast
        self.clock_said = False  # the fast clock named to the operator (once)
        self.measure_from: tuple[int, float] | None = None  # the believed window's first state: stamp, arrival
        self.window_rate: float | None = None  # the clock's rate over the last window (CLOCK_MEASURE_S)
        self.state_hz: float | None = None  # the delivered state rate [Hz of vehicle time], ArduPilot
        # the vehicle's own word
        self.vehicle_hb: HeartbeatIn | None = None
        self.vehicle_wall = -math.inf  # wall time of its last heartbeat
        self.heartbeats = 0
        self.ready: ReadyIn | None = None  # the vehicle's pre-arm report (SYS_STATUS), when it gives one
        self.nav: NavIn | None = None  # the vehicle's navigation filter's report (EKF_STATUS_REPORT), if any
        self.last_text = ""  # the vehicle's last STATUSTEXT (why it refused to arm, say)
        self.text_repeats = 0
        self.armed = False  # as this autopilot last had it acknowledged
        self.expected_mode: int | None = None  # the ArduPilot mode this autopilot set last (operator.py)

    # ------------------------------------------------------------ the state

    def offer(self, rec: StateIn, now: float) -> bool:
        """A state that arrived at wall time now [s]: believed, held as a candidate, or ignored. False for a state
        no newer than the last believed one (the caller may answer a resent state again)."""
        latest = self.latest
        if latest is not None and rec.time_usec <= latest.time_usec:
            return False
        why, ahead = self._implausible(rec, now)
        if ahead and self._fast_clock(rec, now):
            self._believe(rec, now)
        elif why is not None:
            self.implausible += 1
            if self.implausible == 1:
                self.say(f"state ignored: {why}; such states are counted, not believed", "WARN")
        elif latest is not None and not self._consistent(latest, rec):
            self._candidate(rec, now)
        else:
            self._believe(rec, now)
        return True

    def _believe(self, rec: StateIn, now: float) -> None:
        self.latest = rec
        self.latest_wall = now
        self.states_seen += 1
        if self.states_seen == 1:  # ask for the vehicle's clock before the first command needs it
            self.first_state(now, rec.time_usec)
        if self.cfg.lockstep or self.clock_said:
            return
        if self.measure_from is None:
            self.measure_from = (rec.time_usec, now)
        elif now - self.measure_from[1] >= CLOCK_MEASURE_S:
            rate = (rec.time_usec - self.measure_from[0]) * 1e-6 / (now - self.measure_from[1])
            self.measure_from = (rec.time_usec, now)
            last, self.window_rate = self.window_rate, rate
            fast = CLOCK_FAST_SHARE * max(1.0, self.cfg.speedup)
            if last is not None and min(last, rate) > fast and abs(rate - last) <= 0.2 * last:
                self.clock_rate = max(self.clock_rate, rate)
                self._say_clock(rate)

    def _implausible(self, rec: StateIn, now: float) -> tuple[str | None, bool]:
        """Why rec cannot be the vehicle's next state after the last one believed (None if it can), and whether
        that is its stamp, too far ahead (what a fast clock does: _fast_clock)."""
        last = self.latest
        if last is None:
            return None, False
        dt = (rec.time_usec - last.time_usec) * 1e-6
        wall = max(0.0, now - self.latest_wall)
        ahead = 2.0 * wall * max(1.0, self.cfg.speedup, self.clock_rate) + CLOCK_SLACK_S
        if dt > ahead:
            return (f"stamped {dt:.3f} s after the last state, {wall:.3f} s of wall time later (more than "
                    f"{ahead:.3f} s: not the vehicle's clock)"), True
        jump = math.hypot(rec.x - last.x, rec.y - last.y)
        if not jump <= MAX_SPEED_MPS * dt + POSITION_SLACK_M:
            return f"{jump:.1f} m from the last state in {dt:.3f} s (faster than {MAX_SPEED_MPS:g} m/s)", False
        return None, False

    def _fast_clock(self, rec: StateIn, now: float) -> bool:
        """rec, stamped too far ahead of the last state believed: True once FAST_CLOCK_STATES of them, each
        consistent with the one before, come while the believed stream is quiet (the module docstring); the clock's
        rate is then measured and said."""
        fast = self.fast
        if fast and not (rec.time_usec > fast[-1][0].time_usec and self._consistent(fast[-1][0], rec)):
            fast.clear()
        fast.append((rec, now))
        if len(fast) < FAST_CLOCK_STATES or now - self.latest_wall <= self.cfg.stale_s:
            return False
        (first, w0), (last, w1) = fast[0], fast[-1]
        if w1 <= w0:
            return False
        rate = (last.time_usec - first.time_usec) * 1e-6 / (w1 - w0)
        if not 1.0 < rate < 1000.0:
            return False
        self.clock_rate = rate
        fast.clear()
        self._say_clock(rate)
        return True

    def _say_clock(self, rate: float) -> None:
        if self.clock_said:
            return
        self.clock_said = True
        told = max(1.0, self.cfg.speedup)
        self.say(f"the vehicle's clock runs {rate:.1f}x wall time, not the {told:g}x this autopilot was told: is it a "
                 f"SITL with --speedup {rate:.0f}? pass --speedup {rate:.0f}. Believing its states at that rate",
                 "WARN", operator=True)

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
        """A state that cannot follow the believed one: held, with those consistent with it (the module
        docstring)."""
        cand = self.candidates
        if cand and (self._consistent(cand[-1], rec) and rec.time_usec > cand[-1].time_usec):
            cand.append(rec)
        else:
            cand[:] = [rec]
            self.jumps += 1
            if self.jumps == 1:
                assert self.latest is not None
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

    def forget(self) -> None:
        """The vehicle was silent for the lost timeout: what comes next may be a rebooted one (a new clock, new
        stream rates, maybe a new EKF origin). Its next state is believed afresh."""
        self.latest, self.latest_wall = None, -math.inf
        self.candidates.clear()
        self.fast.clear()
        self.measure_from, self.window_rate = None, None
        self.ready, self.nav, self.state_hz = None, None, None
        if self.assembler is not None:
            a = self.assembler
            self.assembler = StateAssembler(a.position, a.origin, a.origins["mission"])

    # ------------------------------------------------------------ the vehicle's own word

    def heartbeat(self, hb: HeartbeatIn, now: float) -> HeartbeatIn | None:
        """The vehicle's heartbeat; returns the one before it."""
        first = self.vehicle_hb is None
        if first or now - self.vehicle_wall > self.cfg.lost_s:
            self.say(f"vehicle {hb.source_system}:{hb.source_component} {'found' if first else 'back'} "
                     f"(MAV_TYPE {hb.mav_type})")
            if hb.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA and not self.profile.speaks_ardupilot:
                self.say("warning: the vehicle is ArduPilot, which sends no ODOMETRY and takes no "
                         "HIL_ACTUATOR_CONTROLS: did you mean --vehicle ardupilot-rover?", "WARN")
        previous = self.vehicle_hb
        self.vehicle_hb = hb
        self.vehicle_wall = now
        self.heartbeats += 1
        return previous

    def navigation(self, rec: NavIn) -> None:
        if self.armed and self.nav is not None and self.nav.ok and not rec.ok:
            self.say(f"the vehicle's EKF lost its fix ({rec.missing()}; EKF_STATUS_REPORT flags {rec.flags:#x}): "
                     "the state may no longer be the boat's", "WARN")
        elif self.armed and self.nav is not None and not self.nav.ok and rec.ok:
            self.say("the vehicle's EKF has its fix again")
        self.nav = rec

    def text(self, rec: TextIn) -> None:
        if rec.text == self.last_text:  # ArduPilot repeats some twice a second ("Field Elevation Set")
            self.text_repeats += 1
            return
        if self.text_repeats:
            self.say(f"vehicle said that {self.text_repeats} more time{'s' if self.text_repeats > 1 else ''}")
            self.text_repeats = 0
        self.last_text = rec.text
        self.say(f"vehicle says: {rec.text}")

    def disarmed(self) -> None:
        """A disarm sent with nobody to answer it (the vehicle lost): taken as done."""
        self.armed = False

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

    def frame_origin(self, mission_origin: Any) -> tuple[float, float, float]:
        """lat, lon [deg], alt [m] of the path's NED frame: the mission's origin, or the boat's EKF origin or home
        (ArduPilot: --origin), once known."""
        o = mission_origin
        if self.assembler is not None:
            known = self.assembler.frame_origin()
            if known is not None:
                return (known[0], known[1], o.alt)
        return (o.lat, o.lon, o.alt)
