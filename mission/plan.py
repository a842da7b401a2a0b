"""Mission-planner waypoint files: QGroundControl .plan (JSON) and QGC WPL 110 (ArduPilot .waypoints).

NAV_WAYPOINT (MAV_CMD 16) and NAV_SPLINE_WAYPOINT (82) items become
waypoints (the path is a C2 spline through them either way). DO_CHANGE_SPEED
(178) gives the desired speed u_d: a mission has one, so the first positive
speed is used and any other is named in a note. Every other item is
skipped, and each skipped item is named in :attr:`Plan.notes` by its index
and command, so that ``asv-mission check`` and ``convert`` can say so.
Complex items that store their generated items (QGroundControl surveys and
corridor scans keep them under ``TransectStyleComplexItem.Items``) are read
item by item; other complex items are refused by name. The plan's
geofence (QGroundControl's ``geoFence`` circles and polygons) is kept, for
the mission's ``[safety]``. Every problem is a :class:`PlanError` naming
the file, the item or line, and the value.

The origin of the local NED frame is the mission's ``[origin]`` when it
gives one, else the plan's planned home (``plannedHomePosition`` in .plan,
item 0 in a WPL file, as ArduPilot writes it), else the first waypoint.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from mission.mavlink.protocol import (
    INVALID,
    INVALID_PARAM1,
    INVALID_PARAM2,
    INVALID_PARAM5_X,
    INVALID_PARAM6_Y,
    UNSUPPORTED_FRAME,
    Item,
)

if TYPE_CHECKING:
    from mission.paths import Path as PathShape

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_SPLINE_WAYPOINT = 82
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_NAV_LOITER_UNLIM, MAV_CMD_NAV_LOITER_TIME, MAV_CMD_NAV_RETURN_TO_LAUNCH = 17, 19, 20
# the items whose position is a point of the path (a loiter's too: the boat holds station there)
WAYPOINT_COMMANDS = (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_SPLINE_WAYPOINT, MAV_CMD_NAV_LOITER_UNLIM,
                     MAV_CMD_NAV_LOITER_TIME)
MAX_HOLD_S = 86_400.0  # [s] the longest a timed hold may be (a day)
# MAV_FRAME: the global frames (latitude, longitude in x, y), the one a DO_ command takes, the one written
GLOBAL_FRAMES = (0, 3, 5, 6, 10, 11)  # GLOBAL, GLOBAL_RELATIVE_ALT, their _INT forms, GLOBAL_TERRAIN_ALT(_INT)
MAV_FRAME_MISSION, MAV_FRAME_GLOBAL_RELATIVE_ALT = 2, 3
# fence items (MAV_MISSION_TYPE_FENCE): polygon vertices (param1 = the polygon's vertex count), circles
FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION = 5001, 5002
FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION = 5003, 5004
SAMPLE_TOL_M = 0.1  # [m] a path sent as waypoints: the polyline stays this close to it
MAX_ITEMS = 10_000
# names of the commands a plan commonly holds, for the notes (MAVLink common.xml MAV_CMD)
COMMAND_NAMES = {
    16: "NAV_WAYPOINT", 17: "NAV_LOITER_UNLIM", 18: "NAV_LOITER_TURNS", 19: "NAV_LOITER_TIME",
    20: "NAV_RETURN_TO_LAUNCH", 21: "NAV_LAND", 22: "NAV_TAKEOFF", 82: "NAV_SPLINE_WAYPOINT", 93: "NAV_DELAY",
    112: "CONDITION_DELAY", 114: "CONDITION_DISTANCE", 177: "DO_JUMP", 178: "DO_CHANGE_SPEED",
    179: "DO_SET_HOME", 181: "DO_SET_RELAY", 183: "DO_SET_SERVO", 189: "DO_LAND_START", 195: "DO_SET_ROI_LOCATION",
    201: "DO_SET_ROI", 203: "DO_DIGICAM_CONTROL", 205: "DO_MOUNT_CONTROL", 206: "DO_SET_CAM_TRIGG_DIST",
    530: "SET_CAMERA_MODE", 2000: "IMAGE_START_CAPTURE", 2001: "IMAGE_STOP_CAPTURE", 2500: "VIDEO_START_CAPTURE",
    2501: "VIDEO_STOP_CAPTURE", 3000: "DO_VTOL_TRANSITION",
}


def command_name(command: object) -> str:
    return f"MAV_CMD {command} ({COMMAND_NAMES[command]})" if command in COMMAND_NAMES else f"MAV_CMD {command}"


@dataclass(frozen=True)
class Fence:
    """The plan's geofence: inclusion/exclusion circles (lat, lon [deg], radius [m]) and polygons."""

    circles: tuple[tuple[float, float, float, bool], ...] = ()  # (lat, lon, radius_m, inclusion)
    polygons: tuple[tuple[tuple[tuple[float, float], ...], bool], ...] = ()  # (((lat, lon), ...), inclusion)

    def __bool__(self) -> bool:
        return bool(self.circles or self.polygons)

    def range_about(self, lat0: float, lon0: float) -> tuple[float | None, list[str]]:
        """The largest distance [m] from (lat0, lon0) that stays inside every inclusion zone, for [safety]
        max_range_m (a disc about the NED origin: conservative where a zone is not centred on it), and notes
        on what of the fence that cannot express."""
        from mission.geodesy import geodetic_to_ned

        ranges: list[float] = []
        notes: list[str] = []
        for i, (lat, lon, radius, inclusion) in enumerate(self.circles):
            where = f"geoFence.circles[{i}]"
            if not inclusion:
                notes.append(f"{where}: exclusion circle not enforced ([safety] has a range, no exclusion zones)")
                continue
            n, e = geodetic_to_ned(lat, lon, lat0, lon0)
            off = math.hypot(n, e)
            if off >= radius:
                notes.append(f"{where}: the origin is outside this inclusion circle ({off:.0f} m from its centre, "
                             f"radius {radius:g} m); not used")
                continue
            ranges.append(radius - off)
        for i, (verts, inclusion) in enumerate(self.polygons):
            where = f"geoFence.polygons[{i}]"
            if not inclusion:
                notes.append(f"{where}: exclusion polygon not enforced ([safety] has a range, no exclusion zones)")
                continue
            pts = [geodetic_to_ned(la, lo, lat0, lon0) for la, lo in verts]
            if not _inside(pts):
                notes.append(f"{where}: the origin is outside this inclusion polygon; not used")
                continue
            ranges.append(min(_segment_distance(a, b) for a, b in zip(pts, pts[1:] + pts[:1], strict=True)))
        return (min(ranges) if ranges else None), notes


