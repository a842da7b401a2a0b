"""Latency compensation ([estimator] latency_s, autopilot/predictor.py): the state carried forward to when the
command acts, through the nominal model and the commands in flight."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import PAPER

from autopilot.predictor import Predictor
from mission.load import MissionError, load
from mission.schema import Disturbance
from sitl.environment import Environment
from sitl.vessel import VesselSim, VesselState
from tools.run import main as run_main
from tools.sim import simulate

LATE = ["sensors.latency_s=0.04"]
COMPENSATED = [*LATE, "estimator.latency_s=0.04"]


def test_the_prediction_is_the_nominal_model_under_the_commands_in_flight() -> None:
    """Against the vessel's own RK4 (a hull equal to the model, a constant disturbance = d_hat), with the
    command switching twice inside the predicted interval."""
    v = load(PAPER).vessel
    d = (1.5, -0.5, 0.3)
    env = Environment(Disturbance(), v)
    env._evaluate = lambda t, psi: d  # type: ignore[method-assign]  # constant: what the predictor assumes
    start = (3.0, -2.0, 0.4, 1.8, 0.1, 0.05)
    sim = VesselSim(v, env, VesselState(*start), max_substep_s=0.001)
    pred = Predictor(v, max_step_s=0.001)
    plan = [(10.00, 40.0, -20.0), (10.02, 60.0, 10.0), (10.04, -5.0, 30.0)]
    for t0, tu, tr in plan:
        pred.sent(t0, tu, tr)
    for _, tu, tr in plan:
        sim.advance(tu, tr, 0.02)
    got = pred.predict(10.0, start, 10.06, d)
    assert got == pytest.approx(sim.state.as_tuple(), abs=1e-9)
    assert pred.predict(10.0, start, 10.0, d) == start  # no interval, no change


def test_compensating_40_and_100_ms_of_latency_ends_the_limit_cycle() -> None:
    """The issue's reference point: a plain forward prediction turned 522 mm / 42 N m into 4 mm / 1.5 N m
    at 40 ms, and 17 mm / 0.65 N m at 100 ms. Measured here: 4.07 mm / 1.38 N m and 17.0 mm / 0.66 N m."""
    late = simulate(load(PAPER, LATE)).metrics()
    fixed = simulate(load(PAPER, COMPENSATED)).metrics()
    assert late["t_conv_ye"] is None and late["sat_frac"] > 0.1
    assert fixed["t_conv_ye"] is not None and fixed["t_conv_ye"] < 40.0
    assert fixed["rms_ye"] < 0.005 and fixed["chatter_tau_r"] < 1.5 and fixed["sat_frac"] == 0.0, fixed
    slow = simulate(load(PAPER, ["sensors.latency_s=0.1", "estimator.latency_s=0.1"])).metrics()
    assert slow["rms_ye"] < 0.02 and slow["chatter_tau_r"] < 1.0 and slow["sat_frac"] == 0.0, slow


def test_without_an_estimator_nothing_changes() -> None:
    a = simulate(load(PAPER), duration_s=30.0).metrics()
    b = simulate(load(PAPER, ["estimator.latency_s=0"]), duration_s=30.0).metrics()
    a.pop("wall_time"), b.pop("wall_time")
    assert a == b


@pytest.mark.parametrize("value", ["-0.1", "2", '"fast"'])
def test_a_bad_estimator_latency_is_named(value: str) -> None:
    with pytest.raises(MissionError, match=r"\[estimator\]\.latency_s: must be"):
        load(PAPER, [f"estimator.latency_s={value}"])


@pytest.mark.slow
def test_the_pair_compensates_as_asv_sim_does(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert run_main([str(PAPER), "--lockstep", "--duration", "60", "--out", str(out), "--rerun", "off",
                     *(f"--set={s}" for s in COMPENSATED)]) == 0
    pair = json.loads((out / "metrics.json").read_text())
    sim = simulate(load(PAPER, COMPENSATED), duration_s=60.0).metrics()
    for key in ("t_conv_ye", "rms_ye", "rms_xe", "chatter_tau_r", "peak_tau_r"):
        assert pair[key] == pytest.approx(sim[key], rel=0.01), key
