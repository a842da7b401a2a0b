"""Handed back: the boat is given back to its own controls, then the run ends.

The hand-back: zero thrust, the RC channels released, HOLD (ArduPilot), disarm, each checked by its
acknowledgement. After a takeover (the operator changed the mode or disarmed) only the release: mode and
arming stay as the operator set them. With the vehicle lost, HOLD and disarm are sent once, unanswered. Then
the run's files are closed (autopilot/run.py) and a service goes back to standby; one-shot exits with the
run's code.
"""

from __future__ import annotations

from typing import Any

from autopilot import handshake
from autopilot.exits import EXIT_LINK_LOST, EXIT_TAKEN_OVER, Stop
from autopilot.modes.base import Mode


class HandedBack(Mode):
    name = "handed back"
    updates_on_input = True

    def enter(self, why: str, **kw: Any) -> None:
        self.code: int = kw["code"]
        self.why = why
        self.ap.life.stop_steering()
        self.steps = self._hand_back()

    def update(self, now: float, period: float) -> None:
        try:
            done = self.step()
        except (Stop, OSError) as exc:
            self.ap.say(f"could not hand back cleanly: {exc}", "WARN")
            done = True
        if done:
            self.ap.life.end_run(self.code, self.why)

    def _hand_back(self):
        ap = self.ap
        run = ap.run
        if run is None:
            return
        if self.code == EXIT_TAKEN_OVER:
            run.output.release(ap.link)  # the operator is in charge: mode and arming stay theirs
            return
        ap.life.zero()
        run.output.release(ap.link)
        hold = ap.profile.hold_mode
        if self.code == EXIT_LINK_LOST:  # nobody answers: say it once each, without waiting for an answer
            if hold is not None:
                ap.link.send_set_mode(hold)
            ap.link.send_arm(False)
            ap.gate.disarmed()
            ap.say("vehicle lost: zero thrust, HOLD and disarm sent once, unanswered")
            return
        if hold is not None and ap.gate.vehicle_hb is not None:
            yield from handshake.set_mode(ap, hold, tries=2)
        if ap.gate.armed or (ap.gate.vehicle_hb is not None and ap.gate.vehicle_hb.armed):
            yield from handshake.arm(ap, False)