def _inside(pts: list[tuple[float, float]]) -> bool:
    """Is (0, 0) inside the polygon (even-odd rule)?"""
    inside = False
    for (x1, y1), (x2, y2) in zip(pts, pts[1:] + pts[:1], strict=True):
        if (y1 > 0.0) != (y2 > 0.0) and 0.0 < x1 + (x2 - x1) * (0.0 - y1) / (y2 - y1):
            inside = not inside
    return inside


def _segment_distance(a: tuple[float, float], b: tuple[float, float]) -> float:
    """Distance [m] from (0, 0) to the segment a-b."""
    (ax, ay), (bx, by) = a, b
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0.0 else max(0.0, min(1.0, -(ax * dx + ay * dy) / length2))
    return math.hypot(ax + t * dx, ay + t * dy)


class PlanError(ValueError):
    """A waypoint file that cannot be used; the message says where and why."""


@dataclass(frozen=True)
class Stop:
    """What the boat does at waypoint ``index`` (of Plan.waypoints): "hold" station there for ``seconds`` (inf:
    until the operator resumes: NAV_LOITER_UNLIM; NAV_LOITER_TIME's param1; NAV_WAYPOINT's hold time, param1),
    or "return" home (NAV_RETURN_TO_LAUNCH, after the waypoint before it). ``where``: the item, for messages."""

    index: int
    kind: str
    seconds: float
    where: str
    seq: int = -1  # an uploaded item's seq (-1: a file's)


