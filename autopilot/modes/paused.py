"""Paused: zero thrust, zero moment; the boat drifts (it does not hold station).

That is what ArduPilot Rover's HOLD does on a boat (its motors stop), and on ArduPilot the boat is put in HOLD,
unless the operator already did (QGroundControl's Pause is HOLD on a Rover). In the MANUAL profile the
overrides go on at neutral while paused, so that a boat without a transmitter (SITL) keeps an RC input and no
radio failsafe trips. The laws do not step: on a resume they start afresh at the path point nearest the boat
(autopilot/modes/preparing.py), near where it paused. A paused run still ends on a lost vehicle or a takeover
(the supervisor, the operator).
"""

from __future__ import annotations

from typing import Any

from autopilot import handshake
from autopilot.modes.base import Mode


class Paused(Mode):
    name = "paused"
    active = True
    per_state = True  # lockstep: each state is answered, with zero, so the vehicle goes on (drifting)

    def enter(self, why: str, **kw: Any) -> None:
        ap = self.ap
        run = ap.run
        self.theta = run.controller.theta if run is not None else None  # where it paused, to rejoin near
        ap.failsafe = False
        ap.zero()
        hold, hb = ap.profile.hold_mode, ap.vehicle_hb
        if hold is not None and hb is not None and hb.custom_mode != hold:
            self.steps = handshake.set_mode(ap, hold, tries=2)
        ap.say(f"paused ({why}): zero thrust, drifting", operator=True)

    def update(self, now: float, period: float) -> None:
        ap, run = self.ap, self.ap.run
        self.step()
        if ap.cfg.lockstep:  # answer each new state once
            s = ap.latest
            if run is None or s is None or s.time_usec <= run.last_used_usec:
                return
            run.last_used_usec = s.time_usec
        ap.zero()  # real time: every tick, so the vehicle's command timeout and Rover's RC input stay fed
