"""The vehicle's two schedules. Lockstep: the boat steps only when the command answering its state arrives (an
unanswered state sent again every ``resend_s``; with no command for ``command_timeout_s`` while armed, the boat
goes on in real time with zero thrust until commands come back). Real time: the boat steps against absolute
wall-clock deadlines, dt / speedup apart, and holds the last command."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sitl.runner import Vehicle

FIRST_COMMAND_GRACE_S = 3.0  # [s] lockstep: from arming to the autopilot's first command (its arm retries, 1 s each)


def run_lockstep(v: Vehicle) -> None:
    clock = v.clock
    now = clock()
    v._send_state()
    v.sim.prepare(v.dt)
    last_sent = now
    v._periodic(now)
    free_run_next = math.inf
    while not v.done():
        if v.awaiting is None and not v.timed_out:  # nothing to answer: step on, command held
            v._step(now)
            last_sent = now
            continue
        timeout = min(v.cfg.resend_s - (now - last_sent), v.next_due - now, free_run_next - now)
        answered, now = v.poll(timeout, clock)
        if answered:
            v._step(now)
            last_sent = now
            free_run_next = math.inf
        else:
            # the autopilot gone: before its first command after arming the boat waits longer (a lost
            # acknowledgement of the arming costs the autopilot a second's retry; measured at 5 % loss:
            # the boat had free-run 24 zero-thrust steps meanwhile), not for ever (an autopilot that
            # died right after arming)
            limit_s = v.cfg.command_timeout_s if v.commanded_since_arm else \
                max(v.cfg.command_timeout_s, FIRST_COMMAND_GRACE_S)
            stale = v.armed and now - v.last_cmd_wall > limit_s
            if stale and not v.timed_out:
                v.timed_out = True
                v._event(f"no command for {v.cfg.command_timeout_s:g} s: zero thrust", "WARNING")
                free_run_next = now
            if v.timed_out and now >= free_run_next:
                # the autopilot is gone: the boat goes on in real time with zero thrust
                v._step(now)
                last_sent = now
                free_run_next = now + v.dt
            elif now - last_sent >= v.cfg.resend_s:
                v._resend_state()
                last_sent = now
        if now >= v.next_due:
            v._periodic(now)


def run_realtime(v: Vehicle) -> None:
    clock = v.clock
    period = v.dt / v.cfg.speedup
    now = clock()
    next_step = now
    v._periodic(now)
    while not v.done():
        _, now = v.poll(min(next_step, v.next_due) - now, clock)
        if now >= next_step:
            v._watchdog(now)
            v._step(now)
            next_step += period
            if now > next_step + period:  # fell behind by more than a step: do not try to catch up
                next_step = now + period
        if now >= v.next_due:
            v._periodic(now)
