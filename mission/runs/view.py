"""The live view in Rerun: the only module that imports rerun.

One recording per run: every process of a run logs with the same
application id and recording id, so the viewer merges them. The timeline
is ``sim_time`` (vehicle time from MAVLink time_usec).

Entities (NED is drawn as (east, -north), so north is up in the 2-D view):

- ``map/path`` the desired path, ``map/grid`` and ``map/grid_labels`` a
  metre grid, ``map/scale`` a scale bar (all static); ``map/track`` the
  boat's position, one point per tick; ``map/track_line`` the track so
  far as one line (points every 0.2 s of sim time, logged as it was once a
  second of sim time, so the map shows the growing track); ``map/hull`` the
  hull outline at its true size, rotated by psi, and ``map/boat`` the same
  shape scaled to 1/40 of the map, to be seen; ``map/target`` the virtual
  target p(theta); ``map/los`` the line of sight to the look-ahead point;
  ``map/psi_d`` the desired heading. The default view fits the path and
  the start;
- one unit per panel: ``series/errors/{x_e, y_e}`` [m],
  ``series/heading/error`` [rad], ``series/speed/{u, u_d}``,
  ``series/yaw_rate/{r, r_cmd}``, ``series/tau_u/{tau_u, max, min}``,
  ``series/tau_r/{...}``, ``series/disturbance/{d_u, d_v, d_r}/{true, estimate}``,
  ``series/theta``, ``series/period/period_ms``,
  ``series/compute/compute_us``; each shows the run from its start up to
  the time cursor;
- ``events``: armed, failsafe, mode changes, path end.

The view cannot hurt control: a tick only appends one tuple to a buffer
(well under a microsecond). All Rerun work, opening the sink included, runs
in a background thread: connecting to a viewer that is not there blocks for
5 s in rerun's gRPC client, and the loop must not wait for that. The thread
sends the buffers in columns (``send_columns``) every ``batch_s`` of wall
time. The map's decorations are decimated to ``decoration_hz`` of simulated
time. Any failure of Rerun (a viewer that goes away, a full disk) becomes
one warning and the view switches itself off. One cost remains outside our
control: with a viewer that went away, rerun's gRPC client may hold the
process for up to 5 s at exit (docs/design.md §6). The loop is never stalled.
"""

from __future__ import annotations

import math
import sys
import threading
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from mission.runs.viewspec import ViewSpec, new_recording_id
from mission.schema import Mission

APPLICATION_ID = "asv-autopilot"
TIMELINE = "sim_time"
EVENT_TIMELINE = "event"  # the events' own sequence number
HULL_LENGTH_M = 1.255  # CyberShip II, whose parameters the paper's Section 5 uses
HULL_BEAM_M = 0.29
def _series(origin: str, name: str) -> rrb.TimeSeriesView:
    """A time series over the whole run up to the time cursor, on an axis of its own (one unit per panel)."""
    whole_run = rr.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())
    return rrb.TimeSeriesView(
        origin=origin, name=name,
        time_ranges=[rr.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                         end=rrb.TimeRangeBoundary.cursor_relative())],
        axis_x=rrb.TimeAxis(view_range=whole_run, link=rrb.components.LinkAxis.Independent),
    )


SERIES_PANELS = (  # (origin, title with its one unit); the series under each origin share that unit
    ("series/errors", "path errors x_e, y_e [m]"),
    ("series/heading", "heading error psi - psi_d [rad]"),
    ("series/speed", "surge speed u vs u_d [m/s]"),
    ("series/yaw_rate", "yaw rate r vs command [rad/s]"),
    ("series/tau_u", "thrust tau_u and limits [N]"),
    ("series/tau_r", "yaw moment tau_r and limits [N m]"),
    ("series/disturbance/d_u", "d_u true vs estimate [N]"),
    ("series/disturbance/d_v", "d_v true vs estimate [N]"),
    ("series/disturbance/d_r", "d_r true vs estimate [N m]"),
    ("series/theta", "path parameter theta [1]"),
    ("series/period", "loop period [ms]"),
    ("series/compute", "controller compute time [us]"),
    ("series/state_age", "age of the state sent, sensors latency [ms]"),
    ("series/states_lost", "states lost so far, sensors dropout [1]"),
)


