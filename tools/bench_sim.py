"""Benchmark: in-process closed-loop speed at 50, 100 and 200 Hz.

    python -m tools.bench_sim [--mission PATH] [--repeats N]

Runs the whole paper mission (160 s simulated, FT controller) and reports
simulated seconds per wall second (median over repeats), and where the
time goes: the share spent in the controller step versus the vessel's
RK4 (sub-steps <= 2 ms, so the vessel's share grows as the rate falls).
Asserts nothing (target: 160 s at 100 Hz in <= 1 s of wall time).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

from autopilot.controller import PathFollowingController
from mission.load import load
from sitl.environment import Environment
from sitl.vessel import VesselSim, VesselState
from tools.sim import simulate

PAPER = Path(__file__).resolve().parent.parent / "mission" / "examples" / "paper.toml"


def split(mission, rate: float) -> tuple[float, float]:
    """(controller seconds, vessel seconds) for one run, timed part by part."""
    dt = 1.0 / rate
    s0 = mission.start
    sim = VesselSim(mission.plant, Environment(mission.disturbance, mission.plant),
                    VesselState(s0.x, s0.y, s0.psi, s0.u, s0.v, s0.r))
    ctrl = PathFollowingController(mission, rate_hz=rate)
    t_ctrl = t_sim = 0.0
    clock = time.perf_counter
    for k in range(round(mission.run.duration_s * rate)):
        st = sim.state
        a = clock()
        tau = ctrl.step(k * dt, st.x, st.y, st.psi, st.u, st.v, st.r)
        b = clock()
        sim.advance(tau[0], tau[1], dt)
        t_ctrl += b - a
        t_sim += clock() - b
    return t_ctrl, t_sim


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench_sim", description=__doc__.split("\n\n")[0])
    p.add_argument("--mission", type=Path, default=PAPER)
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)
    mission = load(args.mission)
    T = mission.run.duration_s
    print(f"in-process closed loop, {mission.name}, {T:g} s simulated, median of {args.repeats}")
    print(f"machine: {os.cpu_count()} cores, {platform.machine()}, python {platform.python_version()}")
    print(f"{'rate Hz':>8}{'wall s':>9}{'sim s / wall s':>16}{'ctrl share':>12}{'vessel share':>14}")
    for rate in (50.0, 100.0, 200.0):
        walls = [simulate(mission, rate_hz=rate, record=False).wall_time for _ in range(args.repeats)]
        c, s = split(mission, rate)
        wall = statistics.median(walls)
        print(f"{rate:>8g}{wall:>9.3f}{T / wall:>16.0f}{c / (c + s):>12.0%}{s / (c + s):>14.0%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
