"""Benchmark: the operator's service (asv-run --standby) as an operator uses it. Prints figures, asserts nothing.

    python -m tools.bench.operator [--cycles 100] [--speedup 4] [--skip-ardupilot]

1. follow: the 6-waypoint plan tests/missions/harbour6.waypoints uploaded to the service's vehicle and
   followed, against asv-sim and the one-shot pair in real time on the same plan converted to a file
   (``asv-mission convert``), with the harbour mission's disturbances (its formulas and gusts) added; the
   service runs on that converted file, so hull, gains and world are the same: rms_ye over the last half,
   from the truth, and the ratios.
2. pause (the paper's mission, paused once converged): the wall time from the ground station's
   DO_PAUSE_CONTINUE 0 to the first vehicle step with zero thrust (the vehicle's truth), against one control
   period.
3. resume: from DO_PAUSE_CONTINUE 1 to |y_e| < 0.1 m for good, against the first approach's time into the
   band (the paper's start, 22 m off the path), after pauses of 10 and 30 s of vehicle time.
4. cycles: N start / pause / resume / stop (a disarm) cycles in one service: its exit, the autopilot's
   resident memory and open files at the start and the end, and each run folder's files.
5. ardupilot: real ArduPilot SITL (the blueboat, MANUAL): the plan uploaded to ArduPilot, then MISSION_START;
   the wall time from the upload's first message to following. Needs $ARDUPILOT_SITL (or the binary where the
   test suite finds it).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mission.mavlink.protocol import Item
from mission.plan import items_from_wpl
from tools.harness.station import Service

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "tests" / "missions" / "harbour6.waypoints"
MISSION_START, DO_PAUSE_CONTINUE, ARM = 300, 193, 400
STANDBY, ACTIVE = 3, 4


def wpl_items(path: Path) -> list[Item]:
    return items_from_wpl(path.read_text(), path.name)


def rows(path: Path) -> list[dict[str, float]]:
    with path.open() as fh:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def t_band(record: list[dict[str, float]], t_from: float, band: float = 0.1) -> float | None:
    """Vehicle time [s] from t_from until |y_e| < band for good, on the autopilot's record."""
    after = [r for r in record if r["t"] >= t_from]
    last_out = None
    for r in after:
        if abs(r["y_e"]) >= band:
            last_out = r["t"]
    if not after:
        return None
    return (last_out if last_out is not None else t_from) - t_from


def converted(folder: Path, disturbances: bool = True) -> Path:
    """tests/missions/harbour6.waypoints as asv-mission convert makes it, with harbour.toml's disturbances (or as
    converted, disturbances=False)."""
    mission = folder / "harbour6.toml"
    subprocess.run([sys.executable, "-m", "tools.mission_cli", "convert", str(PLAN), "-o", str(mission), "--force"],
                   check=True, capture_output=True, cwd=ROOT)
    if not disturbances:
        return mission
    harbour = (ROOT / "mission" / "examples" / "harbour.toml").read_text()
    mission.write_text(mission.read_text() + "\n" + harbour[harbour.index("[disturbance]"):harbour.index("[run]")])
    return mission


