"""Benchmark: the speed targets, beside another commit's, measured in the same run.

    python -m tools.bench.speed [--against REV] [--rounds 5] [--repeats 5]

Three figures, each the median over rounds that alternate the two trees (so that the machine's load falls on
both alike), each tree run in a fresh process of its own (its own imports and compiled code):

- the paper's ideal run in process (``simulate(load("paper"))``, as asv-sim runs it): target <= 0.033 s;
- the realistic run in process (paper-robust.toml in the realistic world of tools/harness/worlds.py, the same
  --set keys for both trees): target <= 0.050 s;
- the lockstep pair (``asv-run paper --lockstep``, 160 s at 50 Hz, pinned to one CPU as asv-run pins it):
  steps per wall second, target >= 2,000.

``--against REV`` checks REV out into a temporary git worktree (removed afterwards) and runs the same there;
without it, only this tree is measured. Prints a Markdown table; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TARGETS = {"ideal": ("<=", 0.033, "s"), "realistic": ("<=", 0.050, "s"), "lockstep": (">=", 2000.0, "steps/s")}

# run in the measured tree's own process: its simulate() on the paper's mission and on the realistic world
CHILD = """
import json, statistics, sys, time
from mission.load import load
from tools.sim import simulate
sets, repeats = json.loads(sys.argv[1]), int(sys.argv[2])
out = {}
for key, name, s in (("ideal", "paper", []), ("realistic", "paper-robust", sets)):
    m = load(name, s)
    simulate(m)  # compiled (or loaded from the cache) before the timing
    took = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(m)
        took.append(time.perf_counter() - t0)
    out[key] = statistics.median(took)
print(json.dumps(out))
"""


def in_process(tree: Path, sets: list[str], repeats: int) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run([sys.executable, "-c", CHILD, json.dumps(sets), str(repeats)], cwd=tree, env=env,
                          check=True, capture_output=True, text=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def lockstep(tree: Path, out: Path) -> float:
    """Steps per wall second of the pair on the paper's mission, as asv-run runs it (pinned, no view)."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    metrics = out / "m.json"
    subprocess.run([sys.executable, "-m", "tools.run", str(tree / "mission/examples/paper.toml"), "--lockstep",
                    "--rerun", "off", "--gcs", "none", "--out", str(out), "--metrics-json", str(metrics)],
                   cwd=tree, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    m = json.loads(metrics.read_text())
    return float(m["steps"]) / float(m["wall_time"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench.speed", description=__doc__.split("\n\n")[0])
    p.add_argument("--against", metavar="REV", help="a commit to measure beside this tree (a temporary worktree)")
    p.add_argument("--rounds", type=int, default=5, help="alternated rounds (default 5)")
    p.add_argument("--repeats", type=int, default=5, help="runs timed in each round's process (default 5)")
    args = p.parse_args(argv)
    from tools.harness.worlds import REALISTIC

    with tempfile.TemporaryDirectory() as tmp:
        trees = {"this tree": ROOT}
        if args.against:
            other = Path(tmp) / "against"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(other), args.against],
                           check=True, capture_output=True)
            trees = {args.against: other, "this tree": ROOT}
        try:
            figures: dict[str, dict[str, list[float]]] = {name: {k: [] for k in TARGETS} for name in trees}
            for i in range(args.rounds):
                for name, tree in trees.items():
                    for key, value in in_process(tree, REALISTIC, args.repeats).items():
                        figures[name][key].append(value)
                    figures[name]["lockstep"].append(lockstep(tree, Path(tmp) / f"{i}-{len(figures[name])}-"
                                                              f"{abs(hash(name))}"))
        finally:
            if args.against:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(trees[args.against])],
                               check=False, capture_output=True)
    print(f"machine: {os.cpu_count()} cores, {platform.machine()}, python {platform.python_version()}; "
          f"{args.rounds} rounds alternated, medians")
    names = list(trees)
    print("\n| figure | " + " | ".join(names) + " | target |")
    print("|---|" + "---|" * len(names) + "---|")
    for key, (op, target, unit) in TARGETS.items():
        cells = []
        for name in names:
            value = statistics.median(figures[name][key])
            met = value <= target if op == "<=" else value >= target
            cells.append(f"{value:,.3f} {unit}{'' if met else ' (missed)'}" if unit == "s"
                         else f"{value:,.0f} {unit}{'' if met else ' (missed)'}")
        print(f"| {key} | " + " | ".join(cells) + f" | {op} {target:g} {unit} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
