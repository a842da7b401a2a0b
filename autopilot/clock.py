"""The vehicle's clock as the autopilot knows it, from MAVLink's TIMESYNC exchange: how old each state is.

A state is stamped with its sample time on the vehicle's clock (ODOMETRY time_usec from this project's
SITL; time_boot_ms from ArduPilot). Its age when the command computed on it is sent is the vehicle's time
now minus that stamp; the latency compensation (autopilot/predictor.py) carries the state forward by it.
The vehicle's time is learnt by TIMESYNC (MAVLink common set): the autopilot sends tc1 = 0 with its own
time ts1; the vehicle answers with tc1 = its time, ts1 echoed.

- Real time: what is learnt is the delivery latency L, how old a state already is when it arrives, and not
  the offset between the two clocks. An answer received at wall time w, whose request left at ts1 (round
  trip rtt = w - ts1), says the vehicle's time at w was at least tc1; the newest state then known arrived at
  w_a and is stamped s, so L >= tc1 - speedup (w - w_a) - s, and at most speedup * rtt more. Of the answers
  of the last ``window_s`` seconds, the one with the shortest round trip is used, at the low end of its
  error: carried forward too far, the paper's laws fall back into their limit cycle (an age 20 ms long does
  it at 40 ms), while one 20 ms short costs a few mm. A state's age is then L plus the vehicle time since it
  arrived, speedup (now - its arrival). Only these short intervals are scaled by the speed-up: a clock
  offset, learnt seconds earlier and carried forward at speedup x wall time, was wrong by every step a
  sped-up SITL had dropped since on a busy machine (measured: at x5 under two CPU hogs the ages so made
  grew by tenths of a second, and the paper's run diverged).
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
        self.samples: deque[tuple[float, float, float]] = deque()  # (wall [s], rtt [s], latency L [s])
        self.latency_s: float | None = None  # L of the answer in use (lockstep: the age itself) [s]
        self.answers = 0
        self.rtt_s: float | None = None  # the round trip of the answer in use [s]
        self.unbelieved = 0  # ages over MAX_AGE_S given as unknown

    def request(self, wall_s: float, answering_usec: int) -> int:
        """ts1 [ns] for a TIMESYNC request sent now (wall_s), while answering the state stamped answering_usec."""
        return answering_usec * 1000 if self.lockstep else round(wall_s * 1e9)

    def reply(self, tc1_ns: int, ts1_ns: int, wall_s: float, stamp_usec: int | None = None,
              arrival_s: float | None = None) -> bool:
        """An answer arrived at wall_s, when the newest state known was stamped stamp_usec and had arrived at
        arrival_s (real time: without a state the answer says nothing yet). False if it says nothing (a stray,
        a too slow one)."""
        if tc1_ns <= 0 or ts1_ns < 0:
            return False
        if self.lockstep:
            age = (tc1_ns - ts1_ns) * 1e-9
            if not 0.0 <= age <= MAX_RTT_S:
                return False
            self.latency_s, self.rtt_s = age, 0.0
        else:
            rtt = wall_s - ts1_ns * 1e-9
            if not 0.0 <= rtt <= MAX_RTT_S or stamp_usec is None or arrival_s is None:
                return False
            latency = tc1_ns * 1e-9 - self.speedup * max(0.0, wall_s - arrival_s) - stamp_usec * 1e-6
            samples = self.samples
            samples.append((wall_s, rtt, max(0.0, latency)))
            while len(samples) > 1 and samples[0][0] < wall_s - self.window_s:
                samples.popleft()
            _, self.rtt_s, self.latency_s = min(samples, key=lambda s: s[1])
        self.answers += 1
        return True

    def age(self, stamp_usec: int, arrival_s: float, wall_s: float) -> float | None:
        """How old [s] the state stamped stamp_usec, which arrived at arrival_s (the kernel's receive time), is at
        wall_s (never below 0); None before any answer, or if the delivery latency itself is more than MAX_AGE_S
        (then counted in ``unbelieved``: a clock at another rate, or a bad one). A state that is old because it
        waited (a stalled loop read it late) gets its whole age: the caller holds one over MAX_AGE_S rather than
        steer on it (carried that far, a state would be a guess), and never takes it as fresh."""
        if self.latency_s is None:
            return None
        if self.latency_s > MAX_AGE_S:
            self.unbelieved += 1
            return None
        if self.lockstep:
            return self.latency_s
        return self.latency_s + self.speedup * max(0.0, wall_s - arrival_s)