@dataclass(frozen=True)
class Plan:
    """Waypoints as (lat, lon, alt) [deg, deg, m]; home when the file has one."""

    source: str
    waypoints: list[tuple[float, float, float]]
    home: tuple[float, float, float] | None
    skipped: int = 0
    notes: tuple[str, ...] = ()  # one per skipped or partly used item: where, which command, why
    speed: float | None = None  # [m/s] the first DO_CHANGE_SPEED
    fence: Fence = Fence()
    seqs: tuple[int, ...] = ()  # uploaded items: the item seq of each waypoint (MISSION_CURRENT, ITEM_REACHED)
    stops: tuple[Stop, ...] = ()  # where the boat holds station or goes home, in the order of the items

    def origin(self) -> tuple[float, float, float]:
        return self.home if self.home is not None else self.waypoints[0]


def _coord(where: str, lat: object, lon: object, alt: object) -> tuple[float, float, float]:
    try:
        la, lo, al = float(lat), float(lon), float(alt)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise PlanError(f"{where}: position must be numbers, got {lat!r}, {lon!r}, {alt!r}") from None
    if not all(math.isfinite(v) for v in (la, lo, al)):
        raise PlanError(f"{where}: position must be finite, got {la!r}, {lo!r}, {al!r}")
    if not (-90.0 <= la <= 90.0 and -180.0 <= lo <= 180.0):
        raise PlanError(f"{where}: latitude/longitude out of range: {la!r}, {lo!r}")
    if la == 0.0 and lo == 0.0:
        raise PlanError(f"{where}: position (0, 0) is not a real position (an unset waypoint?)")
    return la, lo, al


