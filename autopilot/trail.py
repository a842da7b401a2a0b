"""SmartRTL's trail: where the boat has been since home, for a return back along it (autopilot/modes/returning.py).

As ArduPilot's SmartRTL keeps its path (AP_SmartRTL; SRTL_ACCURACY 2 m, SRTL_POINTS 300):

- a point is kept each time the boat is ACCURACY_M from the last one (home is the first);
- a point within ACCURACY_M of an older one cuts the loop between them: the boat came back to where it had been,
  and the way home need not go round the loop again;
- a full trail is simplified (Ramer-Douglas-Peucker, within ACCURACY_M of the track); a trail still full after
  that is lost, and a return along it goes home in a straight line instead, as Rover's SmartRTL falls back to
  RTL, and says so.

The way home is the boat, then the trail's points backwards, to home. Pure: positions in (north, east [m] in
the path frame), points out.
"""

from __future__ import annotations

import math

ACCURACY_M = 2.0  # [m] SRTL_ACCURACY's default
MAX_POINTS = 300  # SRTL_POINTS' default


def simplify(points: list[tuple[float, float]], tol: float) -> list[tuple[float, float]]:
    """Ramer-Douglas-Peucker: the fewest of the points (the first and last kept) whose polyline is within tol [m]
    of every point dropped."""
    if len(points) < 3:
        return list(points)
    keep = [False] * len(points)
    keep[0] = keep[-1] = True
    stack = [(0, len(points) - 1)]
    while stack:
        i, j = stack.pop()
        (x0, y0), (x1, y1) = points[i], points[j]
        dx, dy = x1 - x0, y1 - y0
        length = math.hypot(dx, dy)
        far, at = -1.0, -1
        for k in range(i + 1, j):
            px, py = points[k]
            d = (abs(dy * (px - x0) - dx * (py - y0)) / length if length > 0.0
                 else math.hypot(px - x0, py - y0))  # the segment's distance (a loop back: the point's)
            if d > far:
                far, at = d, k
        if far > tol:
            keep[at] = True
            stack += [(i, at), (at, j)]
    return [p for p, k in zip(points, keep, strict=True) if k]


class Trail:
    """The trail since home: :meth:`start` at home, :meth:`add` each position, :meth:`way_home` from the boat."""

    def __init__(self) -> None:
        self.points: list[tuple[float, float]] = []
        self.lost: str | None = None  # why there is no trail to go back along (None: there is one, or no home)

    def start(self, x: float, y: float) -> None:
        """A trail from home (x, y) [m]."""
        self.points = [(x, y)]
        self.lost = None

    def add(self, x: float, y: float) -> None:
        """The boat at (x, y) [m]: a point if it is ACCURACY_M from the last one, a loop cut where it came back."""
        pts = self.points
        if not pts or self.lost is not None or not (math.isfinite(x) and math.isfinite(y)):
            return
        if math.hypot(x - pts[-1][0], y - pts[-1][1]) < ACCURACY_M:
            return
        for i in range(len(pts) - 1):  # the oldest point it came back to (the last one is its neighbour)
            if math.hypot(x - pts[i][0], y - pts[i][1]) < ACCURACY_M:
                del pts[i + 1:]
                break
        pts.append((x, y))
        if len(pts) > MAX_POINTS:
            self.points = pts = simplify(pts, ACCURACY_M)
            if len(pts) > MAX_POINTS - 1:
                self.lost = (f"the trail of more than {MAX_POINTS} points did not simplify within {ACCURACY_M:g} m "
                             "(SRTL_POINTS, SRTL_ACCURACY)")
                self.points = []

    def way_home(self, x: float, y: float) -> list[tuple[float, float]] | None:
        """From the boat at (x, y) back along the trail to home: points at least ACCURACY_M / 4 apart (a spline's
        chords), home last; None without a trail (lost, or never started)."""
        if self.lost is not None or not self.points:
            return None
        way = [(x, y)]
        for p in reversed(self.points):
            if math.hypot(p[0] - way[-1][0], p[1] - way[-1][1]) >= 0.25 * ACCURACY_M:
                way.append(p)
        if way[-1] != self.points[0]:  # home itself is the end, though the boat be within a metre of it
            way[-1] = self.points[0]
        return way