def blueprint(bounds: tuple[float, float, float, float] | None = None) -> rrb.Blueprint:
    """The default layout: the map on the left (fitted to ``bounds``, view coordinates (east, -north):
    x_min, x_max, y_min, y_max), the event log under it, the series in a two-column grid on the right, each
    over the whole run."""
    map_view = rrb.Spatial2DView(
        origin="map", name="map, north up, east to the right [m]",
        visual_bounds=rrb.VisualBounds2D(x_range=bounds[:2], y_range=bounds[2:]) if bounds else None,
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(map_view, rrb.TextLogView(origin="events", name="events"), row_shares=[5, 1]),
            rrb.Grid(*(_series(o, n) for o, n in SERIES_PANELS), grid_columns=2),
            column_shares=[1, 1],
        ),
        collapse_panels=True,
    )


def map_bounds(mission: Mission, margin: float = 0.12) -> tuple[float, float, float, float]:
    """View-coordinate bounds (east, -north) that fit the path the run covers and the start, with a margin."""
    pts = _path_points(mission, 800)
    north = np.append(pts[:, 0], mission.start.x)
    east = np.append(pts[:, 1], mission.start.y)
    pad = margin * max(float(np.ptp(north)), float(np.ptp(east)), 10.0)
    return (float(east.min() - pad), float(east.max() + pad), float(-north.max() - pad), float(-north.min() + pad))


def nice_step(span: float) -> float:
    """A round grid spacing [m] (1, 2 or 5 times a power of ten) giving about 8 lines over span."""
    raw = max(span, 1e-3) / 8.0
    mag = 10.0 ** math.floor(math.log10(raw))
    return next(m * mag for m in (1.0, 2.0, 5.0, 10.0) if m * mag >= raw)


def _path_points(mission: Mission, n: int = 2000) -> np.ndarray:
    """(north, east) points of the path over what the run can cover: to theta_max, or 1.1 u_d T of arc length."""
    spec = mission.path
    lo = mission.theta_start()
    if spec.theta_max is not None:
        thetas = np.linspace(lo, spec.theta_max, n)
        return np.array([spec.path.point(float(th)) for th in thetas])
    want = 1.1 * mission.u_d * mission.run.duration_s
    pts, th, length = [spec.path.point(lo)], lo, 0.0
    step = max(want / n, 1e-3)
    while length < want and len(pts) < 20 * n:
        _, _, dx, dy, _, _ = spec.path.eval(th)
        th += step / max(math.hypot(dx, dy), 1e-9)
        pts.append(spec.path.point(th))
        length += math.dist(pts[-1], pts[-2])
    return np.array(pts)


