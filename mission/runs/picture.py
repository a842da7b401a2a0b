"""A plain picture of a run, in its folder (run.png): the track over the path, north up, and y_e, u and tau_r
over the run. matplotlib, off screen: no display, GPU or Vulkan driver needed (tools.render's Rerun picture
needs one), about a second."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from mission.schema import Mission


def _columns(path: Path, names: tuple[str, ...]) -> dict[str, np.ndarray] | None:
    """The named columns of a record (autopilot.csv, truth.csv) as arrays, or None without it or its rows."""
    try:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError:
        return None
    if not rows or any(n not in rows[0] for n in names):
        return None
    return {n: np.array([float(r[n]) if r[n] not in ("", None) else np.nan for r in rows]) for n in names}


def run_picture(folder: Path, mission: Mission, png: Path | None = None) -> Path | None:
    """run.png in folder (or png): the path (grey), the track the autopilot measured (blue) and, where the
    vehicle's truth.csv is there, the true one (black, thin); beside it y_e [m], u [m/s] against u_d, and
    tau_r [N m] with its limits, over vehicle time. None where the folder has no record to draw."""
    rec = _columns(folder / "autopilot.csv", ("t", "x", "y", "y_e", "u", "tau_r"))
    if rec is None:
        return None
    truth = _columns(folder / "truth.csv", ("x", "y"))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = mission.path.path
    lo, hi = mission.theta_start(), mission.theta_end()
    pts = np.array([path.point(float(t)) for t in np.linspace(lo, hi, 3000)])
    fig = plt.figure(figsize=(13, 7), dpi=90)
    try:
        grid = fig.add_gridspec(3, 2, width_ratios=(1.1, 1.0))
        ax = fig.add_subplot(grid[:, 0])
        ax.plot(pts[:, 1], pts[:, 0], color="0.6", lw=2.0, label="path")
        if truth is not None:
            ax.plot(truth["y"], truth["x"], color="k", lw=0.6, label="true track")
        ax.plot(rec["y"], rec["x"], color="tab:blue", lw=1.0, label="track (measured)")
        ax.plot(rec["y"][:1], rec["x"][:1], "o", color="tab:blue", ms=6, label="start")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, color="0.9")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.set_title(f"{mission.name}: {folder.name}")
        ax.legend(loc="best", framealpha=0.9, fontsize=8)
        v = mission.vessel
        for i, (key, label, lim) in enumerate((("y_e", "y_e [m]", None), ("u", "u [m/s]", None),
                                                ("tau_r", "tau_r [N m]", v.tau_r_max))):
            a = fig.add_subplot(grid[i, 1])
            a.plot(rec["t"], rec[key], color="tab:blue", lw=0.8)
            if key == "u":
                a.axhline(mission.u_d, color="tab:green", lw=0.8, ls="--", label="u_d")
                a.legend(loc="best", fontsize=8)
            if lim is not None:
                for s in (-1.0, 1.0):
                    a.axhline(s * lim, color="tab:red", lw=0.6, ls=":")
            a.set_ylabel(label)
            a.grid(True, color="0.9")
            if i == 2:
                a.set_xlabel("vehicle time [s]")
        fig.tight_layout()
        out = png or folder / "run.png"
        fig.savefig(out)
        return out
    finally:
        plt.close(fig)
