"""Reproduce the comparison table: controllers x rates x discretization on one mission.

    python -m tools.bench.compare [--mission PATH] [--rates 20 50 100 200] [--json PATH]

Each cell is one closed-loop run of :func:`tools.sim.simulate`; a run that
diverges is reported as such, with the time and reason. This is the source
of the table in docs/paper.md, "Results on the paper's scenario".
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from mission.load import load
from tools.sim import DivergedError, simulate

PAPER = Path(__file__).resolve().parents[2] / "mission" / "examples" / "paper.toml"
COLUMNS = ("t_conv_ye", "rms_ye", "rms_heading", "chatter_tau_r", "peak_tau_r", "rms_d_err_r", "t_conv_d")


def _fmt(v: object) -> str:
    if v is None:
        return "never"
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="compare", description=__doc__.split("\n\n")[0])
    p.add_argument("--mission", type=Path, default=PAPER)
    p.add_argument("--rates", type=float, nargs="+", default=[20.0, 50.0, 100.0, 200.0])
    p.add_argument("--json", type=Path, help="also write all results here")
    args = p.parse_args(argv)
    mission = load(args.mission)
    cases = [("ft", "implicit"), ("dsc", "implicit"), ("pid", "implicit"), ("ft", "explicit")]
    out = []
    print(f"{'controller':<14}{'Hz':>6}" + "".join(f"{c:>15}" for c in COLUMNS))
    for kind, disc in cases:
        for rate in args.rates:
            label = f"{kind}/{disc[:4]}"
            try:
                m = simulate(mission, rate_hz=rate, kind=kind, discretization=disc).metrics()
            except DivergedError as exc:
                print(f"{label:<14}{rate:>6g}  diverged: {exc}")
                out.append({"kind": kind, "discretization": disc, "rate_hz": rate, "diverged": str(exc)})
                continue
            print(f"{label:<14}{rate:>6g}" + "".join(f"{_fmt(m[c]):>15}" for c in COLUMNS))
            out.append({"kind": kind, "discretization": disc, "rate_hz": rate, **m})
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
