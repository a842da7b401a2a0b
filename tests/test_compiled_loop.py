"""The compiled closed loop (tools/compiled_loop.py) against the interpreted one, which is the reference."""

from __future__ import annotations

import math
import types
from pathlib import Path

import numba
import numpy as np
import pytest

from mission import expr, paths, shapes
from mission.load import load
from mission.paths import FormulaPath
from mission.paths import Path as MissionPath
from tools import compiled_loop
from tools.harness.worlds import REALISTIC
from tools.sim import DivergedError, simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = str(ROOT / "mission/examples/paper.toml")
MOTORBOAT = str(ROOT / "mission/examples/motorboat.toml")

FORMULAS = (
    ("10*sin(0.1*theta) + theta", "theta"),
    ("20*cos(theta/20) - 3", "-(20*sin(theta/20 + 1))"),
    ("theta", "5*atan2(sin(theta), 2 + cos(theta)) - log(theta + 100)**2 + sqrt(abs(theta) + 1)*theta**3"),
    ("2**(theta/50) + (theta + 30)**1.5", "-(theta - 3)*exp(-theta/100) + tanh(theta/10)/cosh(theta/30) + sinh(theta/90)"),
    ("asin(theta/100) + acos(theta/200) + tan(theta/70)", "atan(theta) * (theta - 1) / (theta + 30)"),
)

compiled_loop.prepare()  # the compile step: the laws' functions registered, a stale cache dropped
run_program_compiled = numba.njit(expr.run_program)  # as the loop compiles it


@pytest.mark.parametrize(("x", "y"), FORMULAS)
def test_a_path_program_gives_the_closures_numbers_to_the_bit(x: str, y: str) -> None:
    path = FormulaPath.from_text(x, y)
    ops, consts, starts, depth = path.program()
    stack = np.zeros(depth)
    for theta in np.linspace(-20.0, 80.0, 101).tolist():
        want = path.eval(theta)
        for run in (expr.run_program, run_program_compiled):
            got = tuple(run(ops, consts, starts[i], starts[i + 1], theta, stack) for i in range(6))
            assert got == want, (x, y, theta, run)


@pytest.mark.parametrize(("text", "at"), [("log(theta)", -1.0), ("sqrt(theta)", -4.0), ("1/theta", 0.0),
                                          ("asin(theta)", 2.0), ("theta**0.5", -1.0), ("exp(theta)", 1000.0),
                                          ("sin(exp(theta))", 1000.0)])
def test_where_a_closure_raises_the_compiled_program_is_not_finite(text: str, at: float) -> None:
    f = expr.Formula.parse(text, "theta")
    with pytest.raises((ValueError, OverflowError, ZeroDivisionError)):
        f(at)
    ops: list[tuple[int, int]] = []
    consts: list[float] = []
    depth = expr.to_program(f.tree, ops, consts)
    value = run_program_compiled(np.array(ops, dtype=np.int64), np.array([*consts, 0.0]), 0, len(ops), at,
                                 np.zeros(depth))
    assert not math.isfinite(value)


CASES = [
    (PAPER, [], "ft"),
    (PAPER, [], "dsc"),
    (PAPER, [], "pid"),
    (PAPER, ["controller.ft.phi=0.05", "controller.observer.phi=0.02"], "ft"),  # the boundary layers
    (PAPER, ["disturbance.current.north=0.3", "disturbance.current.east=-0.2", "disturbance.gust.sigma_u=3",
             "disturbance.gust.sigma_r=1", "disturbance.gust.seed=7"], "ft"),
    # the missions that name no preset get the real-boat gains, and its rtk filter unless told otherwise
    (MOTORBOAT, ["estimator.sensors=none"], None),  # a [plant] with quadratic damping and thruster lags
    (str(ROOT / "mission/examples/circle.toml"), ["estimator.sensors=none"], None),  # shapes: their formula trees
    (str(ROOT / "mission/examples/lemniscate.toml"), ["estimator.sensors=none"], None),
    # a QGroundControl plan's spline, with harbour.toml's gusts; the blueboat's plan and skid-steer plant
    (str(ROOT / "mission/examples/harbour.toml"), ["estimator.sensors=none"], None),
    (str(ROOT / "mission/examples/blueboat.toml"), ["estimator.sensors=none"], None),
]


