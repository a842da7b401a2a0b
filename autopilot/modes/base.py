"""What every mode has: a name, the MAV_STATE it heartbeats, and enter / update / exit."""

from __future__ import annotations

from collections.abc import Generator
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from autopilot.loop import Autopilot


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

    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.steps: Generator[None, None, Any] | None = None  # a sequence stepped once a tick

    def enter(self, why: str, **kw: Any) -> None:
        """Switched to, for the reason given."""

    def update(self, now: float, period: float) -> None:
        """Once a tick (wall time now [s]; the measured tick period [s], 0 in lockstep)."""

    def exit(self) -> None:
        """Switched away from: a sequence in progress is dropped."""
        if self.steps is not None:
            self.steps.close()
            self.steps = None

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
