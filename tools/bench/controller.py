"""Benchmark: the cost of one controller step, per controller kind, in microseconds.

    python -m tools.bench.controller [--mission PATH] [--repeats N]

The input is the state sequence of a recorded paper run at 50 Hz (so the
laws take the branches they take in flight), replayed into a fresh
controller; each repeat times the whole sequence. Prints the median and
the spread over repeats, and each kind's cost relative to the FT
controller measured in the same run. Then the per-tick cost the ArduPilot
profiles add around the step (autopilot/vehicle.py): assembling a state from
ATTITUDE + LOCAL_POSITION_NED, and the MANUAL output (allocation, PWM) for
the scale and skid-steer actuators, with a link that sends nothing.
Asserts nothing: this machine is shared and noisy (target: FT step <= 10 us).
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

from autopilot.controller import PathFollowingController
from autopilot.mavlink_io import AttitudeIn, LocalPositionIn, StateIn
from autopilot.vehicle import ManualOutput, StateAssembler
from mission.load import load
from mission.schema import CONTROLLER_KINDS
from tools.sim import simulate

PAPER = Path(__file__).resolve().parents[2] / "mission" / "examples" / "paper.toml"
BLUEBOAT = PAPER.with_name("blueboat.toml")


class _NullLink:
    def send_rc_override(self, steering_pwm: int, throttle_pwm: int) -> None:
        pass


def time_rover_path(states: list[tuple[float, ...]], repeats: int) -> dict[str, float]:
    """Median microseconds per tick of the ArduPilot profiles' additions."""
    import math

    msgs = []
    for t, x, y, psi, u, v, r in states:
        c, s = math.cos(psi), math.sin(psi)
        us = round(t * 1e6)
        msgs.append((AttitudeIn(us, psi, r), LocalPositionIn(us, x, y, u * c - v * s, u * s + v * c)))
    outs = {"scale": ManualOutput(load(PAPER).actuator), "skid-steer": ManualOutput(load(BLUEBOAT).actuator)}
    link, s0 = _NullLink(), StateIn(0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0)
    taus = [(20.0 * math.sin(0.01 * i), 30.0 * math.cos(0.013 * i)) for i in range(len(states))]
    res: dict[str, list[float]] = {"state from ATTITUDE + LOCAL_POSITION_NED": [], "MANUAL output, scale": [],
                                   "MANUAL output, skid-steer": []}
    for _ in range(repeats):
        sa = StateAssembler("local", "ekf", (0.0, 0.0))
        t0 = time.perf_counter()
        for att, lpn in msgs:
            sa.feed(att)
            sa.feed(lpn)
        res["state from ATTITUDE + LOCAL_POSITION_NED"].append((time.perf_counter() - t0) / len(msgs) * 1e6)
        for kind, out in outs.items():
            send = out.send
            t0 = time.perf_counter()
            for tu, tr in taus:
                send(link, s0, tu, tr, 0.0)  # type: ignore[arg-type]
            res[f"MANUAL output, {kind}"].append((time.perf_counter() - t0) / len(taus) * 1e6)
    return {k: statistics.median(v) for k, v in res.items()}


def time_kind(mission, kind: str, states: list[tuple[float, ...]], rate: float) -> float:
    """Seconds per step over one replay of ``states``."""
    ctrl = PathFollowingController(mission, kind=kind, rate_hz=rate)
    step = ctrl.step
    t0 = time.perf_counter()
    for s in states:
        step(*s)
    return (time.perf_counter() - t0) / len(states)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench.controller", description=__doc__.split("\n\n")[0])
    p.add_argument("--mission", type=Path, default=PAPER)
    p.add_argument("--repeats", type=int, default=15)
    args = p.parse_args(argv)
    mission = load(args.mission)
    rate = 50.0
    rec = simulate(mission, rate_hz=rate)
    states = [tuple(row[:7]) for row in rec.array().tolist()]  # t, x, y, psi, u, v, r, as Python floats
    results: dict[str, list[float]] = {k: [] for k in CONTROLLER_KINDS}
    for _ in range(args.repeats):  # interleave kinds so drift in machine load hits all alike
        for kind in CONTROLLER_KINDS:
            results[kind].append(time_kind(mission, kind, states, rate) * 1e6)
    ft = statistics.median(results["ft"])
    print(f"controller step cost, {len(states)} recorded states x {args.repeats} repeats")
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print(f"{'kind':<6}{'median us':>11}{'min us':>9}{'max us':>9}{'vs ft':>8}")
    for kind, runs in results.items():
        med = statistics.median(runs)
        print(f"{kind:<6}{med:>11.2f}{min(runs):>9.2f}{max(runs):>9.2f}{med / ft:>8.2f}")
    print("ArduPilot profiles, per tick, around the step:")
    for what, us in time_rover_path(states, args.repeats).items():
        print(f"  {what:<44}{us:>7.2f} us{us / ft:>8.2f} x ft")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