@pytest.mark.parametrize(("mission_path", "sets", "kind"), CASES)
def test_the_compiled_loop_gives_the_interpreted_rows(mission_path: str, sets: list[str], kind: str | None) -> None:
    mission = load(mission_path, sets)
    assert compiled_loop.can_run(mission, kind or mission.controller.kind)
    ref = simulate(mission, kind=kind, duration_s=40.0, compiled=False)
    fast = simulate(mission, kind=kind, duration_s=40.0, compiled=True)
    assert isinstance(fast.rows, np.ndarray)  # it did run compiled
    a, b = ref.array(), fast.array()
    assert a.shape == b.shape == (2000, 23)
    np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12)
    assert fast.ended_by == ref.ended_by == "duration"
    m_ref, m_fast = ref.metrics(), fast.metrics()
    for key in ("rms_ye", "t_conv_ye", "chatter_tau_r", "rms_d_err_r"):
        assert m_fast[key] == pytest.approx(m_ref[key], rel=1e-9), key


def test_a_segments_path_runs_compiled_with_the_interpreted_rows(tmp_path: Path) -> None:
    """A line, an arc and a spline joined (the paper's mission otherwise; a spline of two waypoints is straight, so
    that its tangent meets the arc's), through to the end of the path."""
    text = (ROOT / "mission/examples/paper.toml").read_text()
    at, end = text.index("[path]"), text.index("[speed]")
    path = """[path]
kind = "segments"
[[path.segments]]
kind = "line"
start = [0, 0]
heading_deg = 45
length = 60
[[path.segments]]
kind = "arc"
center = [14.142135623730951, 70.71067811865476]
radius = 40
start_deg = -45
sweep_deg = 90
[[path.segments]]
kind = "spline"
waypoints = [[42.42640687119285, 98.99494936611666], [14.142135623730951, 127.27922061357856]]

"""
    file = tmp_path / "segments.toml"
    file.write_text(text[:at] + path + text[end:])
    mission = load(str(file))
    assert compiled_loop.can_run(mission, "ft")
    ref = simulate(mission, compiled=False)
    fast = simulate(mission)
    assert isinstance(fast.rows, np.ndarray) and fast.ended_by == ref.ended_by == "end of path"
    np.testing.assert_array_equal(fast.array(), ref.array())


def test_a_path_that_ends_ends_the_compiled_run_where_it_ends_the_interpreted_one() -> None:
    mission = load(PAPER, ["path.theta_max=60"])
    ref = simulate(mission, compiled=False)
    fast = simulate(mission)
    assert isinstance(fast.rows, np.ndarray)
    assert fast.ended_by == ref.ended_by == "end of path"
    assert len(fast.rows) == len(ref.rows) < 8000
    np.testing.assert_allclose(fast.array(), ref.array(), rtol=1e-9, atol=1e-12)


def test_a_run_that_does_not_stay_plain_is_told_by_the_interpreted_loop() -> None:
    """Forward Euler of the sign() laws diverges at 50 Hz (u <= 0 at t = 1.02 s): the compiled loop stops at
    that tick and the interpreted run gives the message and the rows up to it."""
    mission = load(PAPER, ["controller.discretization=explicit"])
    assert compiled_loop.run(mission, "ft", "explicit", 50.0, 160.0) is None
    with pytest.raises(DivergedError) as ref:
        simulate(mission, compiled=False)
    with pytest.raises(DivergedError) as got:
        simulate(mission)
    assert str(got.value) == str(ref.value)
    assert "u=" in str(got.value) and "<= 0" in str(got.value)
    np.testing.assert_array_equal(got.value.result.array(), ref.value.result.array())


@pytest.mark.parametrize(("sets", "loop"), [(["sensors.preset=rtk"], "world"), (["estimator.output_delay_s=0.02"], "world"),
                                           (["estimator.state_age_s=0.05"], "world"),
                                           (["estimator.yaw_rate_sigma_radps=0.005"], "world"),
                                           (["sensors.position_lag_s=0.03"], "interpreted"),
                                           (["estimator.velocity_lag_s=0.01"], "interpreted")])
