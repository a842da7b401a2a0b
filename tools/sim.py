"""asv-sim: the closed loop in one process, no network.

The vessel (:mod:`sitl.vessel`) is integrated in RK4 sub-steps with the
command held; the controller (:mod:`autopilot.controller`) runs at the
fixed rate on the exact state. Prints a metrics table; writes the metrics
as JSON and the time series as CSV on request. A plain mission (ideal
sensors, no estimator, a path of formulas, a spline or segments of these,
no live view) runs compiled (:mod:`tools.compiled_loop`): the same laws and
the same rows, about ten times faster.

Exit codes: 0 ran to the end (duration or end of path); 2 bad input
(mission file or flags); 3 the run diverged (non-finite state, u <= 0
under LOS, or cross-track error past ``[run] max_cross_track_m``).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.controller import PathFollowingController
from autopilot.divergence import Divergence
from mission.analysis import metrics
from mission.load import load_for_cli
from mission.paths import PathError
from mission.runs.flags import add_set_flag, add_view_flags, interruptible, open_view, positive_float
from mission.runs.sink import ViewSink
from mission.schema import CONTROLLER_KINDS, DISCRETIZATIONS, Mission
from sitl.environment import Environment
from sitl.sensors import SensorModel
from sitl.vessel import VesselSim, VesselState

EXIT_OK, EXIT_USAGE, EXIT_DIVERGED = 0, 2, 3
TRUTH_KEEP = 200  # steps of true states kept for the metrics of a predicted tick

CSV_COLUMNS = (
    "t", "x", "y", "psi", "u", "v", "r", "theta", "x_e", "y_e", "psi_d", "psi_F", "alpha", "beta1",
    "tau_u", "tau_r", "d_u", "d_v", "d_r", "d_hat_u", "d_hat_v", "d_hat_r", "y_e_measured",
)  # one row per controller tick; the state and x_e, y_e are the truth at the measurement's sample time


class DivergedError(RuntimeError):
    """The closed loop left the region where the run means anything (rules: autopilot/divergence.py).

    ``result`` holds the run up to the tick before, so a diverged run can still be written and looked at."""

    def __init__(self, message: str, result: RunResult | None = None) -> None:
        super().__init__(message)
        self.result = result


@dataclass
class RunResult:
    rows: list[tuple[float, ...]] = field(default_factory=list)
    wall_time: float = 0.0
    ended_by: str = "duration"
    tau_max: tuple[float, float] | None = None  # the actuator limits [N, N m], for sat_frac
    loop: str = "interpreted"  # "compiled": tools/compiled_loop.py ran it whole; "interpreted": the loop below

    def array(self) -> np.ndarray:
        return np.asarray(self.rows, dtype=float)

    def metrics(self) -> dict[str, float | int | None]:
        a = self.array()
        col = {name: a[:, i] for i, name in enumerate(CSV_COLUMNS)}
        heading_err = (col["psi"] - col["psi_d"] + math.pi) % (2 * math.pi) - math.pi
        return metrics.compute(
            col["t"], col["x_e"], col["y_e"], heading_err, col["tau_u"], col["tau_r"],
            a[:, 16:19], a[:, 19:22], self.wall_time, y_e_measured=col["y_e_measured"],
            tau_max=self.tau_max,
        )


def simulate(
    mission: Mission,
    *,
    rate_hz: float | None = None,
    duration_s: float | None = None,
    kind: str | None = None,
    discretization: str | None = None,
    record: bool = True,
    view: ViewSink | None = None,
    compiled: bool = True,
) -> RunResult:
    """Run the closed loop; raises DivergedError with a message when it fails.

    ``compiled``: a plain mission without a view runs in :mod:`tools.compiled_loop` (the same laws, compiled;
    the same rows), anything else, or any run that does not stay plain, in the interpreted loop below."""
    rate = rate_hz or mission.run.rate_hz
    duration = duration_s or mission.run.duration_s
    kind = kind or mission.controller.kind
    integrate = None
    if compiled:
        from tools import compiled_loop  # Numba: loaded only where it is used

        compiled_loop.prepare()
        integrate = compiled_loop.integrate_piece  # the interpreted loop's predictor, compiled (the same rows)
    if compiled and view is None:
        loop_args = (mission, kind, discretization or mission.controller.discretization, rate, duration, record)
        if compiled_loop.can_run(mission, kind):
            done = compiled_loop.run(*loop_args)
        elif compiled_loop.can_run_world(mission, kind):
            done = compiled_loop.run_world(*loop_args, truth_keep=TRUTH_KEEP)
        else:
            done = None
        if done is not None:
            rows, ended_by, wall = done
            return RunResult(rows=rows, wall_time=wall, ended_by=ended_by,  # type: ignore[arg-type]
                             tau_max=(mission.vessel.tau_u_max, mission.vessel.tau_r_max), loop="compiled")
    dt = 1.0 / rate
    steps = round(duration * rate)
    s0 = mission.start
    sim = VesselSim(
        mission.plant, Environment(mission.disturbance, mission.plant),
        VesselState(s0.x, s0.y, s0.psi, s0.u, s0.v, s0.r), mission.run.max_substep_s,
    )
    ctrl = PathFollowingController(mission, kind=kind, rate_hz=rate, discretization=discretization,
                                   integrate=integrate)
    dg = ctrl.diag
    theta_max = mission.path.theta_max
    divergence = Divergence(mission.run.max_cross_track_m, open_loop=bool(mission.maneuvers))
    result = RunResult(tau_max=(mission.vessel.tau_u_max, mission.vessel.tau_r_max))
    rows = result.rows
    sensors = SensorModel(mission.sensors)
    errors = ctrl.guidance.errors
    truth_at: dict[int, tuple[float, ...]] = {}  # step -> true state, while the predictor may refer back
    tau_u = tau_r = 0.0  # held between measurements (none yet: no thrust)
    wall0 = time.perf_counter()
    for k in range(steps):
        t = k * dt
        st = sim.state
        why = divergence.state(t, st.x, st.y, st.psi, st.u, st.v, st.r)  # the true state
        truth_at[k] = st.as_tuple()
        truth_at.pop(k - TRUTH_KEEP, None)
        m = None
        if why is None:
            sensors.sample(t, st.as_tuple())
            m = sensors.released(t)
        if m is not None:  # the controller runs on what the vessel reports, when it reports it
            try:
                tau_u, tau_r = ctrl.step(m.t, m.x, m.y, m.psi, m.u, m.v, m.r, t - m.t)  # its age: exact
            except PathError as exc:
                why = f"at t={m.t:.3f} s: {exc}"
            else:
                why = divergence.step(m.t, dg.x_e, dg.y_e, tau_u, tau_r)
        if why is not None:
            result.wall_time = time.perf_counter() - wall0
            result.ended_by = f"run diverged: {why}"
            raise DivergedError(why, result)
        sim.advance(tau_u, tau_r, dt)
        if m is not None and (view is not None or record):
            # metrics from truth: the true state at the time the laws' state refers to (the sample time; with
            # the predictor, the time the command acts)
            x, y, psi, u, v, r = m.truth if dg.t == m.t else truth_at.get(round(dg.t / dt), st.as_tuple())
            x_e, y_e, _ = (errors(x, y, dg.theta) if not (sensors.ideal and dg.t == m.t)
                           else (dg.x_e, dg.y_e, 0.0))
            # the true disturbance at the row's time: at t, the one the step just integrated started from
            d = sim.env(dg.t, psi) if dg.t != t else sim.d_start
            if view is not None:
                view.autopilot_tick((
                    m.t, m.x, m.y, m.psi, m.u, m.v, m.r, dg.theta, dg.x_e, dg.y_e, dg.psi_d, dg.psi_F, dg.beta1,
                    tau_u, tau_r, dg.d_hat_u, dg.d_hat_v, dg.d_hat_r, dt, 0.0,
                ))
                view.vessel_tick(m.t, d[0], d[1], d[2], None if sensors.ideal else
                                 (x, y, t - m.t, sensors.dropped))
            if record:
                rows.append((
                    dg.t, x, y, psi, u, v, r, dg.theta, x_e, y_e, dg.psi_d, dg.psi_F, dg.alpha, dg.beta1,
                    tau_u, tau_r, d[0], d[1], d[2], dg.d_hat_u, dg.d_hat_v, dg.d_hat_r, dg.y_e,
                ))
        if theta_max is not None and ctrl.theta >= theta_max:
            result.ended_by = "end of path"
            if view is not None:
                view.event(t, f"end of path (theta = {ctrl.theta:.2f})")
            break
    result.wall_time = time.perf_counter() - wall0
    return result


def write_csv(result: RunResult, path: Path) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for row in result.rows:
            w.writerow(f"{v:.9g}" for v in row)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="asv-sim",
        description=(
            "Run a mission's closed loop in one process (no network): the paper's vessel model "
            "integrated with RK4 sub-steps <= 2 ms, the controller at a fixed rate with the command "
            "held between samples. Prints the metrics (definitions in mission/analysis/metrics.py)."
        ),
        epilog="Exit codes: 0 done, 2 bad mission or flags, 3 the run diverged.",
    )
    p.add_argument("mission", type=Path, help="mission file (TOML), e.g. mission/examples/paper.toml")
    p.add_argument("--rate", type=positive_float, metavar="HZ", help="controller rate [Hz] (default: [run] rate_hz)")
    p.add_argument(
        "--duration", type=positive_float, metavar="S", help="simulated time [s] (default: [run] duration_s)"
    )
    p.add_argument("--controller", choices=CONTROLLER_KINDS, help="control law (default: [controller] kind)")
    p.add_argument(
        "--discretization", choices=DISCRETIZATIONS,
        help="how the sign()-based blocks are sampled (default: [controller] discretization, normally implicit)",
    )
    p.add_argument(
        "--interpreted", action="store_true",
        help="run the laws interpreted (the reference loop), not compiled; the rows are the same, about 10x slower",
    )
    p.add_argument("--metrics-json", type=Path, metavar="PATH", help="write the metrics here as JSON")
    p.add_argument("--csv", type=Path, metavar="PATH", help="write the time series here as CSV")
    add_set_flag(p)
    add_view_flags(p, headless="off")
    return p


@interruptible("asv-sim", "nothing was written (the metrics and --csv are written at a run's end)")
def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    mission = load_for_cli(args.mission, "asv-sim", args.set)
    if mission is None:
        return EXIT_USAGE
    if args.rate is not None and args.rate > 2000:
        print(f"asv-sim: --rate must be <= 2000 Hz, got {args.rate:g}", file=sys.stderr)
        return EXIT_USAGE
    kind = args.controller or mission.controller.kind
    if mission.stops:  # the laws alone run here; the modes that make a stop are the autopilot process's
        print(f"asv-sim: warning: the path's {len(mission.stops)} stop(s) ([[stop]], or the plan's loiters and "
              "return) are not made here: asv-sim follows the path through them, as the laws alone do; asv-run "
              "makes them", file=sys.stderr)
    # no display: no recording unless asked for (--rerun save=PATH); a run here takes a second and is rerun at will
    view = open_view(args, mission, "sim", headless="off")
    if view is not None:
        view.event(0.0, f"asv-sim: {mission.name}, {kind} at {args.rate or mission.run.rate_hz:g} Hz")
    code = EXIT_OK
    try:
        result = simulate(
            mission, rate_hz=args.rate, duration_s=args.duration, kind=kind, discretization=args.discretization,
            view=view, compiled=not args.interpreted,
        )
    except DivergedError as exc:
        print(f"asv-sim: run diverged: {exc}", file=sys.stderr)
        if view is not None:
            t_end = exc.result.rows[-1][0] if exc.result and exc.result.rows else 0.0
            view.event(t_end, f"diverged: {exc}", "ERROR")
        result = exc.result or RunResult(ended_by=f"diverged: {exc}")
        code = EXIT_DIVERGED
    if view is not None:
        view.close()
    rate = args.rate or mission.run.rate_hz
    disc = args.discretization or mission.controller.discretization
    m: dict[str, float | int | str | None] | None = None
    if len(result.rows) >= 2:  # a diverged run is the one a user wants to look at: keep what it has
        m = {**result.metrics(), "ended_by": result.ended_by, "loop": result.loop}
        print(metrics.format_table(m, f"{mission.name}: {kind} at {rate:g} Hz ({disc})"))
    for path, writer in ((args.metrics_json, "json"), (args.csv, "csv")):
        if path is None or (writer == "json" and m is None):
            continue
        try:
            if writer == "json":
                path.write_text(metrics.to_json(m))  # type: ignore[arg-type]
            else:
                write_csv(result, path)
        except OSError as exc:
            print(f"asv-sim: cannot write {path}: {exc}", file=sys.stderr)
            return EXIT_USAGE
    return code


if __name__ == "__main__":
    sys.exit(main())
