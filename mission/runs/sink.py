"""The interface the processes' loops log a run to: what the autopilot's and the vehicle's loops call on a view
(mission.runs.view.RunView implements it), so that they need neither rerun nor the command-line flags."""

from __future__ import annotations

from typing import Protocol


class ViewSink(Protocol):
    """A tick's row, the vessel's truth and the events, each a cheap call on the loop's path."""

    def autopilot_tick(self, row: tuple[float, ...]) -> None: ...
    def vessel_tick(self, t: float, d_u: float, d_v: float, d_r: float,
                    truth: tuple[float, float, float, int] | None = None) -> None: ...
    def event(self, t: float, text: str, level: str = "INFO") -> None: ...