def _ne(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    """NED (north x, east y) -> view coordinates (east, -north)."""
    return np.column_stack([np.atleast_1d(y), -np.atleast_1d(x)])


MAX_PENDING = 1_000_000  # ticks buffered while the sender cannot keep up
TRACK_DT = 0.2  # [s] sim time between points of map/track_line
TRACK_SEND_DT = 1.0  # [s] sim time between re-sends of map/track_line

AUTOPILOT_ROW = (
    "t", "x", "y", "psi", "u", "v", "r", "theta", "x_e", "y_e", "psi_d", "psi_F", "r_cmd",
    "tau_u", "tau_r", "d_hat_u", "d_hat_v", "d_hat_r", "period", "compute",
)
VESSEL_ROW = ("t", "d_u", "d_v", "d_r")


def log_static(rec: rr.RecordingStream, mission: Mission) -> float:
    """The map's static parts (the path, the grid, the moving parts' colours and drawing order) and the series'
    styles; returns the size [m] of the boat's marker (the hull at its true size is too small to see on a map
        of the whole path)."""
    pts = _path_points(mission)
    rec.log("map/path", rr.LineStrips2D([_ne(pts[:, 0], pts[:, 1])], colors=[[120, 120, 120]],
                                        radii=[rr.components.Radius.ui_points(1.5)], draw_order=0.0),
            static=True)
    marker = log_grid(rec, map_bounds(mission))
    # colours and drawing order of the moving parts (static components beside the temporal geometry):
    # the path underneath, the track above it, the boat on top
    rec.log("map/hull", rr.LineStrips2D.from_fields(colors=[[30, 110, 220]], draw_order=30.0), static=True)
    rec.log("map/los", rr.LineStrips2D.from_fields(colors=[[240, 160, 0]], draw_order=20.0), static=True)
    rec.log("map/target", rr.Points2D.from_fields(colors=[[240, 160, 0]], radii=[0.8], draw_order=20.0),
            static=True)
    rec.log("map/psi_d", rr.Arrows2D.from_fields(colors=[[40, 180, 80]], draw_order=25.0), static=True)
    rec.log("map/track", rr.Points2D.from_fields(colors=[[255, 255, 255]], draw_order=30.0), static=True)
    rec.log("map/track_line", rr.LineStrips2D.from_fields(radii=[rr.components.Radius.ui_points(1.5)],
                                                          draw_order=10.0), static=True)
    rec.log("map/boat", rr.LineStrips2D.from_fields(colors=[[255, 220, 0]], draw_order=35.0,
                                                    radii=[rr.components.Radius.ui_points(1.5)]),
            static=True)
    for name in ("tau_u", "tau_r"):
        rec.log(f"series/{name}/max", rr.SeriesLines(colors=[[200, 60, 60]], names=["limit"]), static=True)
        rec.log(f"series/{name}/min", rr.SeriesLines(colors=[[200, 60, 60]], names=["-limit"]), static=True)
        rec.log(f"series/{name}/{name}", rr.SeriesLines(names=[name]), static=True)
    for axis in ("d_u", "d_v", "d_r"):
        rec.log(f"series/disturbance/{axis}/true", rr.SeriesLines(names=[f"{axis} true"]), static=True)
        rec.log(f"series/disturbance/{axis}/estimate", rr.SeriesLines(names=[f"{axis} estimate"]), static=True)
    return marker


def log_grid(rec: rr.RecordingStream, bounds: tuple[float, float, float, float]) -> float:
    """A metre grid (round spacing, labelled north and east) and a scale bar, static, under everything; returns
    the boat marker's size [m]."""
    x0, x1, y0, y1 = bounds
    step = nice_step(max(x1 - x0, y1 - y0))
    xs = np.arange(math.floor(x0 / step) * step, x1 + step, step)
    ys = np.arange(math.floor(y0 / step) * step, y1 + step, step)
    lines = [[[x, ys[0]], [x, ys[-1]]] for x in xs] + [[[xs[0], y], [xs[-1], y]] for y in ys]
    rec.log("map/grid", rr.LineStrips2D(lines, colors=[[60, 60, 60]], radii=[rr.components.Radius.ui_points(
            0.5)], draw_order=-10.0), static=True)
    labels = [f"E {x + 0.0:g} m" for x in xs] + [f"N {0.0 - y:g} m" for y in ys]  # (+ 0.0: no "-0")
    top, left = y0 + 0.03 * (y1 - y0), x0 + 0.03 * (x1 - x0)  # inside the default view: top edge, left edge
    where = [[x, top] for x in xs] + [[left, y] for y in ys]
    rec.log("map/grid_labels", rr.Points2D(where, labels=labels, radii=[rr.components.Radius.ui_points(1.0)],
                                           colors=[[140, 140, 140]], show_labels=True, draw_order=-9.0),
            static=True)
    bar_x, bar_y = x0 + 0.05 * (x1 - x0), y1 - 0.04 * (y1 - y0)  # bottom left (the view's y points down)
    rec.log("map/scale", rr.LineStrips2D([[[bar_x, bar_y], [bar_x + step, bar_y]]], colors=[[255, 255, 255]],
                                         radii=[rr.components.Radius.ui_points(3.0)],
                                         labels=[f"{step:g} m"], show_labels=True, draw_order=40.0),
            static=True)
    return max(HULL_LENGTH_M, (x1 - x0) / 40.0)


class RunView:
    """A process's view of the run.

    ``role``: "autopilot", "vehicle", "sim" (both) or "replay". ``mission``
    may be None (a replayed tlog without one): then there is no path, limit,
    target or look-ahead to draw.
    """

    def __init__(
        self,
        spec: ViewSpec,
        mission: Mission | None,
        role: str,
        recording_id: str | None = None,
        batch_s: float = 0.25,
        decoration_hz: float = 10.0,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.spec = spec
        self.mission = mission
        self.role = role
        self.batch_s = batch_s
        self.decoration_dt = 1.0 / decoration_hz
        self._log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.enabled = spec.mode != "off"
        self.recording_id = recording_id or new_recording_id()
        self._rows: list[tuple[float, ...]] = []
        self._vessel_rows: list[tuple[float, ...]] = []
        self._events: list[tuple[float, str, str]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.url: str | None = None
        self.dropped = 0
        self._close_timeout = 2.0
        self.sent_rows = 0
        self.send_seconds = 0.0  # wall time the sender thread spent in Rerun calls
        self._last_decoration = -math.inf  # the last decoration slot sent
        self._events_sent = 0
        self.boat_marker_m = 4.0 * HULL_LENGTH_M  # [m] set from the map's size once the map is drawn
        self._track_line: list[list[float]] = []  # decimated track, view coordinates
        self._last_track_t = -math.inf
        self._last_track_sent = -math.inf
        # set by the sender thread before anything is sent; the loop thread never touches it
        self.rec: rr.RecordingStream = None  # type: ignore[assignment]
        if not self.enabled:
            return
        if spec.mode == "save":
            # fail early and plainly on a path that cannot be written
            try:
                Path(spec.arg).parent.mkdir(parents=True, exist_ok=True)  # type: ignore[arg-type]
            except OSError as exc:
                self._disable(f"cannot write {spec.arg}: {exc}")
                return
        self._thread = threading.Thread(target=self._sender, name="rerun-view", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------- sinks

    def _open_sink(self) -> None:
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        bp = blueprint(map_bounds(self.mission) if self.mission is not None else None)
        mode, arg = self.spec.mode, self.spec.arg
        if mode == "save":
            self.rec.save(arg, default_blueprint=bp)  # type: ignore[arg-type]
            self.url = arg
        elif mode == "spawn":
            self.rec.spawn(default_blueprint=bp)
        elif mode == "connect":
            self.rec.connect_grpc(arg, default_blueprint=bp)
            self.url = arg
        elif mode == "serve":
            self.url = self.rec.serve_grpc(default_blueprint=bp)
            self._log(f"rerun: serving this run at {self.url} (open it with: rerun --connect {self.url})")

    def _disable(self, why: str) -> None:
        if self.enabled:
            self.enabled = False
            warnings.warn(f"rerun view off: {why}", RuntimeWarning, stacklevel=2)
            self._log(f"warning: rerun view off: {why}")

    # ------------------------------------------------------------- static

    def _static(self) -> None:
        """The path, the grid and the series' styles; called only with a mission."""
        if self.mission is not None:
            self.boat_marker_m = log_static(self.rec, self.mission)

    # ------------------------------------------------------------- ticks (cheap)

    def autopilot_tick(self, row: tuple[float, ...]) -> None:
        """One controller tick; ``row`` in AUTOPILOT_ROW order. An append, nothing else."""
        if self.enabled:
            self._rows.append(row)
            if len(self._rows) > MAX_PENDING:  # the sender is stuck: keep memory bounded
                self._rows = self._rows[-MAX_PENDING // 2 :]
                self.dropped += MAX_PENDING // 2

    def vessel_tick(self, t: float, d_u: float, d_v: float, d_r: float,
                    truth: tuple[float, float, float, int] | None = None) -> None:
        """The true disturbance at t; truth: (true x, y [m], the age of the state sent [s], states lost so
        far) where [sensors] is not ideal, for the true track and the sensors' series."""
        if self.enabled:
            nan = math.nan
            self._vessel_rows.append((t, d_u, d_v, d_r, *(truth if truth is not None else (nan, nan, nan, nan))))

    def event(self, t: float, text: str, level: str = "INFO") -> None:
        if self.enabled:
            self._events.append((t, text, level))

    # ------------------------------------------------------------- sending (off the tick)

    def _sender(self) -> None:
        try:
            self._open_sink()
            if self.role in ("autopilot", "sim", "replay") and self.mission is not None:
                self._static()
        except Exception as exc:  # the view must never take the run down
            self._disable(f"cannot start the Rerun view ({self.spec}): {exc}")
            return
        while not self._stop.wait(self.batch_s):
            self._send_pending()
        self._send_pending()
        try:
            self._final_track()
            self.rec.flush(timeout_sec=self._close_timeout)
        except Exception as exc:
            self._disable(f"flushing to Rerun failed: {exc}")
        try:
            self.rec.disconnect()
        except Exception as exc:  # closing a dead sink
            self._log(f"rerun: closing the sink: {exc}")

    def _send_pending(self) -> None:
        with self._lock:
            rows, self._rows = self._rows, []
            vrows, self._vessel_rows = self._vessel_rows, []
            events, self._events = self._events, []
        if not self.enabled or not (rows or vrows or events):
            return
        t0 = time.perf_counter()
        try:
            if rows:
                self._send_autopilot(np.asarray(rows, dtype=float))
            if vrows:
                self._send_vessel(np.asarray(vrows, dtype=float))
            if events:
                self._send_events(events)
        except Exception as exc:
            self._disable(f"sending to Rerun failed: {exc}")
        self.send_seconds += time.perf_counter() - t0
        self.sent_rows += len(rows)

    def _send_events(self, events: list[tuple[float, str, str]]) -> None:
        """Events in one column call, on sim_time and on their own sequence (EVENT_TIMELINE): events at the same
        sim_time (armed and the mode change in one tick) stay separate rows on that timeline."""
        n0 = self._events_sent
        self._events_sent += len(events)
        self.rec.send_columns("events", indexes=[
            rr.TimeColumn(TIMELINE, duration=[t for t, _, _ in events]),
            rr.TimeColumn(EVENT_TIMELINE, sequence=range(n0, n0 + len(events))),
        ], columns=rr.TextLog.columns(text=[e[1] for e in events], level=[e[2] for e in events]))

    def _scalars(self, path: str, times: rr.TimeColumn, values: np.ndarray) -> None:
        self.rec.send_columns(path, indexes=[times], columns=rr.Scalars.columns(scalars=values))

    def _send_autopilot(self, a: np.ndarray) -> None:
        col = {name: a[:, i] for i, name in enumerate(AUTOPILOT_ROW)}
        times = rr.TimeColumn(TIMELINE, duration=col["t"])
        self.rec.send_columns("map/track", indexes=[times], columns=rr.Points2D.columns(
            positions=_ne(col["x"], col["y"]), radii=[rr.components.Radius.ui_points(1.0)] * len(a)))
        heading = (col["psi"] - col["psi_d"] + math.pi) % (2 * math.pi) - math.pi
        for path, values in (
            ("series/errors/x_e", col["x_e"]), ("series/errors/y_e", col["y_e"]), ("series/heading/error", heading),
            ("series/speed/u", col["u"]), ("series/yaw_rate/r", col["r"]), ("series/yaw_rate/r_cmd", col["r_cmd"]),
            ("series/tau_u/tau_u", col["tau_u"]), ("series/tau_r/tau_r", col["tau_r"]),
            ("series/disturbance/d_u/estimate", col["d_hat_u"]), ("series/disturbance/d_v/estimate", col["d_hat_v"]),
            ("series/disturbance/d_r/estimate", col["d_hat_r"]), ("series/theta", col["theta"]),
            ("series/period/period_ms", col["period"] * 1e3), ("series/compute/compute_us", col["compute"] * 1e6),
        ):
            self._scalars(path, times, values)
        n = len(a)
        if self.mission is not None:
            v = self.mission.vessel
            self._scalars("series/speed/u_d", times, np.full(n, self.mission.u_d))
            for name, limit in (("tau_u", v.tau_u_max), ("tau_r", v.tau_r_max)):
                self._scalars(f"series/{name}/max", times, np.full(n, limit))
                self._scalars(f"series/{name}/min", times, np.full(n, -limit))
        self._decorations(a)
        self._track(col["t"], col["x"], col["y"])

    def _track(self, t: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:
        """The growing track as one line, decimated: a point per TRACK_DT of sim time, and the line as it was
        logged once per TRACK_SEND_DT of sim time, however many seconds one batch holds (lockstep: many)."""
        for ti, xi, yi in zip(t, x, y, strict=True):
            if ti - self._last_track_t >= TRACK_DT:
                self._last_track_t = ti
                self._track_line.append([yi, -xi])
            if ti - self._last_track_sent >= TRACK_SEND_DT and len(self._track_line) > 1:
                self._last_track_sent = float(ti)
                self.rec.set_time(TIMELINE, duration=float(ti))
                self.rec.log("map/track_line", rr.LineStrips2D([list(self._track_line)], colors=[[30, 110, 220]]))

    def _decorations(self, a: np.ndarray) -> None:
        """Hull, target, LOS and psi_d at decoration_hz of simulated time, as columns."""
        t = a[:, 0]
        slot = np.floor(t / self.decoration_dt)
        keep = np.ones(len(a), dtype=bool)
        keep[1:] = slot[1:] != slot[:-1]
        keep &= slot > self._last_decoration
        if not keep.any():
            return
        self._last_decoration = float(slot[keep][-1])
        d = a[keep]
        times = rr.TimeColumn(TIMELINE, duration=d[:, 0])
        x, y, psi, theta, psi_d, psi_F = d[:, 1], d[:, 2], d[:, 3], d[:, 7], d[:, 10], d[:, 11]
        # hull outline: body points rotated by psi, in view coordinates (east, -north)
        half_l, half_b = 0.5 * HULL_LENGTH_M, 0.5 * HULL_BEAM_M
        bx = np.array([half_l, 0.25 * half_l, -half_l, -half_l, 0.25 * half_l, half_l])
        by = np.array([0.0, half_b, half_b, -half_b, -half_b, 0.0])
        c, s = np.cos(psi)[:, None], np.sin(psi)[:, None]
        north = x[:, None] + c * bx - s * by
        east = y[:, None] + s * bx + c * by
        hulls = np.stack([east, -north], axis=-1)  # (n, 6, 2)
        self.rec.send_columns("map/hull", indexes=[times],
                              columns=rr.LineStrips2D.columns(strips=list(hulls)).partition([1] * len(d)))
        # the hull keeps its true size (above); a marker of the same shape, big enough to see on the map
        k = self.boat_marker_m / HULL_LENGTH_M
        marker = np.stack([y[:, None] + k * (s * bx + c * by), -(x[:, None] + k * (c * bx - s * by))], axis=-1)
        self.rec.send_columns("map/boat", indexes=[times],
                              columns=rr.LineStrips2D.columns(strips=list(marker)).partition([1] * len(d)))
        if self.mission is None or not np.all(np.isfinite(theta)):
            return  # no path: no target, look-ahead or desired heading to draw
        path = self.mission.path.path
        targets = np.array([path.point(float(th)) for th in theta])
        self.rec.send_columns("map/target", indexes=[times],
                              columns=rr.Points2D.columns(positions=_ne(targets[:, 0], targets[:, 1])))
        Delta = self.mission.controller.guidance.Delta
        lx, ly = targets[:, 0] + Delta * np.cos(psi_F), targets[:, 1] + Delta * np.sin(psi_F)
        los = np.stack([np.column_stack([y, -x]), np.column_stack([ly, -lx])], axis=1)  # (n, 2, 2)
        self.rec.send_columns("map/los", indexes=[times],
                              columns=rr.LineStrips2D.columns(strips=list(los)).partition([1] * len(d)))
        self.rec.send_columns("map/psi_d", indexes=[times], columns=rr.Arrows2D.columns(
            origins=np.column_stack([y, -x]), vectors=np.column_stack([5.0 * np.sin(psi_d), -5.0 * np.cos(psi_d)])))

    def _send_vessel(self, a: np.ndarray) -> None:
        times = rr.TimeColumn(TIMELINE, duration=a[:, 0])
        for i, axis in enumerate(("d_u", "d_v", "d_r"), start=1):
            self._scalars(f"series/disturbance/{axis}/true", times, a[:, i])
        real = np.isfinite(a[:, 4])  # a truthful world: the true track beside what the autopilot believed
        if real.any():
            tt = rr.TimeColumn(TIMELINE, duration=a[real, 0])
            self.rec.send_columns("map/true_track", indexes=[tt], columns=rr.Points2D.columns(
                positions=_ne(a[real, 4], a[real, 5]), colors=[[40, 170, 80]] * int(real.sum()),
                radii=[rr.components.Radius.ui_points(1.0)] * int(real.sum())))
            self._scalars("series/state_age/age_ms", tt, a[real, 6] * 1e3)
            self._scalars("series/states_lost/count", tt, a[real, 7])

    # ------------------------------------------------------------- end

    def _final_track(self) -> None:
        if self._track_line and self.rec is not None and math.isfinite(self._last_track_t):
            self.rec.set_time(TIMELINE, duration=self._last_track_t)
            self.rec.log("map/track_line", rr.LineStrips2D([self._track_line], colors=[[30, 110, 220]]))

    def close(self, timeout_s: float = 2.0) -> None:
        """Send what is left and close the sink; returns within about 2 * timeout_s whatever Rerun does."""
        self._close_timeout = timeout_s
        if self._thread is not None:
            self._stop.set()
            self._thread.join(2.0 * timeout_s + 0.5)
            if self._thread.is_alive():
                self._disable(f"Rerun did not finish within {2 * timeout_s:g} s (viewer unreachable?); "
                              "the rest of the view is dropped")
            self._thread = None
        if self.dropped:
            self._log(f"warning: rerun view dropped {self.dropped} ticks it could not send in time")
        if self.enabled and self.spec.mode == "save" and self.spec.arg:
            self._log(f"rerun: recording saved to {self.spec.arg} (open it with: rerun {self.spec.arg})")


def spawn_viewer(port: int = 9876) -> str:
    """Start a native viewer listening on port; returns the URL processes connect to.

    Through a recording stream: the global rr.spawn() is silently ignored
    unless rr.init() ran first ("Rerun is disabled - spawn() call ignored").
    """
    rec = rr.RecordingStream(APPLICATION_ID)
    rec.spawn(port=port, connect=False)
    return f"rerun+http://127.0.0.1:{port}/proxy"


def cost_text(view: RunView, ticks: int) -> str:
    """The view's measured cost: per tick on the loop (an append), and in the sender thread."""
    per = view.send_seconds / max(1, view.sent_rows) * 1e6
    return (f"rerun: {view.sent_rows} ticks sent; the sender thread spent {view.send_seconds:.3f} s "
            f"({per:.1f} us per tick, off the loop); {ticks} ticks on the loop")


def recording_end(rrd: str | Path) -> float:
    """The last sim_time [s] in a recording (needs rerun-sdk[catalog])."""
    with rr.server.Server(datasets={"run": [str(rrd)]}) as server:
        client = server.client()
        df = client.get_dataset("run").reader(index=TIMELINE).to_pandas()
        del client
    return float(df[TIMELINE].max().total_seconds())


def render_png(rrd: str | Path, png: str | Path, at_s: float | None = None, timeout_s: float = 90.0,
               log_path: str | Path | None = None) -> float:
    """Open rrd in a headless viewer, put the cursor at at_s (default: the end), save the window as PNG.

    The viewer listens on 127.0.0.1 only, its own log goes to ``log_path`` (default: discarded), and the
    picture is taken once two screenshots a second apart agree (loading is asynchronous and the software
    rasterizer is slow), or after timeout_s. Needs a Vulkan driver (Mesa lavapipe works; WGPU_BACKEND=vulkan).
    Returns the time shown.
    """
    import os
    import socket
    import subprocess

    import rerun.experimental as rre

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = int(s.getsockname()[1])
    t = recording_end(rrd) if at_s is None else at_s
    with open(log_path or os.devnull, "w") as log:
        # its own process group: `python -m rerun` runs the native viewer as a child, which outlived a
        # terminate() of the wrapper (found: headless viewers left running after the suite)
        proc = subprocess.Popen([sys.executable, "-m", "rerun", "--headless", "--bind", "127.0.0.1", "--port",
                                 str(port), "--hide-welcome-screen"], stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        try:
            viewer = _open_when_up(rre, f"rerun+http://127.0.0.1:{port}/proxy", str(rrd), proc,
                                   deadline=time.monotonic() + 30.0)
            viewer.set_time(TIMELINE, duration=t, play_state="paused")
            deadline = time.monotonic() + timeout_s
            last = viewer.take_screenshot()
            while time.monotonic() < deadline:
                time.sleep(1.0)
                shot = viewer.take_screenshot()
                if shot == last:
                    break
                last = shot
            Path(png).parent.mkdir(parents=True, exist_ok=True)
            viewer.save_screenshot(str(png))
        finally:
            _stop_group(proc)
    return t


def _stop_group(proc: Any) -> None:
    """SIGTERM to the process group proc leads (the viewer and its children), then SIGKILL after 5 s."""
    import os
    import signal
    import subprocess

    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            continue
        try:  # the wrapper is gone; its children may linger a moment
            for _ in range(50):
                os.killpg(proc.pid, 0)
                time.sleep(0.1)
        except ProcessLookupError:
            break


def _open_when_up(rre: Any, url: str, rrd: str, proc: Any, deadline: float) -> Any:
    """Connect to the viewer we started once its server answers, and open rrd (waits for the initial load)."""
    while True:
        try:
            viewer = rre.ViewerClient.connect(url)
            viewer.open(rrd)
            return viewer
        except (ConnectionError, OSError, RuntimeError) as exc:  # not up yet
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError(f"the headless Rerun viewer at {url} did not open {rrd}: {exc}") from None
            time.sleep(0.5)
