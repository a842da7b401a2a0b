"""What every mode has: a name, the MAV_STATE it heartbeats, and enter / update / exit."""

from __future__ import annotations

from collections.abc import Generator
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

if TYPE_CHECKING:
    from autopilot.home import Home
    from autopilot.inbound import Inbound
    from autopilot.lifecycle import Lifecycle
    from autopilot.loop import LoopConfig
    from autopilot.mavlink_io import StateIn
    from autopilot.operator import Operator
    from autopilot.run import Run
    from autopilot.state_age import StateAge
    from autopilot.state_gate import StateGate
    from autopilot.supervisor import Supervisor
    from autopilot.vehicle import Profile
    from mission.schema import Mission


class ModeContext(Protocol):
    """What a mode may read and ask for: the one door a mode has (the autopilot, autopilot/loop.py, is one).

    Read: the process's settings (cfg, profile, the mission file's mission), what is believed of the vehicle
    (gate), the run in progress (run), the clock. Ask: a mode (set_mode), the run's requests (life: zero,
    rejoin, hand_back, new_run, end_run), a mission transfer (inbound.begin), the failsafes' and the
    operator's (supervisor, operator), home (home), a command or message on the link, a word (say), the
    process's end (finish). A mode assigns nothing of the autopilot's (tests/test_modes.py walks them for it)."""

    cfg: LoopConfig
    profile: Profile
    mission: Mission
    link: Any
    gate: StateGate
    life: Lifecycle
    inbound: Inbound
    supervisor: Supervisor
    operator: Operator
    state_age: StateAge
    home: Home

    @property
    def run(self) -> Run | None: ...

    def clock(self) -> float: ...

    def say(self, text: str, level: str = "INFO", operator: bool = False) -> None: ...

    def set_mode(self, name: str, why: str, **kw: Any) -> bool: ...

    def finish(self, code: int, why: str | None = None) -> None: ...


class Mode:
    """One mode of the autopilot.

    name: in the log, STATUSTEXT and the status file; active: heartbeat MAV_STATE_ACTIVE (else STANDBY);
    answers_states: in lockstep, updated on each new state (a mode that answers the vehicle, which waits for it);
    updates_on_input: updated whenever input arrives, so that a sequence of requests and answers goes at the
    link's pace."""

    name: ClassVar[str] = "?"
    active: ClassVar[bool] = False
    answers_states: ClassVar[bool] = False
    updates_on_input: ClassVar[bool] = False  # updated as soon as input arrives (a handshake), and at least once a tick

    def __init__(self, ap: ModeContext) -> None:
        self.ap = ap
        self.steps: Generator[None, None, Any] | None = None  # a sequence stepped once a tick

    def refusal(self, why: str, **kw: Any) -> str | None:
        """Why this mode will not be entered now, or None where it may (Rover's Mode::_enter() returning false:
        the old mode stays). Asked before the old mode's exit; it must change nothing."""
        return None

    def enter(self, why: str, **kw: Any) -> None:
        """Switched to, for the reason given."""

    def update(self, now: float, period: float) -> None:
        """Once a tick (wall time now [s]; the measured tick period [s], 0 in lockstep)."""

    def exit(self) -> None:
        """Switched away from: a sequence in progress is dropped."""
        if self.steps is not None:
            self.steps.close()
            self.steps = None

    def new_state(self, now: float) -> StateIn | None:
        """The state to answer this tick, or None: lockstep, one not answered yet; real time, one no older than
        --stale-timeout (an older one: the supervisor's stale failsafe). A fresh one clears that failsafe."""
        ap, run, s = self.ap, self.ap.run, self.ap.gate.latest
        if s is None or run is None:
            return None
        if ap.cfg.lockstep:
            if s.time_usec <= run.last_used_usec:
                return None
        elif now - ap.gate.latest_wall > ap.cfg.stale_s:
            ap.supervisor.stale(now)
            return None
        ap.supervisor.fresh()
        return s

    def step(self) -> bool:
        """Step the mode's sequence once; True when it has finished (StopIteration), False while it goes on.
        Anything else it raises (autopilot.loop.Stop) goes to the caller."""
        if self.steps is None:
            return True
        try:
            next(self.steps)
        except StopIteration:
            self.steps = None
            return True
        return False
