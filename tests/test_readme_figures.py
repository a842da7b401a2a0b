"""docs/performance.md's tables of in-process figures are what the commands give, run again, within 2 % (or half
a unit of the last digit printed, for the small ones): the world table ("The truthful world", bench.world),
the robust autopilot's (bench.robust), the delay-margin table (its ages given by estimator.state_age_s), the
defaults' (bench.robust --defaults), and docs/paper.md's comparison (bench.compare). Figures of runs too long for
the suite (ArduPilot, the load, campaigns) are the benchmarks' to print again: docs/performance.md names each."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from tools.bench import robust
from tools.bench.world import WORLDS, sim_metrics

ROOT = Path(__file__).resolve().parent.parent
PERF = (ROOT / "docs" / "performance.md").read_text()

pytestmark = pytest.mark.slow


def _table(after: str, header: bool = True, text: str = PERF) -> list[list[str]]:
    """The rows (cells) of the first Markdown table of text after the line that starts with ``after``, its
    header left out (header=False: ``after`` is the header)."""
    start = text.index(after)
    if not header:
        start = text.rindex("\n", 0, start)
    rows, seen = [], False
    for line in text[start:].splitlines()[1:]:
        if line.startswith("|"):
            seen = True
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not all(c and set(c) <= {"-"} for c in cells):  # not the |---| line
                rows.append(cells)
        elif seen:
            break
    return rows[1:]  # the header left out


def _close(stated: str, measured: float | None) -> bool:
    if stated == "never":
        return measured is None
    if measured is None:
        return False
    number = stated.split()[0]
    value = float(number)
    mantissa = number.lower().split("e")[0]  # 6.4e-3: the last digit printed is 1e-4
    digits = len(mantissa.split(".")[1]) if "." in mantissa else 0
    scale = 10.0 ** int(number.lower().split("e")[1]) if "e" in number.lower() else 1.0
    return abs(measured - value) <= max(0.02 * abs(value), 0.5 * 10.0 ** -digits * scale)


def test_the_world_table_is_what_bench_world_measures() -> None:
    rows = _table("The paper's FT controller at 50 Hz on `paper.toml`")
    assert len(rows) == len(WORLDS), rows
    for cells, (label, sets) in zip(rows, WORLDS, strict=True):
        m = sim_metrics("paper", "ft", sets)
        assert isinstance(m, dict), (label, m)
        got = (m["t_conv_ye"], m["rms_ye"] * 1e3, m["chatter_tau_r"], m["sat_frac"])
        for stated, measured, what in zip(cells[1:5], got, ("t_conv_ye", "rms_ye", "chatter", "sat_frac"),
                                          strict=True):
            assert _close(stated, measured), f"{label}: {what} stated {stated}, measured {measured}"
        assert not math.isnan(got[1])


# the robust table's rows in docs/performance.md's order: (its mission cell, bench.robust's mission and world)
ROBUST_ROWS = [("paper.toml", "paper", "ideal"), ("paper.toml (age measured)", "paper", "latency 40 ms"),
               ("paper.toml (age measured)", "paper", "latency 100 ms"), ("paper-robust.toml", "paper-robust", "rtk noise"),
               ("paper-robust.toml + lags", "paper-robust", "realistic"),
               ("paper-robust.toml + gnss `[estimator]`", "paper-robust", "gnss"),
               ("paper.toml + rtk `[estimator]`", "paper", "rtk noise"),
               ("paper.toml + rtk `[estimator]` + lags", "paper", "realistic")]


def test_the_robust_table_is_what_bench_robust_measures() -> None:
    rows = _table("| world | mission | t_conv_ye [s] |", header=False)
    assert [r[1] for r in rows] == [r[0] for r in ROBUST_ROWS], rows
    worlds = {w[0]: w for w in robust.WORLDS}
    for cells, (_, mission, label) in zip(rows, ROBUST_ROWS, strict=True):
        _, world, autopilot, _ = worlds[label]
        m = sim_metrics(mission, "ft", world + autopilot)
        assert isinstance(m, dict), (label, m)
        got = (m["t_conv_ye"], m["rms_ye"] * 1e3, m["chatter_tau_r"], m["sat_frac"])
        for stated, measured, what in zip(cells[2:6], got, ("t_conv_ye", "rms_ye", "chatter", "sat_frac"),
                                          strict=True):
            assert _close(stated, measured), f"{mission}, {label}: {what} stated {stated}, measured {measured}"


def _figures(cell: str) -> list[str]:
    """'10.3 mm, 0.387 N m, sat_frac 0' -> ['10.3', '0.387', '0']"""
    return re.findall(r"-?\d+(?:\.\d+)?(?:e-?\d+)?", cell)


def test_the_defaults_table_is_what_bench_robust_defaults_measures(tmp_path: Path) -> None:
    rows = _table("| mission | before: paper's gains, no filter | the defaults now |", header=False)
    assert [r[0].split(" (")[0] for r in rows] == robust.DEFAULT_MISSIONS, rows
    for cells in rows:
        now, before = robust.defaults_metrics(cells[0].split(" (")[0], tmp_path)
        for stated, m in ((cells[1], before), (cells[2], now)):
            assert isinstance(m, dict), (cells[0], m)
            got = (m["rms_ye"] * 1e3, m["chatter_tau_r"], m["sat_frac"])
            figures = _figures(stated)
            assert len(figures) == 3, stated
            for text, measured in zip(figures, got, strict=True):
                assert _close(text, measured), f"{cells[0]}: stated {stated}, measured {got}"


NO_FILTER = ["estimator.sensors=none"]
RTK = robust._filter_for("rtk")
LAG_TOLD_HALF = [*(x for x in robust.REALISTIC if "_lag_s" not in x), "plant.tau_u_lag_s=0.2", "plant.tau_r_lag_s=0.2",
                 *RTK, *robust.LAGS]
# the delay-margin table's rows: (the row's first words, the world with the age the autopilot is given, the
# filter) -- paper.toml's gains with none, paper-robust.toml's without its rtk filter unless the row says so
MARGIN_ROWS = [("ideal", [], None), ("state 20 ms old, taken as fresh", ["sensors.latency_s=0.02", "estimator.state_age_s=0"], None),
               ("state 40 ms old, taken as fresh", ["sensors.latency_s=0.04", "estimator.state_age_s=0"], None),
               ("40 ms, age estimated 20 ms short", ["sensors.latency_s=0.04", "estimator.state_age_s=0.02"], None),
               ("40 ms, age estimated 10 ms long", ["sensors.latency_s=0.04", "estimator.state_age_s=0.05"], None),
               ("40 ms, age estimated 20 ms long", ["sensors.latency_s=0.04", "estimator.state_age_s=0.06"], None),
               ("rtk noise, with the rtk `[estimator]`", ["sensors.preset=rtk"], RTK),
               ("realistic (rtk `[estimator]`), thrusters' lag 0.2 s, told 0.1 s", LAG_TOLD_HALF, [])]


def _check_cell(where: str, cell: str, m: dict | str, filtered: dict | str | None = None) -> None:
    """A cell of the delay-margin table against its run: 'diverges', 'limit cycle (...)', or 'rms mm, chatter
    N m[, converges at t_conv s]' (the ideal real-boat cell also '(rms mm with its rtk filter on)')."""
    if cell == "diverges":
        assert isinstance(m, str) and m.startswith("diverged"), (where, m)
        return
    assert isinstance(m, dict), (where, m)
    if cell.startswith("limit cycle"):
        assert m["limit_cycles"] > 0, (where, m["limit_cycles"])
    got = [m["rms_ye"] * 1e3, m["chatter_tau_r"], m["t_conv_ye"]]
    if "with its rtk filter on" in cell:
        assert isinstance(filtered, dict), (where, filtered)
        got[2] = filtered["rms_ye"] * 1e3
    figures = _figures(cell)
    assert figures, (where, cell)
    for text, measured in zip(figures, got, strict=False):
        assert _close(text, measured), f"{where}: stated {cell}, measured {got}"


