"""Benchmark: asv-identify on known hulls, in process, with rtk noise; a table of every parameter's error.

    python -m tools.bench.identify [--hulls paper,blueboat,quadratic-lag] [--noise 0.02] [--seeds 1,2,3]

Each hull flies mission/examples/maneuvers.toml's program (five minutes: speed steps, a zigzag, a turning
circle, a pseudo-random moment) open loop on this project's vessel (sitl/vessel.py), its forces scaled to
the hull (thrust by d11, moment by d33 against the paper's hull, so that every hull sees the same speeds and
turn rates), u and v logged with white noise of --noise [m/s] and r of a quarter of it [rad/s] (rtk's
0.02 m/s, 0.005 rad/s), one log per noise seed of --seeds. The last 60 s are held out and predicted. Hulls:

- paper: Section 5 of the paper (m11 25.8 ... d33 1.9);
- blueboat: mission/examples/blueboat.toml's [vessel];
- quadratic-lag: the paper's hull with quadratic damping (d11_q 1.0, d22_q 2.0 kg/m, d33_q 0.5 kg m^2) and
  0.1 s thruster lags, fitted with ``--quadratic --lag``;
- lag: the paper's hull with a 0.3 s thrust lag and a 0.2 s moment lag, fitted with ``--lag``.

The 5 % / 10 % targets (every parameter within 5 %, m22 and d22 within 10 %) are marked beside each
error. It prints figures and asserts nothing.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from autopilot.maneuver import ManeuverProgram
from mission.load import load
from mission.schema import Plant, Vessel
from sitl.vessel import VesselSim, VesselState
from tools.identify import NAMES, Samples, heading_nrmse, identify, nrmse, predict

ROOT = Path(__file__).resolve().parents[2]
MANEUVERS = ROOT / "mission" / "examples" / "maneuvers.toml"
PAPER = Vessel()


def hulls() -> dict[str, Plant]:
    blue = load(ROOT / "mission" / "examples" / "blueboat.toml").vessel
    return {
        "paper": Plant(**dataclasses.asdict(PAPER)),
        "blueboat": Plant(**dataclasses.asdict(blue)),
        "quadratic-lag": Plant(**dataclasses.asdict(PAPER), d11_q=1.0, d22_q=2.0, d33_q=0.5,
                               tau_u_lag_s=0.1, tau_r_lag_s=0.1),
        "lag": Plant(**dataclasses.asdict(PAPER), tau_u_lag_s=0.3, tau_r_lag_s=0.2),
    }


class _Calm:
    depends_on_heading = False

    def __call__(self, t: float, psi: float) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0)


def fly(hull: Plant, noise: float, seed: int = 1, rate_hz: float = 50.0) -> Samples:
    """The maneuvers' program on hull, its forces scaled to it; the record as a noisy log would give it."""
    ku, kr = hull.d11 / PAPER.d11, hull.d33 / PAPER.d33
    program = ManeuverProgram(tuple(
        dataclasses.replace(m, surge_N=m.surge_N * ku, moment_Nm=m.moment_Nm * kr,
                            steps_N=tuple(x * ku for x in m.steps_N)) for m in load(MANEUVERS).maneuvers))
    sim = VesselSim(hull, _Calm(), VesselState(0, 0, 0, 1.0, 0, 0))  # type: ignore[arg-type]
    h = 1.0 / rate_hz
    n = round(program.duration_s * rate_hz)
    out = np.empty((n, 6))
    for k in range(n):
        s = sim.state
        tau_u, tau_r = program(k * h, s.psi)
        out[k] = (s.u, s.v, s.r, s.psi, tau_u, tau_r)
        sim.advance(tau_u, tau_r, h)
    rng = np.random.default_rng(seed)
    out[:, 0:2] += rng.normal(0.0, noise, (n, 2))
    out[:, 2] += rng.normal(0.0, noise / 4, n)
    return Samples(np.arange(n) * h, out[:, 0], out[:, 1], out[:, 2], out[:, 4], out[:, 5], "bench", out[:, 3])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench.identify", description=__doc__.split("\n\n")[0])
    p.add_argument("--hulls", default=",".join(hulls()), help=f"comma-separated, of {', '.join(hulls())}")
    p.add_argument("--noise", type=float, default=0.02, help="white noise on u and v [m/s] (default rtk's 0.02)")
    p.add_argument("--seeds", default="1", help="comma-separated noise seeds, one log and fit each (default 1)")
    args = p.parse_args(argv)
    try:
        seeds = [int(x) for x in args.seeds.split(",") if x]
    except ValueError:
        print(f"bench.identify: --seeds {args.seeds!r}: expected comma-separated integers", file=sys.stderr)
        return 2
    known = hulls()
    names = [h for h in args.hulls.split(",") if h]
    if any(h not in known for h in names):
        print(f"bench.identify: unknown hull(s) {[h for h in names if h not in known]}; known: {', '.join(known)}",
              file=sys.stderr)
        return 2
    print("| hull | seed | " + " | ".join(NAMES[:6]) + " | d11_q / d22_q / d33_q (--quadratic) | T_u / T_r (--lag) "
          "| held-out NRMSE u / v / r / psi | poorly identified | fit [s] |")
    print("|---|---|" + "---|" * 6 + "---|---|---|---|---|")
    for name, seed in ((n, s) for n in names for s in seeds):
        hull = known[name]
        rec = fly(hull, args.noise, seed)
        cut = int(np.searchsorted(rec.t, rec.t[-1] - 60.0))
        t0 = time.perf_counter()
        quadratic = bool(hull.d11_q or hull.d22_q or hull.d33_q)  # asv-identify --quadratic
        lag = bool(hull.tau_u_lag_s or hull.tau_r_lag_s)  # asv-identify --lag
        fit = identify(rec.slice(0, cut), quadratic=quadratic, lag=lag)
        wall = time.perf_counter() - t0
        held = rec.slice(cut, len(rec.t))
        score = nrmse(*predict(fit.theta, held))
        psi = heading_nrmse(fit.theta, held)
        cells = []
        for j, key in enumerate(NAMES[:6]):
            true = getattr(hull, key)
            err = 100.0 * (fit.theta[j] - true) / true
            tol = 10.0 if key in ("m22", "d22") else 5.0
            cells.append(f"{fit.theta[j]:.4g} ({err:+.1f} %{'' if abs(err) <= tol else ' ✗'})")
        quad = "-"
        if quadratic:
            quad = " / ".join(f"{fit.theta[9 + j]:.3g} (true {getattr(hull, k):g})"
                              for j, k in enumerate(("d11_q", "d22_q", "d33_q")))
        lags = "-"
        if lag:
            true_lags = (hull.tau_u_lag_s, hull.tau_r_lag_s)
            lags = " / ".join(f"{th:.3g} ({100 * (th - tl) / tl:+.0f} %)"
                              for th, tl in zip(fit.theta[-2:], true_lags, strict=True))
        print(f"| {name} | {seed} | " + " | ".join(cells) + f" | {quad} | {lags} | "
              f"{score['u']:.3f} / {score['v']:.3f} / {score['r']:.3f} / {psi:.3f} | "
              f"{', '.join(fit.poor()) or '-'} | {wall:.0f} |", flush=True)
    print(f"\n(true values: the hull's; noise {args.noise:g} m/s on u, v and {args.noise / 4:g} rad/s on r; the last "
          "60 s held out)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
