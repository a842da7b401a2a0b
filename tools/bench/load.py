"""Benchmark: the autopilot on a busy computer. Prints figures, asserts nothing.

    python -m tools.bench.load [--runs 10] [--cases paper-x1,...] [--hogs 2] [--at 30] [--for 5] [--duration 70]

A companion computer runs other work. Each run is one ``asv-run`` in real time; ``--at`` seconds of vehicle
time after the boat is armed, ``--hogs`` busy loops (one process each, ``while True: pass``, at the normal
scheduler's priority) start and run for ``--for`` seconds of wall time, then stop. asv-run puts the autopilot's
loop at SCHED_FIFO 10 where it may (root, or CAP_SYS_NICE), above the hogs; the vehicle (this project's SITL,
ArduPilot) is not; the ``-normal`` cases run the autopilot at the normal priority too (``--rt-priority 0``), as
a companion computer without the capability does. Per case and run it counts:

- divergences: runs that ended with exit 3 (the divergence check: a non-finite or runaway path error, u <= 0);
  any other non-zero exit is named in the row;
- limit cycles: the episodes of mission/analysis/oscillation.py's detector in the record (each a swing at the steering
  limit over at least its SPAN_S, 2 s), and their seconds; the autopilot's own guard acts on the same detector;
- max |y_e| [m] (as the autopilot measured it) over the 10 s before the stall and from the stall to the end, and
  rms_ye over the last half (from the physics' truth); the stall comes after the approach (the paper's mission
  converges at about 51 s under ArduPilot at x1), so the two compare;
- the stall's marks in the autopilot's exit line: ticks that found no new state (the last command stood), the
  longest a state waited in the socket before the loop read it, states held as too old to carry forward;
- the age error [ms] (this project's SITL only, where a command carries its state's stamp): the time the
  autopilot believed its command would act (its record's t: the stamp plus the state's age plus the output
  delay) minus the start of the first step the vehicle applied it over (the truth's cmd_usec; the steps are
  the SITL's 1/rate long, so a constant of up to one step is the measure's own): its median over the run, and
  the worst departure from that median in the stall's window (positive: carried too far).

Cases: this project's SITL at x1 and x2, and real ArduPilot SITL at x1 (MANUAL and GUIDED, the paper's mission
and the blueboat's), where a binary is found ($ARDUPILOT_SITL, --ardupilot, or where the test suite finds it);
without one the ArduPilot cases are left out, and it says so. The paper's hull in GUIDED is refused as a user
runs it (``ardupilot-paper-guided``: autopilot.gain_policy.guided_refusal, counted as refused before the start), and
flown with --allow-unstable-hull in ``ardupilot-paper-guided-allowed``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tools.bench import case_list
from tools.harness.relay import stop_processes

ROOT = Path(__file__).resolve().parents[2]
CASES = {  # name: (mission, vehicle, speedup, needs ArduPilot); the autopilot at asv-run's SCHED_FIFO 10
    "paper-x1": ("paper", "sitl", 1.0, False),
    "paper-x2": ("paper", "sitl", 2.0, False),
    "paper-x1-normal": ("paper", "sitl", 1.0, False),  # the autopilot at the normal scheduler's priority, as hogs
    "ardupilot-paper-manual-normal": ("paper", "ardupilot-rover", 1.0, True),
    "ardupilot-paper-manual": ("paper", "ardupilot-rover", 1.0, True),
    "ardupilot-paper-guided": ("paper", "ardupilot-rover-guided", 1.0, True),  # refused: gain_policy.guided_refusal
    "ardupilot-paper-guided-allowed": ("paper", "ardupilot-rover-guided", 1.0, True),  # flown: --allow-unstable-hull
    "ardupilot-blueboat-manual": ("blueboat", "ardupilot-rover", 1.0, True),
    "ardupilot-blueboat-guided": ("blueboat", "ardupilot-rover-guided", 1.0, True),
}
HOG = "while True:\n    pass\n"


def find_binary(given: str | None) -> str | None:
    for path in (given, os.environ.get("ARDUPILOT_SITL"), str(ROOT.parent / "shared" / "ardupilot" / "ardurover")):
        if path and os.access(path, os.X_OK):
            return path
    return None


def _columns(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def age_error(rec: dict[str, np.ndarray], out: Path, window: tuple[float, float]) -> tuple[float | None, float | None]:
    """(median, worst in window) of believed minus true act time [s], from the record rec and the run's truth;
    None without commands that carry stamps."""
    try:
        tru = _columns(out / "truth.csv")
    except OSError:
        return None, None
    if "cmd_usec" not in tru or not rec:
        return None, None
    first: dict[int, float] = {}
    for usec, t in zip(tru["cmd_usec"].astype(np.int64), tru["t"], strict=True):
        if usec and usec not in first:
            first[int(usec)] = float(t)
    if not first:
        return None, None
    err, when = [], []
    for usec, t_a in zip(rec["time_usec"].astype(np.int64), rec["t"], strict=True):
        t_true = first.get(int(usec))
        if t_true is not None:
            err.append(t_a - t_true)
            when.append(t_true)
    if not err:
        return None, None
    e, w = np.array(err), np.array(when)
    med = float(np.median(e))
    inside = e[(w >= window[0]) & (w <= window[1])] - med
    worst = float(inside[np.argmax(np.abs(inside))]) if inside.size else None
    return med, worst


def run_once(case: str, binary: str | None, out: Path, args: argparse.Namespace) -> dict[str, object]:
    mission, vehicle, speedup, _ = CASES[case]
    argv = [sys.executable, "-m", "tools.run", mission, "--vehicle", vehicle, "--realtime", "--speedup",
            f"{speedup:g}", "--duration", f"{args.duration:g}", "--out", str(out), "--rerun", "off", "--gcs", "none"]
    if binary is not None and vehicle != "sitl":
        argv += ["--ardupilot", binary]
    if case.endswith("-normal"):
        argv += ["--rt-priority", "0"]
    if case.endswith("-allowed"):
        argv += ["--allow-unstable-hull"]
    log_path = out.parent / f"{out.name}.out"
    hogs: list[subprocess.Popen] = []
    row: dict[str, object] = {"case": case}
    with log_path.open("w") as log:
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        try:
            armed_wall = None
            deadline = time.monotonic() + args.duration / speedup + 240.0
            while proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
                ap_log = out / "autopilot.log"
                if armed_wall is None and ap_log.exists() and "asv-autopilot: armed" in ap_log.read_text():
                    armed_wall = time.monotonic()
                if armed_wall is not None and not hogs and time.monotonic() >= armed_wall + args.at / speedup:
                    hogs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(args.hogs)]
                    hog_end = time.monotonic() + args.stall
                if hogs and hogs[0].poll() is None and time.monotonic() >= hog_end:
                    for h in hogs:
                        h.kill()
            row["exit"] = "timeout" if proc.poll() is None else proc.returncode
        finally:
            for h in hogs:
                if h.poll() is None:
                    h.kill()
                h.wait()
            # as Ctrl-C stops it (SIGTERM: it hands the boat back and stops its own processes in order)
            stop_processes([proc], grace_s=30.0)
    row["stalled"] = bool(hogs)
    try:
        metrics = json.loads((out / "metrics.json").read_text())
    except (OSError, ValueError):
        metrics = {}
    row.update({k: metrics.get(k) for k in ("rms_ye", "limit_cycles", "limit_cycle_s", "t_conv_ye", "ended_by")})
    text = (out / "autopilot.log").read_text() if (out / "autopilot.log").exists() else ""
    m = re.search(r"(\d+) ticks found no new state .*? states waited up to ([0-9.]+) ms in the socket, (\d+) states",
                  text)
    row["held_ticks"], row["max_wait_ms"], row["late"] = (int(m.group(1)), float(m.group(2)), int(m.group(3))) \
        if m else (None, None, None)
    diverged = re.search(r"run diverged: (.*)", text)
    refused = re.search(r"asv-run: --vehicle \S+: (.*)", log_path.read_text()) if row["exit"] == 2 else None
    row["refused"] = refused is not None  # before anything started: the case as a user runs it is not flown
    row["why"] = diverged.group(1)[:90] if diverged else f"refused: {refused.group(1)[:90]}" if refused else ""
    t0, rec = 0.0, {}
    try:
        rec = _columns(out / "autopilot.csv")
        t0 = float(rec["t"][0]) if rec else 0.0
        after, before = rec["t"] >= t0 + args.at, (rec["t"] >= t0 + args.at - 10.0) & (rec["t"] < t0 + args.at)
        row["max_ye_after"] = float(np.max(np.abs(rec["y_e"][after]))) if np.any(after) else None
        row["max_ye_before"] = float(np.max(np.abs(rec["y_e"][before]))) if np.any(before) else None
    except (OSError, KeyError, ValueError):
        row["max_ye_after"] = row["max_ye_before"] = None
    row["age_med_ms"], row["age_worst_ms"] = (None if v is None else 1e3 * v for v in
                                              age_error(rec, out, (t0 + args.at,
                                                                   t0 + args.at + args.stall * speedup + 1)))
    return row


def _fmt(v: object, spec: str) -> str:
    return "-" if v is None else (format(v, spec) if isinstance(v, (int, float)) else str(v))


def main(argv: list[str] | None = None) -> int:
    doc = __doc__.split("\n\n")
    p = argparse.ArgumentParser(prog="python -m tools.bench.load", description=doc[0], epilog="\n\n".join(doc[2:]),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=10, help="runs per case (default 10)")
    p.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    p.add_argument("--hogs", type=int, default=2, help="busy loops during the stall (default 2: one per core here)")
    p.add_argument("--at", type=float, default=60.0, metavar="S",
                   help="the stall starts this long after arming [s of vehicle time] (default 60: converged)")
    p.add_argument("--for", dest="stall", type=float, default=5.0, metavar="S",
                   help="the stall lasts this long [s of wall time] (default 5)")
    p.add_argument("--duration", type=float, default=100.0, metavar="S",
                   help="each run's vehicle time from its first command [s] (default 100)")
    p.add_argument("--ardupilot", metavar="ARDUROVER", help="the ardurover SITL binary (default: $ARDUPILOT_SITL)")
    p.add_argument("--keep", metavar="DIR", help="keep the run folders here (default: a temporary folder)")
    args = p.parse_args(argv)
    cases = case_list(args.cases, CASES, "bench.load")
    if cases is None:
        return 2
    if args.runs < 1 or args.hogs < 0 or args.at < 0 or args.stall < 0 or args.duration <= args.at:
        print("bench.load: --runs >= 1, --hogs/--at/--for >= 0 and --duration > --at", file=sys.stderr)
        return 2
    binary = find_binary(args.ardupilot)
    if binary is None and any(CASES[c][3] for c in cases):
        print("bench.load: no ArduPilot binary ($ARDUPILOT_SITL or --ardupilot): its cases are left out")
        cases = [c for c in cases if not CASES[c][3]]
    tmp = tempfile.TemporaryDirectory(prefix="bench-load-") if args.keep is None else None
    base = Path(args.keep or tmp.name)  # type: ignore[union-attr]
    base.mkdir(parents=True, exist_ok=True)
    print(f"bench.load: {args.hogs} busy loops for {args.stall:g} s, {args.at:g} s after arming; "
          f"{args.runs} runs per case of {args.duration:g} s; {os.cpu_count()} CPUs; run folders in {base}", flush=True)
    print("| case | run | exit | limit cycles | in them [s] | max abs(y_e) before / after [m] | rms_ye [m] | "
          "held ticks | max wait [ms] | held old | age err median / stall [ms] | why |", flush=True)
    print("|---|---|---|---|---|---|---|---|---|---|---|---|", flush=True)
    summary = []
    for case in cases:
        rows = []
        for k in range(args.runs):
            r = run_once(case, binary, base / f"{case}-{k}", args)
            rows.append(r)
            print(f"| {case} | {k} | {r['exit']} | {_fmt(r['limit_cycles'], 'd')} | "
                  f"{_fmt(r['limit_cycle_s'], '.1f')} | "
                  f"{_fmt(r['max_ye_before'], '.3f')} / {_fmt(r['max_ye_after'], '.3f')} | "
                  f"{_fmt(r['rms_ye'], '.4f')} | {_fmt(r['held_ticks'], 'd')} | "
                  f"{_fmt(r['max_wait_ms'], '.1f')} | {_fmt(r['late'], 'd')} | "
                  f"{_fmt(r['age_med_ms'], '.1f')} / {_fmt(r['age_worst_ms'], '.1f')} | {r['why']} |", flush=True)
        cycles = sum(1 for r in rows if (r["limit_cycles"] or 0) > 0)
        refused = sum(1 for r in rows if r["refused"])
        summary.append((case, len(rows), refused, sum(1 for r in rows if r["exit"] == 3), cycles,
                        sum(1 for r in rows if r["exit"] not in (0, 3) and not r["refused"]),
                        sum(1 for r in rows if not r["stalled"] and not r["refused"])))
    print("\n| case | runs | refused before the start | diverged (exit 3) | with a limit cycle (>= 2 s) | "
          "other failures | not stalled |")
    print("|---|---|---|---|---|---|---|")
    for case, n, ref, div, cyc, other, missed in summary:
        print(f"| {case} | {n} | {ref} | {div} | {cyc} | {other} | {missed} |")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