def test_the_delay_margin_table_is_what_its_runs_give() -> None:
    rows = _table("| | paper's gains | gains for real boats |", header=False)
    rows = [r for r in rows if not r[0].startswith("real ArduPilot")]  # bench.ardupilot's, real time
    assert [r[0] for r in rows] == [r[0] for r in MARGIN_ROWS], rows
    for cells, (label, world, est) in zip(rows, MARGIN_ROWS, strict=True):
        paper = sim_metrics("paper", "ft", world + (est or []))
        real = sim_metrics("paper-robust", "ft", world + (est if est is not None else NO_FILTER))
        _check_cell(f"{label}, paper's gains", cells[1], paper)
        filtered = sim_metrics("paper-robust", "ft", world) if "with its rtk filter on" in cells[2] else None
        _check_cell(f"{label}, gains for real boats", cells[2], real, filtered)


PAPER_DOC = (ROOT / "docs" / "paper.md").read_text()
COMPARE_KINDS = {"FT (paper), implicit": ("ft", "implicit"), "DSC baseline": ("dsc", "implicit"),
                 "PID baseline": ("pid", "implicit"), "FT, explicit Euler": ("ft", "explicit")}


def test_the_papers_results_in_docs_are_what_bench_compare_measures() -> None:
    """docs/paper.md's table (python -m tools.bench.compare): every controller, rate and discretization."""
    from mission.load import load
    from tools.sim import DivergedError, simulate

    rows = _table("| controller | rate | t_conv_ye [s] |", header=False, text=PAPER_DOC)
    assert len(rows) == 10, rows
    mission = load("paper")
    for cells in rows:
        kind, disc = COMPARE_KINDS[cells[0]]
        rate = float(cells[1].split()[0])
        where = f"{cells[0]} at {rate:g} Hz"
        try:
            m = simulate(mission, rate_hz=rate, kind=kind, discretization=disc).metrics()
        except DivergedError as exc:
            assert cells[2].startswith("diverged at t = "), (where, str(exc))
            t = re.search(r"at t=([\d.]+)", str(exc))
            assert t and _close(cells[2].split("= ")[1], float(t.group(1))), (where, cells[2], str(exc))
            continue
        assert not cells[2].startswith("diverged"), (where, m)
        got = (m["t_conv_ye"], m["rms_ye"], m["chatter_tau_r"], m["peak_tau_r"], m["rms_d_err_r"], m["t_conv_d"])
        for stated, measured, what in zip(cells[2:8], got, ("t_conv_ye", "rms_ye", "chatter_tau_r", "peak_tau_r",
                                                            "rms_d_err_r", "t_conv_d"), strict=True):
            stated = stated.replace("*", "").replace(" (limit)", "")
            assert _close(stated, measured), f"{where}: {what} stated {stated}, measured {measured}"