def test_a_mission_that_is_not_plain_runs_in_the_world_loop_or_interpreted(sets: list[str], loop: str) -> None:
    mission = load(PAPER, sets)
    assert not compiled_loop.can_run(mission, "ft")
    assert compiled_loop.can_run_world(mission, "ft") is (loop == "world")
    res = simulate(mission, duration_s=2.0)
    assert isinstance(res.rows, np.ndarray if loop == "world" else list)
    assert res.loop == ("compiled" if loop == "world" else "interpreted")


def test_a_maneuver_and_segments_of_segments_are_not_plain() -> None:
    assert not compiled_loop.can_run(load(str(ROOT / "mission/examples/maneuvers.toml")), "ft")
    line = shapes.LinePath(0.0, 0.0, 0.0, 10.0)
    assert shapes.SegmentsPath([shapes.SegmentsPath([line])]).table() is None


SEGMENTS = shapes.SegmentsPath([shapes.LinePath(0.0, 0.0, 0.0, 50.0), shapes.ArcPath(50.0, 20.0, 20.0, -math.pi / 2, math.pi / 2),
                                shapes.SplinePath([(70.0, 20.0), (70.0, 40.0), (60.0, 70.0), (65.0, 90.0)])], tol_rad=1.0)
eval_table_compiled = numba.njit(paths.eval_table)


@pytest.mark.parametrize("path", [shapes.SplinePath([(0.0, 0.0), (30.0, 5.0), (40.0, 40.0), (10.0, 60.0)]),
                                  shapes.SplinePath([(1.0, 2.0), (4.0, -2.0)]), SEGMENTS],
                         ids=["spline", "two-waypoint spline", "line-arc-spline segments"])
def test_a_path_tables_evaluation_gives_the_paths_eval_to_the_bit(path: MissionPath) -> None:
    """A spline's pieces and a SegmentsPath's look-up, compiled, are its eval's numbers, in and past its
    range (a spline extrapolates its end pieces, segments their end segments)."""
    tab = path.table()
    assert tab is not None
    stack = np.zeros(tab.depth)
    lo, hi = path.theta_range
    for theta in np.linspace(lo - 10.0, hi + 10.0, 1001).tolist():
        got = eval_table_compiled(theta, tab.segmented, tab.start, tab.offset, tab.kind, tab.a, tab.b, tab.ops,
                                  tab.consts, tab.starts, stack, tab.knots, tab.coef)
        assert got == path.eval(theta), theta


@pytest.mark.parametrize("path", [shapes.LinePath(3.0, -2.0, 0.7, 100.0), shapes.ArcPath(1.0, 2.0, 80.0, math.pi, 2 * math.pi),
                                  shapes.ArcPath(1.0, 2.0, 30.0, 0.3, -1.5), shapes.LemniscatePath(0.5, -1.0, 60.0),
                                  shapes.LissajousPath(1.0, 2.0, 40.0, 30.0, 1.0, 2.0, 0.3)],
                         ids=["line", "circle", "arc-ccw", "lemniscate", "lissajous"])
def test_a_shapes_program_gives_its_eval_to_the_bit(path: MissionPath) -> None:
    ops, consts, starts, depth = path.program()
    stack = np.zeros(depth)
    for theta in np.linspace(-10.0, 300.0, 157).tolist():
        got = tuple(run_program_compiled(ops, consts, starts[i], starts[i + 1], theta, stack) for i in range(6))
        assert got == path.eval(theta), theta


