"""How old each state is when the command computed on it acts: TIMESYNC requests on a schedule, and the age read
off the vehicle's clock as autopilot/clock.py learns it.

Requests go every TIMESYNC_S (the first TIMESYNC_FIRST of them TIMESYNC_FAST_S apart in real time, so the
shortest round trip wins early). In lockstep the request goes before the answer to a state, so that the
vehicle, frozen until it, answers with the time that state waits at. An age the clock cannot give (no answer
yet, a vehicle that answers none, a clock at another rate) is taken as 0 and said once; the mission's
``[estimator] state_age_s`` replaces it where it is known.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from autopilot.clock import MAX_AGE_S, VehicleClock
from autopilot.mavlink_io import StateIn, TimesyncIn

TIMESYNC_S = 0.5  # [s] between TIMESYNC requests (wall time; lockstep: vehicle time)
TIMESYNC_FAST_S, TIMESYNC_FIRST = 0.05, 5  # the first few answers come quicker


class StateAge:
    def __init__(self, cfg: Any, link: Any, say: Callable[..., None], age_known: bool) -> None:
        self.cfg, self.link, self.say = cfg, link, say
        self.age_known = age_known  # [estimator] state_age_s is set: an unknown age is not worth a warning
        self.forget()

    def forget(self) -> None:
        """A vehicle heard afresh (rebooted, maybe): its clock is learnt anew."""
        self.vclock = VehicleClock(self.cfg.lockstep, self.cfg.speedup)
        self.next_timesync = -math.inf
        self.timesyncs_sent = 0
        self.age_said = False

    def ask(self, now: float, answering_usec: int) -> None:
        """A TIMESYNC request (autopilot/clock.py), sent while answering the state stamped answering_usec."""
        self.link.send_timesync(self.vclock.request(now, answering_usec))
        self.timesyncs_sent += 1

    def reply(self, rec: TimesyncIn, arrived: float, latest: StateIn | None, latest_wall: float) -> None:
        self.vclock.reply(rec.tc1, rec.ts1, arrived, latest.time_usec if latest is not None else None, latest_wall)

    def age(self, s: StateIn, t: float, now: float, arrived: float) -> float:
        """How old s is now [s], by the vehicle's clock; asks for the clock on the way (the module docstring).
        t: the laws' time [s], arrived: the wall time s arrived [s]."""
        vc = self.vclock
        due_at = t if self.cfg.lockstep else now
        if due_at >= self.next_timesync:
            self.ask(now, s.time_usec)
            fast = vc.answers < TIMESYNC_FIRST  # a few at once first: the shortest round trip wins
            self.next_timesync = due_at + (TIMESYNC_FAST_S if fast and not self.cfg.lockstep else TIMESYNC_S)
        age = vc.age(s.time_usec, arrived, now)
        if age is None and vc.unbelieved and not self.age_said:
            self.age_said = True
            self.say(f"the vehicle's clock gives states over {MAX_AGE_S:g} s old (a clock at another rate than "
                     "ours?): not believed, the age is taken as 0; set [estimator] state_age_s if it is known",
                     "WARN")
        if age is None:
            if self.timesyncs_sent > TIMESYNC_FIRST and not self.age_said and not self.age_known:
                self.age_said = True
                self.say(f"the vehicle answers no TIMESYNC ({self.timesyncs_sent} asked): the age of its states is "
                         "taken as 0; set [estimator] state_age_s if it is known", "WARN")
            return 0.0
        return age
