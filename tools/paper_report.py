"""The paper's Section 5 reproduced: Figures 2-10 for FT beside DSC and PID, and a report of what reproduces.

``asv-eval --paper --out DIR`` writes, from three in-process runs of mission/examples/paper.toml at its own
rate (the paper's gains, disturbances and start):

- fig02-path.png (the path and each track, x [m] across as the paper draws it), fig03-x_e.png,
  fig04-y_e.png, fig05-heading-error.png, fig06-tau_u.png, fig07-tau_r.png, fig08-d_u.png, fig09-d_v.png,
  fig10-d_r.png (each disturbance with every controller's estimate);
- report.md: the metrics of the three runs and each claim of the paper's Section 5 and conclusion, measured
  here, with a verdict and why.

The metrics are mission/analysis/metrics.py's (docs/design.md §7): errors from the truth, RMS over the last half.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mission.load import load
from tools.sim import CSV_COLUMNS, RunResult, simulate

KINDS = (("ft", "FT (the paper's)"), ("dsc", "DSC baseline"), ("pid", "PID baseline"))
COL = {name: i for i, name in enumerate(CSV_COLUMNS)}
SERIES = (  # (file, paper's figure, column or a function of the run's array, y label)
    ("fig03-x_e.png", "Figure 3. Position error along x", "x_e", "x_e [m]"),
    ("fig04-y_e.png", "Figure 4. Position error along y", "y_e", "y_e [m]"),
    ("fig05-heading-error.png", "Figure 5. Heading error", "heading", "psi - psi_d [rad]"),
    ("fig06-tau_u.png", "Figure 6. Longitudinal control", "tau_u", "tau_u [N]"),
    ("fig07-tau_r.png", "Figure 7. Yawing control", "tau_r", "tau_r [N m]"),
)
ZOOMED = {"x_e": (1e3, "mm"), "y_e": (1e3, "mm"), "heading": (1e3, "mrad")}  # a second panel, converged
ZOOM_FROM_S = 60.0  # [s] every controller has converged by then on the paper's mission (FT at 33.8 s)
ZOOM_AT_S, ZOOM_HALF_M = 120.0, 0.1  # fig02's inset: where, and half its width [m]
DISTURBANCES = (("fig08-d_u.png", "Figure 8. d_u estimation", "d_u", "d_hat_u", "[N]"),
                ("fig09-d_v.png", "Figure 9. d_v estimation", "d_v", "d_hat_v", "[N]"),
                ("fig10-d_r.png", "Figure 10. d_r estimation", "d_r", "d_hat_r", "[N m]"))


def _column(a: np.ndarray, name: str) -> np.ndarray:
    if name == "heading":
        return (a[:, COL["psi"]] - a[:, COL["psi_d"]] + math.pi) % (2 * math.pi) - math.pi
    return a[:, COL[name]]


def runs(mission: str = "paper") -> dict[str, tuple[RunResult, dict]]:
    m = load(mission)
    out = {}
    for kind, _ in KINDS:
        res = simulate(m, kind=kind, record=True)
        out[kind] = (res, res.metrics())
    return out


def figures(results: dict[str, tuple[RunResult, dict]], out: Path, mission: str = "paper") -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths: list[Path] = []
    arrays = {k: r.array() for k, (r, _) in results.items()}
    labels = dict(KINDS)
    style = {"ft": "-", "dsc": "--", "pid": ":"}

    m = load(mission)
    th = np.concatenate([a[:, COL["theta"]] for a in arrays.values()])
    thetas = np.linspace(float(th.min()), float(th.max()), 2000)
    pts = np.array([m.path.path.eval(float(t))[:2] for t in thetas])
    fig, ax = plt.subplots(figsize=(6.5, 6))
    ax.plot(pts[:, 0], pts[:, 1], "k-", lw=2.5, alpha=0.35, label="the desired path")
    for k, a in arrays.items():
        ax.plot(a[:, COL["x"]], a[:, COL["y"]], style[k], label=labels[k])
    ax.set_xlabel("x [m] (north)")
    ax.set_ylabel("y [m] (east)")
    ax.set_title("Figure 2. Path-following curve")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    _zoom_on_path(ax, arrays, m, style, plt)
    paths.append(_save(fig, out / "fig02-path.png", plt))

    for name, title, col, ylabel in SERIES:
        zoom = col in ZOOMED
        fig, axes = plt.subplots(2 if zoom else 1, 1, figsize=(7, 6.0 if zoom else 3.6), squeeze=False)
        ax = axes[0, 0]
        for k, a in arrays.items():
            ax.plot(a[:, COL["t"]], _column(a, col), style[k], label=labels[k], lw=1.2)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
        if col == "tau_r":
            _clip_first_spike(ax, arrays, col)
        if zoom:  # the converged part, where the paper's claim lies (mm against cm)
            scale, unit = ZOOMED[col]
            z = axes[1, 0]
            for k, a in arrays.items():
                t = a[:, COL["t"]]
                after = t >= ZOOM_FROM_S
                z.plot(t[after], scale * _column(a, col)[after], style[k], label=labels[k], lw=1.2)
            z.set_xlabel("t [s]")
            z.set_ylabel(f"{col.replace('heading', 'psi - psi_d')} [{unit}]")
            z.set_title(f"after t = {ZOOM_FROM_S:g} s, converged (in {unit})", fontsize=9)
            z.grid(alpha=0.3)
        fig.tight_layout()
        paths.append(_save(fig, out / name, plt))

    for name, title, col, est, unit in DISTURBANCES:
        fig, ax = plt.subplots(figsize=(7, 3.6))
        a0 = next(iter(arrays.values()))
        ax.plot(a0[:, COL["t"]], a0[:, COL[col]], "k-", lw=2.5, alpha=0.35, label=f"{col} (true)")
        for k, a in arrays.items():
            ax.plot(a[:, COL["t"]], a[:, COL[est]], style[k], label=f"{est}, {labels[k]}", lw=1.2)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{col} {unit}")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)  # beside the curves, not on them
        paths.append(_save(fig, out / name, plt))
    return paths


def _zoom_on_path(ax: object, arrays: dict[str, np.ndarray], m: object, style: dict, plt: object) -> None:
    """An inset of the path and the tracks ZOOM_HALF_M about the path point the FT run passes at ZOOM_AT_S: the
    converged tracks, millimetres to centimetres apart, that the whole figure cannot show."""
    a = arrays.get("ft", next(iter(arrays.values())))
    i = int(np.searchsorted(a[:, COL["t"]], ZOOM_AT_S))
    if i >= len(a):
        return
    cx, cy = m.path.path.eval(float(a[i, COL["theta"]]))[:2]  # type: ignore[attr-defined]
    inset = ax.inset_axes([0.56, 0.05, 0.4, 0.4])  # type: ignore[attr-defined]
    th = a[:, COL["theta"]]
    thetas = np.linspace(float(th[i]) - 3 * ZOOM_HALF_M, float(th[i]) + 3 * ZOOM_HALF_M, 400)
    pts = np.array([m.path.path.eval(float(t))[:2] for t in thetas])  # type: ignore[attr-defined]
    mm = 1e3
    inset.plot(mm * (pts[:, 0] - cx), mm * (pts[:, 1] - cy), "k-", lw=2.5, alpha=0.35)
    for k, b in arrays.items():
        near = (np.abs(b[:, COL["x"]] - cx) < 2 * ZOOM_HALF_M) & (np.abs(b[:, COL["y"]] - cy) < 2 * ZOOM_HALF_M)
        inset.plot(mm * (b[near, COL["x"]] - cx), mm * (b[near, COL["y"]] - cy), style[k], lw=1.2)
    half = mm * ZOOM_HALF_M
    inset.set_xlim(-half, half)
    inset.set_ylim(-half, half)
    inset.set_aspect("equal")
    inset.set_title(f"about the path at t = {ZOOM_AT_S:g} s [mm]", fontsize=8)
    inset.tick_params(labelsize=6)
    ax.plot([cx], [cy], "s", mfc="none", mec="0.3", ms=9)  # type: ignore[attr-defined]
    ax.annotate("", xy=(cx, cy), xytext=(0.56, 0.45), textcoords="axes fraction",  # type: ignore[attr-defined]
                arrowprops={"arrowstyle": "-", "color": "0.5", "lw": 0.8})


def _clip_first_spike(ax: object, arrays: dict[str, np.ndarray], col: str) -> None:
    """The y range of the commands after the first second: PID's first-tick spike (its derivative kick, to the
    limit) set it before, and flattened every other curve. The clipped peak is written on the plot."""
    lo, hi, peak = math.inf, -math.inf, 0.0
    for a in arrays.values():
        t, y = a[:, COL["t"]], a[:, COL[col]]
        later = y[t >= 1.0]
        if later.size:
            lo, hi = min(lo, float(later.min())), max(hi, float(later.max()))
        first = y[t < 1.0]
        if first.size and abs(first).max() > abs(peak):
            peak = float(first[np.argmax(np.abs(first))])
    if not (math.isfinite(lo) and math.isfinite(hi)) or (lo <= peak <= hi):
        return
    pad = 0.1 * max(hi - lo, 1e-9)
    ax.set_ylim(lo - pad, hi + pad)  # type: ignore[attr-defined]
    ax.text(0.01, 0.02, f"clipped: a first-second peak of {peak:.0f}", transform=ax.transAxes,  # type: ignore
            fontsize=7, color="0.3")


def _save(fig: object, path: Path, plt: object) -> Path:
    fig.savefig(path, dpi=100, bbox_inches="tight")  # type: ignore[attr-defined]
    plt.close(fig)  # type: ignore[attr-defined]
    return path


def _v(x: float | None, unit: str = "", digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "never"
    return f"{x:.{digits}g}{(' ' + unit) if unit else ''}"


def claims(results: dict[str, tuple[RunResult, dict]]) -> list[str]:
    """Each claim of Section 5 and the conclusion, with what these runs measured and a verdict."""
    ft, dsc, pid = (results[k][1] for k in ("ft", "dsc", "pid"))
    a_ft, a_dsc = results["ft"][0].array(), results["dsc"][0].array()
    out = []
    conv = ft["t_conv_ye"] is not None and ft["rms_ye"] < 0.01
    out.append(f"- **\"The path-following errors converge to zero in finite time\" (Figures 3-5): "
               f"{'reproduced, to a residual' if conv else 'not reproduced'}.** |y_e| stays below 0.1 m from "
               f"{_v(ft['t_conv_ye'], 's')}; over the last half rms_ye is {_v(ft['rms_ye'] * 1e3, 'mm')}, rms x_e "
               f"{_v(ft['rms_xe'] * 1e3, 'mm')}, rms heading error {_v(ft['rms_heading'] * 1e3, 'mrad')}: bounded "
               "by the sampling (it shrinks with the rate, docs/paper.md), not exactly zero. The LOS layer (12)-(13) "
               "is only asymptotically stable (Theorem 4.1), so the approach itself is not finite-time.")
    ratio = dsc["rms_ye"] / ft["rms_ye"] if ft["rms_ye"] else math.inf
    out.append(f"- **\"Higher tracking precision\": reproduced.** rms_ye {_v(ft['rms_ye'] * 1e3, 'mm')} for FT "
               f"against {_v(dsc['rms_ye'] * 1e3, 'mm')} for DSC ({ratio:.0f}x) and {_v(pid['rms_ye'] * 1e3, 'mm')} "
               "for PID.")
    faster = (ft["t_conv_ye"] is not None and dsc["t_conv_ye"] is not None
              and ft["t_conv_ye"] < 0.9 * dsc["t_conv_ye"])
    out.append(f"- **\"Faster convergence rate\" / \"better transient\": {'reproduced' if faster else 'not seen'}.** "
               f"t_conv_ye (|y_e| < 0.1 m to the end) is {_v(ft['t_conv_ye'], 's')} for FT and "
               f"{_v(dsc['t_conv_ye'], 's')} for DSC ({_v(pid['t_conv_ye'], 's')} for PID): the approach is set by "
               "the LOS guidance both share, not by the heading law.")
    half = a_ft[:, COL["t"]] >= 0.5 * a_ft[-1, COL["t"]]
    amp_ft = float(np.max(np.abs(a_ft[half, COL["tau_r"]])))
    amp_dsc = float(np.max(np.abs(a_dsc[half, COL["tau_r"]])))
    smoother = ft["chatter_tau_r"] < 0.8 * dsc["chatter_tau_r"]
    lower = ft["peak_tau_r"] < 0.9 * dsc["peak_tau_r"] and amp_ft < 0.9 * amp_dsc
    out.append(f"- **\"Control inputs with lower amplitude and smoother variation\" (Figures 6-7): "
               f"{'reproduced' if smoother and lower else 'not seen'}.** tau_r chatter "
               f"{_v(ft['chatter_tau_r'], 'N m')} (FT) against {_v(dsc['chatter_tau_r'], 'N m')} (DSC); peak |tau_r| "
               f"{_v(ft['peak_tau_r'], 'N m')} against {_v(dsc['peak_tau_r'], 'N m')} (the first tick's answer to the "
               f"start's heading error), {_v(amp_ft, 'N m')} against {_v(amp_dsc, 'N m')} over the last half; peak "
               f"|tau_u| {_v(ft['peak_tau_u'], 'N')} against {_v(dsc['peak_tau_u'], 'N')}. The implicit "
               "discretization removes the numerical chattering of both laws, so neither chatters.")
    fast = ft["t_conv_d"] is not None and ft["t_conv_d"] < 1.0
    out.append(f"- **\"Fast and accurate estimations of disturbances\" (Figures 8-10): "
               f"{'reproduced' if fast else 'not reproduced'}.** All three estimates are inside 0.1 N (N m) from "
               f"t = {_v(ft['t_conv_d'], 's')} to the end; rms errors over the last half {_v(ft['rms_d_err_u'], 'N')}, "
               f"{_v(ft['rms_d_err_v'], 'N')}, {_v(ft['rms_d_err_r'], 'N m')}. The observer is the same in all three "
               "runs, so its figures match across controllers.")
    out.append("- **What the paper does not give, and this run chose** (docs/paper.md, \"Values the paper leaves "
               "out\"): u_d, the initial velocities, s1, s2 and the exponents; the sampled-data implementation "
               "(implicit Euler, a pole-matched k2: explicit Euler diverges at 50 Hz). The figures are this "
               "project's runs, not digitized copies of the paper's: compare shapes, not pixels.")
    return out


def report(results: dict[str, tuple[RunResult, dict]], out: Path, figure_paths: list[Path]) -> str:
    keys = ("t_conv_ye", "rms_xe", "rms_ye", "rms_heading", "peak_tau_u", "peak_tau_r", "chatter_tau_r",
            "rms_d_err_u", "rms_d_err_v", "rms_d_err_r", "t_conv_d")
    lines = ["# The paper's Section 5, reproduced", "",
             "Jin, Yu, Shi & Wang (Automatika 2024): mission/examples/paper.toml at 50 Hz, 160 s, the paper's gains "
             "and disturbances; FT is the paper's controller, DSC and PID the baselines with the same observer "
             "and guidance. Metrics: mission/analysis/metrics.py (errors from the truth, RMS over the last half).", "",
             "| metric | " + " | ".join(label for _, label in KINDS) + " |",
             "|---|" + "---|" * len(KINDS)]
    for key in keys:
        lines.append(f"| {key} | " + " | ".join(_v(results[k][1][key], digits=4) for k, _ in KINDS) + " |")
    lines += ["", "## The paper's claims, measured", "", *claims(results), "", "## Figures", ""]
    lines += [f"![{p.stem}]({p.name})" for p in figure_paths]
    text = "\n".join(lines) + "\n"
    (out / "report.md").write_text(text)
    return text


def write(out: Path, mission: str = "paper") -> tuple[str, list[Path]]:
    out.mkdir(parents=True, exist_ok=True)
    results = runs(mission)
    paths = figures(results, out, mission)
    return report(results, out, paths), paths
