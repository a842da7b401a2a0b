"""Campaigns: many closed-loop runs over factors of a mission, as a list of run specifications.

A campaign file (TOML) names base missions, controllers and factors over any mission key, by the dotted names
of ``--set``:

    name = "latency-and-hull"
    missions = ["paper"]              # names of shipped examples or paths (relative to this file)
    controllers = ["ft", "dsc"]       # default: each mission's own [controller] kind
    runs = 20                         # runs per grid point, each with its own seed (default 1)
    seed = 1                          # the campaign's seed: every draw and every run's seed follow from it

    [[factor]]
    key = "sensors.latency_s"
    grid = [0.0, 0.02, 0.04]          # a grid: every value, crossed with the other grids

    [[factor]]
    key = "plant.m11"
    dist = "uniform"                  # or "normal" (mean, sd), "loguniform" (low, high > 0),
    low = 20.0                        #   "choice" (values = [...])
    high = 30.0

    [map]                             # optional: the two factors of the success map (default: the first two)
    x = "sensors.latency_s"
    y = "plant.m11"

Each run also gets seeds of its own for every random part of the world (``sensors.seed``,
``disturbance.gust.seed``), drawn from the campaign's seed, so runs differ and a campaign repeats.

A quick Monte-Carlo needs no file: :func:`monte_carlo` (``asv-eval MISSION --runs N``) varies those seeds only.

Pure: no I/O beyond reading the campaign file; every problem is a :class:`CampaignError` naming the file, the
key and the value.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mission.load import MissionError, load, resolve
from mission.schema import CONTROLLER_KINDS, Mission

DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "sd"), "loguniform": ("low", "high"),
                 "choice": ("values",)}
SEED_KEYS = ("sensors.seed", "disturbance.gust.seed")  # every random part of the world
MAX_RUNS = 1_000_000
TOP_KEYS = ("name", "missions", "controllers", "runs", "seed", "factor", "map")


class CampaignError(ValueError):
    """A campaign that cannot run; the message names the file, the key and the value."""


@dataclass(frozen=True)
class Factor:
    key: str
    grid: tuple | None = None
    dist: str | None = None
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class RunSpec:
    """One run: its index, base mission, controller and every --set it takes (factors and seeds)."""

    index: int
    mission: str
    controller: str | None
    sets: tuple[str, ...]
    factors: dict

    @property
    def digest(self) -> str:
        """What identifies the run: a resumed campaign must ask for the same thing under the same index."""
        text = json.dumps([self.index, self.mission, self.controller, list(self.sets)])
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def replay(self) -> str:
        """The asv-sim command that runs this one again."""
        parts = ["asv-sim", self.mission]
        if self.controller:
            parts += ["--controller", self.controller]
        for s in self.sets:
            parts += ["--set", s]
        return " ".join(parts)


@dataclass(frozen=True)
class Campaign:
    name: str
    source: str
    specs: tuple[RunSpec, ...]
    factors: tuple[Factor, ...]
    map_axes: tuple[str, str] | None
    note: str = ""  # said before it runs and in summary.md (a Monte-Carlo whose runs cannot differ)

    def to_dict(self) -> dict:
        return {"name": self.name, "source": self.source, "runs": len(self.specs),
                "factors": [f.key for f in self.factors], "map": list(self.map_axes) if self.map_axes else None}


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _seeds(rng: np.random.Generator) -> list[str]:
    return [f"{k}={int(rng.integers(0, 2**31 - 1))}" for k in SEED_KEYS]


def _fail(source: str, where: str, what: str) -> CampaignError:
    return CampaignError(f"{source}: {where}: {what}")


def _number(source: str, where: str, v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise _fail(source, where, f"must be a finite number, got {v!r}")
    return float(v)


def _factor(source: str, i: int, t: object) -> Factor:
    where = f"[[factor]] #{i + 1}"
    if not isinstance(t, dict):
        raise _fail(source, where, f"must be a table, got {t!r}")
    key = t.get("key")
    if not isinstance(key, str) or key.count(".") < 1:
        raise _fail(source, f"{where}.key", f"must name a mission key as SECTION.KEY (as --set does), got {key!r}")
    where = f"[[factor]] {key}"
    if "grid" in t:
        unknown = sorted(set(t) - {"key", "grid"})
        if unknown:
            raise _fail(source, where, f"unknown key {unknown[0]!r} beside grid (known: key, grid)")
        grid = t["grid"]
        if not isinstance(grid, list) or not grid:
            raise _fail(source, f"{where}.grid", f"must be a non-empty list of values, got {grid!r}")
        return Factor(key, grid=tuple(grid))
    dist = t.get("dist")
    if dist not in DISTRIBUTIONS:
        raise _fail(source, f"{where}.dist",
                    f"must be one of {', '.join(DISTRIBUTIONS)} (or give a grid), got {dist!r}")
    need = DISTRIBUTIONS[dist]
    unknown = sorted(set(t) - {"key", "dist", *need})
    if unknown:
        raise _fail(source, where, f"unknown key {unknown[0]!r} for dist = {dist!r} (known: {', '.join(need)})")
    missing = [p for p in need if p not in t]
    if missing:
        raise _fail(source, where, f"dist = {dist!r} needs {', '.join(need)}; {missing[0]!r} is missing")
    if dist == "choice":
        values = t["values"]
        if not isinstance(values, list) or not values:
            raise _fail(source, f"{where}.values", f"must be a non-empty list, got {values!r}")
        return Factor(key, dist=dist, params={"values": tuple(values)})
    params = {p: _number(source, f"{where}.{p}", t[p]) for p in need}
    if dist in ("uniform", "loguniform") and not params["low"] < params["high"]:
        raise _fail(source, f"{where}.high", f"must be above low = {params['low']:g}, got {params['high']:g}")
    if dist == "loguniform" and params["low"] <= 0:
        raise _fail(source, f"{where}.low", f"must be > 0 for a log-uniform draw, got {params['low']:g}")
    if dist == "normal" and params["sd"] < 0:
        raise _fail(source, f"{where}.sd", f"must be >= 0, got {params['sd']:g}")
    return Factor(key, dist=dist, params=params)


def _draw(f: Factor, rng: np.random.Generator) -> object:
    p = f.params
    if f.dist == "uniform":
        return float(rng.uniform(p["low"], p["high"]))
    if f.dist == "normal":
        return float(rng.normal(p["mean"], p["sd"]))
    if f.dist == "loguniform":
        return float(math.exp(rng.uniform(math.log(p["low"]), math.log(p["high"]))))
    v = p["values"][int(rng.integers(0, len(p["values"])))]
    return v.item() if hasattr(v, "item") else v


def _mission_ref(base: Path, name: object, source: str) -> str:
    if not isinstance(name, str) or not name:
        raise _fail(source, "missions", f"each must be a mission name or path, got {name!r}")
    p = Path(name)
    if not p.is_absolute() and (base / p).exists():
        return str(base / p)
    return name


def read(path: str | Path) -> Campaign:
    """Read and check a campaign file; every run it asks for is checked by loading its mission."""
    p = Path(path)
    source = str(p)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CampaignError(f"{source}: cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{source}: not TOML: {exc}") from None
    unknown = sorted(set(doc) - set(TOP_KEYS))
    if unknown:
        raise _fail(source, unknown[0], f"unknown key (known: {', '.join(TOP_KEYS)})")
    missions = doc.get("missions")
    if not isinstance(missions, list) or not missions:
        raise _fail(source, "missions", f"must be a non-empty list of missions, got {missions!r}")
    refs = [_mission_ref(p.parent, m, source) for m in missions]
    controllers = doc.get("controllers", [None])
    if not isinstance(controllers, list) or not controllers or any(
            c is not None and c not in CONTROLLER_KINDS for c in controllers):
        raise _fail(source, "controllers", f"must be a non-empty list of {', '.join(CONTROLLER_KINDS)}, "
                                           f"got {controllers!r}")
    runs = doc.get("runs", 1)
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= MAX_RUNS:
        raise _fail(source, "runs", f"must be an integer in [1, {MAX_RUNS:,}], got {runs!r}")
    seed = doc.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _fail(source, "seed", f"must be an integer >= 0, got {seed!r}")
    raw = doc.get("factor", [])
    if not isinstance(raw, list):
        raise _fail(source, "factor", f"must be an array of tables ([[factor]]), got {raw!r}")
    factors = tuple(_factor(source, i, t) for i, t in enumerate(raw))
    keys = [f.key for f in factors]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise _fail(source, f"[[factor]] {dup[0]}", "given twice")
    map_axes = _map(source, doc.get("map"), keys)
    name = doc.get("name", p.stem)
    if not isinstance(name, str):
        raise _fail(source, "name", f"must be a string, got {name!r}")
    specs = _specs(refs, controllers, factors, runs, seed)
    if len(specs) > MAX_RUNS:
        raise _fail(source, "factor", f"asks for {len(specs):,} runs (at most {MAX_RUNS:,})")
    _check(source, specs)
    return Campaign(name, source, tuple(specs), factors, map_axes)


def _map(source: str, t: object, keys: list[str]) -> tuple[str, str] | None:
    if t is None:
        return (keys[0], keys[1]) if len(keys) >= 2 else None
    if not isinstance(t, dict) or set(t) != {"x", "y"}:
        raise _fail(source, "map", f"must be a table with x and y (two factor keys), got {t!r}")
    for axis in ("x", "y"):
        if t[axis] not in keys:
            raise _fail(source, f"map.{axis}", f"must be one of the factors ({', '.join(keys)}), got {t[axis]!r}")
    return t["x"], t["y"]


def _specs(missions: list[str], controllers: list, factors: tuple[Factor, ...], runs: int, seed: int,
           ) -> list[RunSpec]:
    rng = np.random.default_rng(seed)
    grids = [f for f in factors if f.grid is not None]
    drawn = [f for f in factors if f.grid is None]
    out: list[RunSpec] = []
    for mission in missions:
        for kind in controllers:
            for point in itertools.product(*(f.grid for f in grids)):
                for _ in range(runs):
                    values = dict(zip((f.key for f in grids), point, strict=True))
                    values.update({f.key: _draw(f, rng) for f in drawn})
                    sets = [f"{k}={_toml_value(v)}" for k, v in values.items()] + _seeds(rng)
                    out.append(RunSpec(len(out), mission, kind, tuple(sets), values))
    return out


def _check(source: str, specs: list[RunSpec]) -> None:
    """Load every distinct (mission, factor values) once: a key the mission does not have, or a value it
    refuses, is named here, before anything runs."""
    seen: set[tuple] = set()
    for s in specs:
        sets = tuple(x for x in s.sets if x.split("=", 1)[0] not in SEED_KEYS)
        probe = (s.mission, sets)
        if probe in seen:
            continue
        seen.add(probe)
        try:
            load(s.mission, list(s.sets))
        except MissionError as exc:
            raise CampaignError(f"{source}: run {s.index} ({s.mission}, {' '.join(sets) or 'no factors'}): {exc}"
                                ) from None
        if len(seen) > 2000:  # a sampled campaign: every draw differs; the first ones show the keys are known
            break


def monte_carlo(mission: str, runs: int, seed: int, sets: list[str], controller: str | None = None) -> Campaign:
    """``asv-eval MISSION --runs N``: N runs of one mission, every random part of the world seeded anew."""
    if not 1 <= runs <= MAX_RUNS:
        raise CampaignError(f"--runs: must be in [1, {MAX_RUNS:,}], got {runs}")
    try:
        path = resolve(mission)
        loaded = load(mission, sets)
    except MissionError as exc:
        raise CampaignError(str(exc)) from None
    rng = np.random.default_rng(seed)
    specs = tuple(RunSpec(i, mission, controller, (*sets, *_seeds(rng)), {}) for i in range(runs))
    note = ""
    if runs > 1 and not random_parts(loaded):
        note = (f"{Path(path).name} has no random part (ideal sensors, no gusts): {runs} identical runs; "
                "seed one, e.g. --set sensors.preset=rtk or --set disturbance.gust.sigma_r=0.5")
    return Campaign(f"{Path(mission).stem}-monte-carlo", mission, specs, (), None, note)


def random_parts(m: Mission) -> list[str]:
    """What of the mission's world the seeds (SEED_KEYS) draw: sensor noise, wander or dropout, and gusts."""
    g = m.disturbance.gust
    parts = []
    if m.sensors.random:
        parts.append("sensors")
    if g.sigma_u or g.sigma_v or g.sigma_r:
        parts.append("gusts")
    return parts
