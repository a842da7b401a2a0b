"""The failsafes, over every mode. Each one asks for a mode (as ArduPilot's failsafes ask Rover::set_mode) and
says why, in the log and in a STATUSTEXT; none acts behind a mode's back.

- Stale state: no new state for ``--stale-timeout`` while following: zero thrust, until states return (the
  laws restart their observer across the gap).
- Lost vehicle: no state for ``--lost-timeout`` while following or paused: hand back (exit 5 one-shot); in
  standby the vehicle is forgotten, so that a rebooted one is believed afresh (a new clock, new stream rates).
- Divergence (autopilot/divergence.py, asv-sim's rules): a non-finite state or command, u <= 0 once under
  way, a path error past ``[run] max_cross_track_m``: hand back (exit 3).
- Fence and speed limit (autopilot/safety.py): outside the fence, in a service, the mission's ``[failsafe]
  fence`` action (as ArduPilot's FENCE_ACTION; one-shot hands back, exit 6, its scripted contract): "return"
  home (the default; where home is unknown or outside the fence, hold), "hold" station where the boat is, or
  "hand_back" (exit 6); a return that breaches its own fence holds, a hold that does (outside, 20 m from its
  point: autopilot/modes/holding.py) hands back. Above the speed limit, no forward thrust.
- Ground station lost (a service): the operator's ground station (``--gcs-sysid``: its heartbeat, MAV_TYPE_GCS) was
  heard, and not for ``--gcs-timeout`` while following: ``[failsafe] gcs_lost``, "hold" station (the default; a resume
  goes back to the path), "return" home, "smart_return" (home back along the boat's trail, FS_ACTION 3), "drift"
  (paused: on ArduPilot, HOLD, FS_ACTION 2), or "continue". ArduPilot's own GCS failsafe cannot be relied on here: it
  watches SYSID_MYGCS, and the MANUAL profile's overrides come from that id, which keeps it quiet (ArduPilot PR 9664;
  measured, docs/operator.md).
- The path's end (a service): ``[failsafe] path_end``, "hold" station (the default, as an ArduPilot boat
  loiters at its mission's end), "return" home, or "drift" / "hand_back" (handed back in HOLD: exit 0).

- Limit cycle (mission/analysis/oscillation.py), on the steering command (the yaw moment over its limit; GUIDED: the
  yaw-rate target over ``--max-yaw-rate``): the first one puts the run on the safe gains
  (autopilot.gain_policy.safe_gains) and restarts the laws where the boat is; one on the safe gains that lasts
  PERSIST_S hands back (exit 3). Each said, and counted in the run's metrics.json (guard_alarms, safe_gains_at).

Takeover (the operator's mode change or disarm) is the operator's own request: autopilot/operator.py.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

from autopilot.exits import EXIT_DIVERGED, EXIT_FENCE, EXIT_LINK_LOST, Stop
from autopilot.gain_policy import safe_gains
from autopilot.mavlink_io import GcsHeartbeatIn, StateIn
from mission.analysis.oscillation import REVERSALS, SPAN_S
from mission.paths import PathError

if TYPE_CHECKING:
    from autopilot.loop import Autopilot

PERSIST_S = 15.0  # [s] a limit cycle on the safe gains that lasts this long hands the boat back (the real-boat
# gains on the paper's mission with a 40 ms old state taken as fresh swing for 8.7 s from the start, then settle)
# preparing has its handshakes' own timeouts (a lockstep vehicle sends no new state until it is answered)
STEERING = ("following", "paused", "holding", "returning")


class Supervisor:
    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.gcs_wall: dict[tuple[int, int], float] = {}  # each ground station's last heartbeat (wall time)
        self.gcs_lost_said = False
        self.lost_said = False
        self.failsafe = False  # stale state: zero thrust until states return
        self.limit_cycles = 0  # the limit-cycle guard's alarms, over every run

    def clear_failsafe(self) -> None:
        """A mode that steers again, or a run's end: the stale-state failsafe is over, unsaid."""
        self.failsafe = False

    # ------------------------------------------------------------ every tick

    def tick(self, now: float) -> None:
        ap = self.ap
        name = ap.mode.name
        quiet = now - ap.gate.latest_wall
        if name in STEERING and ap.run is not None and math.isfinite(ap.gate.latest_wall) and quiet > ap.cfg.lost_s:
            why = f"vehicle lost: no state for {quiet:.1f} s"
            ap.say(f"failsafe: {why}", "WARN", operator=True)
            ap.life.hand_back(EXIT_LINK_LOST, why)
            return
        if name == "standby" and ap.gate.latest is not None and quiet > ap.cfg.lost_s:
            ap.say(f"no state from the vehicle for {quiet:.1f} s: it will be believed afresh when it is back")
            ap.forget_vehicle()
        if ap.cfg.standby and name in ("following", "paused") and self.gcs_wall:
            heard = max(self.gcs_wall.values())
            silent = now - heard
            if silent > ap.cfg.gcs_timeout_s and not self.gcs_lost_said:
                self.gcs_lost_said = True
                action = ap.mission.failsafe.gcs_lost
                if name == "following" and action != "continue":
                    doing = {"return": "returning home", "smart_return": "returning home along its trail",
                             "drift": "pausing, drifting"}.get(action, "holding station")
                    ap.say(f"failsafe: no ground station heard for {silent:.1f} s: {doing}", "WARN", operator=True)
                    if not self._return(action, "failsafe: ground station lost"):
                        ap.operator.halt("failsafe: ground station lost", "drift" if action == "drift" else "hold")
                elif name == "following":
                    ap.say(f"failsafe: no ground station heard for {silent:.1f} s: going on ([failsafe] gcs_lost "
                           "= \"continue\")", "WARN", operator=True)

    def fence_breached(self, why: str) -> None:
        """Outside the fence: the mission's [failsafe] fence action (the module docstring), said."""
        ap = self.ap
        name, action = ap.mode.name, ap.mission.failsafe.fence if ap.cfg.standby else "hand_back"
        if action in ("return", "smart_return") and name != "returning":
            ap.say(f"failsafe: {why}: returning home" + (" along its trail" if action == "smart_return" else ""),
                   "WARN", operator=True)
            if self._return(action, f"failsafe: {why}"):
                return
            action = "hold"
        if action == "hold" and name != "holding":
            ap.say(f"failsafe: {why}: holding station", "WARN", operator=True)
            if ap.set_mode("holding", f"failsafe: {why}"):
                return
        ap.say(f"{why}: stopping and handing back", "WARN", operator=True)
        ap.life.hand_back(EXIT_FENCE, f"{why}: stopping and handing back")

    def path_end(self, reason: str) -> bool:
        """A service's path ended: the mission's [failsafe] path_end action; False where the run is to be handed
        back (one-shot, "drift", "hand_back", or what was asked refused)."""
        ap = self.ap
        action = ap.mission.failsafe.path_end if ap.cfg.standby else "hand_back"
        if action in ("return", "smart_return"):
            return self._return(action, "the path's end") or ap.set_mode("holding", "the path's end", then=reason)
        if action == "hold":
            return ap.set_mode("holding", "the path's end", then=reason)
        return False

    def _return(self, action: str, why: str) -> bool:
        """A failsafe's "return" (a straight line home) or "smart_return" (back along the trail); False where the
        action is neither, or the return was refused."""
        if action not in ("return", "smart_return"):
            return False
        return self.ap.set_mode("returning", why, along_trail=action == "smart_return")

    def gcs_heard(self, rec: GcsHeartbeatIn, now: float) -> None:
        """A ground station's heartbeat: the operator's (--gcs-sysid, or anyone's on a signed link) counts for the
        failsafe; one with this autopilot's RC id is one the boat cannot tell from it."""
        ap = self.ap
        who = (rec.source_system, rec.source_component)
        if not (ap.link.signed or rec.source_system == ap.cfg.gcs_sysid):
            return
        if who not in self.gcs_wall:
            ap.say(f"ground station {who[0]}:{who[1]} heard")
            rc = getattr(ap.link, "rc_sysid", None)
            if ap.profile.name == "ardupilot-rover" and rec.source_system == rc:
                ap.say(f"warning: ground station {who[0]}:{who[1]} has the system id this autopilot sends its RC "
                       "overrides under (SYSID_MYGCS): ArduPilot takes its overrides too, and cannot tell the two "
                       "apart; give the ground station another id (MAVProxy --source-system 250)", "WARN")
        if self.gcs_lost_said:
            ap.say(f"ground station {who[0]}:{who[1]} back")
            self.gcs_lost_said = False
        self.gcs_wall[who] = now

    # ------------------------------------------------------------ following

    def stale(self, now: float) -> None:
        """No fresh state this tick: zero thrust, said once."""
        ap = self.ap
        if now - ap.gate.latest_wall > ap.cfg.stale_s:
            if not self.failsafe:
                self.failsafe = True
                ap.say(f"failsafe: no vehicle state for {ap.cfg.stale_s:g} s, commanding zero thrust", "WARN",
                       operator=True)
            ap.life.zero()

    def fresh(self) -> None:
        ap = self.ap
        if self.failsafe:
            self.failsafe = False
            ap.say("vehicle state is back: resuming on the path", operator=True)

    def check_state(self, t: float, s: StateIn) -> None:
        run = self.ap.run
        assert run is not None
        why = run.divergence.state(t, s.x, s.y, s.psi, s.u, s.v, s.r)
        if why is not None:
            raise Stop(EXIT_DIVERGED, f"run diverged: {why}")

    def check_step(self, t: float, s: StateIn, age: float) -> tuple[float, float]:
        """The controller's step on s, checked: a diverged step or a breach of the fence is a Stop."""

        run = self.ap.run
        assert run is not None
        ctrl = run.controller
        try:
            tau_u, tau_r = ctrl.step(t, s.x, s.y, s.psi, s.u, s.v, s.r, age)
        except PathError as exc:
            raise Stop(EXIT_DIVERGED, f"run diverged: at t={t:.3f} s: {exc}") from None
        why = run.divergence.step(t, ctrl.diag.x_e, ctrl.diag.y_e, tau_u, tau_r)
        if why is not None:
            raise Stop(EXIT_DIVERGED, f"run diverged: {why}")
        breach = run.safety.fence(s.x, s.y, ctrl.diag.y_e)
        if breach is not None:
            raise Stop(EXIT_FENCE, breach)
        return tau_u, tau_r

    def limit_cycle(self, t: float) -> None:
        """The limit-cycle guard on the command just computed (the module docstring)."""

        ap, run = self.ap, self.ap.run
        assert run is not None
        dg = run.controller.diag
        inner = ap.profile.vehicle_inner_loops
        q = dg.beta1 / ap.cfg.max_yaw_rate if inner else dg.tau_r / run.mission.vessel.tau_r_max
        g = run.guard
        was = g.episodes
        g.update(t, q)
        if g.episodes == was and (run.safe_gains_at is None or g.onset is None or t - g.onset < PERSIST_S):
            return  # the every-tick case: nothing new
        if g.episodes > was:
            run.guard_alarms += 1
            self.limit_cycles += 1
        what = (f"limit cycle: the {'yaw-rate target' if inner else 'yaw moment'} swung between its limits "
                f"{REVERSALS} times or more over {SPAN_S:g} s (t = {t:.1f} s)")
        if run.safe_gains_at is not None:  # on the safe gains: a fresh law's first swings may take a while
            if g.onset is not None and t - g.onset >= PERSIST_S:
                raise Stop(EXIT_DIVERGED, f"failsafe: a limit cycle on the safe gains for {t - g.onset:.1f} s "
                                          f"(t = {t:.1f} s): handing back")
            ap.say(f"failsafe: {what}, on the safe gains: handing back if it lasts {PERSIST_S:g} s", "WARN",
                   operator=True)
            return
        kind = ap.controller_kind or run.mission.controller.kind  # --controller overrides the mission's
        safe = safe_gains(dataclasses.replace(run.mission.controller, kind=kind), run.mission.vessel, inner)
        if safe is None:
            raise Stop(EXIT_DIVERGED, f"failsafe: {what} ({kind} has no safe gains): handing back")
        controller, said = safe
        run.plan = dataclasses.replace(run.plan, mission=dataclasses.replace(run.mission, controller=controller))
        run.safe_gains_at = t
        ap.say(f"failsafe: {what}: the safe gains ({said}), the laws restarted where the boat is", "WARN",
               operator=True)
        ap.life.rejoin(run.controller.theta)
        g.reset()

    def speed(self, u: float) -> bool:
        """True while forward thrust is withheld (above the speed limit); each change said."""
        ap, run = self.ap, self.ap.run
        assert run is not None
        safety = run.safety
        was = safety.overspeed
        over = safety.speed(u)
        if over != was:
            ap.say(f"speed limit {safety.max_speed_mps:g} m/s exceeded: no forward thrust" if over
                   else "back under the speed limit", "WARN" if over else "INFO", operator=True)
        return over
