"""Closed-loop metrics, with the definitions of docs/design.md §7 so runs compare.

For a run of duration T (SI units; ``None`` where something never converged):

- t_conv_ye: the earliest time after which |y_e| < 0.1 m until the end,
  counted from the run's first sample.
- rms_xe, rms_ye, rms_heading (wrap(psi - psi_d)): RMS over the last half.
- peak_tau_u, peak_tau_r: max |.| over the whole run.
- chatter_tau_r: RMS over the last half of tau_r minus its centred 0.2 s
  moving average (samples within 0.1 s of the end, where the window does
  not fit, are left out).
- rms_d_err_u/v/r: RMS of d - d_hat over the last half.
- t_conv_d: the earliest time after which |d - d_hat| < 0.1 N (N m) on all
  three axes until the end.
- rms_ye_measured: rms_ye of what the autopilot believed (its measured
  y_e); equal to rms_ye where the sensors are ideal. x_e, y_e and the
  heading above are the truth: the true position at the measurement's
  sample time, against the path point at the controller's theta.
- sat_frac: the fraction of last-half ticks with a command at its limit
  (|tau_u| = tau_u_max or |tau_r| = tau_r_max).
- limit_cycles, limit_cycle_s: the limit cycles at the steering limit over
  the whole run, and the seconds spent in them (mission/analysis/oscillation.py, the
  autopilot's own detector, run on the record): of tau_r at its moment
  limit, or of the steering command given (``steering``: for a GUIDED run,
  the yaw-rate target over its bound, which its guard watches too).

For a GUIDED run (ArduPilot closes the speed and yaw-rate loops) the laws'
tau_u and tau_r are not what the boat gets: the pair's metrics give the
moments the physics applied (its truth) to peak_tau_*, chatter_tau_r and
sat_frac instead (tools/run.py, pair_metrics).
- sim_time [s], wall_time [s], steps.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from mission.analysis import oscillation

if TYPE_CHECKING:
    from mission.schema import Mission

METRIC_KEYS = (
    "t_conv_ye", "rms_xe", "rms_ye", "rms_heading", "peak_tau_u", "peak_tau_r", "chatter_tau_r",
    "rms_d_err_u", "rms_d_err_v", "rms_d_err_r", "t_conv_d", "sim_time", "wall_time", "steps",
    "rms_ye_measured", "sat_frac", "limit_cycles", "limit_cycle_s",
)
YE_BAND_M = 0.1
D_BAND = 0.1
CHATTER_WINDOW_S = 0.2


def _t_conv(t: np.ndarray, inside: np.ndarray) -> float | None:
    """Earliest time after which ``inside`` holds until the end, counted from the run's first sample (a boat's
    clock may start long before the run: ArduPilot counts from boot); None if it ends outside."""
    if len(inside) == 0 or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    if len(outside) == 0:
        return 0.0
    last = outside[-1]
    return float(t[last + 1] - t[0])


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def centred_moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over n (odd) samples; edges use what is there."""
    if n <= 1:
        return x.astype(float)
    c = np.cumsum(np.concatenate([[0.0], x]))
    half = n // 2
    idx = np.arange(len(x))
    lo = np.clip(idx - half, 0, len(x))
    hi = np.clip(idx + half + 1, 0, len(x))
    return (c[hi] - c[lo]) / (hi - lo)


