"""asv-mission: check, convert and show missions.

    asv-mission check MISSION.toml
    asv-mission convert FILE.plan|FILE.waypoints -o MISSION.toml [--speed U] [--force]
    asv-mission show MISSION.toml [-o PICTURE.png | --rerun SPEC]

check validates the file and reports:

- the path kind and the theta range the run uses;
- the path length;
- the largest curvature, and where it is;
- a warning for any turn this hull cannot hold.

The model (2) has a steady turn only if its radius exceeds R_min = m11 u_d /
d22. The sway of a held turn, v = -(m11/d22) u r, adds to the speed over
ground, and for smaller radii no turn rate closes the circle. Bends
tighter than R_min are followed well when they end: the paper's path has
15.6 m bends (63 deg each), the lemniscate example has lobes of 246 deg
tighter than R_min, and both are tracked to millimetres. A turn that does
not end is not: a 40 m circle diverges after about 100 s, four laps, at
2 m/s. So the warning is for a same-direction stretch tighter than R_min that
turns the path by a full turn (360 deg) or more, measured rather than derived.

convert writes an editable mission: [origin] from the plan's home (or first
waypoint), the waypoints in local NED [m] as a spline, the start at the
first waypoint heading for the second, and a duration from the length.

show draws the path (grey), the start (blue), theta(0) (orange) and the end
(red) north up, as a PNG, or logs it to Rerun.

Exit codes: 0 fine (check: warnings may be printed), 2 a bad file or flags.
"""

from __future__ import annotations

import argparse
import itertools
import math
import struct
import sys
import zlib
from pathlib import Path

import numpy as np

from mission.flags import view_spec
from mission.geodesy import geodetic_to_ned
from mission.load import load_for_cli
from mission.plan import PlanError, read_plan
from mission.schema import Mission, Vessel

EXIT_OK, EXIT_USAGE = 0, 2
SUSTAINED_TURN_DEG = 360.0  # measured: 246 deg lobes are followed, 40 m circles are not


def turning_radius_min(vessel: Vessel, u: float) -> float:
    """R_min = m11 u / d22 [m]: below it the model (2) has no steady turn at surge speed u."""
    return vessel.m11 * u / vessel.d22


def survey(mission: Mission, samples: int = 8001) -> dict[str, float]:
    """Length, largest curvature and the worst sustained turn tighter than R_min, on the used range."""
    path = mission.path.path
    lo, hi = mission.theta_start(), mission.theta_end()
    r_min = turning_radius_min(mission.vessel, mission.u_d)
    th = np.linspace(lo, hi, samples)
    ev = np.array([path.eval(float(t)) for t in th])
    speed = np.hypot(ev[:, 2], ev[:, 3])
    kappa = (ev[:, 2] * ev[:, 5] - ev[:, 3] * ev[:, 4]) / speed**3
    dth = (hi - lo) / (samples - 1)
    ds = speed * dth
    worst_turn, run, sign = 0.0, 0.0, 0.0
    for k, s in zip(kappa, ds, strict=True):  # accumulate heading change while tighter than R_min, same sense
        if abs(k) > 1.0 / r_min and (sign == 0.0 or math.copysign(1.0, k) == sign):
            run += abs(k) * s
            sign = math.copysign(1.0, k)
        else:
            run, sign = 0.0, 0.0
        worst_turn = max(worst_turn, run)
    i = int(np.argmax(np.abs(kappa)))
    return {
        "theta0": lo, "theta_end": hi, "length_m": float(np.sum(ds)),
        "max_curvature": float(kappa[i]), "max_curvature_theta": float(th[i]),
        "r_min_m": r_min, "worst_sustained_turn_deg": math.degrees(worst_turn),
    }


def cmd_check(args: argparse.Namespace) -> int:
    mission = load_for_cli(args.file, "asv-mission")
    if mission is None:
        return EXIT_USAGE
    s = survey(mission)
    k = s["max_curvature"]
    print(f"{mission.source}: {mission.name}: valid")
    print(f"  path: {type(mission.path.path).__name__}, theta {s['theta0']:.6g} to {s['theta_end']:.6g}"
          f"{' (theta_max)' if mission.path.theta_max is not None else ' (what 1.2 u_d T reaches)'}")
    print(f"  length: {s['length_m']:.1f} m; at u_d = {mission.u_d:g} m/s: {s['length_m'] / mission.u_d:.0f} s "
          f"(duration_s = {mission.run.duration_s:g})")
    radius = math.inf if k == 0 else 1.0 / abs(k)
    print(f"  largest curvature: {abs(k):.4g} 1/m (radius {radius:.1f} m) at theta = {s['max_curvature_theta']:.4g}")
    print(f"  turning ability: no steady turn tighter than R_min = m11 u_d / d22 = {s['r_min_m']:.1f} m")
    warnings = 0
    if s["worst_sustained_turn_deg"] > SUSTAINED_TURN_DEG:
        warnings += 1
        print(f"  warning: the path turns {s['worst_sustained_turn_deg']:.0f} deg in one sense tighter than R_min: "
              "the hull cannot hold that turn (sway builds until the actuators saturate); widen it or slow down")
    if mission.path.theta_max is not None and s["length_m"] / mission.u_d > mission.run.duration_s:
        warnings += 1
        print(f"  warning: the path is {s['length_m'] / mission.u_d:.0f} s long at u_d; the run stops after "
              f"{mission.run.duration_s:g} s")
    print(f"  {warnings} warning{'s' if warnings != 1 else ''}")
    return EXIT_OK