def follow(folder: Path, speedup: float) -> dict[str, object]:
    """Part 1: the plan uploaded to a service and followed to its end, against asv-sim and the one-shot pair in
    real time on the same plan converted to a file."""
    mission = converted(folder)
    out: dict[str, object] = {}
    sim_json, pair_json = folder / "sim.json", folder / "pair.json"
    subprocess.run([sys.executable, "-m", "tools.sim", str(mission), "--rerun", "off", "--metrics-json",
                    str(sim_json)], check=True, capture_output=True, cwd=ROOT)
    done = subprocess.run([sys.executable, "-m", "tools.run", str(mission), "--speedup", f"{speedup:g}", "--rerun",
                           "off", "--gcs", "none", "--out", str(folder / "pair"), "--metrics-json", str(pair_json)],
                          capture_output=True, cwd=ROOT, text=True)
    if done.returncode != 0:  # a figure too: how the one-shot pair ended
        out["one-shot pair"] = f"exit {done.returncode}: {done.stdout.strip().splitlines()[-1:]}"
    sim = json.loads(sim_json.read_text())
    pair = json.loads(pair_json.read_text()) if pair_json.exists() else {"rms_ye": math.nan, "t_conv_ye": None}
    (folder / "svc").mkdir()
    svc = Service(folder / "svc", mission, speedup=speedup)
    g = svc.gcs
    try:
        svc.wait(lambda: g.service_state() == STANDBY, 60, "standby")
        svc.wait(lambda: "for ground stations to draw" in svc.autopilot_log(), 30, "the path")
        up = g.upload(wpl_items(PLAN))
        if up.error:
            raise AssertionError(f"upload: {up.error}")
        g.command(MISSION_START)
        svc.wait(lambda: any("finished" in s for _, _, s in g.texts), 600, "the end of the path")
        svc.wait(lambda: g.service_state() == STANDBY, 30, "standby after the run")
    finally:
        svc.stop()
    (run,) = svc.runs()
    m = json.loads((run / "metrics.json").read_text())
    for name, src in (("asv-sim", sim), (f"one-shot pair x{speedup:g}", pair), (f"service x{speedup:g}", m)):
        out[f"{name}: rms_ye_m"] = src["rms_ye"]
        out[f"{name}: t_conv_ye_s"] = src["t_conv_ye"]
    out["service / asv-sim"] = m["rms_ye"] / sim["rms_ye"]
    out["service / one-shot pair"] = m["rms_ye"] / pair["rms_ye"]
    return out


def pause_resume(folder: Path, speedup: float, pauses: tuple[float, ...] = (10.0, 30.0)) -> dict[str, object]:
    """Parts 2-3 on the paper's mission (its start 22 m off the path, as the paper's): converged, paused for
    each of pauses [s of vehicle time], resumed; zero thrust after the pause, the way back into the band."""
    out: dict[str, object] = {"control_period_ms": 1e3 / (50.0 * speedup)}
    for pause_s in pauses:
        sub = folder / f"p{pause_s:g}"
        sub.mkdir()
        svc = Service(sub, "paper", speedup=speedup)
        g = svc.gcs
        try:
            svc.wait(lambda g=g: g.service_state() == STANDBY, 60, "standby")
            g.command(MISSION_START)
            svc.wait(lambda g=g: g.service_state() == ACTIVE, 30, "following")
            time.sleep(60.0 / speedup)
            paused = time.monotonic()
            g.command(DO_PAUSE_CONTINUE, 0)
            time.sleep(pause_s / speedup)
            resumed = time.monotonic()
            g.command(DO_PAUSE_CONTINUE, 1)
            time.sleep(70.0 / speedup)
        finally:
            svc.stop()
        (run,) = svc.runs()
        rec = rows(run / "autopilot.csv")
        truth = rows(svc.out / "truth.csv")
        zero = next((r for r in truth if r["wall"] > paused and r["tau_u"] == 0.0), None)
        after = [r for r in rec if r["wall"] >= resumed]
        out[f"pause {pause_s:g} s: to zero thrust [ms]"] = None if zero is None else (zero["wall"] - paused) * 1e3
        out[f"pause {pause_s:g} s: first approach [s]"] = t_band([r for r in rec if r["wall"] < paused], rec[0]["t"])
        out[f"pause {pause_s:g} s: resume to band [s]"] = t_band(after, after[0]["t"]) if after else None
        out[f"pause {pause_s:g} s: |y_e|, u at resume"] = (round(abs(after[0]["y_e"]), 2), round(after[0]["u"], 2)) \
            if after else None
    return out


