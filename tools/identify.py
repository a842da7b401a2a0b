"""System identification of the paper's 3-DOF hull, eq. (2), from logged maneuvers.

    m11 u_dot = m22 v r - d11 u + tau_u + b_u
    m22 v_dot = -m11 u r - d22 v + b_v
    m33 r_dot = (m11 - m22) u v - d33 r + tau_r + b_r

b_u, b_v, b_r are constant biases (a steady current or wind, a thrust offset): fitted, and reported, so that
they are not taken for damping. As in Fossen's handbook (ch. 14), in stages:

1. Equation error, for a start: u_dot, v_dot, r_dot from the logged speeds by a Savitzky-Golay filter, and
   each equation of (2) solved by linear least squares (surge, then sway with that m11, then yaw).
2. Output error: (2) integrated with the logged commands held between samples, and theta fitted by
   scipy.optimize.least_squares (Levenberg-Marquardt) so that it reproduces the logged u, v, r, first over
   2 s pieces started from the smoothed logged states, then over 5 s pieces whose first states are fitted
   too. The paper's hull is directionally unstable (the Munk moment): over longer pieces a start 10 % off
   ends far from the log and the fit gets lost. The standard errors come from the Jacobian at the optimum,
   sigma^2 (J^T J)^-1.

A parameter whose standard error is over ``POOR`` of its value is reported as poorly identified: the
maneuvers did not excite it (m22 and d22 need sway, which only turning gives an underactuated hull).

numpy and scipy; no I/O but :func:`load_record` and the command, :func:`main` (asv-identify).
"""

from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

NAMES = ("m11", "m22", "m33", "d11", "d22", "d33", "b_u", "b_v", "b_r")
UNITS = ("kg", "kg", "kg m^2", "kg/s", "kg/s", "kg m^2/s", "N", "N", "N m")
POOR = 0.1  # a standard error over this fraction of the value: poorly identified
MIN_SAMPLES = 200
SHORT_SEGMENT_S = 2.0  # [s] the first output-error pass's segments
MAX_EVALUATIONS = 200  # output-error iterations: from a start 25 % off, 30 stopped far from the optimum (measured)


class IdentifyError(ValueError):
    """A log that cannot be fitted; the message says what is missing."""


@dataclass(frozen=True)
class Record:
    """Samples of one run, on the vehicle's clock: t [s], u, v [m/s], r [rad/s], tau_u [N], tau_r [N m]
    (the command in force from each sample to the next)."""

    t: np.ndarray
    u: np.ndarray
    v: np.ndarray
    r: np.ndarray
    tau_u: np.ndarray
    tau_r: np.ndarray
    source: str = ""

    def slice(self, start: int, stop: int) -> Record:
        return Record(self.t[start:stop], self.u[start:stop], self.v[start:stop], self.r[start:stop],
                      self.tau_u[start:stop], self.tau_r[start:stop], self.source)


@dataclass(frozen=True)
class Fit:
    theta: np.ndarray  # NAMES
    stderr: np.ndarray  # NAMES, [same units]
    nrmse: dict[str, float]  # per state (u, v, r) on the fitted data
    cost: float = 0.0  # the output error's sum of squared (scaled) residuals

    def poor(self) -> list[str]:
        """The mass and damping terms not identified (standard error over POOR of the value)."""
        return [n for n, th, se in zip(NAMES[:6], self.theta[:6], self.stderr[:6], strict=True)
                if not (np.isfinite(se) and se <= POOR * abs(th))]


def load_record(path: Path) -> Record:
    """The autopilot's record (autopilot.csv of a run folder, or the folder itself)."""
    if path.is_dir():
        path = path / "autopilot.csv"
    try:
        with path.open() as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise IdentifyError(f"{path}: cannot read the record ({exc.strerror or exc})") from None
    need = ("time_usec", "u", "v", "r", "tau_u", "tau_r")
    if not rows or any(k not in rows[0] for k in need):
        have = ", ".join(rows[0]) if rows else "no rows"
        raise IdentifyError(f"{path}: a record needs the columns {', '.join(need)} (has {have})")
    a = {k: np.array([float(r[k]) for r in rows]) for k in need}
    t = a["time_usec"] * 1e-6
    tau_u, tau_r = a["tau_u"], a["tau_r"]
    if "age" in rows[0]:  # the command made on the state stamped t acts from t + age: the one in force at each t
        acts = t + np.array([float(r["age"] or 0.0) for r in rows])
        k = np.clip(np.searchsorted(acts, t + 1e-9, side="right") - 1, 0, len(t) - 1)
        tau_u, tau_r = tau_u[k], tau_r[k]
    return Record(t, a["u"], a["v"], a["r"], tau_u, tau_r, str(path))