@pytest.mark.parametrize("loop", ["run_block", "run_world_block"])
def test_a_changed_law_module_drops_the_cached_machine_code(loop: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Numba's cache tracks only compiled_loop.py; the stamp of the law modules' sources makes it drop the cached
    loop when a law changes, and leaves it alone when none did. The flush is watched as a call: the index file
    alone cannot show it where nothing was cached yet (a fresh checkout, before the loop's first compile)."""
    cache = getattr(compiled_loop, loop)._cache
    stamp = Path(cache._cache_path) / f"compiled_loop.{loop}.laws.sha256"
    compiled_loop._invalidate_stale_cache()
    good = stamp.read_text()
    flushed: list[bool] = []
    monkeypatch.setattr(cache, "flush", lambda: flushed.append(True))
    compiled_loop._invalidate_stale_cache()
    assert flushed == []  # the laws as cached: kept
    stamp.write_text("a law changed")
    compiled_loop._invalidate_stale_cache()
    assert flushed == [True] and stamp.read_text() == good


def test_the_cache_digest_covers_every_module_the_loop_compiles_in() -> None:
    """Numba's cache knows only compiled_loop.py: every other file whose functions run_block calls, directly or
    through the laws, must be in the digest that drops the cache (or an edited law would run its old code)."""
    covered = {m.__name__ for m in compiled_loop.LAW_MODULES} | {"tools.compiled_loop"}
    seen: set[object] = set()
    todo: list[object] = [compiled_loop.run_block.py_func, compiled_loop.run_world_block.py_func,
                          *compiled_loop.COMPILED_IN]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        code, glob = f.__code__, f.__globals__  # type: ignore[attr-defined]
        for name in code.co_names:
            obj = glob.get(name)
            if isinstance(obj, types.ModuleType):
                mod = obj.__name__
            else:
                mod = getattr(obj, "__module__", None) or ""
                obj = getattr(obj, "py_func", obj)  # a Numba dispatcher: its Python source
                if isinstance(obj, types.FunctionType):
                    todo.append(obj)
            if mod.split(".")[0] in ("autopilot", "mission", "sitl", "tools"):
                assert mod in covered, (f.__name__, name, mod)


@pytest.mark.parametrize("sets", [
    REALISTIC,  # bench.robust's: rtk, 40 ms, a heavier, quadratically damped hull with 0.1 s thruster lags
    [*REALISTIC, "estimator.tau_u_lag_s=0.1", "estimator.tau_r_lag_s=0.1"],  # the predictor models the lags
    ["sensors.latency_s=0.06", "estimator.sensors=none", "estimator.output_delay_s=0.02"],  # the predictor alone
])
def test_the_interpreted_loops_compiled_predictor_gives_its_rows_to_the_bit(sets: list[str]) -> None:
    """A truthful world runs interpreted, and two thirds of its time went to the latency predictor's
    RK4 (profiled). asv-sim gives the predictor autopilot/predictor.py's integrate_piece compiled; the rows
    are the pure function's to the bit."""
    m = load("paper-robust", sets)
    assert not compiled_loop.can_run(m, "ft")
    fast = simulate(m, duration_s=40.0).array()
    slow = simulate(m, duration_s=40.0, compiled=False).array()
    assert fast.shape == slow.shape and np.array_equal(fast, slow)
    s, hull = (0.0, 0.0, 0.3, 1.5, 0.1, 0.02), (25.8, 33.8, 2.76, 0.72, 0.86, 1.9, 0.1, -0.2, 0.05)
    from autopilot.predictor import integrate_piece
    for lagged in (False, True):
        args = (s, 0.047, 3.0, -1.0, 2.0, 0.5, 0.1, 0.2, lagged, 0.005, hull)
        assert compiled_loop.integrate_piece(*args) == integrate_piece(*args)


def test_each_run_says_which_loop_ran_it(tmp_path: Path) -> None:
    """a run says in its metrics which loop ran it; asv-eval's summary counts them."""
    from tools.eval import run_one, write_summary
    from tools.sim import main as sim_main

    assert simulate(load("paper")).loop == "compiled"
    assert simulate(load("paper", ["sensors.preset=rtk"])).loop == "compiled"  # the truthful world's loop
    assert simulate(load("paper", ["sensors.position_lag_s=0.03"])).loop == "interpreted"
    assert simulate(load("paper"), compiled=False).loop == "interpreted"
    assert sim_main(["paper", "--duration", "5", "--metrics-json", str(tmp_path / "m.json")]) == 0
    assert '"loop": "compiled"' in (tmp_path / "m.json").read_text()
    spec = {"index": 0, "mission": "paper", "controller": None, "factors": {}, "sets": ["run.duration_s=5"]}
    rows = [run_one(spec), run_one({**spec, "index": 1, "sets": ["run.duration_s=5", "sensors.velocity_lag_s=0.01"]})]
    assert [r["loop"] for r in rows] == ["compiled", "interpreted"]
    from tools import campaign as cp

    specs = tuple(cp.RunSpec(r["run"], "paper", None, (), {}) for r in rows)
    text = write_summary(cp.Campaign("c", "paper", specs, (), None), rows, tmp_path)
    assert "Loop: 1 runs compiled, 1 interpreted" in text


@numba.njit
def _draws(mt: np.ndarray, ws: np.ndarray, n: int) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        out[i] = compiled_loop._random(mt) if i % 7 == 3 else compiled_loop._gauss(mt, ws)
    return out


@pytest.mark.parametrize("seed", [0, 7, 2**40 + 3])
def test_the_compiled_generator_goes_on_with_cpythons_random_to_the_bit(seed: int) -> None:
    """The sensor model's noise, drawn in the compiled loop, is random.Random's: MT19937 and gauss()
    continued from its state (here mid-stream, with a gauss pair half used), past several regenerations."""
    import random

    rng = random.Random(seed)
    for _ in range(1001):
        rng.gauss(0.0, 1.0)
    _, words, gauss_next = rng.getstate()
    mt = np.array(words, dtype=np.int64)
    ws = np.zeros(compiled_loop.WORLD_STATE)
    if gauss_next is not None:
        ws[compiled_loop.W_GAUSS], ws[compiled_loop.W_HAS_GAUSS] = gauss_next, 1.0
    want = [rng.random() if i % 7 == 3 else rng.gauss(0.0, 1.0) for i in range(5000)]
    assert _draws(mt, ws, 5000).tolist() == want


WORLDS = [
    (PAPER, ["sensors.preset=rtk"]),
    ("paper-robust", REALISTIC),  # bench.robust's: rtk, 40 ms, a heavier, quadratically damped hull, 0.1 s lags
    ("paper-robust", [*REALISTIC, "estimator.tau_u_lag_s=0.1", "estimator.tau_r_lag_s=0.1"]),  # the model's lags
    (PAPER, ["sensors.preset=gnss", "estimator.sensors=gnss", "controller.preset=real-boat"]),  # the wander
    (PAPER, ["sensors.preset=rtk", "sensors.rate_hz=10", "sensors.dropout=0.2", "sensors.seed=5",
             "estimator.sensors=rtk"]),  # a slow, lossy link: the filter on several intervals, restarts
    (PAPER, ["sensors.latency_s=0.04", "estimator.state_age_s=0"]),  # told the states are fresh
    (PAPER, ["sensors.latency_s=0.06", "estimator.output_delay_s=0.02"]),  # the predictor alone
    (str(ROOT / "mission/examples/harbour.toml"), []),  # as shipped: ideal sensors, its rtk filter, a spline
]


@pytest.mark.parametrize(("name", "sets"), WORLDS)
def test_a_truthful_world_runs_compiled_with_the_interpreted_rows(name: str, sets: list[str]) -> None:
    """Sensors, the filter and the latency predictor compiled (tools/compiled_loop.py, run_world):
    the rows are the interpreted loop's, to the bit."""
    m = load(name, sets)
    assert not compiled_loop.can_run(m, m.controller.kind) and compiled_loop.can_run_world(m, m.controller.kind)
    fast = simulate(m, duration_s=60.0)
    slow = simulate(m, duration_s=60.0, compiled=False)
    assert fast.loop == "compiled" and slow.loop == "interpreted"
    a, b = slow.array(), fast.array()
    assert a.shape == b.shape and fast.ended_by == slow.ended_by
    np.testing.assert_array_equal(b, a)


def test_a_world_with_a_sensor_lag_runs_interpreted() -> None:
    m = load(PAPER, ["sensors.position_lag_s=0.03"])
    assert not compiled_loop.can_run_world(m, "ft")
    assert simulate(m, duration_s=2.0).loop == "interpreted"