def _from_plan_json(text: str, name: str) -> Plan:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanError(f"{name}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanError(f"{name}: not a QGroundControl plan (fileType must be 'Plan')")
    mission = doc.get("mission")
    if not isinstance(mission, dict) or not isinstance(mission.get("items"), list):
        raise PlanError(f"{name}: mission.items: missing or not a list")
    home = None
    if "plannedHomePosition" in mission:
        php = mission["plannedHomePosition"]
        if not (isinstance(php, list) and len(php) == 3):
            raise PlanError(f"{name}: mission.plannedHomePosition: expected [lat, lon, alt], got {php!r}")
        home = _coord(f"{name}: mission.plannedHomePosition", *php)
    items = mission["items"]
    if len(items) > MAX_ITEMS:
        raise PlanError(f"{name}: mission.items: more than {MAX_ITEMS} items")
    reader = _Items(name)
    for i, item in enumerate(items):
        where = f"{name}: mission.items[{i}]"
        if not isinstance(item, dict):
            raise PlanError(f"{where}: expected an object, got {type(item).__name__}")
        if item.get("type") == "ComplexItem":
            kind = item.get("complexItemType", "?")
            generated = item.get("TransectStyleComplexItem", {})
            inner = generated.get("Items") if isinstance(generated, dict) else None
            if not isinstance(inner, list):
                raise PlanError(f"{where}: complex item {kind!r} is not supported: it stores no generated items "
                                "(only surveys and corridor scans keep them, under TransectStyleComplexItem.Items)")
            if len(inner) > MAX_ITEMS:
                raise PlanError(f"{where}: complex item {kind!r}: more than {MAX_ITEMS} items")
            for j, sub in enumerate(inner):
                sub_where = f"{where} ({kind}).TransectStyleComplexItem.Items[{j}]"
                if not isinstance(sub, dict):
                    raise PlanError(f"{sub_where}: expected an object, got {type(sub).__name__}")
                reader.item(sub_where, sub.get("command"), sub.get("params"))
            continue
        reader.item(where, item.get("command"), item.get("params"))
    fence = _fence(name, doc.get("geoFence"))
    return Plan(name, reader.waypoints, home, len(reader.notes), tuple(reader.notes), reader.speed, fence,
                stops=tuple(reader.stops))


class _Items:
    """Mission items in order -> waypoints, the speed, and a note for each item not used as it stands."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.waypoints: list[tuple[float, float, float]] = []
        self.speed: float | None = None
        self.notes: list[str] = []
        self.stops: list[Stop] = []
        self.returned = False  # a NAV_RETURN_TO_LAUNCH ends what is followed
        self.loitered = False  # the last point was a loiter's

    def item(self, where: str, command: object, params: object, seq: int = -1) -> None:
        if command in WAYPOINT_COMMANDS or command == MAV_CMD_DO_CHANGE_SPEED:
            if not (isinstance(params, list) and len(params) == 7):
                raise PlanError(f"{where}.params: expected 7 numbers, got {params!r}")
        if self.returned:
            self.notes.append(f"{where}: {command_name(command)} skipped: it comes after the return home")
        elif command in WAYPOINT_COMMANDS:
            point = _coord(where, params[4], params[5], params[6])  # type: ignore[index]
            same = bool(self.waypoints) and all(abs(a - b) < 1e-7 for a, b in zip(point[:2], self.waypoints[-1][:2],
                                                                                  strict=True))
            loiter = command in (MAV_CMD_NAV_LOITER_UNLIM, MAV_CMD_NAV_LOITER_TIME)
            if not (same and (loiter or self.loitered)):  # a loiter on the waypoint before or after it holds
                self.waypoints.append(point)  # there: one point of the path
            self.loitered = loiter
            self._hold(where, command, params[0], seq)  # type: ignore[index]
        elif command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if self.waypoints:
                self.stops.append(Stop(len(self.waypoints) - 1, "return", 0.0, where, seq))
                self.returned = True
            else:
                self.notes.append(f"{where}: {command_name(command)} skipped: no waypoint before it")
        elif command == MAV_CMD_DO_CHANGE_SPEED:
            self.change_speed(where, params[1])  # type: ignore[index]
        else:
            self.notes.append(f"{where}: {command_name(command)} skipped: only waypoints and speed changes "
                              "shape a path to follow")

    def _hold(self, where: str, command: object, param1: object, seq: int) -> None:
        """A loiter's (or a waypoint's hold time's) stop at the waypoint just added."""
        if command == MAV_CMD_NAV_LOITER_UNLIM:
            self.stops.append(Stop(len(self.waypoints) - 1, "hold", math.inf, where, seq))
            return
        if command not in (MAV_CMD_NAV_LOITER_TIME, MAV_CMD_NAV_WAYPOINT):
            return
        try:
            seconds = float(param1)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise PlanError(f"{where}: {command_name(command)} hold time (param1) must be a number, got "
                            f"{param1!r}") from None
        if not (math.isfinite(seconds) and 0.0 <= seconds <= MAX_HOLD_S):
            raise PlanError(f"{where}: {command_name(command)} hold time (param1) must be 0 to {MAX_HOLD_S:g} s, "
                            f"got {seconds!r}")
        if seconds > 0.0:
            self.stops.append(Stop(len(self.waypoints) - 1, "hold", seconds, where, seq))

    def change_speed(self, where: str, value: object) -> None:
        try:
            speed = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise PlanError(f"{where}: DO_CHANGE_SPEED speed must be a number, got {value!r}") from None
        if not (math.isfinite(speed) and speed > 0):
            self.notes.append(f"{where}: {command_name(MAV_CMD_DO_CHANGE_SPEED)} with speed {speed!r} "
                              "skipped: not a speed > 0 (-1 means 'no change')")
        elif self.speed is None:
            self.speed = speed
        elif speed != self.speed:
            self.notes.append(f"{where}: {command_name(MAV_CMD_DO_CHANGE_SPEED)} to {speed:g} m/s skipped: a "
                              f"mission has one desired speed, the first ({self.speed:g} m/s)")


def _fence(name: str, fence: object) -> Fence:
    """QGroundControl's geoFence (version 2: circles and polygons, each with inclusion)."""
    if fence is None:
        return Fence()
    where = f"{name}: geoFence"
    if not isinstance(fence, dict):
        raise PlanError(f"{where}: expected an object, got {type(fence).__name__}")
    circles, polygons = [], []
    for i, c in enumerate(fence.get("circles", []) or []):
        w = f"{where}.circles[{i}]"
        circle = c.get("circle") if isinstance(c, dict) else None
        if not (isinstance(circle, dict) and isinstance(circle.get("center"), list) and len(circle["center"]) == 2):
            raise PlanError(f"{w}: expected {{\"circle\": {{\"center\": [lat, lon], \"radius\": R}}}}, got {c!r}")
        lat, lon, _ = _coord(w, circle["center"][0], circle["center"][1], 0.0)
        radius = circle.get("radius")
        if not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius > 0):
            raise PlanError(f"{w}.circle.radius: must be a number > 0 [m], got {radius!r}")
        circles.append((lat, lon, float(radius), bool(c.get("inclusion", True))))
    for i, p in enumerate(fence.get("polygons", []) or []):
        w = f"{where}.polygons[{i}]"
        pts = p.get("polygon") if isinstance(p, dict) else None
        if not (isinstance(pts, list) and len(pts) >= 3 and len(pts) <= MAX_ITEMS):
            raise PlanError(f"{w}.polygon: expected at least 3 [lat, lon] vertices, got {pts!r}"[:200])
        verts = []
        for j, v in enumerate(pts):
            if not (isinstance(v, list) and len(v) == 2):
                raise PlanError(f"{w}.polygon[{j}]: expected [lat, lon], got {v!r}")
            verts.append(_coord(f"{w}.polygon[{j}]", v[0], v[1], 0.0)[:2])
        polygons.append((tuple(verts), bool(p.get("inclusion", True))))
    return Fence(tuple(circles), tuple(polygons))


