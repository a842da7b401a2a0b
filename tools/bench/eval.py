"""Benchmark: what campaigns cost. Prints the serial time of one run, campaign throughput through Ray, Ray's
overhead against a plain loop over the same runs, and lockstep steps/s beside the bare ping-pong ceiling,
each measured in this run (medians where repeated).

    python -m tools.bench.eval [--runs 100] [--workers N] [--lockstep-steps 8000]

Targets: 1,000 runs of the realistic world (paper-robust.toml in
bench.robust's world, with gusts, every run's sensor and gust seeds its own) in at most 60 s through Ray on
this 2-core machine, Ray's start included; lockstep at least 80 % of the ping-pong ceiling. First, the seconds
of one run in each truthful world, as asv-sim runs it and wholly interpreted.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from tools import campaign as cp
from tools.eval import _spec_dict, run_campaign, run_one

# the target: a spline path's run within 1.5x of a formula path's of the same length (harbour's ideal run
# ends at its last waypoint at 201.42 s; the paper's mission is given its gusts and that length)
SPLINE = "harbour.toml, ideal (a spline path; estimator.sensors=none)"
FORMULA = "paper.toml, ideal, with harbour's gusts, 201.42 s (a formula path)"
MC_GUSTS = ["disturbance.gust.sigma_u=0.5", "disturbance.gust.sigma_v=0.5", "disturbance.gust.sigma_r=0.2",
            "disturbance.gust.tau_s=5"]  # harbour.toml's gusts, for the campaign's Monte-Carlo
TRUTHFUL = (  # (label, mission, --set): the table of one paper-length run in each world
    ("paper.toml, ideal", "paper", []),
    ("lemniscate.toml as shipped (rtk filter)", "lemniscate", []),
    ("harbour.toml as shipped (a spline path, rtk filter)", "harbour", []),
    (SPLINE, "harbour", ["estimator.sensors=none"]),
    (FORMULA, "paper", ["disturbance.gust.sigma_u=0.5", "disturbance.gust.sigma_v=0.5", "disturbance.gust.sigma_r=0.2",
                        "disturbance.gust.tau_s=5", "disturbance.gust.seed=1", "run.duration_s=201.42"]),
    ("paper.toml, sensors.preset=rtk", "paper", ["sensors.preset=rtk"]),
    ("paper-robust.toml, rtk", "paper-robust", ["sensors.preset=rtk"]),
    ("paper-robust.toml, bench.robust's realistic world", "paper-robust", None),
)


def truthful_table(repeats: int = 5) -> None:
    """Seconds per run in each world (median of repeats), as asv-sim runs it (the compiled loop where the mission
    is plain, else the interpreted loop with its predictor compiled) and wholly interpreted, in this process."""
    from mission.load import load
    from tools.harness.worlds import REALISTIC
    from tools.sim import simulate

    print("\n| world | loop | s per run | interpreted, s per run | vs the compiled ideal run |")
    print("|---|---|---|---|---|")
    base, took = None, {}
    for label, name, sets in TRUTHFUL:
        m = load(name, REALISTIC if sets is None else sets)
        simulate(m)  # compiled and cached before the timing
        fast, slow, loop = [], [], ""
        for _ in range(repeats):  # alternated, so that the machine's load falls on both alike
            t0 = time.perf_counter()
            loop = simulate(m).loop
            fast.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            simulate(m, compiled=False)
            slow.append(time.perf_counter() - t0)
        f, sl = statistics.median(fast), statistics.median(slow)
        base = base or f
        took[label] = f
        print(f"| {label} | {loop} | {f:.3f} | {sl:.3f} | {f / base:.1f}x |")
    print(f"\na spline path against a formula path of the same length: {took[SPLINE] / took[FORMULA]:.2f}x "
          "(target 1.5x)")
    tick_share(load("paper-robust", REALISTIC), repeats)


def tick_share(mission: object, repeats: int) -> None:
    """The physical limit a run chases: the compiled ticks themselves (laws, filter, predictor, sensors, RK4
    sub-steps: tools.compiled_loop.run_world_block), timed inside the run by run_world's ``ticks_time``, against
    the whole run as asv-sim runs it (tools.sim.simulate); the rest is the run's set-up in Python (the mission's
    objects, the disturbance's samples, the filter's gains)."""
    from tools import compiled_loop
    from tools.sim import simulate

    m = mission
    whole, ticks_s, ticks = [], [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = simulate(m)  # type: ignore[arg-type]
        whole.append(time.perf_counter() - t0)
        ticks = len(res.rows)
        inside: list[float] = []
        compiled_loop.run_world(m, m.controller.kind, m.controller.discretization,  # type: ignore[attr-defined]
                                m.run.rate_hz, m.run.duration_s, ticks_time=inside)  # type: ignore[attr-defined]
        ticks_s.append(sum(inside))
    w, k = statistics.median(whole), statistics.median(ticks_s)
    print(f"the realistic world's run, {ticks} ticks: {w:.3f} s, of which {k:.3f} s in the compiled ticks "
          f"({k / ticks * 1e6:.1f} us a tick, {k / w:.0%} of the run); the rest is its set-up in Python")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench.eval", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=100, help="runs of the realistic-world Monte-Carlo (default 100)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="Ray workers (default: cores)")
    p.add_argument("--lockstep-steps", type=int, default=8000, help="steps of the lockstep measurement (0: skip)")
    p.add_argument("--worlds-only", action="store_true", help="only the table of truthful worlds")
    args = p.parse_args(argv)
    print(f"machine: {os.cpu_count()} cores, {platform.machine()}, python {platform.python_version()}")
    truthful_table()
    if args.worlds_only:
        return 0
    from tools.harness.worlds import REALISTIC

    # the case users run: the realistic world, every run's sensor noise and gusts seeded anew
    c = cp.monte_carlo("paper-robust", args.runs, 1, [*REALISTIC, *MC_GUSTS])
    specs = [_spec_dict(s) for s in c.specs]

    serial = [run_one(specs[i % len(specs)])["run_wall_s"] for i in range(5)]
    one = statistics.median(serial)
    print(f"one run (paper-robust, the realistic world with gusts, 160 s at 50 Hz, FT, in process): median "
          f"{one:.3f} s of 5 = {160.0 / one:,.0f}x real time")

    t0 = time.perf_counter()
    for s in specs:
        run_one(s)
    plain = time.perf_counter() - t0
    print(f"plain loop, {args.runs} runs, one process: {plain:.1f} s = {args.runs / plain:.2f} runs/s")

    import ray

    t0 = time.perf_counter()
    ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False, logging_level="ERROR")
    ray.get(ray.remote(lambda: 0).remote())
    start = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="bench-eval-") as d:
        t0 = time.perf_counter()
        rows = run_campaign(c, Path(d) / "out", progress=False)
        on_ray = time.perf_counter() - t0
    ray.shutdown()
    ideal = plain / args.workers
    distinct = len({r["rms_ye"] for r in rows})
    print(f"Ray, {args.workers} workers, {len(rows)} runs ({distinct} distinct rms_ye): {on_ray:.1f} s = "
          f"{len(rows) / on_ray:.2f} runs/s, {start + on_ray:.1f} s with Ray's start ({start:.1f} s); 1,000 runs "
          f"would take {start + 1000 / (len(rows) / on_ray):.0f} s with it (target 60 s)")
    print(f"Ray against a plain loop split over {args.workers} workers: {ideal:.1f} s ideal, {on_ray:.1f} s "
          f"measured: {ideal / on_ray:.0%} efficiency, {on_ray - ideal:+.1f} s overhead")

    if args.lockstep_steps:
        from tools.bench.wire import pair, pingpong

        cpu = max(os.sched_getaffinity(0))
        pp, pr = [], []
        with tempfile.TemporaryDirectory() as tmp:
            for i in range(3):  # interleaved so machine load hits both alike
                pp.append(pingpong(args.lockstep_steps, cpu))
                m = pair(args.lockstep_steps / 50.0, 50.0, True, Path(tmp) / f"r{i}", str(cpu))
                pr.append(m["steps"] / m["wall_time"])
        p_med, r_med = statistics.median(pp), statistics.median(pr)
        print(f"lockstep pair, both on CPU {cpu}: {r_med:,.0f} steps/s against a bare ping-pong of {p_med:,.0f}: "
              f"{r_med / p_med:.0%} of the ceiling (target 80 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
