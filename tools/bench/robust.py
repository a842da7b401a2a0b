"""Benchmark: the robust autopilot (measured state age, [estimator] filter, actuator lags) in its worlds.

Each world changes only the vessel's side (``--set sensors.*`` / ``plant.*``); the autopilot is configured as
its user would configure it for that boat (the ``[estimator]`` lines of AUTOPILOT: the noise levels of the
sensor class and, for the realistic hull, the thrusters' measured lag), the same for FT, DSC and PID so the
comparison stays fair. The state's age is measured (exact in process, TIMESYNC over the wire), never told.
Prints t_conv_ye, rms_ye (from truth), chatter_tau_r and sat_frac per row as a Markdown table, with the
target beside each figure, in process on every mission and over the wire (lockstep) for the paper.

    python -m tools.bench.robust [--missions paper,paper-robust,circle,lemniscate,harbour] [--controllers ft,dsc,pid]
                                 [--no-wire]
    python -m tools.bench.robust --defaults

``--defaults`` prints docs/performance.md's table of the defaults instead ("They are the default"): FT on each
mission as a user gets it (a QGroundControl plan converted by asv-mission convert, and four shipped missions without a
``[controller]``) in its hull's realistic world, with the defaults and with the paper's gains and no filter.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

from mission.load import MissionError, load
from mission.schema import ESTIMATOR_SENSORS, SENSOR_PRESETS
from tools.bench.operator import converted
from tools.bench.world import sim_metrics, wire_metrics
from tools.harness.worlds import REALISTIC, realistic

DEFAULT_MISSIONS = ["harbour6.waypoints converted", "harbour", "circle", "lemniscate", "blueboat"]
PAPERS_GAINS = ["controller.preset=paper", "estimator.sensors=none"]  # what every mission got before the presets


def _filter_for(preset: str) -> list[str]:
    """The autopilot's [estimator] noise levels for a sensor class, as `[estimator] sensors` names them."""
    return [f"estimator.{k}={v}" for k, v in ESTIMATOR_SENSORS[preset].items()]


LAGS = ["estimator.tau_u_lag_s=0.1", "estimator.tau_r_lag_s=0.1"]  # the thrusters' lag, measured at bring-up
# (label, the world's --set, the autopilot's --set, targets: t_conv_ye s, rms_ye mm, chatter N m)
WORLDS: list[tuple[str, list[str], list[str], tuple[float | None, float | None, float]]] = [
    ("ideal", [], [], (35.0, 1.2, 0.01)),
    ("latency 40 ms", ["sensors.latency_s=0.04"], [], (40.0, 3.0, 0.1)),
    ("latency 100 ms", ["sensors.latency_s=0.1"], [], (40.0, 10.0, 0.3)),
    ("rtk noise", ["sensors.preset=rtk"], _filter_for("rtk"), (40.0, 10.0, 0.3)),
    ("realistic", REALISTIC, [*_filter_for("rtk"), *LAGS], (45.0, 20.0, 0.5)),
    ("gnss", ["sensors.preset=gnss"], _filter_for("gnss"), (None, None, 1.0)),
]
# the gnss target: rms_ye <= 0.25 x the sensor's rms position error (per axis: white and wander together)
GNSS_RMS_M = math.hypot(SENSOR_PRESETS["gnss"]["position_sigma_m"], SENSOR_PRESETS["gnss"]["position_wander_sigma_m"])


def _cells(m: dict | str, targets: tuple, gnss: bool) -> str:
    if isinstance(m, str):  # why the run did not end at its duration
        return f"{m} | | | |"
    t_t, ye_t, ch_t = targets
    if gnss:
        ye_t = 0.25 * GNSS_RMS_M * 1e3
    conv = m["t_conv_ye"]
    ok_c = conv is not None and (t_t is None or conv <= t_t)
    ok_y = m["rms_ye"] * 1e3 <= ye_t
    ok_ch = m["chatter_tau_r"] <= ch_t
    ok_s = m["sat_frac"] == 0.0

    def mark(ok: bool) -> str:
        return "" if ok else " ✗"

    c = "never" if conv is None else f"{conv:.1f}"
    return (f"{c}{mark(ok_c)} | {m['rms_ye'] * 1e3:.2f}{mark(ok_y)} | {m['chatter_tau_r']:.3f}{mark(ok_ch)} | "
            f"{m['sat_frac']:.3f}{mark(ok_s)} |")


