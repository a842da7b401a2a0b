"""The README's in-process figures are what the commands give: its world table ("How real the simulated boat
is"), run again, within 2 % (or half a unit of the last digit printed, for the small ones)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from tools.bench.world import WORLDS, sim_metrics

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()

pytestmark = pytest.mark.slow


def _table(after: str) -> list[list[str]]:
    """The rows (cells) of the first Markdown table after the line that starts with ``after``."""
    start = README.index(after)
    rows, seen = [], False
    for line in README[start:].splitlines()[1:]:
        if line.startswith("|"):
            seen = True
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if not set(cells[0]) <= {"-"}:
                rows.append(cells)
        elif seen:
            break
    return rows[1:]  # the header left out


def _close(stated: str, measured: float | None) -> bool:
    if stated == "never":
        return measured is None
    if measured is None:
        return False
    value = float(stated.split()[0])
    digits = len(stated.split()[0].split(".")[1]) if "." in stated.split()[0] else 0
    return abs(measured - value) <= max(0.02 * abs(value), 0.5 * 10.0 ** -digits)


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


def test_the_table_reader_fails_on_a_wrong_figure() -> None:
    assert _close("1.17", 0.00117e3) and not _close("1.17", 1.30) and _close("never", None)
    assert not _close("never", 33.8) and _close("0.005", 0.0049) and not _close("0.005", 0.0062)
    assert re.match(r"\d", _table("The paper's FT controller at 50 Hz on `paper.toml`")[0][1])
