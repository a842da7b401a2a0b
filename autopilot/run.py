"""One run: the path it follows, the laws' state, its outputs and checks, and what it leaves behind.

A run starts when the operator starts one (or, one-shot, when the vehicle is found) and ends when it is handed
back. Each has its own controller (the laws' memory: observer, filters, guidance's theta), its own output stage
(a throttle's slew), its own fence, and, in a service, a run folder of its own: ``NNN-<time>-<mission>/`` with
``autopilot.tlog`` (every packet both ways while it ran), ``autopilot.csv`` (the controller's record),
``mission.toml`` (the mission file) and, where the path was the vehicle's plan, ``plan.waypoints`` (QGC WPL 110:
``asv-mission convert`` makes an editable mission of it), and at the end ``loop.json`` (its loop statistics) and
``metrics.json`` (the metrics of what the autopilot measured: on a boat there is no truth).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.controller import PathFollowingController
from autopilot.divergence import Divergence
from autopilot.plans import RunPlan, RunStop
from autopilot.safety import Safety
from autopilot.vehicle import Output
from mission.analysis.oscillation import LimitCycleDetector
from mission.mavlink.logs import TlogWriter
from mission.mavlink.protocol import Item
from mission.plan import wpl_text
from mission.runs.record import CsvRecord
from mission.runs.sink import ViewSink
from mission.schema import Mission

RECORD_COLUMNS = (
    "time_usec", "t", "wall", "x", "y", "psi", "u", "v", "r", "theta", "x_e", "y_e", "psi_d", "psi_F",
    "alpha", "beta1", "tau_u", "tau_r", "d_hat_u", "d_hat_v", "d_hat_r", "period", "compute", "failsafe",
    "age",
)  # age [s]: how far the state was carried forward (its measured age plus the output delay)


def open_tick_record(path: str | Path) -> CsvRecord:
    """The per-tick diagnostics record (RECORD_COLUMNS), written as CSV at close."""
    return CsvRecord(path, RECORD_COLUMNS)


def period_stats(periods: list[float], overruns: int) -> dict[str, float | int | None]:
    """Period percentiles [s] (None in lockstep, where there is no period) and the overrun count."""
    ps = sorted(periods)
    if not ps:
        return {"period_p50": None, "period_p99": None, "period_max": None, "overruns": overruns}
    return {"period_p50": ps[len(ps) // 2], "period_p99": ps[min(len(ps) - 1, int(0.99 * len(ps)))],
            "period_max": ps[-1], "overruns": overruns}


@dataclass
class Run:
    """A run's laws, outputs, checks and files. Counters and times are the run's own."""

    number: int
    plan: RunPlan
    controller: PathFollowingController
    output: Output
    safety: Safety
    divergence: Divergence
    folder: Path | None = None
    record: CsvRecord | None = None
    tlog: TlogWriter | None = None
    view: ViewSink | None = None
    owns_files: bool = True  # a service's run closes its files; a one-shot run's are the process's
    t0: float | None = None  # vehicle time of the first command [s]: the duration counts from it
    stopped_s: float = 0.0  # [s of vehicle time] paused or holding before a resume: the duration does not count it
    ticks: int = 0
    last_used_usec: int = -1  # the stamp of the last state steered on
    last_out: tuple | None = None  # the last command's Output.send arguments, to answer a resent state again
    resent: int = 0
    next_nav_report: float = -math.inf  # vehicle time [s]
    reached: int = -1  # the last of the plan's waypoints passed (an index into plan.thetas)
    start_theta: float | None = None  # a start from an item (MISSION_START's first item)
    periods: list[float] = field(default_factory=list)  # real time: the measured tick periods [s]
    overruns: int = 0
    held_ticks: int = 0  # real time: ticks that found no new state (the last command stands)
    late_states: int = 0  # states older than MAX_AGE_S when steered on: held, not steered on (autopilot/clock.py)
    max_state_wait_s: float = 0.0  # the longest a state waited in the socket before the loop read it [s]
    rewinds_before: int = 0  # the rewinds of the controllers this run replaced (a rejoin makes a new one)
    code: int | None = None  # how it ended
    ended_by: str = ""
    finished: str = ""  # why it stopped following while it stays open (the path's end, then holding station)
    stops_done: set[RunStop] = field(default_factory=set)  # the plan's stops already made (two may share an item)
    guard: LimitCycleDetector = field(default_factory=LimitCycleDetector)  # the limit-cycle guard's detector
    guard_alarms: int = 0  # limit cycles it saw
    safe_gains_at: float | None = None  # vehicle time [s] the run went over to the safe gains (None: never)

    @property
    def mission(self) -> Mission:
        return self.plan.mission

    def loop_stats(self) -> dict[str, float | int | None]:
        """Its loop's periods and overruns, and the limit-cycle guard's alarms (loop.json, metrics.json)."""
        return {**period_stats(self.periods, self.overruns), "held_ticks": self.held_ticks,
                "late_states": self.late_states, "max_state_wait_s": self.max_state_wait_s,
                "guard_alarms": self.guard_alarms, "safe_gains_at": self.safe_gains_at, "rewinds": self.rewinds}

    @property
    def rewinds(self) -> int:
        """States that found the vehicle's clock behind the last command's time (PathFollowingController.step)."""
        return self.rewinds_before + self.controller.rewinds

    def placed(self, theta: float) -> None:
        """The virtual target put at theta (a start, a rejoin, a jump): the waypoints behind it count as passed
        without a MISSION_ITEM_REACHED each, and the plan's stops behind it as made (a jump back makes none
        again)."""
        self.controller.guidance.theta = theta
        self.reached = sum(1 for th in self.plan.thetas if th <= theta) - 1
        self.stops_done |= {st for st in self.plan.stops if st.theta < theta - 1e-9}  # behind: not made

    def close(self, stats: dict[str, object], log: Callable[[str], None]) -> None:
        """Close the run's files; in a run folder write loop.json and metrics.json (strict JSON)."""
        if not self.owns_files:
            return
        for c in (self.record, self.tlog, self.view):
            if c is not None:
                c.close()  # type: ignore[union-attr]
        if self.folder is None:
            return
        from mission.analysis import metrics

        try:
            (self.folder / "loop.json").write_text(json.dumps(stats, indent=2, allow_nan=False) + "\n")
            try:
                m = metrics.record_metrics(self.folder / "autopilot.csv", stats, self.mission)
            except (OSError, ValueError, ArithmeticError) as exc:  # no tick recorded (refused before steering)
                m = {"error": str(exc)}
            (self.folder / "metrics.json").write_text(metrics.to_json({**m, "ended_by": self.ended_by,
                                                                       "exit_code": self.code}))
        except OSError as exc:
            log(f"cannot write the run's files in {self.folder}: {exc}")


def write_run_files(folder: Path, mission_text: str | None, items: list[Item] | tuple[Item, ...] | None) -> None:
    """What a run folder keeps of where the run went: the mission file, and the vehicle's plan when it was one."""
    if mission_text is not None:
        (folder / "mission.toml").write_text(mission_text)
    if items:
        (folder / "plan.waypoints").write_text(wpl_text(items))
