"""A run's life: made (its laws, output stage, checks and files), restarted, rejoined, handed back and closed.

- made: the run's path and mission (autopilot/plans.py), the gains its vehicle's profile needs
  (autopilot/gain_policy.py: a heading gain for a boat that closes its own yaw-rate loop), the controller, the
  output stage for the profile (autopilot/vehicle.py), the fence and speed limit (autopilot/safety.py), the
  divergence rules, and in a service a run folder of its own (a full disk is said and the run goes on without
  one: the boat is still steered);
- refused where the profile cannot fly the hull (GUIDED on a hull that departs from straight faster than the
  boat's own yaw-rate loop holds), before anything is armed;
- rejoined: the laws start afresh at the path point nearest the boat (a resume, the safe gains' restart);
- handed back (autopilot/modes/handed_back.py), then closed: its files and loop.json, metrics.json; a service
  goes back to standby, one-shot exits with the run's code.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from autopilot.controller import PathFollowingController
from autopilot.divergence import Divergence
from autopilot.exits import EXIT_OK
from autopilot.gain_policy import guided_refusal, inner_loop_gains
from autopilot.plans import RunPlan
from autopilot.run import Run, open_tick_record, period_stats, write_run_files
from autopilot.safety import Safety
from autopilot.surge import ITSMSurge
from autopilot.vehicle import output_for
from mission.mavlink.logs import TlogWriter
from mission.runs.record import new_run_folder
from mission.schema import Mission

if TYPE_CHECKING:
    from autopilot.loop import Autopilot

REJOIN_WINDOW_M = 20.0  # [m] a resume searches the path within the boat's distance plus this much arc of its pause


class Lifecycle:
    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.run: Run | None = None
        self.last_run: Run | None = None
        self.runs = 0
        self.ticks = 0  # over all runs
        self.steering = False  # True from the first command of a run: the heartbeat is then watched for takeover
        self.ended_by = ""  # why the last run ended, in words (loop.json, asv-run's summary)

    def refusal(self, mission: Mission) -> str | None:
        """Why this profile does not start a run of ``mission`` (GUIDED on a hull its own yaw-rate loop cannot
        hold: autopilot.gain_policy.guided_refusal, unless --allow-unstable-hull); None where it may."""
        ap = self.ap
        if not ap.profile.vehicle_inner_loops or ap.cfg.allow_unstable_hull:
            return None
        why = guided_refusal(mission.vessel, mission.u_d)
        return None if why is None else f"{ap.profile.name}: {why}; --allow-unstable-hull flies it anyway"

    def duration(self, mission: Mission) -> float:
        """A run's length [s of vehicle time]: --duration, or its mission's [run] duration_s."""
        cfg = self.ap.cfg
        return cfg.duration_s if cfg.duration_s is not None else mission.run.duration_s

    def new_run(self, plan: RunPlan, items: Any = None) -> Run:
        """The run's laws, outputs, checks and files (the module docstring)."""
        ap = self.ap
        m, cfg, profile = plan.mission, ap.cfg, ap.profile
        inner = inner_loop_gains(m.controller, m.vessel, m.u_d) if profile.vehicle_inner_loops else None
        if inner is not None:  # the boat closes the yaw-rate loop: a heading gain for its loop, not ours
            plan = dataclasses.replace(plan, mission=dataclasses.replace(m, controller=inner[0]))
            m = plan.mission
            ap.say(f"{profile.name}: the boat's own yaw-rate loop steers: a heading gain for its loop ({inner[1]})")
        stability = m.vessel.straight_line_stability(m.u_d)
        unstable = guided_refusal(m.vessel, m.u_d) if profile.vehicle_inner_loops else None
        if unstable is not None:  # not refused (refusal): --allow-unstable-hull
            ap.say(f"warning: {profile.name}: flown as told (--allow-unstable-hull), though {unstable}")
        elif profile.vehicle_inner_loops and stability < 0.0:
            ap.say(f"warning: {profile.name}: this hull is directionally unstable at u_d {m.u_d:g} m/s "
                   f"(d22 d33 + m11 (m11 - m22) u_d^2 = {stability:.3g} < 0), slowly (a straight run departs "
                   f"at {m.vessel.divergence_rate(m.u_d):.2f} 1/s): the boat's own yaw-rate loop holds it on "
                   "the laws' soft heading gain; where it may, fly MANUAL (--vehicle ardupilot-rover)")
        self.runs += 1
        ctrl = self._controller(m)
        ctrl.warm()  # before arming: no early tick stalls on the filter's gains
        output = output_for(profile, m.vessel, m.actuator, m.u_d, cfg.lockstep, cfg.command, cfg.max_yaw_rate)
        run = Run(self.runs, plan, ctrl, output, Safety(m, self.duration(m)),
                  Divergence(m.run.max_cross_track_m, open_loop=bool(m.maneuvers)))
        if cfg.runs is None:  # one-shot: the process's files
            run.record, run.tlog, run.view, run.owns_files = ap.recorder, ap.tlog, ap.view, False
        else:
            self._run_folder(run, cfg.runs, m, items)
        self.run = run
        self.steering = False
        return run

    def _controller(self, m: Mission) -> PathFollowingController:
        ap = self.ap
        return PathFollowingController(m, kind=ap.controller_kind, rate_hz=ap.cfg.rate_hz,
                                       vehicle_inner_loops=ap.profile.vehicle_inner_loops)

    def _run_folder(self, run: Run, runs: Path, m: Mission, items: Any) -> None:
        ap = self.ap
        try:
            run.folder = new_run_folder(runs, f"{self.runs:03d}-{m.name}")
            write_run_files(run.folder, ap.mission_text, items)
            run.record = open_tick_record(run.folder / "autopilot.csv")
            run.tlog = TlogWriter(run.folder / "autopilot.tlog")
            ap.link.tlog = run.tlog
            run.view = ap.view_for_run(run.folder, m) if ap.view_for_run is not None else None
        except OSError as exc:  # a full disk must not stop the boat from being steered: said, then run on
            ap.say(f"cannot write the run folder under {runs}: {exc}; running without one", "WARN")

    def mark_steering(self) -> None:
        """The run's first command went out: from now on a disarm or a mode change is a takeover; the first run's
        sets home where the boat is, if nothing else did (autopilot/operator.py)."""
        if not self.steering:
            self.steering = True
            self.ap.home.here_if_unset()

    def stop_steering(self) -> None:
        """The hand-back began: no command goes out any more."""
        self.steering = False

    def end_run(self, code: int, why: str) -> None:
        """After the hand-back: the run's files closed; a service goes back to standby, one-shot exits."""
        ap = self.ap
        self.close_run(code, why)
        if ap.cfg.standby and not ap.stop_requested:
            ap.set_mode("standby", why)
        else:
            ap.finish(code)

    def close_run(self, code: int, why: str) -> None:
        ap = self.ap
        run = self.run
        if run is not None and run.finished:
            why = f"{run.finished}; then {why}"
        self.ended_by = why
        self.steering = False
        ap.supervisor.clear_failsafe()
        if run is not None:
            run.code, run.ended_by = code, why
            self.ticks += run.ticks
            run.close(self.stats(code), lambda s: ap.say(s, "WARN"))
            ap.link.tlog = ap.tlog
            self.last_run = run
            self.run = None

    def restart(self, why: str, first_item: int | None) -> None:
        """A start while following: this run ends where it is (zero thrust, the boat stays armed and in its mode)
        and the next one is prepared at once, on the vehicle's plan as it is now."""
        ap = self.ap
        self.zero()
        ap.say("started again: reading the plan once more", operator=True)
        self.close_run(EXIT_OK, f"started again ({why})")
        ap.set_mode("preparing", f"started: {why}", first_item=first_item)

    def hand_back(self, code: int, why: str) -> None:
        """Stop steering and hand the boat back (autopilot/modes/handed_back.py), once."""
        ap = self.ap
        if ap.mode.name == "handed back":
            return
        ap.set_mode("handed back", why, code=code)

    def zero(self) -> None:
        """No thrust, no turn (a stale state, a pause, the hand-back)."""
        ap, run = self.ap, self.run
        if run is None:
            return
        run.last_out = None  # after a zero, a resent state gets no older command again
        latest = ap.gate.latest
        run.output.zero(ap.link, latest.time_usec if latest is not None else 0, ap.gate.armed)

    def rejoin(self, near: float | None) -> None:
        """A fresh start of the laws at the path point nearest the boat: near the parameter ``near`` (a resume:
        within the boat's distance plus REJOIN_WINDOW_M of arc of where it paused), or anywhere on the run's
        range."""
        ap, run, s = self.ap, self.run, self.ap.gate.latest
        if run is None or s is None:
            return
        m = run.mission
        path = m.path.path
        lo, hi = m.theta_search_range()
        if near is not None:
            px, py, dx, dy, _, _ = path.eval(near)
            window = (math.hypot(s.x - px, s.y - py) + REJOIN_WINDOW_M) / max(math.hypot(dx, dy), 1e-9)
            lo, hi = max(lo, near - window), min(hi, near + window)
        theta = path.closest_theta(s.x, s.y, lo, hi)
        run.rewinds_before = run.rewinds
        run.controller = self._controller(m)
        if near is not None and isinstance(run.controller.surge, ITSMSurge):
            run.controller.surge.reach()  # back up to speed by (39), not on (37)'s slow surface
        run.placed(theta)
        run.divergence = Divergence(m.run.max_cross_track_m, open_loop=bool(m.maneuvers))  # from rest again
        self.zero()
        run.controller.warm()  # after the zero: the safe gains' restart comes mid-run, on a swinging boat
        x, y = path.point(theta)
        ap.say(f"rejoining the path at theta = {theta:.2f}, {math.hypot(x - s.x, y - s.y):.1f} m away")

    def stats(self, code: int) -> dict[str, object]:
        """loop.json: how the run ended, and its loop's figures."""
        ap = self.ap
        run = self.run or self.last_run
        stats = run.loop_stats() if run is not None else period_stats([], 0)
        return {"exit_code": code, "ended_by": self.ended_by, "ticks": (run.ticks if run else 0),
                "lockstep": ap.cfg.lockstep, "vehicle": ap.profile.name, "max_yaw_rate": ap.cfg.max_yaw_rate,
                "rejected": getattr(ap.link, "rejected", 0), "implausible_states": ap.gate.implausible,
                "resent_states": ap.inbound.resent, "foreign": sum(getattr(ap.link, "foreign", {}).values()),
                **stats}