def _from_wpl(text: str, name: str) -> Plan:
    lines = text.splitlines()
    if not lines or not lines[0].strip().startswith("QGC WPL 110"):
        raise PlanError(f"{name}: line 1: expected the header 'QGC WPL 110', got {lines[0][:40]!r}" if lines
                        else f"{name}: empty file")
    if len(lines) > MAX_ITEMS:
        raise PlanError(f"{name}: more than {MAX_ITEMS} lines")
    home = None
    reader = _Items(name)
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = line.split("\t") if "\t" in line else line.split()
        if len(fields) != 12:
            raise PlanError(f"{name}: line {n}: expected 12 fields, got {len(fields)}: {line[:60]!r}")
        try:
            seq, command = int(fields[0]), int(fields[3])
        except ValueError:
            raise PlanError(f"{name}: line {n}: index and command must be integers: {line[:60]!r}") from None
        if seq == 0:  # ArduPilot writes home as item 0
            home = _coord(f"{name}: line {n} (home)", fields[8], fields[9], fields[10])
            continue
        reader.item(f"{name}: line {n}", command, fields[4:11])
    return Plan(name, reader.waypoints, home, len(reader.notes), tuple(reader.notes), reader.speed,
                stops=tuple(reader.stops))


def read_plan(path: str | Path, min_waypoints: int = 2) -> Plan:
    """Read a .plan or WPL file (told apart by content)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise PlanError(f"{p}: no such waypoint file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PlanError(f"{p}: cannot read: {exc}") from None
    name = p.name
    plan = _from_wpl(text, name) if text.lstrip().startswith("QGC WPL") else _from_plan_json(text, name)
    if len(plan.waypoints) < min_waypoints:
        raise PlanError(f"{name}: {len(plan.waypoints)} waypoint item(s) (NAV_WAYPOINT, NAV_SPLINE_WAYPOINT); "
                        f"a path needs at least {min_waypoints}")
    return plan


# --------------------------------------------------------------------- MAVLink mission items


class ItemError(PlanError):
    """An uploaded item that cannot be used; ``result`` is the MAV_MISSION_RESULT that says which field."""

    def __init__(self, message: str, result: int) -> None:
        super().__init__(message)
        self.result = result


def plan_from_items(items: Sequence[Item], source: str = "the uploaded plan", fence: Sequence[Item] = (),
                    min_waypoints: int = 2) -> Plan:
    """A MAVLink mission (MISSION_ITEM_INT items, item 0 the vehicle's home, as ArduPilot keeps it) as a plan, by
    the rules of the file readers: waypoints and spline waypoints become the path's waypoints, the first
    DO_CHANGE_SPEED the speed, every other item a note naming it. ``fence``: the vehicle's
    MAV_MISSION_TYPE_FENCE items (polygons and circles). ItemError names the item and the field."""
    reader = _Items(source)
    home: tuple[float, float, float] | None = None
    seqs: list[int] = []
    for it in items:
        where = f"{source}: item {it.seq}"
        lat, lon = it.x * 1e-7, it.y * 1e-7
        if it.seq == 0:  # the vehicle's home (all zero until a fix: no home yet)
            if it.frame in GLOBAL_FRAMES and (it.x or it.y) and abs(lat) <= 90 and abs(lon) <= 180:
                home = (lat, lon, float(it.z) if math.isfinite(it.z) else 0.0)
            continue
        if it.command in WAYPOINT_COMMANDS:
            if it.frame not in GLOBAL_FRAMES:
                raise ItemError(f"{where}: {command_name(it.command)} in frame {it.frame}: only global frames "
                                "(latitude, longitude) are supported", UNSUPPORTED_FRAME)
            if not -90.0 <= lat <= 90.0 or (it.x == 0 and it.y == 0):
                raise ItemError(f"{where}: latitude {lat!r} is not a position", INVALID_PARAM5_X)
            if not -180.0 <= lon <= 180.0:
                raise ItemError(f"{where}: longitude {lon!r} is not a position", INVALID_PARAM6_Y)
            hold = it.param1
            if it.command in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LOITER_TIME) and not (
                    math.isfinite(hold) and 0.0 <= hold <= MAX_HOLD_S):
                raise ItemError(f"{where}: {command_name(it.command)} hold time (param1) must be 0 to "
                                f"{MAX_HOLD_S:g} s, got {hold!r}", INVALID_PARAM1)
        elif it.command == MAV_CMD_DO_CHANGE_SPEED and not math.isfinite(it.param2):
            raise ItemError(f"{where}: DO_CHANGE_SPEED with speed {it.param2!r}", INVALID_PARAM2)
        z = it.z if math.isfinite(it.z) else 0.0
        before = len(reader.waypoints)
        reader.item(where, it.command, [it.param1, it.param2, it.param3, it.param4, lat, lon, z], it.seq)
        if len(reader.waypoints) > before:
            seqs.append(it.seq)
    if len(reader.waypoints) < min_waypoints:
        raise ItemError(f"{source}: {len(reader.waypoints)} waypoint item(s) (NAV_WAYPOINT, NAV_SPLINE_WAYPOINT); a "
                        f"path needs at least {min_waypoints}", INVALID)
    return Plan(source, reader.waypoints, home, len(reader.notes), tuple(reader.notes), reader.speed,
                fence_from_items(fence), tuple(seqs), tuple(reader.stops))


def fence_from_items(items: Sequence[Item]) -> Fence:
    """MAV_MISSION_TYPE_FENCE items as a :class:`Fence`: consecutive polygon vertices (param1 = the count) and
    circles (param1 = the radius [m]); return points and anything else are not fences."""
    circles: list[tuple[float, float, float, bool]] = []
    polygons: list[tuple[tuple[tuple[float, float], ...], bool]] = []
    vertices: list[tuple[float, float]] = []
    for it in items:
        lat, lon = it.x * 1e-7, it.y * 1e-7
        if it.command in (FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION):
            if math.isfinite(it.param1) and it.param1 > 0:
                circles.append((lat, lon, float(it.param1), it.command == FENCE_CIRCLE_INCLUSION))
        elif it.command in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION):
            vertices.append((lat, lon))
            n = int(it.param1) if math.isfinite(it.param1) else 0
            if n >= 3 and len(vertices) >= n:
                polygons.append((tuple(vertices[-n:]), it.command == FENCE_POLYGON_INCLUSION))
                vertices = []
    return Fence(tuple(circles), tuple(polygons))


def _f32(x: float) -> float:
    """x as MAVLink's float fields carry it, so that an item sent and read back compares equal."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def sample_path(path: PathShape, lo: float, hi: float, tol_m: float = SAMPLE_TOL_M,
                max_points: int = 100_000) -> list[float]:
    """Parameters theta from lo to hi whose polyline stays within tol_m of the path: each chord is split until
    the path's points between its ends (at 16 parameters) lie within tol_m of it."""
    def off(a: float, b: float) -> float:
        (ax, ay), (bx, by) = path.point(a), path.point(b)
        dx, dy = bx - ax, by - ay
        length2 = dx * dx + dy * dy
        worst = 0.0
        for k in range(1, 16):
            px, py = path.point(a + (b - a) * k / 16)
            t = 0.0 if length2 == 0.0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / length2))
            worst = max(worst, math.hypot(ax + t * dx - px, ay + t * dy - py))
        return worst

    out = [lo]
    stack = [(lo, hi)]
    while stack:  # depth first from the start: out stays in order
        a, b = stack.pop()
        if off(a, b) > tol_m and b - a > 1e-9 and len(out) < max_points:
            m = 0.5 * (a + b)
            stack += [(m, b), (a, m)]
        else:
            out.append(b)
    return out


