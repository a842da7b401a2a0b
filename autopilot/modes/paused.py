"""Paused: zero forward thrust; the boat coasts and drifts (it does not hold station).

On ArduPilot the boat is put in HOLD, unless the operator already did (QGroundControl's Pause is HOLD on a
Rover): Rover's HOLD stops a boat's motors, and it drifts. In the MANUAL profile the overrides go on at neutral
while paused, so that a boat without a transmitter (SITL) keeps an RC input and no radio failsafe trips. On
this project's SITL the thrust is zero and the yaw moment holds the heading the boat paused on
(autopilot.heading.hold_heading): with no moment at all the paper's hull, directionally unstable, went on
turning and shed its surge into sway, 2.0 to -0.1 m/s of u and 1.4 m/s of v in 8.5 s (measured), and the laws
could not get it going again (LOS (12) needs u > 0). The laws do not step: on a resume they start afresh at
the path point nearest the boat (autopilot/modes/preparing.py), near where it paused. A paused run still ends
on a lost vehicle or a takeover (the supervisor, the operator).
"""

from __future__ import annotations

from typing import Any

from autopilot import handshake
from autopilot.heading import hold_heading
from autopilot.modes.base import Mode


class Paused(Mode):
    name = "paused"
    active = True
    answers_states = True  # lockstep: each state is answered, with zero, so the vehicle goes on (drifting)

    def enter(self, why: str, **kw: Any) -> None:
        ap = self.ap
        run = ap.run
        self.theta = run.controller.theta if run is not None else None  # where it paused, to rejoin near
        ap.supervisor.clear_failsafe()
        self.psi = ap.gate.latest.psi if ap.gate.latest is not None else None  # the heading to hold (SITL)
        self.since_usec = ap.gate.latest.time_usec if ap.gate.latest is not None else None  # a resume: not counted
        ap.life.zero()
        hold, hb = ap.profile.hold_mode, ap.gate.vehicle_hb
        if hold is not None and hb is not None and hb.custom_mode != hold:
            self.steps = handshake.set_mode(ap, hold, tries=2)
        ap.say(f"paused ({why}): zero thrust, drifting", operator=True)

    def rejoin_at(self, theta: float) -> None:
        """A jump while paused (autopilot/operator.py): the resume rejoins the path near theta."""
        self.theta = theta

    def update(self, now: float, period: float) -> None:
        ap, run = self.ap, self.ap.run
        self.step()
        if ap.cfg.lockstep:  # answer each new state once
            s = ap.gate.latest
            if run is None or s is None or s.time_usec <= run.last_used_usec:
                return
            run.last_used_usec = s.time_usec
        s = ap.gate.latest
        if not ap.profile.speaks_ardupilot and run is not None and s is not None and self.psi is not None:
            v = run.mission.vessel
            d_hat_r = run.controller.d_hat[2]  # the last estimate: the observer does not step paused
            tau_r = hold_heading(s.psi, s.r, s.u, s.v, self.psi, v.m11, v.m22, v.m33, v.d33, d_hat_r, v.tau_r_max)
            run.last_out = None
            run.output.send(ap.link, s, 0.0, tau_r, 0.0, True)
            return
        ap.life.zero()  # real time: every tick, so the vehicle's command timeout and Rover's RC input stay fed
