"""Benchmark: how the controllers fare in a truthful world ([sensors], [plant]), at 50 Hz.

For FT, DSC and PID on the paper, circle and harbour missions, in process (asv-sim), and for the paper
with FT also over the wire in lockstep (asv-run), each world changes only what its --set says. Prints
t_conv_ye, rms_ye (from truth), chatter_tau_r and sat_frac per row, as a Markdown table.

    python -m tools.bench.world [--missions paper,circle] [--no-wire]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path

from mission.load import load
from tools.harness.worlds import REALISTIC
from tools.sim import DivergedError, simulate

WORLDS: list[tuple[str, list[str]]] = [
    ("ideal", []),
    ("state 20 ms old", ["sensors.latency_s=0.02"]),
    ("state 40 ms old", ["sensors.latency_s=0.04"]),
    ("state 100 ms old", ["sensors.latency_s=0.1"]),
    ("rtk noise", ["sensors.preset=rtk"]),
    ("velocity noise 2 cm/s alone", ["sensors.velocity_sigma_mps=0.02"]),
    ("gnss (wandering position)", ["sensors.preset=gnss"]),
    ("plant masses +30 %", ["plant.m11=33.54", "plant.m22=43.94", "plant.m33=3.588"]),
    ("realistic (rtk, 40 ms, hull 1.3x mass 2x damping, quadratic damping, 0.1 s lags)", REALISTIC),
]
MISSIONS = {"paper": "paper", "circle": "circle", "harbour": "harbour"}


def _fmt(m: dict) -> str:
    conv = "never" if m["t_conv_ye"] is None else f"{m['t_conv_ye']:.1f}"
    return f"{conv} | {m['rms_ye'] * 1e3:.2f} | {m['chatter_tau_r']:.3f} | {m['sat_frac']:.3f} |"


def sim_metrics(mission: str, kind: str, sets: list[str]) -> dict | str:
    """One in-process run at 50 Hz: its metrics, or why it diverged."""
    try:
        return simulate(load(mission, sets), rate_hz=50.0, kind=kind, record=True).metrics()
    except DivergedError as exc:
        return f"diverged ({str(exc)[:60]})"


def wire_metrics(mission: str, sets: list[str]) -> dict | str:
    """One lockstep pair run (asv-run): its metrics, or how it ended if not at its duration."""
    from tools.run import main as run_main

    with tempfile.TemporaryDirectory(prefix="bench-world-") as d:
        out = Path(d) / "run"
        args = [mission, "--lockstep", "--out", str(out), "--rerun", "off", *(f"--set={s}" for s in sets)]
        with contextlib.redirect_stdout(io.StringIO()):  # its own metrics table: the row says it
            code = run_main(args)
        try:
            m = json.loads((out / "metrics.json").read_text())
        except OSError:
            return f"exit {code}"
        return m if code == 0 else f"exit {code}: {m.get('ended_by', '')[:60]}"


def _row(m: dict | str) -> str:
    return _fmt(m) if isinstance(m, dict) else f"{m} | | | |"


def in_process(mission: str, kind: str, sets: list[str]) -> str:
    return _row(sim_metrics(MISSIONS[mission], kind, sets))


def over_the_wire(sets: list[str]) -> str:
    return _row(wire_metrics("paper", sets))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench.world", description=__doc__.split("\n\n")[0])
    p.add_argument("--missions", default="paper,circle,harbour", help="comma-separated (default: all three)")
    p.add_argument("--no-wire", action="store_true", help="skip the paper rows over the wire (lockstep)")
    args = p.parse_args(argv)
    names = [n.strip() for n in args.missions.split(",") if n.strip()]
    bad = [n for n in names if n not in MISSIONS]
    if bad:
        print(f"bench.world: --missions: unknown {', '.join(bad)} (known: {', '.join(MISSIONS)})", file=sys.stderr)
        return 2
    print("| mission | controller | world | t_conv_ye s | rms_ye mm (truth) | chatter_tau_r N m | sat_frac |")
    print("|---|---|---|---|---|---|---|")
    for name in names:
        for kind in ("ft", "dsc", "pid"):
            for label, sets in WORLDS:
                print(f"| {name} | {kind} | {label} | {in_process(name, kind, sets)}", flush=True)
    if not args.no_wire:
        for label, sets in WORLDS:
            print(f"| paper, lockstep pair | ft | {label} | {over_the_wire(sets)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
