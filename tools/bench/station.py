"""Holding station and returning home, measured: a table (docs/performance.md, "Holding station").

    python -m tools.bench.station [--seconds 180] [--png held.png] [--pair] [--ardupilot ARDUROVER]

- law: the station-keeping law (autopilot/station.py) with the observer (8)-(10) on this project's vessel model,
  in process, holding the origin on the paper's hull (its own disturbance and the harbour's gusts), the harbour
  mission (the paper's hull, the real-boat gains) and the blueboat (its gusts), in currents of 0, 0.3 and
  0.5 m/s north, from rest and from speed (a pause): p95, max and rms distance [m] after the first 60 s,
  ahead/astern reversals a minute, the mean thrust |tau_u| [N] and how much the boat turned [rad/min];
- pair (--pair): the service on the SITL pair (``asv-run MISSION --standby``, x4) in a 0.3 m/s current, driven
  by a scripted ground station: MISSION_START, DO_PAUSE_CONTINUE 0 after 24 s, NAV_RETURN_TO_LAUNCH 48 s
  later; from the vehicle's truth, the pause's p95 and max from 15 s after it, the return's time and p95
  distance from its line, and the p95 at home from 12 s after arriving;
- ardupilot (--ardupilot): the same pause and return on real ArduPilot Rover 4.6.2 (the MANUAL profile, this
  project's physics through ArduPilot's JSON interface), beside ArduPilot's own LOITER and RTL on the same
  hull, physics and current, twice: its defaults, and LOIT_RADIUS at --loiter-radius. Under way in the GUIDED
  profile, then put in LOITER by the ground station (which that profile leaves to ArduPilot): p95 and max from
  where it was put in LOITER, from 20 s after, for 120 s, and its ahead/astern reversals; then in RTL: the time
  to within 3 m of its home and the p95 distance from the line there.

It prints figures and asserts nothing; --png draws the held tracks (matplotlib).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import math
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mission.load import load
from tools.harness.holds import SETTLE_S, hold

GUSTS = ["disturbance.gust.sigma_u=0.5", "disturbance.gust.sigma_v=0.5", "disturbance.gust.sigma_r=0.2",
         "disturbance.gust.tau_s=5.0", "disturbance.gust.seed=1"]  # the harbour mission's
CASES = [("paper", GUSTS, 2.0), ("harbour", [], 2.0), ("blueboat", [], 1.5)]  # mission, sets, its u_d


def law_case(name: str, sets: list[str], current: float, u0: float, seconds: float) -> dict:
    held = hold(name, sets, current, u0, seconds)
    minutes = (seconds - SETTLE_S) / 60.0
    d = np.array(held.distances)
    return {"p95": float(np.percentile(d, 95)), "max": float(d.max()), "rms": float(np.sqrt(np.mean(d * d))),
            "reversals": held.reversals / minutes, "thrust": float(np.mean(held.thrust)),
            "turned": held.turned / minutes, "track": held.track}


def law_table(seconds: float) -> dict:
    print(f"law, in process: the origin held for {seconds:g} s, figures after the first 60 s")
    print(f"{'mission':9s} {'current':>7s} {'from':>8s} {'p95 m':>7s} {'max m':>7s} {'rms m':>7s} {'rev/min':>7s} "
          f"{'|tau_u| N':>9s} {'turn rad/min':>12s}")
    out = {}
    for name, sets, u_d in CASES:
        for current in (0.0, 0.3, 0.5):
            for u0 in (0.0, u_d):
                r = law_case(name, sets, current, u0, seconds)
                out[(name, current, u0)] = r
                print(f"{name:9s} {current:5.1f} m/s {'rest' if u0 == 0 else f'{u0:g} m/s':>8s} {r['p95']:7.3f} "
                      f"{r['max']:7.3f} {r['rms']:7.3f} {r['reversals']:7.1f} {r['thrust']:9.2f} {r['turned']:12.1f}")
    return out


def draw(rows: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(CASES), figsize=(12, 4.2))
    for ax, (name, _sets, _u) in zip(axes, CASES, strict=True):
        for current, colour in ((0.0, "tab:blue"), (0.3, "tab:orange"), (0.5, "tab:red")):
            tr = rows[(name, current, 0.0)]["track"]
            ax.plot(tr[3000:, 1], tr[3000:, 0], color=colour, lw=0.7, label=f"{current:g} m/s")
        ax.add_patch(plt.Circle((0.0, 0.0), 0.5, fill=False, ls="--", color="k", lw=0.8))
        ax.set_aspect("equal")
        ax.set_xlim(-0.8, 0.8)
        ax.set_ylim(-0.8, 0.8)
        ax.set_title(f"{name}: held, after 60 s")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
    axes[0].legend(title="current (north)", fontsize=8)
    fig.suptitle("Station keeping (autopilot/station.py) in process; dashed: 0.5 m")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"the held tracks drawn in {path}")


# ------------------------------------------------------------------ the service


def pair_case(mission: str, extra: tuple[str, ...], speedup: float, label: str,
              target: tuple[int, int] = (1, 1)) -> None:
    """The service driven as tests/test_holding.py drives it; the figures from the vehicle's truth."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
    from tools.harness.station import Service

    with tempfile.TemporaryDirectory() as tmp:
        svc = Service(Path(tmp), mission, "--set", "disturbance.current.north=0.3", *extra, speedup=speedup)
        st = svc.gcs
        scale = 4.0 / speedup
        try:
            svc.wait(lambda: st.service_state() == 3, 120.0, "the service in standby")
            for _ in range(20):
                since = time.monotonic()
                st.command(300, target=target)
                try:
                    st.wait_text("started", 10.0, since)
                    break
                except AssertionError:
                    time.sleep(3.0)
            time.sleep(6.0 * scale)
            st.command(193, 0, target=target)
            time.sleep(12.0 * scale)
            since = time.monotonic()
            st.command(20, target=target)
            st.wait_text("home reached", 120.0, since)
            time.sleep(8.0 * scale)
        finally:
            svc.stop()
        log = svc.autopilot_log()
        with (svc.out / "truth.csv").open() as f:
            rows = list(csv.DictReader(f))
        tr = [(int(r["time_usec"]) * 1e-6, float(r["x"]), float(r["y"]), r["armed"]) for r in rows]
        tau_u = [(int(r["time_usec"]) * 1e-6, float(r["tau_u"])) for r in rows]
        tau_max = load(mission).vessel.tau_u_max
    paused = re.findall(r"holding station at (-?[\d.]+) m N, (-?[\d.]+) m E", log)
    home = re.findall(r"home set where the boat is: (-?[\d.]+) m N, (-?[\d.]+) m E", log)
    back = re.findall(r"returning home \(NAV_RETURN_TO_LAUNCH\): ([\d.]+) m", log)
    if not (paused and home and back):
        print(f"{label}: the run did not get through pause and return; the autopilot's log ends:\n{log[-1500:]}")
        return
    px, py = map(float, paused[0])
    hx, hy = map(float, home[0])
    t_p = next(t for t, x, y, _ in tr if t > 5.0 and math.hypot(x - px, y - py) < 0.3)
    held = np.array([math.hypot(x - px, y - py) for t, x, y, _ in tr if t_p + 15.0 < t < t_p + 45.0])
    t_r = next(t for t, x, y, _ in tr if t > t_p + 45.0 and math.hypot(x - px, y - py) > 1.5)
    t_h = next(t for t, x, y, _ in tr if t > t_r and math.hypot(x - hx, y - hy) < 3.0)
    ux, uy = hx - px, hy - py
    n = math.hypot(ux, uy)
    xtrack = np.array([abs((x - px) * uy - (y - py) * ux) / n for t, x, y, _ in tr if t_r < t < t_h])
    at = np.array([math.hypot(x - hx, y - hy) for t, x, y, a in tr if t > t_h + 12.0 and a == "1"])
    rev = reversals_per_minute([r for r in tau_u if t_p + 15.0 < r[0] < t_p + 45.0], tau_max)
    print(f"{label}: pause held p95 {np.percentile(held, 95):.3f} m, max {held.max():.3f} m, {rev:.1f} "
          f"reversals a minute; return "
          f"{float(back[0]):.0f} m in {t_h - t_r:.1f} s, off its line p95 {np.percentile(xtrack, 95):.2f} m; "
          f"at home p95 {np.percentile(at, 95):.3f} m, max {at.max():.3f} m")


