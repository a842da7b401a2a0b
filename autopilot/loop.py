"""The autopilot process: the schedule, and the one door between its modes.

The process is a mode machine (autopilot/modes/, a class per mode, as ArduPilot Rover's Rover/mode_*.cpp):

    standby -> preparing -> following <-> paused -> handed back -> standby

:meth:`Autopilot.set_mode` is the one place that calls exit() on the old mode and enter() on the new one; a
mode may refuse to be entered (:meth:`autopilot.modes.base.Mode.refusal`, Rover's ``_enter()`` returning
false), and the old mode then stays. The supervisor's failsafes (autopilot/supervisor.py) and the operator's
requests (autopilot/operator.py) only ask for modes. One-shot (``asv-autopilot MISSION``) starts a run as
soon as the vehicle is there and exits when it is handed back, with the run's exit code; a service
(``--standby``) goes back to standby and waits for the next start until it is stopped.

The parts, each a file (docs/architecture.md walks one state through them):

- messages in: autopilot/inbound.py; what is believed of the vehicle: autopilot/state_gate.py; each state's
  age: autopilot/state_age.py;
- a run's life (made, rejoined, handed back, closed): autopilot/lifecycle.py;
- the failsafes: autopilot/supervisor.py; the operator's requests: autopilot/operator.py;
- what the autopilot tells (heartbeat, status, loop figures): autopilot/reports.py.

The schedule (this module's own work):

- real time: ticks against absolute deadlines 1 / (rate * speedup) apart; a late tick is counted as an overrun
  and the schedule moves on rather than catching up; every mode is updated once a tick;
- lockstep (this project's SITL): a mode that answers the vehicle's states (following, paused) is updated on
  every new state, whose answer the vehicle waits for; the other modes tick on the wall clock at the rate.

The link is passed in (anything with the :class:`autopilot.mavlink_io.AutopilotLink` methods), and so is the
clock, so tests can drive the process directly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
from autopilot.home import Home
from autopilot.inbound import Inbound
from autopilot.lifecycle import Lifecycle
from autopilot.modes import MODES, Mode
from autopilot.operator import Operator
from autopilot.reports import Reports
from autopilot.run import Run
from autopilot.state_age import StateAge
from autopilot.state_gate import StateGate
from autopilot.supervisor import Supervisor
from autopilot.vehicle import PROFILES, Profile, StateAssembler
from mission.mavlink.logs import TlogWriter
from mission.mavlink.wire import from_usec
from mission.runs.record import CsvRecord
from mission.runs.sink import ViewSink
from mission.schema import Mission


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
    """The process: its parts (the module docstring), the modes, and the schedule that runs them."""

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
        self.status_hook = status  # called with the status every reports.STATUS_S of wall time
        assembler = None
        if profile.speaks_ardupilot:
            origin = cfg.origin
            if origin == "auto":
                origin = "mission" if mission.origin_given else "ekf"
            assembler = StateAssembler(cfg.position, origin, (mission.origin.lat, mission.origin.lon))
        self.state_age = StateAge(cfg, link, self.say, age_known=mission.estimator.state_age_s is not None)
        self.gate = StateGate(cfg, profile, assembler, self.say, self.state_age.ask)
        self.inbound = Inbound(self)
        self.life = Lifecycle(self)
        self.reports = Reports(self)
        self.supervisor = Supervisor(self)
        self.operator = Operator(self)
        self.home = Home(self)
        self.modes: dict[str, Mode] = {cls.name: cls(self) for cls in MODES}
        self.mode: Mode = self.modes["standby"]
        self.exit_code: int | None = None
        self.stop_requested = 0  # a signal number, set from a handler

    # ------------------------------------------------------------ what the parts share

    @property
    def run(self) -> Run | None:
        """The run in progress (autopilot/lifecycle.py), or None."""
        return self.life.run

    def say(self, text: str, level: str = "INFO", operator: bool = False) -> None:
        """The log and the view; with operator, a STATUSTEXT for the ground station too (the transitions)."""
        self.log(f"asv-autopilot: {text}")
        run = self.life.run
        view = run.view if run is not None else self.view
        if view is not None:
            latest = self.gate.latest
            view.event(from_usec(latest.time_usec) if latest is not None else 0.0, text, level)
        if operator:
            try:
                self.link.send_statustext(text, "WARNING" if level == "WARN" else level)
            except OSError:
                pass  # a ground station that cannot hear us changes nothing here

    def set_mode(self, name: str, why: str, **kw: Any) -> bool:
        """Leave the current mode and enter another: the one place modes change (Rover::set_mode). A mode that
        refuses to be entered (Mode.refusal) is said, and the old one stays; returns whether it changed."""
        new = self.modes[name]
        refused = new.refusal(why, **kw)
        if refused is not None:
            self.say(f"{name} refused: {refused}", "WARN", operator=True)
            return False
        old = self.mode
        old.exit()
        self.mode = new
        self.reports.heartbeat_now()  # the ground station sees the new MAV_STATE at once
        new.enter(why, **kw)
        if old is not new and self.cfg.standby:
            self.log(f"asv-autopilot: mode {old.name} -> {new.name}")
        return True

    def finish(self, code: int, why: str | None = None) -> None:
        """The process ends with this exit code (one-shot's run handed back, no vehicle, an interrupt)."""
        if why is not None:
            self.life.ended_by = why
        self.exit_code = code

    def forget_vehicle(self) -> None:
        """The vehicle was silent for the lost timeout: its next state and clock are believed afresh."""
        self.gate.forget()
        self.state_age.forget()

    def stats(self, code: int) -> dict[str, object]:
        return self.life.stats(code)

    def loop_stats_text(self) -> str:
        return self.reports.loop_stats_text()

    # ------------------------------------------------------------ the schedule

    def pump(self, timeout: float) -> None:
        self.inbound.pump(timeout)

    def _periodic(self, now: float) -> None:
        self.reports.tick(now)
        transfer = self.inbound.transfer
        if transfer is not None and not transfer.done:
            transfer.tick(now)
        self.supervisor.tick(now)

    def _interrupt(self) -> None:
        """Ctrl-C or SIGTERM: a run is handed back first; then the process exits."""
        if self.run is not None and self.mode.name != "handed back":
            self.say("interrupted: handing back", "WARN", operator=True)
            self.life.hand_back(EXIT_INTERRUPTED, "interrupted: handing back")
        elif self.mode.name != "handed back":
            self.finish(EXIT_INTERRUPTED)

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
                        self.life.close_run(EXIT_FAILED, f"internal error: {exc!r}")
                    if not self.cfg.standby:
                        return EXIT_FAILED
                    self.set_mode("standby", f"internal error: {exc!r}")
                else:
                    self.life.hand_back(EXIT_FAILED, f"internal error: {exc!r}")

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
                timeout = self.cfg.stale_s - (now - self.gate.latest_wall)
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
            self.status_hook(self.reports.status(self.clock()))
        return self.exit_code