def items_from_path(path: PathShape, lo: float, hi: float, origin: tuple[float, float, float], u_d: float,
                    home: tuple[float, float, float] | None = None, tol_m: float = SAMPLE_TOL_M) -> list[Item]:
    """A path (theta lo..hi) as MAVLink mission items a ground station draws: item 0 home (default the origin),
    a DO_CHANGE_SPEED to u_d [m/s], then NAV_WAYPOINTs at :func:`sample_path`'s points, about the origin (lat,
    lon [deg], alt [m]) of the path's NED frame. Drawn as straight lines between waypoints, it stays within
    tol_m of the path (the points are rounded to 1e-7 degree, about 1 cm)."""
    from mission.geodesy import ned_to_geodetic

    lat0, lon0, _ = origin
    hlat, hlon, halt = home if home is not None else origin

    def item(seq: int, frame: int, command: int, p2: float, lat: float, lon: float, z: float) -> Item:
        return Item(seq, frame, command, 0, 1, 0.0, _f32(p2), 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), _f32(z))

    items = [item(0, 0, MAV_CMD_NAV_WAYPOINT, 0.0, hlat, hlon, halt),
             item(1, MAV_FRAME_MISSION, MAV_CMD_DO_CHANGE_SPEED, u_d, 0.0, 0.0, 0.0)._replace(param1=1.0, param3=-1.0)]
    for theta in sample_path(path, lo, hi, 0.8 * tol_m):  # a margin for the rounding and between the checks
        lat, lon = ned_to_geodetic(*path.point(theta), lat0, lon0)
        items.append(item(len(items), MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_WAYPOINT, 0.0, lat, lon, 0.0))
    return items


