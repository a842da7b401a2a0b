"""Every mission file loads into a Mission or a clean MissionError, and every mission that loads runs (or
diverges cleanly): the cases a fault campaign found (10,000 mutated files gave 355 tracebacks; 48 of 300
accepted missions crashed when run), then Hypothesis over the same kinds of input."""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission.load import MissionError, loads
from tools.harness.mission_fuzz import mutate, outcome
from tools.sim import DivergedError, simulate

EXAMPLES = sorted((Path(__file__).resolve().parent.parent / "mission" / "examples").glob("*.toml"))
TEXTS = [p.read_text() for p in EXAMPLES]
PAPER = TEXTS[[p.stem for p in EXAMPLES].index("paper")]
CIRCLE = TEXTS[[p.stem for p in EXAMPLES].index("circle")]


def _with(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.mark.parametrize(("text", "message"), [
    (PAPER + "\nnested = " + "[" * 5000 + "]" * 5000 + "\n", "nested too deeply"),
    (_with(PAPER, '"10*sin(0.1*theta) + theta"', '"theta' + "+1" * 997 + '"'), "operations deep (limit 200)"),
    (_with(PAPER, "x = 0.0 ", "x = 1e300 "), "[start].x: must be at most 1e+12 in size, got 1e+300"),
    (_with(PAPER, "x = 0.0 ", "x = 123456789012345678901234567890 "), "[start].x: must be at most"),
    (_with(CIRCLE, "radius = 80.0", "radius = 5e-324"), "[path]"),
    (_with(PAPER, 'd_u = "2*sin(0.5*t + 0.3*pi)"', 'd_u = "1/0"'), "[disturbance].d_u: '1/0' cannot be evaluated"),
    (_with(PAPER, 'd_u = "2*sin(0.5*t + 0.3*pi)"', 'd_u = "1/(t-0.16)"'), "[disturbance].d_u"),
    (_with(PAPER, 'd_r = "2*cos(0.5*t + 0.2*pi)"', 'd_r = "1.7e308"'), "[disturbance].d_r: '1.7e308' is 1.7e+308"),
    (PAPER + "\n[disturbance.gust]\nseed = -1\n", "[disturbance.gust].seed: must be an integer in 0..4294967295"),
    (_with(PAPER, '"10*sin(0.1*theta) + theta"', '"' + "sin(" * 30 + "theta" + ")" * 30 + '"'), "terms (limit"),
    ('name = "p"\n[path]\nkind = "plan"\nfile = "a\\u0000b.plan"\n', "[path].file: must be a file name without"),
], ids=["nested-arrays", "operator-chain", "start-1e300", "start-huge-int", "tiny-radius", "d_u-1/0",
        "d_u-pole", "d_r-1.7e308", "gust-seed-1", "nested-sin-30", "null-byte-plan"])
def test_the_campaigns_crashes_are_clean_errors(text: str, message: str) -> None:
    with pytest.raises(MissionError) as info:
        loads(text, source="m.toml")
    assert message in str(info.value), str(info.value)
    assert str(info.value).startswith("m.toml: ")


def test_a_formula_that_fails_between_the_samples_ends_the_run_as_diverged() -> None:
    """1/(t - 0.0031) is finite at every load-time sample and infinite at one tick of the run: the run
    diverges (exit 3 under asv-sim), it does not raise."""
    text = _with(PAPER, 'd_u = "2*sin(0.5*t + 0.3*pi)"', 'd_u = "1/(t-0.02)"')
    mission = loads(text.replace("duration_s = 160.0", "duration_s = 0.3"), source="m.toml")
    with pytest.raises(DivergedError, match="not finite"):
        simulate(mission, duration_s=0.3, record=False)


MANEUVERS = TEXTS[[p.stem for p in EXAMPLES].index("motorboat-maneuvers")]
ROBUST = TEXTS[[p.stem for p in EXAMPLES].index("paper-robust")]


def test_a_rate_with_no_tick_is_refused_at_load() -> None:
    """[run] rate_hz = 1e-6: asv-mission check raised IndexError in its dry run."""
    with pytest.raises(MissionError, match=r"\[run\]\.rate_hz: must be >= 1 Hz.*got 1e-06"):
        loads(_with(MANEUVERS, "rate_hz = 50.0", "rate_hz = 1e-6"), source="m.toml")


def test_an_absurd_hull_diverges_cleanly_in_sim_and_check(tmp_path: Path) -> None:
    """[vessel] m22 = 1e9 kg: the predictor's cos() of a blown-up heading raised "math domain error"
    (exit 1) in asv-sim and asv-mission check; now the run diverges, exit 3 for both."""
    import subprocess
    import sys

    path = tmp_path / "m22.toml"
    path.write_text(_with(ROBUST, "m22 = 33.8 ", "m22 = 1e9 "))
    for cmd in (["tools.sim", str(path)], ["tools.mission_cli", "check", str(path)]):
        done = subprocess.run([sys.executable, "-m", *cmd], capture_output=True, text=True, timeout=120)
        text = done.stdout + done.stderr
        assert done.returncode == 3, text
        assert "Traceback" not in text and "not finite" in text, text


@pytest.mark.slow
def test_ten_thousand_mutated_missions_give_no_traceback() -> None:
    """The campaign's own count (355 tracebacks in 10,000 before), seeded; the loop runs in a few seconds."""
    rng = random.Random(20261215)
    bad = [o for o in (outcome(mutate(rng.choice(TEXTS), rng)) for _ in range(10_000)) if o.startswith("traceback")]
    assert bad == []


def test_mutated_missions_that_load_run_or_diverge_cleanly() -> None:
    rng = random.Random(7)
    seen: dict[str, int] = {}
    for _ in range(600):
        o = outcome(mutate(rng.choice(TEXTS), rng), run_s=3.0)
        key = o.split(":")[0]
        seen[key] = seen.get(key, 0) + 1
        assert not o.startswith("traceback"), o
    assert seen.get("ran", 0) > 10 and seen.get("error", 0) > 100  # the sample holds both kinds


# ------------------------------------------------------------------ Hypothesis

number = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(min_value=-(2**80), max_value=2**80),
    st.sampled_from([5e-324, 1e300, -1e300, 1.8e308, 0.0, -0.0]),
)


