"""The vehicle's clock as the autopilot knows it, from MAVLink's TIMESYNC exchange: how old each state is.

A state is stamped with its sample time on the vehicle's clock (ODOMETRY time_usec from this project's
SITL; time_boot_ms from ArduPilot). Its age when the command computed on it is sent is the vehicle's time
now minus that stamp; the latency compensation (autopilot/predictor.py) carries the state forward by it.
The vehicle's time now is learnt by TIMESYNC (MAVLink common set): the autopilot sends tc1 = 0 with its
own time ts1; the vehicle answers with tc1 = its time, ts1 echoed.

- Real time: offset = tc1 - speedup (ts1 + rtt / 2), the vehicle's clock against the autopilot's wall clock
  (a SITL sped up by ``speedup`` runs that much faster). Of the answers of the last ``window_s`` seconds
  the one with the shortest round trip is used: its half round trip bounds its error (a clock that drifts,
  a SITL falling behind on a busy machine, is followed within that window). The vehicle's time now is
  speedup * wall + offset, and the age is taken at the low end of its error, less speedup * rtt / 2:
  carried forward too far, the paper's laws fall back into their limit cycle (an age 20 ms long does it at
  40 ms), while one 20 ms short costs a few mm.
- Lockstep: the vehicle waits for the answer to the state it sent, so its time is frozen; the request's ts1
  is that state's stamp and the answer's tc1 - ts1 is the age itself, exactly.

Pure: no I/O. Times in s, MAVLink's in ns.
"""

from __future__ import annotations

from collections import deque

MAX_RTT_S = 1.0  # [s] an answer slower than this (or from the future) says nothing about the clock
MAX_AGE_S = 0.5  # [s] a state measured older than this is not believed to be: a clock at another rate, or a bad one


class VehicleClock:
    def __init__(self, lockstep: bool, speedup: float = 1.0, window_s: float = 5.0) -> None:
        self.lockstep = lockstep
        self.speedup = speedup
        self.window_s = window_s
        self.samples: deque[tuple[float, float, float]] = deque()  # (wall [s], rtt [s], offset [s])
        self.offset_s: float | None = None
        self.answers = 0
        self.rtt_s: float | None = None  # the round trip of the answer in use [s]
        self.unbelieved = 0  # ages over MAX_AGE_S given as unknown

    def request(self, wall_s: float, answering_usec: int) -> int:
        """ts1 [ns] for a TIMESYNC request sent now (wall_s), while answering the state stamped answering_usec."""
        return answering_usec * 1000 if self.lockstep else round(wall_s * 1e9)

    def reply(self, tc1_ns: int, ts1_ns: int, wall_s: float) -> bool:
        """An answer arrived at wall_s; False if it says nothing (a stray or a too slow one)."""
        if tc1_ns <= 0 or ts1_ns < 0:
            return False
        if self.lockstep:
            age = (tc1_ns - ts1_ns) * 1e-9
            if not 0.0 <= age <= MAX_RTT_S:
                return False
            self.offset_s, self.rtt_s = age, 0.0
        else:
            rtt = wall_s - ts1_ns * 1e-9
            if not 0.0 <= rtt <= MAX_RTT_S:
                return False
            samples = self.samples
            samples.append((wall_s, rtt, tc1_ns * 1e-9 - self.speedup * (ts1_ns * 1e-9 + 0.5 * rtt)))
            while len(samples) > 1 and samples[0][0] < wall_s - self.window_s:
                samples.popleft()
            _, self.rtt_s, self.offset_s = min(samples, key=lambda s: s[1])
        self.answers += 1
        return True

    def age(self, stamp_usec: int, wall_s: float) -> float | None:
        """How old [s] the state stamped stamp_usec is now (never below 0), or None before any answer, or if the
        clock says more than MAX_AGE_S (then counted in ``unbelieved``: carried that far, a state would be
        a guess; the loop's stale-state failsafe deals with truly old states)."""
        if self.offset_s is None:
            return None
        if self.lockstep:
            age = self.offset_s
        else:
            late = self.speedup * (0.5 * (self.rtt_s or 0.0))  # the low end of what the answer allows
            age = max(0.0, self.speedup * wall_s + self.offset_s - stamp_usec * 1e-6 - late)
        if age > MAX_AGE_S:
            self.unbelieved += 1
            return None
        return age
