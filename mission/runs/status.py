"""The live status line of a run, shown with rich: asv-autopilot's own (on its terminal) and asv-run's (from
the autopilot's ``--status-file``).

Only where stdout is a terminal: in a log or a pipe there is nothing to redraw, and the run's end
summary says it all. The autopilot rewrites the file atomically twice a second; a missing or
half-written file is simply not shown. Log lines printed while the line is up appear above it.
"""

from __future__ import annotations

import json
from pathlib import Path

from rich.console import Console
from rich.live import Live
from rich.text import Text


def status_text(st: dict[str, object]) -> str:
    """One line: vehicle time, cross-track error, surge speed, phase or mode, link health."""

    def num(key: str, fmt: str, unit: str) -> str:
        v = st.get(key)
        return f"{v:{fmt}} {unit}" if isinstance(v, (int, float)) else "-"

    age = st.get("state_age")
    link = "link ok" if isinstance(age, (int, float)) and age < 0.25 else (
        f"no state for {age:.1f} s" if isinstance(age, (int, float)) else "no state yet")
    mode = f" ({st['mode']})" if st.get("mode") else ""
    over = f", {st['overruns']} overruns" if st.get("overruns") else ""
    return (f"t {num('t', '7.1f', 's')} | y_e {num('y_e', '+8.3f', 'm')} | u {num('u', '5.2f', 'm/s')} | "
            f"{st.get('phase', '?')}{mode} | {link} | {st.get('ticks', 0)} ticks{over}")


class StatusLine:
    """Redraws one terminal line from a status (``show``) or by polling a status file (``update``); does
    nothing when not enabled."""

    def __init__(self, path: Path | None, enabled: bool) -> None:
        self.path = path
        self.live: Live | None = None
        self.last = ""
        if enabled:
            self.live = Live(Text("waiting for the autopilot ..."), console=Console(), refresh_per_second=4,
                             transient=True)
            self.live.start()

    def update(self) -> None:
        """Show what the status file says now."""
        if self.live is None or self.path is None:
            return
        try:
            st = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return
        self.show(st)

    def show(self, st: dict[str, object]) -> None:
        if self.live is None:
            return
        line = status_text(st)
        if line != self.last:
            self.last = line
            self.live.update(Text(line))

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None
