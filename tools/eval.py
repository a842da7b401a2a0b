"""asv-eval: campaigns of closed-loop runs, on Ray; a results table, a summary and figures in a run folder.

    asv-eval CAMPAIGN.toml --out DIR            # factors over missions and controllers (tools/campaign.py)
    asv-eval MISSION --runs N [--seed S] [--set KEY=VALUE ...] --out DIR   # a quick Monte-Carlo
    asv-eval --paper --out DIR                   # the paper's Figures 2-10 and report (tools/paper_report.py)

Each run is an in-process closed loop (tools/sim.py's simulate) in a Ray task: ``ray.init()`` on this machine
by default, with as many workers as cores; ``--address auto`` or ``ray://HOST:PORT`` joins a running cluster.
A run that raises or diverges is a row with its reason (``ok`` false, ``error``), never a lost campaign.
Every finished run is appended to ``DIR/runs.jsonl`` as it finishes: a campaign stopped and started again
with the same ``--out`` computes only what is missing. At the end (also after a resume) it writes:

- ``DIR/results.parquet`` and ``DIR/results.csv``: one row per run, its factors and every metric under its
  metrics-JSON name, plus ``ok`` and ``error``;
- ``DIR/summary.md``: success rate, p50/p95/max of each metric per controller, the worst runs with the
  ``asv-sim`` command that replays each;
- ``DIR/cdf-<metric>.png`` (one line per controller) and, with two factors, ``DIR/success-map.png``.

A run is ``ok`` when it ran to its end and converged (t_conv_ye is not None).

Exit codes: 0 done (failed runs are rows), 2 bad input (campaign, mission, flags, an --out of another
campaign), 1 Ray could not start.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from mission.analysis.metrics import METRIC_KEYS
from mission.analysis.metrics import UNITS as METRIC_UNITS
from mission.load import MissionError, load
from mission.runs.flags import add_set_flag, ctrl_c_interrupts, positive_int
from mission.schema import CONTROLLER_KINDS
from tools import campaign as cp

EXIT_OK, EXIT_RAY, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
SHOWN = ("t_conv_ye", "rms_ye", "rms_xe", "rms_heading", "chatter_tau_r", "peak_tau_r", "peak_tau_u", "sat_frac",
         "rms_d_err_u", "rms_d_err_v", "rms_d_err_r", "rms_ye_measured")  # the metrics summarised and plotted
WORST = 5


def run_one(spec: dict) -> dict:
    """One run (in a Ray worker): the row of the results table. Never raises: a failure is the row's error."""
    from tools.sim import DivergedError, simulate

    t0 = time.perf_counter()
    row: dict = {"run": spec["index"], "mission": spec["mission"], "controller": spec["controller"] or "",
                 **{f"factor:{k}": v for k, v in spec["factors"].items()}, "sets": " ".join(spec["sets"]),
                 "ok": False, "error": "", "loop": "interpreted"}
    metrics: dict = {}
    try:
        mission = load(spec["mission"], list(spec["sets"]))
        res = simulate(mission, kind=spec["controller"] or None, record=True)
        row["loop"] = res.loop
        metrics = res.metrics()
        row["ok"] = metrics["t_conv_ye"] is not None
        if not row["ok"]:
            row["error"] = "did not converge (|y_e| not below 0.1 m at the end)"
    except DivergedError as exc:
        row["error"] = f"diverged: {exc}"
        if exc.result is not None and len(exc.result.rows) >= 2:
            metrics = exc.result.metrics()
    except Exception as exc:  # one run's failure, whatever it is, is that run's row
        row["error"] = f"{type(exc).__name__}: {exc}"
    for key in METRIC_KEYS:
        v = metrics.get(key)
        row[key] = float(v) if v is not None else math.nan
    row["run_wall_s"] = time.perf_counter() - t0
    return row


def _spec_dict(s: cp.RunSpec) -> dict:
    return {"index": s.index, "mission": s.mission, "controller": s.controller, "sets": list(s.sets),
            "factors": s.factors}