def cmd_convert(args: argparse.Namespace) -> int:
    try:
        plan = read_plan(args.file)
    except PlanError as exc:
        print(f"asv-mission: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.output.exists() and not args.force:
        print(f"asv-mission: {args.output} exists; --force overwrites it", file=sys.stderr)
        return EXIT_USAGE
    lat0, lon0, alt0 = plan.origin()
    pts = [geodetic_to_ned(la, lo, lat0, lon0) for la, lo, _ in plan.waypoints]
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(pts))
    (n0, e0), (n1, e1) = pts[0], pts[1]
    psi0 = math.atan2(e1 - e0, n1 - n0)
    duration = math.ceil(1.1 * length / args.speed / 10.0) * 10.0
    wps = ",\n".join(f"    [{n:.3f}, {e:.3f}]" for n, e in pts)
    text = f'''# Converted by asv-mission from {plan.source}: {len(pts)} waypoints ({plan.skipped} other items skipped).
# The waypoints are in local NED [m] (north, east) about [origin], joined by a C2 spline.
name = "{Path(args.output).stem}"

[origin]
lat = {lat0:.8f}
lon = {lon0:.8f}
alt = {alt0:.2f}

[path]
kind = "spline"
waypoints = [
{wps},
]

[speed]
u_d = {args.speed:g}              # [m/s]

[start]                  # at the first waypoint, heading for the second
x = {n0:.3f}
y = {e0:.3f}
psi = {psi0:.4f}         # [rad]
u = {args.speed:g}

[run]
rate_hz = 50.0
duration_s = {duration:g}     # 1.1 x the spline's chord length at u_d
'''
    try:
        args.output.write_text(text)
    except OSError as exc:
        print(f"asv-mission: cannot write {args.output}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    check = load_for_cli(args.output, "asv-mission")  # what it wrote must load
    if check is None:
        return EXIT_USAGE
    print(f"asv-mission: wrote {args.output}: {len(pts)} waypoints, {length:.0f} m of chords, "
          f"origin {lat0:.6f}, {lon0:.6f}")
    return EXIT_OK


def _png(path: Path, rgb: np.ndarray) -> None:
    """Write an (h, w, 3) uint8 array as PNG (zlib only)."""
    h, w, _ = rgb.shape
    raw = b"".join(b"\x00" + rgb[i].tobytes() for i in range(h))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))


def draw(mission: Mission, size: int = 800) -> np.ndarray:
    """The path north up (east to the right) on a white square, with start, theta(0) and end marked."""
    path = mission.path.path
    lo, hi = mission.theta_start(), mission.theta_end()
    pts = np.array([path.point(float(t)) for t in np.linspace(lo, hi, 4000)])
    start = np.array([mission.start.x, mission.start.y])
    allp = np.vstack([pts, start])
    n_lo, e_lo = allp.min(axis=0)
    n_hi, e_hi = allp.max(axis=0)
    span = max(n_hi - n_lo, e_hi - e_lo, 1.0) * 1.1
    cn, ce = (n_lo + n_hi) / 2, (e_lo + e_hi) / 2
    img = np.full((size, size, 3), 255, dtype=np.uint8)

    def px(n: float, e: float) -> tuple[int, int]:
        return int((cn + span / 2 - n) / span * (size - 1)), int((e - (ce - span / 2)) / span * (size - 1))

    def dot(n: float, e: float, color: tuple[int, int, int], r: int) -> None:
        i, j = px(n, e)
        img[max(0, i - r): i + r + 1, max(0, j - r): j + r + 1] = color

    dense = np.array([path.point(float(t)) for t in np.linspace(lo, hi, 20 * size)])
    for n, e in dense:
        dot(n, e, (110, 110, 110), 1)
    dot(float(start[0]), float(start[1]), (30, 110, 220), 5)
    dot(float(pts[0, 0]), float(pts[0, 1]), (240, 160, 0), 4)
    dot(float(pts[-1, 0]), float(pts[-1, 1]), (200, 40, 40), 4)
    return img


def cmd_show(args: argparse.Namespace) -> int:
    mission = load_for_cli(args.file, "asv-mission")
    if mission is None:
        return EXIT_USAGE
    if args.rerun is not None:
        from mission.view import RunView

        view = RunView(args.rerun, mission, "replay")
        view.event(0.0, f"mission {mission.name}: the path")
        view.close()
        return EXIT_OK
    out = args.output or Path(args.file).with_suffix(".png")
    try:
        _png(out, draw(mission))
    except OSError as exc:
        print(f"asv-mission: cannot write {out}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"asv-mission: {out}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="asv-mission", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Exit codes: 0 fine, 2 a bad file or flags.")
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser("check", help="validate a mission and report its path")
    c.add_argument("file", type=Path)
    c.set_defaults(func=cmd_check)
    v = sub.add_parser("convert", help="a QGroundControl .plan or QGC WPL 110 file -> an editable mission")
    v.add_argument("file", type=Path)
    v.add_argument("-o", "--output", type=Path, required=True)
    v.add_argument("--speed", type=float, default=2.0, help="desired surge speed u_d [m/s] (default 2)")
    v.add_argument("--force", action="store_true", help="overwrite the output")
    v.set_defaults(func=cmd_convert)
    s = sub.add_parser("show", help="a picture of the path (PNG), or the Rerun view")
    s.add_argument("file", type=Path)
    g = s.add_mutually_exclusive_group()
    g.add_argument("-o", "--output", type=Path, help="PNG to write (default: the mission's name .png)")
    g.add_argument("--rerun", type=view_spec, metavar="SPEC", help="log the path to Rerun instead")
    s.set_defaults(func=cmd_show)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "convert" and not (math.isfinite(args.speed) and args.speed > 0):
        print(f"asv-mission: --speed must be > 0, got {args.speed!r}", file=sys.stderr)
        return EXIT_USAGE
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
