"""The autopilot against the Rover personality and against real ArduPilot SITL on this vessel: a table.

    python -m tools.bench.ardupilot [--ardupilot ARDUROVER] [--cases paper-manual,blueboat-manual,...]

Each case is one ``asv-run`` (real time; the personality at x5, ArduPilot at x2) and prints, beside the
metrics (t_conv_ye, rms_ye, chatter_tau_r, rms observer error), what the link adds:

- cmd->servo: the lag [ms] at which the physics' applied tau_r best matches the autopilot's commanded
  tau_r (cross-correlation over 0-150 ms, 2.5 ms steps), i.e. from the command's state time to the force;
- state age: the lag [ms] at which the autopilot's yaw rate best matches the true one;
- nav err: the rms distance [m] from the reported position to the true one at its stamp, and the heading
  bias [rad], over the second half: what the boat's own navigation (ArduPilot's EKF) adds;
- telemetry: the state rate the autopilot measured before arming [Hz of vehicle time];
- stale: how many times the stale-state failsafe fired; arm wait: wall seconds from the boat being ready
  (its pre-arm checks passing in SYS_STATUS and its EKF_STATUS_REPORT showing an absolute position, for
  good) to its arming ACK, from the tlog.

It prints figures and asserts nothing. Without a binary ($ARDUPILOT_SITL, --ardupilot) the ArduPilot rows are
left out, and it says so.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

from autopilot.mavlink_io import NavIn
from mission.mavlink.logs import read_tlog
from tools.bench import case_list
from tools.run import main as run_main

ROOT = Path(__file__).resolve().parents[2]
CASES = {  # name: (mission, vehicle, duration [s], ArduPilot parameters beyond asv-boat.parm's)
    "paper-manual": ("paper", "ardupilot-rover", 160.0, ()),
    "blueboat-manual": ("blueboat", "ardupilot-rover", 60.0, ()),
    "blueboat-guided": ("blueboat", "ardupilot-rover-guided", 60.0, ()),
    # ArduPilot SITL's default simulated gyro drift, which asv-boat.parm turns off (the personality has none)
    "paper-manual-drift": ("paper", "ardupilot-rover", 160.0, ("SIM_DRIFT_SPEED=0.05",)),
}
PREARM = 1 << 28  # MAV_SYS_STATUS_PREARM_CHECK


def _columns(path: Path, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return {n: np.array([float(r[n]) for r in rows]) for n in names}


def best_lag(t: np.ndarray, a: np.ndarray, tt: np.ndarray, b: np.ndarray, sign: float) -> float:
    """The lag [s] in 0-150 ms maximizing corr(a(t), b(t + sign * lag)), b interpolated at those times."""
    keep = slice(len(t) // 10, None)  # past the start's transient
    lags = np.arange(0.0, 0.1501, 0.0025)
    corr = [np.corrcoef(a[keep], np.interp(t[keep] + sign * lag, tt, b))[0, 1] for lag in lags]
    return float(lags[int(np.nanargmax(corr))])


def nav_error(out: Path) -> tuple[float, float]:
    """What the boat reports against the truth, over the run's second half: the rms distance [m] between the
    state's position and the true one at the state's stamp, and the mean heading error [rad] (a bias there
    steers the boat off the path by the lookahead times it)."""
    rec = _columns(out / "autopilot.csv", ("time_usec", "x", "y", "psi"))
    tru = _columns(out / "truth.csv", ("time_usec", "x", "y", "psi"))
    t, tt = rec["time_usec"] * 1e-6, tru["time_usec"] * 1e-6
    keep = t > t[0] + 0.5 * (t[-1] - t[0])
    ex, ey = (rec[k][keep] - np.interp(t[keep], tt, tru[k]) for k in ("x", "y"))
    ep = np.angle(np.exp(1j * (rec["psi"][keep] - np.interp(t[keep], tt, np.unwrap(tru["psi"])))))
    return float(np.sqrt(np.mean(ex**2 + ey**2))), float(np.mean(ep))


def arm_wait(tlog: Path) -> float | str | None:
    """Wall seconds from the boat being ready to the accepted arming ACK. Ready: the pre-arm check passing
    (SYS_STATUS) and, where it reports one, its EKF with an absolute position (EKF_STATUS_REPORT), since the
    last time either was not so (ArduPilot's pre-arm bit passes, then fails again while its EKF waits for GPS:
    counted from its first pass, a wait of 10 s was the EKF's, not the autopilot's)."""
    prearm = False
    nav: bool | None = None  # None: no EKF_STATUS_REPORT seen
    ready = None
    for wall, r in read_tlog(str(tlog)):
        if r["src"][0] == 1 and r["type"] == "SYS_STATUS":
            prearm = bool(r["onboard_control_sensors_present"] & PREARM and r["onboard_control_sensors_health"]
                          & PREARM)
        elif r["src"][0] == 1 and r["type"] == "EKF_STATUS_REPORT":
            nav = NavIn(r["flags"]).ok  # the autopilot's own test of a fix
        elif r["type"] == "COMMAND_ACK" and r["command"] == 400 and r["result"] == 0:
            return "before ready" if ready is None else wall - ready
        ok = prearm and nav is not False
        ready = (ready if ready is not None else wall) if ok else None
    return None


def run_case(name: str, binary: str | None, out: Path) -> dict[str, object]:
    mission, vehicle, duration, params = CASES[name]
    argv = [mission, "--vehicle", vehicle, "--duration", f"{duration:g}", "--out", str(out), "--rerun", "off",
            "--gcs", "none", "--speedup", "2" if binary else "5"]
    if binary:
        argv += ["--ardupilot", binary, *(f"--ardupilot-param={x}" for x in params)]
    code = run_main(argv)
    row: dict[str, object] = {"case": name, "world": "ArduPilot SITL" if binary else "personality", "exit": code}
    try:
        row.update(json.loads((out / "metrics.json").read_text()))
    except (OSError, ValueError):
        return row
    rec = _columns(out / "autopilot.csv", ("t", "tau_r", "r"))
    tru = _columns(out / "truth.csv", ("t", "tau_r", "r"))
    if vehicle.endswith("guided"):  # the boat's own loops make the servo outputs: no command to match them to
        row["cmd_servo_ms"] = None
    else:
        row["cmd_servo_ms"] = 1e3 * best_lag(rec["t"], rec["tau_r"], tru["t"], tru["tau_r"], +1.0)
    row["state_age_ms"] = 1e3 * best_lag(rec["t"], rec["r"], tru["t"], tru["r"], -1.0)
    row["nav_err_m"], row["heading_err_rad"] = nav_error(out)
    log = (out / "autopilot.log").read_text()
    m = re.search(r"telemetry: state at ([0-9.]+) Hz", log)
    row["telemetry_hz"] = float(m.group(1)) if m else None
    row["stale"] = log.count("failsafe: no vehicle state")
    row["arm_wait_s"] = arm_wait(out / "autopilot.tlog")
    return row


def _fmt(v: object, spec: str) -> str:
    return "-" if v is None else (format(v, spec) if isinstance(v, (int, float)) else str(v))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tools.bench.ardupilot", description=__doc__.split("\n\n")[0])
    p.add_argument("--ardupilot", metavar="ARDUROVER", default=os.environ.get("ARDUPILOT_SITL"),
                   help="the ardurover SITL binary (default: $ARDUPILOT_SITL)")
    p.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    args = p.parse_args(argv)
    cases = case_list(args.cases, CASES, "bench.ardupilot")
    if cases is None:
        return 2
    worlds: list[str | None] = [None]
    if args.ardupilot:
        worlds.append(args.ardupilot)
    else:
        print("bench.ardupilot: no ArduPilot binary ($ARDUPILOT_SITL or --ardupilot): personality rows only")
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-ardupilot-") as tmp:
        for binary in worlds:
            for case in cases:
                if binary is None and CASES[case][3]:  # ArduPilot's parameters: no personality row
                    continue
                rows.append(run_case(case, binary, Path(tmp) / f"{case}-{'ap' if binary else 'pers'}"))
    print(f"\n{os.cpu_count()} CPUs; real time (personality x5, ArduPilot x2); metrics from the physics' truth")
    print("| case | world | exit | t_conv_ye [s] | rms_ye [m] | chatter_tau_r [N m] | rms d_err u/v/r | "
          "cmd->servo [ms] | state age [ms] | nav err [m] | heading bias [rad] | telemetry [Hz] | stale | "
          "arm wait [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        d_err = "/".join(_fmt(r.get(k), ".3g") for k in ("rms_d_err_u", "rms_d_err_v", "rms_d_err_r"))
        print(f"| {r['case']} | {r['world']} | {r['exit']} | {_fmt(r.get('t_conv_ye'), '.1f')} | "
              f"{_fmt(r.get('rms_ye'), '.3g')} | {_fmt(r.get('chatter_tau_r'), '.3g')} | {d_err} | "
              f"{_fmt(r.get('cmd_servo_ms'), '.1f')} | {_fmt(r.get('state_age_ms'), '.1f')} | "
              f"{_fmt(r.get('nav_err_m'), '.3g')} | {_fmt(r.get('heading_err_rad'), '.2g')} | "
              f"{_fmt(r.get('telemetry_hz'), '.1f')} | {_fmt(r.get('stale'), 'd')} | "
              f"{_fmt(r.get('arm_wait_s'), '.2f')} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