class Store:
    """DIR/campaign.json (what the campaign is) and DIR/runs.jsonl (each finished run, appended at once)."""

    @staticmethod
    def stored(out: Path) -> list[str]:
        """The whole lines of DIR/runs.jsonl (none when there is none): the runs a resume will not do again."""
        try:
            return [ln for ln in (out / "runs.jsonl").read_text().splitlines() if ln.endswith("}")]
        except OSError:
            return []

    def __init__(self, out: Path, c: cp.Campaign) -> None:
        self.out = out
        self.runs_path = out / "runs.jsonl"
        digests = [s.digest for s in c.specs]
        meta = {**c.to_dict(), "digests": digests}
        meta_path = out / "campaign.json"
        if meta_path.exists():
            try:
                old = json.loads(meta_path.read_text())
            except (OSError, ValueError) as exc:
                raise cp.CampaignError(f"{meta_path}: unreadable ({exc}); use another --out") from None
            if old.get("digests") != digests:
                raise cp.CampaignError(f"{out}: holds another campaign ({old.get('name')!r}, {old.get('runs')} runs): "
                                       "use another --out, or remove it to start again")
        else:
            out.mkdir(parents=True, exist_ok=True)
            meta_path.write_text(json.dumps(meta, indent=1) + "\n")
        self.digests = digests
        self.done: dict[int, dict] = {}
        if self.runs_path.exists():
            for line in self.runs_path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue  # a line cut short when the campaign was killed: that run is done again
                i = rec.get("row", {}).get("run")
                if isinstance(i, int) and 0 <= i < len(digests) and rec.get("digest") == digests[i]:
                    self.done[i] = rec["row"]
        self._fh = self.runs_path.open("a")
        if self.runs_path.stat().st_size and not self.runs_path.read_bytes().endswith(b"\n"):
            self._fh.write("\n")  # a line cut short by a kill: the next run starts a line of its own

    def add(self, row: dict) -> None:
        self.done[row["run"]] = row
        self._fh.write(json.dumps({"digest": self.digests[row["run"]], "row": row}, allow_nan=True) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


def run_campaign(c: cp.Campaign, out: Path, address: str | None = None, workers: int | None = None,
                 progress: bool = True) -> list[dict]:
    """Run what is not yet in DIR; returns every row, in run order."""
    store = Store(out, c)
    todo = [s for s in c.specs if s.index not in store.done]
    try:
        if todo:
            _on_ray(todo, store, address, workers, progress)
    finally:
        store.close()
    return [store.done[i] for i in sorted(store.done)]


def start_ray(address: str | None, workers: int | None) -> None:
    """Ray, once per process: the cluster at address, or a local one with workers CPUs (default: all cores)."""
    import ray

    if ray.is_initialized():
        return
    kwargs: dict = {"include_dashboard": False, "log_to_driver": False, "logging_level": "ERROR"}
    if address:
        kwargs["address"] = address
    elif workers:
        kwargs["num_cpus"] = workers
    ray.init(**kwargs)


def add_ray_flags(p: argparse.ArgumentParser) -> None:
    """--address, --workers and --no-progress: where the runs go, and the progress bar (asv-eval, asv-tune)."""
    p.add_argument("--address", metavar="ADDR", help="an existing Ray cluster: auto, or ray://HOST:PORT "
                                                     "(default: a local Ray with one worker per core)")
    p.add_argument("--workers", type=positive_int, metavar="N", help="local Ray: this many workers (default: cores)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _on_ray(todo: list[cp.RunSpec], store: Store, address: str | None, workers: int | None,
            progress: bool) -> None:
    import ray
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    start_ray(address, workers)
    task = ray.remote(num_cpus=1, max_retries=0)(run_one)
    pending = [task.remote(_spec_dict(s)) for s in todo]
    failed = sum(not r["ok"] for r in store.done.values())
    with Progress(TextColumn("[bold]asv-eval[/]"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[failed]} failed"), TimeElapsedColumn(), TextColumn("ETA"),
                  TimeRemainingColumn(), disable=not progress, transient=False) as bar:
        t = bar.add_task("runs", total=len(store.digests), completed=len(store.done), failed=failed)
        while pending:
            done, pending = ray.wait(pending, num_returns=min(len(pending), 8), timeout=0.5)
            for ref in done:
                try:
                    row = ray.get(ref)
                except Exception as exc:  # a worker lost (killed, out of memory): say so, go on
                    print(f"asv-eval: a run was lost with its worker: {exc}", file=sys.stderr)
                    continue
                store.add(row)
                failed += not row["ok"]
                bar.update(t, advance=1, failed=failed)


# --------------------------------------------------------------------------------------------- outputs

def _columns(rows: list[dict]) -> list[str]:
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


def write_tables(rows: list[dict], out: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = _columns(rows)
    table = {c: [r.get(c) for r in rows] for c in cols}
    for c, values in table.items():  # a factor that is a number in some runs and a string in others
        if len({type(v) for v in values if v is not None} - {int, float, bool}) and any(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            table[c] = [None if v is None else str(v) for v in values]
    pq.write_table(pa.table(table), out / "results.parquet")
    with (out / "results.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})


def _by_controller(rows: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in rows:
        out.setdefault(r["controller"] or "(mission's)", []).append(r)
    return out


def _fmt(v: float) -> str:
    return "n/a" if not math.isfinite(v) else f"{v:.4g}"


def write_summary(c: cp.Campaign, rows: list[dict], out: Path) -> str:
    lines = [f"# {c.name}", "", f"{len(rows)} runs of {c.source}"
             + (f"; factors: {', '.join(f.key for f in c.factors)}" if c.factors else ""), ""]
    if c.note:
        lines += [f"**{c.note}.**", ""]
    if rows:
        compiled = sum(1 for r in rows if r.get("loop") == "compiled")
        lines += [f"Loop: {compiled} runs compiled, {len(rows) - compiled} interpreted (the truthful parts of a "
                  "world, a spline path, a maneuver, or a run that stopped being plain: tools/compiled_loop.py)",
                  ""]
    lines += ["| controller | runs | ok | success |", "|---|---|---|---|"]
    groups = _by_controller(rows)
    for kind, rs in groups.items():
        ok = sum(r["ok"] for r in rs)
        lines.append(f"| {kind} | {len(rs)} | {ok} | {100.0 * ok / len(rs):.1f} % |")
    lines += ["", "| controller | metric | p50 | p95 | max | runs with a value |", "|---|---|---|---|---|---|"]
    for kind, rs in groups.items():
        for key in SHOWN:
            v = np.array([r[key] for r in rs], dtype=float)
            v = v[np.isfinite(v)]
            if len(v):
                lines.append(f"| {kind} | {key} | {_fmt(float(np.percentile(v, 50)))} | "
                             f"{_fmt(float(np.percentile(v, 95)))} | {_fmt(float(v.max()))} | {len(v)} |")
    worst = sorted(rows, key=lambda r: (r["ok"], -(r["rms_ye"] if math.isfinite(r["rms_ye"]) else math.inf)))
    specs = {s.index: s for s in c.specs}
    lines += ["", f"## The worst {min(WORST, len(rows))} runs", ""]
    for r in worst[:WORST]:
        why = r["error"] or "ok"
        lines += [f"- run {r['run']} ({r['controller'] or 'the mission controller'}): rms_ye {_fmt(r['rms_ye'])} m, "
                  f"{why}", f"  `{specs[r['run']].replay()}`"]
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    return text


def write_figures(c: cp.Campaign, rows: list[dict], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    groups = _by_controller(rows)
    for key in SHOWN:
        fig, ax = plt.subplots(figsize=(6, 4))
        drawn = False
        for kind, rs in groups.items():
            v = np.sort(np.array([r[key] for r in rs], dtype=float))
            v = v[np.isfinite(v)]
            if len(v):
                ax.step(v, np.arange(1, len(v) + 1) / len(rs), where="post", label=f"{kind} ({len(v)}/{len(rs)})")
                drawn = True
        if drawn:
            unit = METRIC_UNITS.get(key, "")
            ax.set_xlabel(f"{key} [{unit}]" if unit else key)
            ax.set_ylabel("fraction of runs")
            ax.set_title(f"{c.name}: {key}")
            ax.grid(alpha=0.3)
            ax.legend()
            p = out / f"cdf-{key}.png"
            fig.savefig(p, dpi=100, bbox_inches="tight")
            paths.append(p)
        plt.close(fig)
    if c.map_axes:
        x_key, y_key = c.map_axes
        xs = [r.get(f"factor:{x_key}") for r in rows]
        ys = [r.get(f"factor:{y_key}") for r in rows]
        fig, ax = plt.subplots(figsize=(6, 4.5))
        if all(isinstance(v, (int, float)) for v in xs + ys):
            cells: dict[tuple, list[bool]] = {}
            for x, y, r in zip(xs, ys, rows, strict=True):
                cells.setdefault((x, y), []).append(bool(r["ok"]))
            pts = np.array([(x, y, np.mean(v)) for (x, y), v in cells.items()], dtype=float)
            sc = ax.scatter(pts[:, 0], pts[:, 1], c=pts[:, 2], cmap="RdYlGn", vmin=0, vmax=1, s=60,
                            edgecolors="k")
            fig.colorbar(sc, ax=ax, label="success")
            ax.set_xlabel(x_key)
            ax.set_ylabel(y_key)
            ax.set_title(f"{c.name}: success")
            p = out / "success-map.png"
            fig.savefig(p, dpi=100, bbox_inches="tight")
            paths.append(p)
        plt.close(fig)
    return paths


# ------------------------------------------------------------------------------------------------- CLI

def _is_campaign(path: str) -> bool:
    p = Path(path)
    if not p.is_file():
        return False
    try:
        return "missions" in tomllib.loads(p.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return False


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="asv-eval",
        description=("Run many closed-loop runs on Ray: a campaign file's factors over missions and controllers, "
                     "or a quick Monte-Carlo of one mission (--runs), every random part of the world seeded anew. "
                     "Writes results.parquet, results.csv, summary.md and figures to --out; a stopped campaign "
                     "resumes where it was."),
        epilog="Exit codes: 0 done (failed runs are rows of the table), 1 Ray did not start, 2 bad input.",
    )
    p.add_argument("target", nargs="?", help="a campaign file (TOML with 'missions'), or a mission for a Monte-Carlo")
    p.add_argument("--paper", action="store_true", help="reproduce the paper's Section 5 instead: Figures 2-10 "
                                                        "(FT beside DSC and PID) and report.md in --out")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the run folder (resumed if it exists)")
    p.add_argument("--runs", type=positive_int, metavar="N", help="Monte-Carlo: the number of runs (default 20)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="Monte-Carlo: the seed of the seeds (default 0)")
    p.add_argument("--controller", choices=CONTROLLER_KINDS, help="Monte-Carlo: the control law (default: the "
                                                                   "mission's)")
    add_ray_flags(p)
    add_set_flag(p)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    ctrl_c_interrupts()
    if args.paper:
        if args.target or args.runs is not None or args.set or args.controller:
            parser.error("--paper runs the paper's own scenario: give it --out only")
        from tools.paper_report import write

        text, paths = write(args.out)
        print(text.split("\n## Figures")[0].rstrip())
        print(f"\nasv-eval: {args.out}/report.md and {len(paths)} figures")
        return EXIT_OK
    if not args.target:
        parser.error("give a campaign file or a mission (or --paper)")
    try:
        if _is_campaign(args.target):
            if args.runs is not None or args.set or args.controller:
                raise cp.CampaignError(f"{args.target}: a campaign file says its own runs, factors and controllers "
                                       "(--runs, --set and --controller are for a Monte-Carlo of one mission)")
            c = cp.read(args.target)
        else:
            c = cp.monte_carlo(args.target, args.runs or 20, args.seed, list(args.set), args.controller)
        if c.note:
            print(f"asv-eval: {c.note}", flush=True)
        t0 = time.perf_counter()
        before = len(Store.stored(args.out))
        if before:
            print(f"asv-eval: resuming {args.out}: {before} of {len(c.specs)} runs already stored", flush=True)
        rows = run_campaign(c, args.out, args.address, args.workers, progress=not args.no_progress)
    except KeyboardInterrupt:  # every finished run is stored as it finishes: nothing is lost
        print(f"\nasv-eval: interrupted; {len(Store.stored(args.out))} runs are stored in {args.out}, and the same "
              "command resumes from there", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (cp.CampaignError, MissionError) as exc:
        print(f"asv-eval: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (ConnectionError, RuntimeError) as exc:
        print(f"asv-eval: Ray did not start: {exc}", file=sys.stderr)
        return EXIT_RAY
    wall = time.perf_counter() - t0
    write_tables(rows, args.out)
    summary = write_summary(c, rows, args.out)
    figures = write_figures(c, rows, args.out)
    ok = sum(r["ok"] for r in rows)
    print(summary.split("\n| controller | metric")[0].rstrip())
    print(f"\nasv-eval: {len(rows)} runs ({ok} ok) in {wall:.1f} s; {args.out}/results.parquet, results.csv, "
          f"summary.md, {len(figures)} figures")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
