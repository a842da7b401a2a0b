"""Benchmark: in-process closed-loop speed at 50, 100 and 200 Hz.

    python -m tools.bench.sim [--mission PATH] [--repeats N]

Runs the whole paper mission (160 s simulated, FT controller) and reports
simulated seconds per wall second (median over repeats) of the compiled
loop (tools/compiled_loop.py, what asv-sim runs) and of the interpreted
one, measured in the same run, and where the interpreted loop's time goes:
the share spent in the controller step versus the vessel's RK4 (sub-steps
<= 2 ms, so the vessel's share grows as the rate falls). Asserts nothing
(target: 160 s at 100 Hz in <= 1 s of wall time).

    python -m tools.bench.sim plant [--batches 1,10,100,1000]

The vessel's RK4 alone, one 20 ms period of ten 2 ms sub-steps, three ways: interpreted (the kernel's own
Python source), compiled by Numba (what runs), and as numpy arrays over a batch of B runs at once (the
other way to make it fast; per run and period). The figures chose Numba: see docs/performance.md.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

import sitl.rk4 as kernel
from autopilot.controller import PathFollowingController
from mission.load import load
from sitl.environment import Environment
from sitl.vessel import VesselSim, VesselState
from tools.sim import simulate

PAPER = Path(__file__).resolve().parents[2] / "mission" / "examples" / "paper.toml"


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


def rk4_batch(st: np.ndarray, hull: np.ndarray, tau_u: np.ndarray, tau_r: np.ndarray, d: np.ndarray, n: int,
              h: float) -> None:
    """The kernel's RK4 as numpy arrays over a batch: st (8, B), tau (B,), d (2n + 1, 3) shared; linear hull
    without lags (the paper's), so the batch pays only for what the paper's plant needs."""
    m11, m22, m33, d11, d22, d33 = hull[:6]

    def rhs(psi, u, v, r, e):
        c, s = np.cos(psi), np.sin(psi)
        return (u * c - v * s, u * s + v * c, r, (m22 * v * r - d11 * u + tau_u + e[0]) / m11,
                (-m11 * u * r - d22 * v + e[1]) / m22, ((m11 - m22) * u * v - d33 * r + tau_r + e[2]) / m33)

    x, y, psi, u, v, r = st[:6]
    hh, h6 = 0.5 * h, h / 6.0
    for k in range(n):
        k1 = rhs(psi, u, v, r, d[2 * k])
        k2 = rhs(psi + hh * k1[2], u + hh * k1[3], v + hh * k1[4], r + hh * k1[5], d[2 * k + 1])
        k3 = rhs(psi + hh * k2[2], u + hh * k2[3], v + hh * k2[4], r + hh * k2[5], d[2 * k + 1])
        k4 = rhs(psi + h * k3[2], u + h * k3[3], v + h * k3[4], r + h * k3[5], d[2 * k + 2])
        x, y, psi, u, v, r = (a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                              for a, b1, b2, b3, b4 in zip((x, y, psi, u, v, r), k1, k2, k3, k4, strict=True))
    st[:6] = x, y, psi, u, v, r


def plant(batches: list[int], periods: int) -> None:
    """Per run and period: interpreted, compiled, batched; the batched result checked against the compiled."""
    mission = load(PAPER)
    p = mission.plant
    s0 = mission.start
    sim = VesselSim(p, Environment(mission.disturbance, p), VesselState(s0.x, s0.y, s0.psi, s0.u, s0.v, s0.r))
    hull, n, h = sim.hull, 10, 0.002
    d = sim._samples(0.02)[0]  # one period's samples, as advance() uses them
    st0 = np.array([0.0, 0.0, 0.3, 1.5, 0.1, 0.0, 0.0, 0.0])
    clock = time.perf_counter

    def per_period(f, count: int) -> float:
        best = math.inf
        for _ in range(3):
            st = st0.copy()
            t0 = clock()
            for _ in range(count):
                f(st)
            best = min(best, (clock() - t0) / count)
        return best

    saved = kernel._rhs
    kernel._rhs = kernel._rhs.py_func  # the interpreted kernel calls the interpreted right-hand side
    try:
        interp = per_period(lambda st: kernel.rk4_held.py_func(st, hull, 40.0, 1.0, d, 0, n, h), max(1, periods // 20))
    finally:
        kernel._rhs = saved
    compiled = per_period(lambda st: kernel.rk4_held(st, hull, 40.0, 1.0, d, 0, n, h), periods)
    advance = per_period(lambda st: sim.advance(40.0, 1.0, 0.02), periods)
    print(f"the vessel's RK4, one 20 ms period (10 sub-steps), per run; machine: {os.cpu_count()} cores, "
          f"{platform.machine()}, python {platform.python_version()}")
    print(f"  interpreted (the kernel's Python source): {interp * 1e6:8.2f} us")
    print(f"  compiled (Numba), the kernel call:        {compiled * 1e6:8.2f} us  ({interp / compiled:.0f}x)")
    print(f"  compiled, through VesselSim.advance():    {advance * 1e6:8.2f} us")
    ref = st0.copy()
    kernel.rk4_held(ref, hull, 40.0, 1.0, d, 0, n, h)
    for b in batches:
        st = np.tile(st0[:, None], (1, b))
        tu, tr = np.full(b, 40.0), np.full(b, 1.0)
        count = max(3, periods // max(1, b // 10))
        t = per_period(lambda _s, st=st, tu=tu, tr=tr: rk4_batch(st.copy(), hull, tu, tr, d[0], n, h), count)
        out = st.copy()
        rk4_batch(out, hull, tu, tr, d[0], n, h)
        err = float(np.max(np.abs(out[:6, 0] - ref[:6]) / np.maximum(np.abs(ref[:6]), 1e-3)))
        print(f"  numpy batch of {b:>5} runs:               {t / b * 1e6:8.2f} us per run  "
              f"({t * 1e6:,.0f} us per batch; max rel. diff. from the compiled {err:.1e})")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench.sim", description=__doc__.split("\n\n")[0])
    p.add_argument("what", nargs="?", choices=("loop", "plant"), default="loop",
                   help="loop: the closed loop at 50, 100, 200 Hz (default); plant: the RK4 alone, three ways")
    p.add_argument("--mission", type=Path, default=PAPER)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--batches", default="1,10,100,1000", help="plant: batch sizes of the numpy way")
    p.add_argument("--periods", type=int, default=20000, help="plant: periods timed per way")
    args = p.parse_args(argv)
    if args.what == "plant":
        plant([int(b) for b in args.batches.split(",")], args.periods)
        return 0
    mission = load(args.mission)
    T = mission.run.duration_s
    print(f"in-process closed loop, {mission.name}, {T:g} s simulated, median of {args.repeats}")
    print(f"machine: {os.cpu_count()} cores, {platform.machine()}, python {platform.python_version()}")
    print(f"{'rate Hz':>8}{'compiled s':>12}{'sim/wall':>10}{'interpreted s':>15}{'sim/wall':>10}"
          f"{'ctrl share':>12}{'vessel share':>14}")
    simulate(mission, duration_s=1.0)  # load (or on a machine's first run, compile) the compiled loop first
    for rate in (50.0, 100.0, 200.0):
        fast, slow = [], []
        for _ in range(args.repeats):  # interleaved, so machine load hits both alike
            fast.append(simulate(mission, rate_hz=rate, record=False).wall_time)
            slow.append(simulate(mission, rate_hz=rate, record=False, compiled=False).wall_time)
        c, s = split(mission, rate)
        f, w = statistics.median(fast), statistics.median(slow)
        print(f"{rate:>8g}{f:>12.3f}{T / f:>10.0f}{w:>15.3f}{T / w:>10.0f}{c / (c + s):>12.0%}{s / (c + s):>14.0%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