def wpl_text(items: Sequence[Item]) -> str:
    """Mission items as a QGC WPL 110 file (what MAVProxy's ``wp save`` writes; :func:`read_plan` and
    ``asv-mission convert`` read it): per line seq, current, frame, command, param1-4, x, y, z, autocontinue,
    tab-separated, latitude and longitude in degrees."""
    lines = ["QGC WPL 110"]
    for it in items:
        glob = it.frame in GLOBAL_FRAMES
        x, y = (f"{it.x * 1e-7:.8f}", f"{it.y * 1e-7:.8f}") if glob else (f"{it.x * 1e-4:g}", f"{it.y * 1e-4:g}")
        fields = [str(it.seq), str(it.current), str(it.frame), str(it.command),
                  *(f"{p:.8g}" for p in (it.param1, it.param2, it.param3, it.param4)), x, y, f"{it.z:.6g}",
                  str(it.autocontinue)]
        lines.append("\t".join(fields))
    return "\n".join(lines) + "\n"


def items_from_wpl(text: str, source: str = "<waypoints>") -> list[Item]:
    """A QGC WPL 110 file's lines as mission items, as a ground station uploads them (:func:`wpl_text`'s inverse;
    latitude and longitude of a global frame in 1e-7 degrees). PlanError names a line that is not one."""
    lines = text.splitlines()
    if not lines or not lines[0].strip().startswith("QGC WPL 110"):
        raise PlanError(f"{source}: line 1: expected the header 'QGC WPL 110'")
    out = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        f = line.split("\t") if "\t" in line else line.split()
        if len(f) != 12:
            raise PlanError(f"{source}: line {n}: expected 12 fields, got {len(f)}")
        try:
            frame = int(f[2])
            x, y = float(f[8]), float(f[9])
            scale = 1e7 if frame in GLOBAL_FRAMES else 1e4
            out.append(Item(int(f[0]), frame, int(f[3]), int(f[1]), int(f[11]), *(float(v) for v in f[4:8]),
                            round(x * scale), round(y * scale), float(f[10])))
        except ValueError:
            raise PlanError(f"{source}: line {n}: not numbers: {line[:60]!r}") from None
    return out