def defaults_metrics(name: str, folder: Path) -> tuple[dict | str, dict | str]:
    """A mission of DEFAULT_MISSIONS in its hull's realistic world: FT's metrics with the defaults, and with the
    paper's gains and no filter. The plan is converted into folder as a user converts it."""
    mission = str(converted(folder, disturbances=False)) if name.endswith(" converted") else name
    world = realistic(load(mission).vessel)
    return sim_metrics(mission, "ft", world), sim_metrics(mission, "ft", world + PAPERS_GAINS)


def _brief(m: dict | str) -> str:
    if isinstance(m, str):
        return m
    return f"{m['rms_ye'] * 1e3:.3g} mm, {m['chatter_tau_r']:.3g} N m, sat_frac {m['sat_frac']:.2g}"


def defaults_table() -> None:
    print("| mission | before: paper's gains, no filter | the defaults now |")
    print("|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="bench-robust-") as d:
        for name in DEFAULT_MISSIONS:
            now, before = defaults_metrics(name, Path(d))
            print(f"| {name} | {_brief(before)} | {_brief(now)} |", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench.robust", description=__doc__.split("\n\n")[0])
    p.add_argument("--missions", default="paper,paper-robust,circle,lemniscate,harbour", help="comma-separated")
    p.add_argument("--controllers", default="ft,dsc,pid", help="comma-separated (ft, dsc, pid)")
    p.add_argument("--no-wire", action="store_true", help="skip the paper rows over the wire (lockstep)")
    p.add_argument("--defaults", action="store_true",
                   help="print the table of the defaults (docs/performance.md) instead")
    args = p.parse_args(argv)
    if args.defaults:
        defaults_table()
        return 0
    missions = [n.strip() for n in args.missions.split(",") if n.strip()]
    kinds = [k.strip() for k in args.controllers.split(",") if k.strip()]
    bad = [k for k in kinds if k not in ("ft", "dsc", "pid")]
    if bad:
        print(f"bench.robust: --controllers: unknown {', '.join(bad)} (known: ft, dsc, pid)", file=sys.stderr)
        return 2
    for name in missions:
        try:
            load(name)
        except MissionError as exc:  # a bad name is a usage error, said in one line
            print(f"bench.robust: --missions: {name}: {exc}", file=sys.stderr)
            return 2
    print("✗: misses its target (targets: ideal 35 s / 1.2 mm / 0.01 N m; 40 ms 40 s / 3 mm / 0.1; 100 ms "
          "40 s / 10 mm / 0.3; rtk 40 s / 10 mm / 0.3; realistic 45 s / 20 mm / 0.5; gnss converges / "
          f"{0.25 * GNSS_RMS_M * 1e3:.0f} mm / 1 N m; sat_frac 0)\n")
    print("| mission | controller | world | t_conv_ye s | rms_ye mm (truth) | chatter_tau_r N m | sat_frac |")
    print("|---|---|---|---|---|---|---|")
    for name in missions:
        for kind in kinds:
            for label, world, autopilot, targets in WORLDS:
                m = sim_metrics(name, kind, world + autopilot)
                print(f"| {name} | {kind} | {label} | {_cells(m, targets, label == 'gnss')}", flush=True)
    if not args.no_wire:
        for name in [n for n in missions if n.startswith("paper")]:
            for label, world, autopilot, targets in WORLDS:
                m = wire_metrics(name, world + autopilot)
                print(f"| {name}, lockstep pair | ft | {label} | {_cells(m, targets, label == 'gnss')}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