def test_the_table_reader_fails_on_a_wrong_figure() -> None:
    assert _close("1.17", 0.00117e3) and not _close("1.17", 1.30) and _close("never", None)
    assert not _close("never", 33.8) and _close("0.005", 0.0049) and not _close("0.005", 0.0062)
    assert re.match(r"\d", _table("The paper's FT controller at 50 Hz on `paper.toml`")[0][1])
    assert _figures("80.9 mm, 119 N m, sat_frac 0.16") == ["80.9", "119", "0.16"]
    assert _close("6.4e-3", 0.00645) and not _close("6.4e-3", 0.0068) and _close("150", 150.0)


def test_the_drawn_paths_waypoints_in_docs_are_what_the_service_writes() -> None:
    """docs/operator.md's count of the waypoints a vehicle with no mission is given (it said 148 and 57; the
    sampling gives 175 and 60): the mission file's path sampled within 0.1 m, home and the speed aside."""
    from autopilot.plans import file_path_items
    from mission.load import load

    doc = (ROOT / "docs" / "operator.md").read_text()
    said = re.search(r"(\d+) waypoints for the paper's path, (\d+) for the harbour's", " ".join(doc.split()))
    assert said, "docs/operator.md no longer states the counts"
    for name, stated in (("paper", said[1]), ("harbour", said[2])):
        m = load(name)
        items, thetas = file_path_items(m, (m.origin.lat, m.origin.lon, m.origin.alt))
        assert len(items) - 2 == len(thetas) == int(stated), (name, len(thetas), stated)