def compute(
    t: ArrayLike,
    x_e: ArrayLike,
    y_e: ArrayLike,
    heading_err: ArrayLike,
    tau_u: ArrayLike,
    tau_r: ArrayLike,
    d: ArrayLike | None,
    d_hat: ArrayLike | None,
    wall_time: float,
    y_e_measured: ArrayLike | None = None,
    tau_max: tuple[float, float] | None = None,
    steering: ArrayLike | None = None,
) -> dict[str, float | int | None]:
    """Metrics of one run. x_e, y_e, heading_err: from the true state; y_e_measured: what the autopilot
    believed (default: y_e); d and d_hat are (n, 3) arrays (or None without truth); tau_max: the actuator
    limits (tau_u_max, tau_r_max) for sat_frac (None: not computed); steering: the steering command over its
    limit, for the limit-cycle scan (default: tau_r / tau_r_max)."""
    ta = np.asarray(t, dtype=float)
    n = len(ta)
    if n < 2:
        raise ValueError(f"a run needs at least 2 samples for metrics, got {n}")
    T = ta[-1]
    half = ta >= ta[0] + 0.5 * (T - ta[0])
    xe, ye, he = (np.asarray(a, dtype=float) for a in (x_e, y_e, heading_err))
    tu, tr = np.asarray(tau_u, dtype=float), np.asarray(tau_r, dtype=float)
    steps = np.diff(ta)
    steps = steps[steps > 0.0]  # (a real-time loop steers on a state twice when no new one came: the same t)
    h = float(np.median(steps)) if len(steps) else CHATTER_WINDOW_S
    win = max(1, round(CHATTER_WINDOW_S / h))
    if win % 2 == 0:
        win += 1
    chatter = tr - centred_moving_average(tr, win)
    # only where the whole centred window fits: a cut window at the ends sees the slope
    full = np.zeros(n, dtype=bool)
    full[win // 2 : n - win // 2] = True
    out: dict[str, float | int | None] = {
        "t_conv_ye": _t_conv(ta, np.abs(ye) < YE_BAND_M),
        "rms_xe": _rms(xe[half]),
        "rms_ye": _rms(ye[half]),
        "rms_heading": _rms(he[half]),
        "peak_tau_u": float(np.max(np.abs(tu))),
        "peak_tau_r": float(np.max(np.abs(tr))),
        "chatter_tau_r": _rms(chatter[half & full]),
        "rms_ye_measured": _rms(np.asarray(y_e_measured, dtype=float)[half]) if y_e_measured is not None
        else _rms(ye[half]),
        "sat_frac": (float(np.mean((np.abs(tu[half]) >= tau_max[0] * (1 - 1e-6))
                                   | (np.abs(tr[half]) >= tau_max[1] * (1 - 1e-6))))
                     if tau_max is not None else None),
    }
    if steering is not None or (tau_max is not None and tau_max[1] > 0.0):
        q = np.asarray(steering, dtype=float) if steering is not None else tr / tau_max[1]  # type: ignore[index]
        episodes, seconds, _ = oscillation.scan(ta, q)
        out["limit_cycles"], out["limit_cycle_s"] = episodes, seconds
    else:
        out["limit_cycles"] = out["limit_cycle_s"] = None
    if d is not None and d_hat is not None:
        err = np.asarray(d, dtype=float) - np.asarray(d_hat, dtype=float)
        out["rms_d_err_u"] = _rms(err[half, 0])
        out["rms_d_err_v"] = _rms(err[half, 1])
        out["rms_d_err_r"] = _rms(err[half, 2])
        out["t_conv_d"] = _t_conv(ta, np.all(np.abs(err) < D_BAND, axis=1))
    else:
        for key in ("rms_d_err_u", "rms_d_err_v", "rms_d_err_r", "t_conv_d"):
            out[key] = None
    out["sim_time"] = float(T - ta[0] + h)
    out["wall_time"] = float(wall_time)
    out["steps"] = int(n)
    return {key: out[key] for key in METRIC_KEYS}


UNITS = {
    "t_conv_ye": "s", "rms_xe": "m", "rms_ye": "m", "rms_heading": "rad", "peak_tau_u": "N",
    "peak_tau_r": "N m", "chatter_tau_r": "N m", "rms_d_err_u": "N", "rms_d_err_v": "N",
    "rms_d_err_r": "N m", "t_conv_d": "s", "sim_time": "s", "wall_time": "s", "steps": "ticks",
    "rms_ye_measured": "m", "sat_frac": "", "limit_cycles": "", "limit_cycle_s": "s",
    "period_p50": "ms", "period_p99": "ms", "period_max": "ms", "overruns": "ticks",
}
SHOWN_IN_MS = ("period_p50", "period_p99", "period_max")  # stored in s, like every other time


def value_text(key: str, value: float | int | str | None) -> str:
    """A metric's value as the terminal shows it: 4 significant digits, "never" for a convergence that did not
    come, "n/a" for none."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "never" if key.startswith("t_conv") else "n/a"
    if isinstance(value, str):
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        return f"{value:,}"
    if key in SHOWN_IN_MS:
        return f"{value * 1e3:.3f}"
    return f"{value:.4g}"


def format_table(metrics: dict[str, float | int | str | None], title: str = "") -> str:
    """A two-column table for the terminal, every value with its unit; ``ended_by`` and ``loop`` (text) last."""
    lines = [title] if title else []
    for key, value in metrics.items():
        if key in ("ended_by", "loop"):
            continue
        text = value_text(key, value)
        unit = UNITS.get(key, "") if text not in ("never", "n/a") else ""  # "never", not "never s"
        lines.append(f"  {key:<14} {text:>14} {unit}".rstrip())
    if metrics.get("ended_by"):
        lines.append(f"  ended by: {metrics['ended_by']}")
    if metrics.get("loop"):
        lines.append(f"  loop: {metrics['loop']}")
    return "\n".join(lines)


def json_safe(value: object) -> object:
    """value with every non-finite float as None: JSON has no NaN (json.dumps would write NaN)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def to_json(metrics: dict[str, object]) -> str:
    """The metrics as strict JSON (null for what never converged or was never measured)."""
    return json.dumps(json_safe(metrics), indent=2, allow_nan=False) + "\n"


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if len(rows) < 2:
        raise ValueError(f"{path}: no data rows (the run ended before its first step)")
    return rows[0], np.array(rows[1:], dtype=float)


def with_loop_stats(out: dict, stats: dict | None) -> dict:
    """out with the autopilot's loop statistics (real time only: in lockstep the period is the pair's) and its
    limit-cycle guard's alarms (guard_alarms, safe_gains_at: when the run went over to the safe gains)."""
    if stats is not None and not stats.get("lockstep", True):
        for key in ("period_p50", "period_p99", "period_max", "overruns"):
            out[key] = stats.get(key)
    if stats is not None and "guard_alarms" in stats:
        out["guard_alarms"], out["safe_gains_at"] = stats["guard_alarms"], stats.get("safe_gains_at")
    return out


def record_metrics(record: Path, stats: dict | None, mission: Mission) -> dict[str, float | int | None]:
    """Metrics of a run with no truth (ArduPilot's own physics, a real boat): of the state the boat reported, as
    the autopilot recorded it. The disturbance is unknown: the observer-error metrics are None."""
    rh, rec = read_csv(record)
    r = {name: rec[:, i] for i, name in enumerate(rh)}
    heading_err = (r["psi"] - r["psi_d"] + math.pi) % (2 * math.pi) - math.pi
    d_hat = np.column_stack([r["d_hat_u"], r["d_hat_v"], r["d_hat_r"]])
    wall = float(r["wall"][-1] - r["wall"][0]) if len(r["wall"]) > 1 else 0.0
    out = compute(r["t"], r["x_e"], r["y_e"], heading_err, r["tau_u"], r["tau_r"], d_hat, d_hat, wall,
                  y_e_measured=r["y_e"], tau_max=(mission.vessel.tau_u_max, mission.vessel.tau_r_max))
    for key in ("rms_d_err_u", "rms_d_err_v", "rms_d_err_r", "t_conv_d"):
        out[key] = None
    return with_loop_stats(out, stats)