def _check(rec: Record) -> None:
    n = len(rec.t)
    if n < MIN_SAMPLES:
        raise IdentifyError(f"{rec.source or 'the log'}: {n} samples, at least {MIN_SAMPLES} are needed")
    if not np.all(np.diff(rec.t) > 0):
        raise IdentifyError(f"{rec.source or 'the log'}: its times do not increase")
    if np.ptp(rec.tau_r) < 1e-6 or np.ptp(rec.r) < 1e-4:
        raise IdentifyError(f"{rec.source or 'the log'}: no excitation in yaw (tau_r and r are constant): fly "
                            "maneuvers (zigzag, turning circle) before identifying")
    if np.ptp(rec.tau_u) < 1e-6 or np.ptp(rec.u) < 1e-3:
        raise IdentifyError(f"{rec.source or 'the log'}: no excitation in surge (tau_u and u are constant): fly "
                            "speed steps before identifying")


def equation_error(rec: Record, window_s: float = 2.0) -> np.ndarray:
    """theta from linear least squares, equation by equation: surge (m11, m22, d11, b_u), then sway with that
    m11 (m22, d22, b_v), then yaw (m33, d33, b_r, and m22 - m11 through the Munk term). (Solved together,
    each weighted by its spread, the sway equation, which has no input, pulled every mass toward 0.)"""
    h = float(np.median(np.diff(rec.t)))
    w = max(5, round(window_s / h) | 1)
    u_dot, v_dot, r_dot = (savgol_filter(x, w, 3, deriv=1, delta=h) for x in (rec.u, rec.v, rec.r))
    u, v, r = (savgol_filter(x, w, 3) for x in (rec.u, rec.v, rec.r))
    edge = min(len(u) // 4, w)  # the filter's ends are poor
    keep = slice(edge, len(u) - edge)
    one = np.ones_like(u)

    def solve(a: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.linalg.lstsq(a[keep], y[keep], rcond=None)[0]

    m11, _, d11, bu = solve(np.column_stack([u_dot, -v * r, u, -one]), rec.tau_u)  # m22 is weak here
    m22, d22, bv = solve(np.column_stack([v_dot, v, -one]), -m11 * u * r)
    m33, d33, br, _ = solve(np.column_stack([r_dot, r, -one, u * v]), rec.tau_r)
    return np.array([m11, m22, m33, d11, d22, d33, bu, bv, br])


@dataclass(frozen=True)
class _Batch:
    """Segments of equal length side by side: s0 (S, 3) first states, tau_u, tau_r, h (S, L - 1)."""

    s0: np.ndarray
    tau_u: np.ndarray
    tau_r: np.ndarray
    h: np.ndarray
    logged: np.ndarray  # (S, L, 3)

    @staticmethod
    def of(segs: list[Record], starts: list[tuple[float, float, float]] | None = None) -> _Batch:
        """starts: each segment's first state (default: its first sample)."""
        s0 = np.array(starts if starts is not None else [[seg.u[0], seg.v[0], seg.r[0]] for seg in segs])
        return _Batch(s0, np.array([seg.tau_u[:-1] for seg in segs]), np.array([seg.tau_r[:-1] for seg in segs]),
                      np.array([np.diff(seg.t) for seg in segs]),
                      np.array([np.column_stack([seg.u, seg.v, seg.r]) for seg in segs]))


def simulate_batch(thetas: np.ndarray, b: _Batch, s0: np.ndarray | None = None) -> np.ndarray:
    """(P, S, L, 3): u, v, r of (2) for P parameter sets on S segments at once (RK4, commands held), from the
    first states s0 (P, S, 3) (default: the batch's)."""
    th = thetas[:, None, :]
    m11, m22, m33, d11, d22, d33, bu, bv, br = (th[..., j] for j in range(9))
    n_s, n_l = b.tau_u.shape[0], b.tau_u.shape[1] + 1
    out = np.empty((len(thetas), n_s, n_l, 3))
    start = np.broadcast_to(b.s0, (len(thetas), n_s, 3)) if s0 is None else s0
    u, v, r = (start[..., j].copy() for j in range(3))
    out[:, :, 0] = np.stack([u, v, r], axis=-1)
    a_ = (m11 - m22) / m33

    def f(u: np.ndarray, v: np.ndarray, r: np.ndarray, tu: np.ndarray, tr: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return ((m22 * v * r - d11 * u + tu + bu) / m11, (-m11 * u * r - d22 * v + bv) / m22,
                a_ * u * v + (tr + br - d33 * r) / m33)

    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(n_l - 1):
            tu, tr, h = b.tau_u[:, k], b.tau_r[:, k], b.h[:, k]
            k1 = f(u, v, r, tu, tr)
            k2 = f(u + 0.5 * h * k1[0], v + 0.5 * h * k1[1], r + 0.5 * h * k1[2], tu, tr)
            k3 = f(u + 0.5 * h * k2[0], v + 0.5 * h * k2[1], r + 0.5 * h * k2[2], tu, tr)
            k4 = f(u + h * k3[0], v + h * k3[1], r + h * k3[2], tu, tr)
            u = u + h / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            v = v + h / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            r = r + h / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            out[:, :, k + 1, 0], out[:, :, k + 1, 1], out[:, :, k + 1, 2] = u, v, r
    return np.where(np.isfinite(out), np.clip(out, -1e3, 1e3), 1e3)


def nrmse(sim: np.ndarray, logged: np.ndarray) -> dict[str, float]:
    """Normalized rms error of the simulated u, v, r (N, 3) against the logged ones: rms error / range."""
    out = {}
    for j, name in enumerate(("u", "v", "r")):
        span = float(np.ptp(logged[:, j])) or 1.0
        out[name] = float(np.sqrt(np.mean((sim[:, j] - logged[:, j]) ** 2)) / span)
    return out


def _segments(rec: Record, segment_s: float) -> _Batch:
    """rec cut into pieces of segment_s [s] (equal sample counts; a shorter tail is left out), each started
    from the smoothed logged state: a noisy first sample would bias all that follows it."""
    h = float(np.median(np.diff(rec.t)))
    per = max(20, round(segment_s / h))
    w = min(len(rec.t) - (1 - len(rec.t) % 2), max(5, round(0.5 / h) | 1))
    smooth = [savgol_filter(x, w, 3) if w >= 5 else x for x in (rec.u, rec.v, rec.r)]
    firsts = list(range(0, len(rec.t) - per, per))
    if not firsts:
        raise IdentifyError(f"{rec.source or 'the log'}: shorter than one {segment_s:g} s segment")
    return _Batch.of([rec.slice(i, i + per + 1) for i in firsts],
                     [(smooth[0][i], smooth[1][i], smooth[2][i]) for i in firsts])


def predict(theta: np.ndarray, rec: Record, segment_s: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """The model's u, v, r over rec, restarted from the smoothed logged state every segment_s seconds, and the
    logged u, v, r at the same samples (a tail shorter than a segment is left out)."""
    b = _segments(rec, segment_s)
    return simulate_batch(theta[None, :], b)[0].reshape(-1, 3), b.logged.reshape(-1, 3)


def output_error(recs: list[Record], start: np.ndarray, segment_s: float = 20.0, fit_starts: bool = True) -> Fit:
    """theta fitting the simulated u, v, r to the logged ones. Each log is cut into segments of segment_s, each
    integrated from a first state of its own that is fitted too (a nuisance parameter: restarted from the
    noisy logged state instead, the fit's errors were 3-4 times its standard errors' claim, measured); so an
    unstable or drifting mode cannot run away, and the residuals are the sensor noise. All segments, and the
    Jacobian's perturbed parameter sets, are integrated at once (numpy)."""
    batches = [_segments(rec, segment_s) for rec in recs]
    logged = np.concatenate([b.logged.reshape(-1, 3) for b in batches])
    spans = np.ptp(logged, axis=0)
    spans = np.where(spans > 0, spans, 1.0)
    # masses and damping in units of their start; the biases in N and N m (scaled by a start near 0, a bias's
    # step was a millionth of a newton and the fit wandered off: measured)
    scale = np.concatenate([np.where(np.abs(start[:6]) > 1e-6, np.abs(start[:6]), 1.0), np.ones(len(start) - 6)])
    counts = [len(b.s0) for b in batches]
    n_th = len(start)
    # the column of each residual's segment's first state (u; v and r follow)
    first_col = np.concatenate([n_th + 3 * (sum(counts[:j]) + np.arange(len(b.s0)).repeat(b.logged.shape[1] * 3))
                                for j, b in enumerate(batches)])

    def split(ps: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        thetas = ps[:, :n_th] * scale
        if not fit_starts:  # from the smoothed logged states
            return thetas, [np.broadcast_to(b.s0, (len(ps), *b.s0.shape)) for b in batches]
        s0, at = [], n_th
        for n in counts:
            s0.append(ps[:, at:at + 3 * n].reshape(len(ps), n, 3) * spans)
            at += 3 * n
        return thetas, s0

    def sims(ps: np.ndarray) -> np.ndarray:  # (P, N * 3) scaled residuals for P parameter vectors
        thetas, s0 = split(ps)
        parts = [((simulate_batch(thetas, b, x0) - b.logged[None]) / spans).reshape(len(ps), -1)
                 for b, x0 in zip(batches, s0, strict=True)]
        res = np.concatenate(parts, axis=1)
        res[np.any(thetas[:, :6] <= 0, axis=1)] = 1e3
        return res

    def residuals(p: np.ndarray) -> np.ndarray:
        return sims(p[None, :])[0]

    def jacobian(p: np.ndarray) -> np.ndarray:
        """theta's columns one perturbation each; the first states' three (u, v, r of every segment at once:
        a segment's residuals depend on its own first state only)."""
        step = 1e-6 * np.maximum(1.0, np.abs(p))
        ps = [p]
        for j in range(n_th):
            q = p.copy()
            q[j] += step[j]
            ps.append(q)
        for c in range(3 if fit_starts else 0):
            q = p.copy()
            q[n_th + c::3] += step[n_th + c::3]
            ps.append(q)
        res = sims(np.array(ps))
        jac = np.zeros((res.shape[1], len(p)))
        jac[:, :n_th] = ((res[1:n_th + 1] - res[0]) / step[:n_th, None]).T
        if not fit_starts:
            return jac
        rows = np.arange(res.shape[1])
        for c in range(3):  # block-diagonal: each residual's column is its own segment's first-state column
            cols = first_col[rows] + c
            jac[rows, cols] = (res[n_th + 1 + c] - res[0]) / step[cols]
        return jac

    x0 = np.concatenate([start / scale, *[(b.s0 / spans).ravel() for b in batches if fit_starts]])
    # Levenberg-Marquardt: from an equation-error start 10 % off, the bounded trust-region method stepped
    # into a hull whose segments blew up and settled there (cost 1e3 against 1e-14; measured)
    sol = least_squares(residuals, x0, jac=jacobian, x_scale="jac", method="lm", max_nfev=MAX_EVALUATIONS)
    theta = sol.x[:n_th] * scale
    dof = max(1, len(sol.fun) - len(sol.x))
    sigma2 = float(sol.fun @ sol.fun) / dof
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * sigma2
        stderr = np.sqrt(np.clip(np.diag(cov)[:n_th], 0.0, None)) * np.abs(scale)
    except np.linalg.LinAlgError:
        stderr = np.full(n_th, np.inf)
    pred = [predict(theta, rec, segment_s) for rec in recs]
    return Fit(theta, stderr, nrmse(np.vstack([q for q, _ in pred]), np.vstack([lg for _, lg in pred])),
               float(sol.fun @ sol.fun))


def identify(recs: Record | list[Record], segment_s: float = 5.0, prior: np.ndarray | None = None) -> Fit:
    """Both stages on one or more records (:class:`IdentifyError` for a log that cannot be fitted). prior: a
    second start for the output error (the hull the mission was flown with: m11..d33, biases 0); the fit with
    the lower cost is kept (noisy derivatives bias equation error toward zero masses, and from there the
    output error can settle in a wrong minimum: measured on weakly excited logs)."""
    recs = [recs] if isinstance(recs, Record) else list(recs)
    for rec in recs:
        _check(rec)
    start = equation_error(recs[0]) if len(recs) == 1 else _stacked_start(recs)
    starts = []
    if np.all(start[:6] > 0) and np.all(np.isfinite(start)):
        starts.append(start)
    if prior is not None:
        starts.append(np.concatenate([np.asarray(prior[:6], float), np.zeros(3)]))
    if not starts:
        starts.append(np.concatenate([np.ones(6), np.zeros(3)]))
    # short segments first: this hull is directionally unstable (the Munk moment), and over 20 s a start 10 %
    # off already ends 1.7 m/s away, where the long fit got lost (measured); 2 s pieces cannot run away, and
    # their result starts the long fit that pins the slow surge dynamics (m11 / d11 = 36 s here)
    fits = [output_error(recs, output_error(recs, s0, SHORT_SEGMENT_S, fit_starts=False).theta, segment_s)
            for s0 in starts]
    return min(fits, key=lambda f: f.cost)


def _stacked_start(recs: list[Record]) -> np.ndarray:
    """The equation-error start over several records: their estimates' median."""
    return np.median(np.array([equation_error(rec) for rec in recs]), axis=0)


# ------------------------------------------------------------------ asv-identify


def vessel_toml(theta: np.ndarray, stderr: np.ndarray, poor: list[str], source: str, limits: tuple[float, float]
                ) -> str:
    """A [vessel] table to paste into a mission, each value with its standard error and the biases as notes."""
    lines = [f"# identified by asv-identify from {source}", "[vessel]"]
    for name, unit, th, se in zip(NAMES[:6], UNITS[:6], theta[:6], stderr[:6], strict=True):
        flag = "  POORLY IDENTIFIED: excite it more" if name in poor else ""
        lines.append(f"{name} = {th:.4g}".ljust(22) + f"# [{unit}] +- {se:.2g}{flag}")
    lines.append(f"tau_u_max = {limits[0]:g}".ljust(22) + "# [N] (from the mission)")
    lines.append(f"tau_r_max = {limits[1]:g}".ljust(22) + "# [N m] (from the mission)")
    lines.append("# constant biases over the logs (a current, wind or thrust offset; not part of [vessel]):")
    lines.append("# " + ", ".join(f"{n} {th:+.3g} {u}" for n, u, th in zip(NAMES[6:], UNITS[6:], theta[6:],
                                                                             strict=True)))
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="asv-identify",
        description="Fit the paper's 3-DOF hull (m11 m22 m33 d11 d22 d33, eq. (2)) to logged maneuvers, and write "
                    "a [vessel] table. Fly mission/examples/maneuvers.toml first (asv-run, or the autopilot "
                    "against the boat); then give its run folder.")
    p.add_argument("logs", nargs="+", type=Path, metavar="RUN_FOLDER_OR_CSV",
                   help="a run folder (its autopilot.csv) or an autopilot record (--record) of maneuvers")
    p.add_argument("-o", "--output", type=Path, metavar="VESSEL.toml", help="write the [vessel] table here")
    p.add_argument("--holdout", type=float, default=60.0, metavar="S",
                   help="the last S seconds of the last log are left out of the fit and predicted (default 60; "
                        "0: none)")
    p.add_argument("--mission", type=Path, metavar="MISSION.toml",
                   help="for the thrust limits written with the table, and the hull it was flown with as a "
                        "second start (default: the run folder's mission.toml)")
    return p


def main(argv: list[str] | None = None) -> int:
    from mission.load import MissionError, load

    args = build_parser().parse_args(argv)
    try:
        recs = [load_record(path) for path in args.logs]
        held: Record | None = None
        if args.holdout > 0:
            last = recs[-1]
            cut = int(np.searchsorted(last.t, last.t[-1] - args.holdout))
            if cut < MIN_SAMPLES:
                raise IdentifyError(f"{last.source}: --holdout {args.holdout:g} s leaves {cut} samples to fit "
                                    f"(at least {MIN_SAMPLES}); give a longer log or a shorter --holdout")
            recs[-1], held = last.slice(0, cut), last.slice(cut, len(last.t))
        mission_path = args.mission or (args.logs[0] / "mission.toml" if args.logs[0].is_dir() else None)
        limits, prior = (200.0, 150.0), None
        if mission_path is not None and (args.mission is not None or mission_path.exists()):
            v = load(mission_path).vessel
            limits, prior = (v.tau_u_max, v.tau_r_max), np.array([v.m11, v.m22, v.m33, v.d11, v.d22, v.d33])
        fit = identify(recs, prior=prior)
    except (IdentifyError, MissionError) as exc:
        print(f"asv-identify: {exc}", file=sys.stderr)
        return 2
    poor = fit.poor()
    print(f"{'parameter':<10} {'value':>10} {'std err':>10} {'':>8}")
    for name, unit, th, se in zip(NAMES, UNITS, fit.theta, fit.stderr, strict=True):
        rel = f"{100 * se / abs(th):.1f} %" if th else ""
        note = "  poorly identified" if name in poor else ""
        print(f"{name:<10} {th:>10.4g} {se:>10.2g} {rel:>8}  [{unit}]{note}")
    print("fit NRMSE: " + ", ".join(f"{k} {v:.3f}" for k, v in fit.nrmse.items()))
    if held is not None:
        score = nrmse(*predict(fit.theta, held))
        print(f"held-out last {args.holdout:g} s: NRMSE " + ", ".join(f"{k} {v:.3f}" for k, v in score.items()))
    if poor:
        print(f"asv-identify: {', '.join(poor)} poorly identified (standard error over {POOR:.0%} of the value): "
              "the maneuvers did not excite them; fly more turning (zigzag, turning circle) and fit again",
              file=sys.stderr)
    text = vessel_toml(fit.theta, fit.stderr, poor, ", ".join(str(p) for p in args.logs), limits)
    if args.output is not None:
        args.output.write_text(text)
        print(f"wrote {args.output}")
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