def cycles(folder: Path, n: int, speedup: float) -> dict[str, object]:
    svc = Service(folder, "paper", speedup=speedup)
    g = svc.gcs
    rss: list[int] = []
    fds: list[int] = []

    def sample() -> None:
        pid = svc.autopilot_pid()
        if pid is None:
            return
        time.sleep(0.3)  # the run's files closed
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                rss.append(int(line.split()[1]))
        fds.append(len(os.listdir(f"/proc/{pid}/fd")))

    try:
        svc.wait(lambda: g.service_state() == STANDBY, 60, "standby")
        for k in range(n):
            g.command(MISSION_START)
            svc.wait(lambda: g.service_state() == ACTIVE, 30, f"cycle {k}: following")
            time.sleep(0.6)
            g.command(DO_PAUSE_CONTINUE, 0)
            time.sleep(0.3)
            g.command(DO_PAUSE_CONTINUE, 1)
            time.sleep(0.6)
            g.command(ARM, 0)  # a stop: the operator disarms
            svc.wait(lambda: g.service_state() == STANDBY, 30, f"cycle {k}: standby")
            sample()
        alive = svc.proc.poll() is None
    finally:
        code = svc.stop()
    folders = svc.runs()
    complete = sum(1 for f in folders if {"autopilot.csv", "autopilot.tlog", "loop.json", "metrics.json"}
                   <= {p.name for p in f.iterdir()})
    return {"cycles": n, "alive": alive, "exit": code, "folders": len(folders), "complete": complete,
            "rss_kb_first": rss[0] if rss else None, "rss_kb_last": rss[-1] if rss else None,
            "rss_kb_max": max(rss) if rss else None, "fds_first": fds[0] if fds else None,
            "fds_last": fds[-1] if fds else None, "fds_max": max(fds) if fds else None,
            "fds_at_cycles_1_10_50_n": [fds[i] for i in (0, 9, 49, -1) if -len(fds) <= i < len(fds)]}


def ardupilot(folder: Path) -> dict[str, object]:
    binary = os.environ.get("ARDUPILOT_SITL") or str(ROOT.parent / "shared" / "ardupilot" / "ardurover")
    if not Path(binary).is_file():
        return {"skipped": f"no ArduPilot SITL binary at {binary}"}
    svc = Service(folder, "blueboat", "--vehicle", "ardupilot-rover", "--ardupilot", binary, speedup=1.0)
    g = svc.gcs
    try:
        svc.wait(lambda: g.service_state() == STANDBY, 120, "standby")
        svc.wait(lambda: "for ground stations to draw" in (svc.out / "autopilot.log").read_text(), 90, "the path")
        svc.wait(lambda: "EKF3 IMU0 is using GPS" in " ".join(s for _, _, s in g.texts), 120, "the EKF's fix")
        time.sleep(8.0)  # pre-arm checks
        t0 = time.monotonic()
        up = g.upload(wpl_items(PLAN))
        uploaded = time.monotonic() - t0
        g.command(MISSION_START)
        svc.wait(lambda: any(t > t0 and "started" in s for t, _, s in g.texts), 60, "following")
        following = max(t for t, _, s in g.texts if "started" in s) - t0
        return {"upload_s": uploaded, "upload_to_following_s": following, "upload_error": up.error}
    finally:
        svc.stop()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench.operator", description=__doc__.split("\n\n")[0])
    p.add_argument("--cycles", type=int, default=100)
    p.add_argument("--speedup", type=float, default=4.0)
    p.add_argument("--skip-ardupilot", action="store_true")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        for d in "abcd":
            (base / d).mkdir()
        for name, part in (("follow an uploaded plan", lambda: follow(base / "a", args.speedup)),
                           ("pause and resume", lambda: pause_resume(base / "d", args.speedup)),
                           ("cycles", lambda: cycles(base / "b", args.cycles, max(args.speedup, 5.0))),
                           ("ardupilot", lambda: {"skipped": "--skip-ardupilot"} if args.skip_ardupilot
                            else ardupilot(base / "c"))):
            t = time.monotonic()
            try:
                figures = part()
            except AssertionError as exc:  # what the service did not do, in words
                figures = {"failed": str(exc)}
            print(f"{name} ({time.monotonic() - t:.0f} s wall):")
            for k, v in figures.items():
                print(f"  {k:28s} {v:.4g}" if isinstance(v, float) else f"  {k:28s} {v}")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
