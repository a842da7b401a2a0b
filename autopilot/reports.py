"""What the autopilot tells: its HEARTBEAT (MAV_STATE active or standby, 1 Hz of vehicle time: a sped-up SITL's
GCS failsafe counts vehicle time), the live status asv-run shows (every STATUS_S of wall time), and its loop's
figures in words (the process's last line).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from autopilot.clock import MAX_AGE_S
from autopilot.run import period_stats
from mission.mavlink.ardupilot import rover_mode_name
from mission.mavlink.wire import from_usec

if TYPE_CHECKING:
    from autopilot.loop import Autopilot

STATUS_S = 0.5  # [s] wall time between status reports (asv-run's live status line)
PHASES = {"following": "steering", "preparing": "starting", "handed back": "ended"}  # mode -> status phase


class Reports:
    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.next_heartbeat = self.next_status = -math.inf

    def heartbeat_now(self) -> None:
        """The next heartbeat at once (a mode change: the ground station sees the new MAV_STATE)."""
        self.next_heartbeat = -math.inf

    def tick(self, now: float) -> None:
        ap = self.ap
        if now >= self.next_heartbeat:
            ap.link.send_heartbeat(ap.mode.active)
            self.next_heartbeat = now + ap.cfg.heartbeat_s / (1.0 if ap.cfg.lockstep else ap.cfg.speedup)
        if ap.status_hook is not None and now >= self.next_status:
            self.next_status = now + STATUS_S
            ap.status_hook(self.status(now))

    def status(self, now: float) -> dict[str, object]:
        """What a live status line shows: vehicle time [s], y_e [m], u [m/s], phase, state age [s], counts."""
        ap, gate, life = self.ap, self.ap.gate, self.ap.life
        s, run = gate.latest, life.run or life.last_run
        hb = gate.vehicle_hb
        dg = run.controller.diag if run is not None else None
        phase = PHASES.get(ap.mode.name, ap.mode.name)
        if ap.exit_code is not None:
            phase = "ended"
        elif ap.supervisor.failsafe:
            phase = "failsafe"
        elif ap.mode.name == "preparing" and not (gate.prearm_ok() and gate.nav_ok()):
            phase = f"waiting for {gate.not_ready()}"  # ArduPilot's pre-arm checks and EKF: 20-40 s after boot
        mode = rover_mode_name(hb.custom_mode) if hb is not None and ap.profile.speaks_ardupilot else None
        return {
            "t": from_usec(s.time_usec) if s is not None else None,
            "y_e": dg.y_e if dg is not None and run is not None and run.ticks else None,
            "u": s.u if s is not None else None, "theta": dg.theta if dg is not None else None,
            "phase": phase, "mode": mode,
            "state_age": now - gate.latest_wall if math.isfinite(gate.latest_wall) else None,
            "ticks": life.ticks + (life.run.ticks if life.run is not None else 0),
            "overruns": run.overruns if run is not None else 0, "run": run.number if run is not None else 0,
        }

    def loop_stats(self) -> dict[str, float | int | None]:
        run = self.ap.life.run or self.ap.life.last_run
        return run.loop_stats() if run is not None else period_stats([], 0)

    def loop_stats_text(self) -> str:
        st = self.loop_stats()
        run = self.ap.life.run or self.ap.life.last_run

        def ms(key: str) -> str:
            v = st[key]
            return "-" if v is None else f"{v * 1e3:.3f}"

        text = (f"loop: period p50 {ms('period_p50')} ms, p99 {ms('period_p99')} ms, max {ms('period_max')} ms, "
                f"{st['overruns']} overruns in {run.ticks if run else 0} ticks")
        if run is not None and not self.ap.cfg.lockstep:
            text += (f"; {run.held_ticks} ticks found no new state (the last command stood), states waited up to "
                     f"{run.max_state_wait_s * 1e3:.1f} ms in the socket, {run.late_states} states over "
                     f"{MAX_AGE_S:g} s old held, {run.rewinds} found the vehicle's clock behind the last "
                     "command's time (its time retaken)")
        return text