def reversals_per_minute(rows: list[tuple[float, float]], tau_max: float) -> float:
    """Ahead/astern changes a minute of the applied surge force (t [s], tau_u [N]), ignoring |tau_u| under 1 %
    of tau_max (a thruster at rest)."""
    signs = [1 if tau > 0 else -1 for _t, tau in rows if abs(tau) > 0.01 * tau_max]
    span = (rows[-1][0] - rows[0][0]) / 60.0 if len(rows) > 1 else 0.0
    return sum(1 for a, b in itertools.pairwise(signs) if a != b) / span if span > 0 else math.nan


def ardupilot_own(binary: str, seconds: float, radius: float | None) -> None:
    """ArduPilot's own LOITER and RTL on the blueboat, this project's physics, a 0.3 m/s current: the service in
    the GUIDED profile starts a run (the JSON physics keeps the boat moored until something pushes it), and after
    20 s the ground station puts the boat in LOITER, which that profile leaves to ArduPilot (taken over); after
    ``seconds`` more, in RTL. LOITER's figures from the truth, from where it was put in LOITER (the autopilot's
    tlog: the heartbeat's mode and the state's stamp), from 20 s after, for ``seconds``; RTL's: the time from the
    mode change to within 3 m of its home (where it armed), and the p95 distance from the straight line there.
    radius: LOIT_RADIUS [m] (None: its default, 2 m)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
    from mission.mavlink.logs import read_tlog
    from tools.harness.station import Service

    extra = ("--ardupilot-param", f"LOIT_RADIUS={radius:g}") if radius is not None else ()
    label = f"LOIT_RADIUS {radius:g} m" if radius is not None else "defaults"
    with tempfile.TemporaryDirectory() as tmp:
        svc = Service(Path(tmp), "blueboat", "--set", "disturbance.current.north=0.3", "--vehicle",
                      "ardupilot-rover-guided", "--ardupilot", binary, *extra, speedup=2.0)
        st = svc.gcs
        try:
            svc.wait(lambda: st.service_state() == 3, 120.0, "the service in standby")
            for _ in range(40):
                since = time.monotonic()
                st.command(300, target=(1, 191))
                try:
                    st.wait_text("started", 10.0, since)
                    break
                except AssertionError:
                    time.sleep(3.0)
            time.sleep(10.0)  # 20 s of vehicle time under way
            for mode, wait in ((5, seconds / 2.0 + 12.0), (11, 45.0)):  # LOITER, then RTL
                for _ in range(10):
                    since = time.monotonic()
                    st.command(176, 1, mode)  # DO_SET_MODE: custom
                    if st.wait_ack(176, 5.0, since) == 0:
                        break
                    time.sleep(1.0)
                time.sleep(wait)
        finally:
            svc.stop()
        t_mode: dict[int, float] = {}
        last_ms = None
        for _, r in read_tlog(str(svc.out / "autopilot.tlog")):
            if r["type"] == "LOCAL_POSITION_NED":
                last_ms = r["time_boot_ms"]
            elif (r["type"] == "HEARTBEAT" and r.get("autopilot") == 3 and r.get("custom_mode") in (5, 11)
                  and last_ms and r["custom_mode"] not in t_mode):
                t_mode[r["custom_mode"]] = last_ms * 1e-3
        with (svc.out / "truth.csv").open() as f:
            tr = [(int(r["time_usec"]) * 1e-6, float(r["x"]), float(r["y"]), float(r["tau_u"]), r["armed"])
                  for r in csv.DictReader(f)]
    if 5 not in t_mode:
        print(f"ArduPilot LOITER ({label}): the boat was never seen in LOITER")
        return
    t_loiter = t_mode[5]
    x0, y0 = next((x, y) for t, x, y, _, _ in tr if t >= t_loiter)
    held = [(t, math.hypot(x - x0, y - y0), tau) for t, x, y, tau, _ in tr
            if t_loiter + 20.0 < t < t_loiter + 20.0 + seconds]
    d = np.array([h[1] for h in held])
    xy = np.array([(x, y) for t, x, y, _, _ in tr if t_loiter + 20.0 < t < t_loiter + 20.0 + seconds])
    spread = np.hypot(*(xy - xy.mean(axis=0)).T)  # ArduPilot's own target is not told: about where it sat, too
    print(f"ArduPilot 4.6.2's own LOITER ({label}), blueboat, x2: {held[-1][0] - held[0][0]:.0f} s from 20 s "
          f"after: p95 {np.percentile(d, 95):.2f} m, max {d.max():.2f} m from where it was put in LOITER "
          f"(p95 {np.percentile(spread, 95):.2f} m about where it sat), "
          f"{reversals_per_minute([(h[0], h[2]) for h in held], 100.0):.1f} ahead/astern reversals a minute")
    if 11 not in t_mode:
        print(f"ArduPilot RTL ({label}): the boat was never seen in RTL")
        return
    armed_at = next(((x, y) for t, x, y, _, a in tr if a == "1"), None)
    t_rtl = t_mode[11]
    px, py = next((x, y) for t, x, y, _, _ in tr if t >= t_rtl)
    hx, hy = armed_at if armed_at is not None else (tr[0][1], tr[0][2])
    back = next((t for t, x, y, _, _ in tr if t > t_rtl and math.hypot(x - hx, y - hy) < 3.0), None)
    if back is None:
        print(f"ArduPilot RTL ({label}): not within 3 m of home {math.hypot(px - hx, py - hy):.0f} m away in 90 s")
        return
    ux, uy = hx - px, hy - py
    n = max(math.hypot(ux, uy), 1e-9)
    xtrack = np.array([abs((x - px) * uy - (y - py) * ux) / n for t, x, y, _, _ in tr if t_rtl < t < back])
    print(f"ArduPilot 4.6.2's own RTL ({label}): {n:.0f} m in {back - t_rtl:.1f} s, off its line p95 "
          f"{np.percentile(xtrack, 95):.2f} m")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench.station", description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=180.0, help="each in-process hold's length [s] (default 180)")
    p.add_argument("--png", type=Path, help="draw the held tracks here (matplotlib)")
    p.add_argument("--pair", action="store_true", help="also the service on the SITL pair (about a minute each)")
    p.add_argument("--ardupilot", help="an ardurover SITL binary: also real ArduPilot (several minutes)")
    p.add_argument("--loiter-seconds", type=float, default=120.0, help="ArduPilot's LOITER measured this long [s]")
    p.add_argument("--loiter-radius", type=float, default=0.5,
                   help="ArduPilot's LOITER again with this LOIT_RADIUS [m] (default 0.5, its smallest useful)")
    args = p.parse_args(argv)
    if not args.seconds > 60.0:
        p.error(f"--seconds must be over 60 (the figures start after 60 s), got {args.seconds:g}")
    rows = law_table(args.seconds)
    if args.png:
        draw(rows, args.png)
    if args.pair:
        pair_case("harbour", (), 4.0, "pair, harbour (paper hull), x4")
        pair_case("blueboat", (), 4.0, "pair, blueboat, x4")
    if args.ardupilot:
        pair_case("blueboat", ("--vehicle", "ardupilot-rover", "--ardupilot", args.ardupilot), 2.0,
                  "this autopilot on ArduPilot 4.6.2 MANUAL, blueboat, x2", target=(1, 191))
        pair_case("harbour", ("--vehicle", "ardupilot-rover", "--ardupilot", args.ardupilot), 2.0,
                  "this autopilot on ArduPilot 4.6.2 MANUAL, harbour (the paper's hull), x2", target=(1, 191))
        ardupilot_own(args.ardupilot, args.loiter_seconds, None)
        ardupilot_own(args.ardupilot, args.loiter_seconds, args.loiter_radius)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
