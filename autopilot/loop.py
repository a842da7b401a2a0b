"""The autopilot's run loop: connect, arm, steer at a fixed rate, fail safe, hand back.

Sequence: wait for the vehicle's HEARTBEAT; arm it (MAV_CMD_COMPONENT_ARM_DISARM,
checked by COMMAND_ACK, retried); then steer:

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

End: at the end of the path (theta >= [path] theta_max) or of the
duration (vehicle time), the loop commands zero, disarms and returns 0.

The link is passed in (anything with the :class:`autopilot.link.AutopilotLink`
methods), and so is the clock, so tests can drive the loop directly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from autopilot.controller import PathFollowingController
from autopilot.link import AckIn, HeartbeatIn, Inbound, StateIn, TextIn
from mission.flags import ViewSink
from mission.record import Record
from mission.schema import Mission
from mission.wire import from_usec, normalize

EXIT_OK, EXIT_FAILED, EXIT_NO_VEHICLE, EXIT_LINK_LOST, EXIT_INTERRUPTED = 0, 1, 4, 5, 130
MAV_RESULT_ACCEPTED = 0
MAV_CMD_COMPONENT_ARM_DISARM = 400
RECORD_COLUMNS = (
    "time_usec", "t", "wall", "x", "y", "psi", "u", "v", "r", "theta", "x_e", "y_e", "psi_d", "psi_F",
    "alpha", "beta1", "tau_u", "tau_r", "d_hat_u", "d_hat_v", "d_hat_r", "period", "compute", "failsafe",
)


class Link(Protocol):
    def wait(self, timeout: float) -> bool: ...
    def poll(self) -> list[Inbound]: ...
    def send_heartbeat(self) -> None: ...
    def send_controls(self, time_usec: int, surge: float, yaw: float, armed: bool, lockstep: bool) -> None: ...
    def send_arm(self, arm: bool) -> None: ...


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
    ) -> None:
        self.mission = mission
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
        self.failsafe = False
        self.armed = False
        self.ticks = 0
        self.overruns = 0
        self.periods: list[float] = []
        self.next_heartbeat = -math.inf
        self.tau = (0.0, 0.0)

    # ------------------------------------------------------------ plumbing

    def _say(self, text: str, level: str = "INFO") -> None:
        self.log(f"asv-autopilot: {text}")
        if self.view is not None:
            t = from_usec(self.latest.time_usec) if self.latest is not None else 0.0
            self.view.event(t, text, level)

    def _heartbeat(self, now: float) -> None:
        if now >= self.next_heartbeat:
            self.link.send_heartbeat()
            self.next_heartbeat = now + self.cfg.heartbeat_s

    def _pump(self, timeout: float) -> list[Inbound]:
        """Wait up to timeout for input; keep the newest state; return the other records."""
        if self.stop_requested:
            raise Stop(EXIT_INTERRUPTED, "interrupted")
        self.link.wait(timeout)
        others: list[Inbound] = []
        now = self.clock()
        for rec in self.link.poll():
            if isinstance(rec, StateIn):
                if self.latest is None or rec.time_usec > self.latest.time_usec:
                    self.latest = rec
                    self.latest_wall = now
            elif isinstance(rec, TextIn):
                self._say(f"vehicle says: {rec.text}")
            else:
                others.append(rec)
        return others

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
                    return

    def arm(self, arm: bool = True) -> bool:
        what = "arm" if arm else "disarm"
        for _attempt in range(self.cfg.arm_retries if arm else 2):
            self.link.send_arm(arm)
            deadline = self.clock() + self.cfg.arm_timeout_s
            while self.clock() < deadline:
                self._heartbeat(self.clock())
                for rec in self._pump(deadline - self.clock()):
                    if isinstance(rec, AckIn) and rec.command == MAV_CMD_COMPONENT_ARM_DISARM:
                        if rec.result == MAV_RESULT_ACCEPTED:
                            self.armed = arm
                            self._say("armed" if arm else "disarmed")
                            return True
                        if arm:
                            raise Stop(EXIT_FAILED, f"the vehicle refused to arm (MAV_RESULT {rec.result})")
                        return False
        if arm:
            raise Stop(EXIT_NO_VEHICLE, f"no answer to {what} after {self.cfg.arm_retries} tries")
        self._say("no answer to disarm")
        return False

    def _end_reason(self, s: StateIn) -> str | None:
        d = self.cfg.duration_s
        if d is not None and from_usec(s.time_usec) >= d - 1e-9:
            return f"duration reached (t = {from_usec(s.time_usec):.2f} s)"
        theta_max = self.mission.path.theta_max
        if theta_max is not None and self.ctrl.theta >= theta_max:
            return f"end of path (theta = {self.ctrl.theta:.2f})"
        return None

    def _command(self, s: StateIn, now: float, period: float) -> None:
        """Run the controller on s and send the command stamped with s.time_usec."""
        t0 = self.clock()
        tau_u, tau_r = self.ctrl.step(from_usec(s.time_usec), s.x, s.y, s.psi, s.u, s.v, s.r)
        v = self.mission.vessel
        self.link.send_controls(
            s.time_usec, normalize(tau_u, v.tau_u_max), normalize(tau_r, v.tau_r_max), True, self.cfg.lockstep,
        )
        compute = self.clock() - t0
        self.tau = (tau_u, tau_r)
        self.last_used_usec = s.time_usec
        self.ticks += 1
        dg = self.ctrl.diag
        if self.view is not None:
            self.view.autopilot_tick((
                from_usec(s.time_usec), s.x, s.y, s.psi, s.u, s.v, s.r, dg.theta, dg.x_e, dg.y_e, dg.psi_d,
                dg.psi_F, dg.beta1, tau_u, tau_r, dg.d_hat_u, dg.d_hat_v, dg.d_hat_r, period, compute,
            ))
        if self.recorder is not None:
            self.recorder.write((
                s.time_usec, from_usec(s.time_usec), now, s.x, s.y, s.psi, s.u, s.v, s.r, dg.theta, dg.x_e, dg.y_e,
                dg.psi_d, dg.psi_F, dg.alpha, dg.beta1, tau_u, tau_r, dg.d_hat_u, dg.d_hat_v, dg.d_hat_r,
                period, compute, 0,
            ))

    def _zero(self) -> None:
        usec = self.latest.time_usec if self.latest is not None else 0
        self.link.send_controls(usec, 0.0, 0.0, self.armed, self.cfg.lockstep)

    def _check_stale(self, now: float) -> None:
        age = now - self.latest_wall
        if age > self.cfg.lost_s:
            raise Stop(EXIT_LINK_LOST, f"vehicle lost: no state for {age:.1f} s")
        if age > self.cfg.stale_s:
            if not self.failsafe:
                self.failsafe = True
                self._say(f"failsafe: no vehicle state for {self.cfg.stale_s:g} s, commanding zero thrust", "WARN")
            self._zero()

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
            self.arm(True)
            reason = self.steer()
            self._say(reason)
            code = EXIT_OK
        except Stop as stop:
            code = stop.code
            self._say(stop.message if code != EXIT_INTERRUPTED else "interrupted: handing back")
        # hand back: zero thrust and disarm, whatever happened
        try:
            self.stop_requested = 0
            self._zero()
            if self.armed:
                self.arm(False)
        except (Stop, OSError) as exc:
            self._say(f"could not hand back cleanly: {exc}")
        if not self.cfg.lockstep and self.periods:
            self._say(self.loop_stats_text())
        return code

    def loop_stats(self) -> dict[str, float | int]:
        ps = sorted(self.periods)
        if not ps:
            return {"period_p50": math.nan, "period_p99": math.nan, "period_max": math.nan, "overruns": self.overruns}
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
