"""Load and validate a mission file (TOML) into :class:`mission.schema.Mission`.

Every problem is a :class:`MissionError` whose message names the file, the
key and what is wrong, e.g. ::

    paper.toml: [path].x: unknown name 'thetta' (the variable here is 'theta') at column 12
    paper.toml: [vessel].m11: must be > 0, got -1.0
    paper.toml: [speed]: unknown key 'ud' (known: u_d)

The file format (all keys, units and defaults) is documented in
``mission/README.md``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path
from typing import Any

from mission.expr import Formula, FormulaError
from mission.paths import FormulaPath, PathError
from mission.schema import (
    CONTROLLER_KINDS,
    DISCRETIZATIONS,
    Controller,
    Current,
    Disturbance,
    DSCGains,
    FTGains,
    Guidance,
    Gust,
    Mission,
    ObserverGains,
    Origin,
    PathSpec,
    PIDGains,
    Run,
    Start,
    Vessel,
)


class MissionError(ValueError):
    """A mission file that cannot be used; the message says where and why."""


class _Ctx:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, what: str) -> MissionError:
        return MissionError(f"{self.source}: {where}: {what}" if where else f"{self.source}: {what}")


def _where(section: str, key: str | None = None) -> str:
    return f"[{section}].{key}" if key else f"[{section}]"


def _number(ctx: _Ctx, section: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ctx.fail(_where(section, key), f"must be a number, got {type(value).__name__} {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ctx.fail(_where(section, key), f"must be finite, got {value!r}")
    return out


def _integer(ctx: _Ctx, section: str, key: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ctx.fail(_where(section, key), f"must be an integer, got {type(value).__name__} {value!r}")
    return value


def _formula(ctx: _Ctx, section: str, key: str, value: Any, variable: str) -> Formula:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = repr(_number(ctx, section, key, value))
    if not isinstance(value, str):
        raise ctx.fail(
            _where(section, key), f"must be a formula in {variable} (a string), got {type(value).__name__}"
        )
    try:
        return Formula.parse(value, variable)
    except FormulaError as exc:
        raise ctx.fail(_where(section, key), str(exc)) from None


def _table(ctx: _Ctx, section: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ctx.fail(_where(section), f"must be a table, got {type(value).__name__} {value!r}")
    return value


def _known(ctx: _Ctx, section: str, table: dict[str, Any], known: list[str]) -> None:
    for key in table:
        if key not in known:
            raise ctx.fail(_where(section), f"unknown key {key!r} (known: {', '.join(known)})")


def _scalars(ctx: _Ctx, cls: type, section: str, table: dict[str, Any], skip: tuple[str, ...] = ()) -> Any:
    """Build a dataclass of numeric fields from a table, defaults for absent keys."""
    fields = [f for f in dataclasses.fields(cls) if f.name not in skip]
    _known(ctx, section, {k: v for k, v in table.items() if k not in skip}, [f.name for f in fields])
    kwargs: dict[str, Any] = {}
    for f in fields:
        if f.name not in table:
            continue
        if f.type == "int":
            kwargs[f.name] = _integer(ctx, section, f.name, table[f.name])
        else:
            kwargs[f.name] = _number(ctx, section, f.name, table[f.name])
    return cls(**kwargs)


def _positive(ctx: _Ctx, section: str, obj: Any, names: tuple[str, ...], allow_zero: bool = False) -> None:
    for name in names:
        value = getattr(obj, name)
        if value < 0 or (value == 0 and not allow_zero):
            bound = ">= 0" if allow_zero else "> 0"
            raise ctx.fail(_where(section, name), f"must be {bound}, got {value!r}")


def _exponent(ctx: _Ctx, section: str, obj: Any, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(obj, name)
        if not 0.0 < value < 1.0:
            raise ctx.fail(_where(section, name), f"must be in (0, 1), got {value!r}")


SECTIONS = ["name", "path", "speed", "vessel", "start", "disturbance", "controller", "run", "origin"]


def loads(text: str, source: str = "<mission>") -> Mission:
    """Parse mission text; ``source`` names it in messages."""
    ctx = _Ctx(source)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ctx.fail("", f"not valid TOML: {exc}") from None
    for key in doc:
        if key not in SECTIONS:
            raise ctx.fail("", f"unknown section or key {key!r} (known: {', '.join(SECTIONS)})")

    name = doc.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ctx.fail("name", f"must be a string, got {type(name).__name__}")

    path = _path(ctx, doc.get("path"))

    speed = _table(ctx, "speed", doc.get("speed", {}))
    _known(ctx, "speed", speed, ["u_d"])
    u_d = _number(ctx, "speed", "u_d", speed.get("u_d", 2.0))
    if u_d <= 0:
        raise ctx.fail(_where("speed", "u_d"), f"must be > 0 (LOS guidance needs forward speed), got {u_d!r}")

    vessel = _scalars(ctx, Vessel, "vessel", _table(ctx, "vessel", doc.get("vessel", {})))
    _positive(ctx, "vessel", vessel, tuple(f.name for f in dataclasses.fields(Vessel)))

    start = _scalars(ctx, Start, "start", _table(ctx, "start", doc.get("start", {})))
    if start.u <= 0:
        raise ctx.fail(_where("start", "u"), f"must be > 0 (LOS guidance needs forward speed), got {start.u!r}")

    disturbance = _disturbance(ctx, _table(ctx, "disturbance", doc.get("disturbance", {})))
    controller = _controller(ctx, _table(ctx, "controller", doc.get("controller", {})))

    run = _scalars(ctx, Run, "run", _table(ctx, "run", doc.get("run", {})))
    _positive(ctx, "run", run, ("rate_hz", "duration_s", "max_substep_s", "max_cross_track_m"))
    if run.rate_hz > 2000:
        raise ctx.fail(_where("run", "rate_hz"), f"must be <= 2000 Hz, got {run.rate_hz!r}")
    if run.max_substep_s > 0.002:
        raise ctx.fail(_where("run", "max_substep_s"), f"must be <= 0.002 s, got {run.max_substep_s!r}")

    origin = _scalars(ctx, Origin, "origin", _table(ctx, "origin", doc.get("origin", {})))
    if not -90.0 <= origin.lat <= 90.0:
        raise ctx.fail(_where("origin", "lat"), f"must be in [-90, 90] deg, got {origin.lat!r}")
    if not -180.0 <= origin.lon <= 180.0:
        raise ctx.fail(_where("origin", "lon"), f"must be in [-180, 180] deg, got {origin.lon!r}")
    mission = Mission(name, source, path, u_d, vessel, start, disturbance, controller, run, origin)
    try:
        theta0 = mission.theta_start()
        path.path.eval(theta0)
    except PathError as exc:
        raise ctx.fail("[path]", str(exc)) from None
    if math.hypot(*path.path.eval(theta0)[2:4]) == 0.0:
        raise ctx.fail("[path]", f"path is degenerate (|p'(theta)| = 0) at theta0={theta0:g}")
    return mission


def _path(ctx: _Ctx, table: Any) -> PathSpec:
    if table is None:
        raise ctx.fail("[path]", "missing: a mission needs [path] x = \"...\", y = \"...\"")
    table = _table(ctx, "path", table)
    known = ["x", "y", "theta0", "theta_min", "theta_max"]
    _known(ctx, "path", table, known)
    for key in ("x", "y"):
        if key not in table:
            raise ctx.fail(_where("path", key), "missing (a formula in theta)")
    x = _formula(ctx, "path", "x", table["x"], "theta")
    y = _formula(ctx, "path", "y", table["y"], "theta")
    try:
        fpath = FormulaPath(x, y)
    except FormulaError as exc:
        raise ctx.fail("[path]", str(exc)) from None
    theta0 = _number(ctx, "path", "theta0", table["theta0"]) if "theta0" in table else None
    theta_min = _number(ctx, "path", "theta_min", table.get("theta_min", 0.0))
    theta_max = _number(ctx, "path", "theta_max", table["theta_max"]) if "theta_max" in table else None
    if theta_max is not None and theta_max <= theta_min:
        raise ctx.fail(_where("path", "theta_max"), f"must be > theta_min = {theta_min:g}, got {theta_max:g}")
    return PathSpec(fpath, theta0, theta_min, theta_max)


def _disturbance(ctx: _Ctx, table: dict[str, Any]) -> Disturbance:
    _known(ctx, "disturbance", table, ["d_u", "d_v", "d_r", "current", "gust"])
    formulas = {
        key: _formula(ctx, "disturbance", key, table[key], "t")
        for key in ("d_u", "d_v", "d_r")
        if key in table
    }
    current_table = _table(ctx, "disturbance.current", table.get("current", {}))
    current = _scalars(ctx, Current, "disturbance.current", current_table)
    gust = _scalars(ctx, Gust, "disturbance.gust", _table(ctx, "disturbance.gust", table.get("gust", {})))
    _positive(ctx, "disturbance.gust", gust, ("sigma_u", "sigma_v", "sigma_r"), allow_zero=True)
    _positive(ctx, "disturbance.gust", gust, ("tau_s",))
    return Disturbance(**formulas, current=current, gust=gust)


def _controller(ctx: _Ctx, table: dict[str, Any]) -> Controller:
    subtables: dict[str, type[Any]] = {
        "guidance": Guidance, "observer": ObserverGains, "ft": FTGains, "dsc": DSCGains, "pid": PIDGains,
    }
    _known(ctx, "controller", table, ["kind", "discretization", *subtables])
    kind = table.get("kind", "ft")
    if kind not in CONTROLLER_KINDS:
        raise ctx.fail(_where("controller", "kind"), f"must be one of {', '.join(CONTROLLER_KINDS)}, got {kind!r}")
    disc = table.get("discretization", "implicit")
    if disc not in DISCRETIZATIONS:
        raise ctx.fail(
            _where("controller", "discretization"), f"must be one of {', '.join(DISCRETIZATIONS)}, got {disc!r}"
        )
    built = {}
    for key, cls in subtables.items():
        section = f"controller.{key}"
        obj = _scalars(ctx, cls, section, _table(ctx, section, table.get(key, {})))
        _positive(ctx, section, obj, tuple(f.name for f in dataclasses.fields(cls) if not f.name.startswith("gamma")))
        built[key] = obj
    _exponent(ctx, "controller.ft", built["ft"], ("gamma", "gamma1", "gamma2"))
    return Controller(kind=kind, discretization=disc, **built)


def load(path: str | Path) -> Mission:
    """Load a mission file; MissionError names the file on any problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError(f"{p}: no such mission file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError(f"{p}: cannot read: {exc}") from None
    return loads(text, source=p.name)


def load_for_cli(path: str | Path, prog: str) -> Mission | None:
    """load(), or None after printing ``PROG: file: [key]: what`` to stderr (the caller exits 2)."""
    try:
        return load(path)
    except MissionError as exc:
        import sys

        print(f"{prog}: {exc}", file=sys.stderr)
        return None