def _toml_number(x: float | int) -> str:
    return repr(x) if not isinstance(x, float) or "e" in repr(x) or "." in repr(x) else f"{x}.0"


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(section=st.sampled_from(["start", "vessel", "run", "safety", "speed", "origin", "disturbance.current"]),
       key=st.sampled_from(["x", "y", "psi", "u", "m11", "d33", "rate_hz", "duration_s", "max_range_m", "u_d",
                            "lat", "north", "max_cross_track_m"]),
       value=number)
def test_any_number_anywhere_loads_or_fails_cleanly(section: str, key: str, value: float) -> None:
    text = PAPER + f"\n[{section}]\n{key} = {_toml_number(value)}\n"
    try:
        loads(text, source="h.toml")
    except MissionError:
        pass


@settings(max_examples=150, deadline=None)
@given(ops=st.lists(st.sampled_from(["+", "-", "*", "/", "**"]), min_size=1, max_size=1100),
       operand=st.sampled_from(["1", "theta", "0", "2.5", "1e300"]))
def test_operator_chains_load_or_fail_cleanly(ops: list[str], operand: str) -> None:
    body = "theta" + "".join(f"{op}{operand}" for op in ops)
    try:
        loads(_with(PAPER, '"10*sin(0.1*theta) + theta"', f'"{body}"'), source="h.toml")
    except MissionError:
        pass


@settings(max_examples=100, deadline=None)
@given(funcs=st.lists(st.sampled_from(["sin", "cos", "exp", "log", "sqrt", "abs", "tanh", "atan", "-"]),
                      min_size=1, max_size=80),
       where=st.sampled_from(["x", "d_u"]))
def test_nested_functions_load_or_fail_cleanly(funcs: list[str], where: str) -> None:
    var = "theta" if where == "x" else "t"
    body = "".join("-(" if f == "-" else f"{f}(" for f in funcs) + var + ")" * len(funcs)
    old = '"10*sin(0.1*theta) + theta"' if where == "x" else '"2*sin(0.5*t + 0.3*pi)"'
    try:
        loads(_with(PAPER, old, f'"{body}"'), source="h.toml")
    except MissionError:
        pass


@settings(max_examples=200, deadline=None)
@given(data=st.binary(min_size=1, max_size=400), at=st.integers(min_value=0, max_value=len(PAPER)))
def test_bytes_cut_into_a_mission_load_or_fail_cleanly(data: bytes, at: int) -> None:
    text = PAPER[:at] + data.decode("utf-8", errors="replace") + PAPER[at:]
    try:
        loads(text, source="h.toml")
    except MissionError:
        pass
