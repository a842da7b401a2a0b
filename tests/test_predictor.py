"""Latency compensation (autopilot/predictor.py, autopilot/clock.py): the state carried forward by its measured
age to when the command acts, through the nominal model and the commands in flight."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import PAPER

from autopilot.controller import PathFollowingController
from autopilot.predictor import Predictor
from autopilot.run import RECORD_COLUMNS
from mission.load import MissionError, load
from mission.schema import Disturbance
from sitl.environment import Environment
from sitl.vessel import VesselSim, VesselState
from tools.run import main as run_main
from tools.sim import simulate

LATE = ["sensors.latency_s=0.04"]
UNCOMPENSATED = [*LATE, "estimator.state_age_s=0"]  # the autopilot told the states are fresh


def test_the_prediction_is_the_nominal_model_under_the_commands_in_flight() -> None:
    """Against the vessel's own RK4 (a hull equal to the model, a constant disturbance = d_hat), with the
    command switching twice inside the predicted interval."""
    v = load(PAPER).vessel
    d = (1.5, -0.5, 0.3)
    env = Environment(Disturbance(), v)
    env.time_part = lambda ts: np.tile(d, (len(ts), 1))  # type: ignore[method-assign]  # constant: what the predictor assumes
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
    """Run on the late state as if it were fresh, the paper's laws fall into a limit cycle at the torque limit;
    carried forward by its age (exact in process), the run converges. Measured: 2.10 mm / 0.005 N m at 40 ms,
    4.39 mm / 0.005 N m at 100 ms (uncompensated: never converges)."""
    late = simulate(load(PAPER, UNCOMPENSATED)).metrics()
    fixed = simulate(load(PAPER, LATE)).metrics()
    assert late["t_conv_ye"] is None and late["sat_frac"] > 0.1
    assert fixed["t_conv_ye"] is not None and fixed["t_conv_ye"] < 40.0
    assert fixed["rms_ye"] < 0.004 and fixed["chatter_tau_r"] < 0.1 and fixed["sat_frac"] == 0.0, fixed
    slow = simulate(load(PAPER, ["sensors.latency_s=0.1"])).metrics()
    assert slow["rms_ye"] < 0.01 and slow["chatter_tau_r"] < 0.1 and slow["sat_frac"] == 0.0, slow


def test_a_known_output_delay_is_added_to_the_age() -> None:
    """The same 40 ms, once as the state's age and once as the delay from command to hull, give the same run."""
    a = simulate(load(PAPER, LATE), duration_s=40.0).metrics()
    b = simulate(load(PAPER, [*LATE, "estimator.state_age_s=0", "estimator.output_delay_s=0.04"]),
                 duration_s=40.0).metrics()
    a.pop("wall_time"), b.pop("wall_time")
    assert b == pytest.approx(a, rel=1e-3)  # t + age + 0 against t + 0 + delay: the last bits differ


def test_without_latency_nothing_changes() -> None:
    a = simulate(load(PAPER), duration_s=30.0).metrics()
    b = simulate(load(PAPER, ["estimator.state_age_s=0", "estimator.output_delay_s=0"]), duration_s=30.0).metrics()
    a.pop("wall_time"), b.pop("wall_time")
    assert a == b
    # bit for bit the run before the estimator and the measured age existed (commit abdfafb)
    assert a["rms_ye"] == pytest.approx(1.523418874787917, rel=1e-12)


@pytest.mark.parametrize(("key", "value"), [("state_age_s", "-0.1"), ("output_delay_s", "2"),
                                            ("state_age_s", '"fast"'), ("tau_r_lag_s", "-1")])
def test_a_bad_estimator_time_is_named(key: str, value: str) -> None:
    with pytest.raises(MissionError, match=rf"\[estimator\]\.{key}: must be"):
        load(PAPER, [f"estimator.{key}={value}"])


@pytest.mark.slow
def test_the_pair_compensates_as_asv_sim_does(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert run_main([str(PAPER), "--lockstep", "--duration", "60", "--out", str(out), "--rerun", "off",
                     *(f"--set={s}" for s in LATE)]) == 0
    pair = json.loads((out / "metrics.json").read_text())
    sim = simulate(load(PAPER, LATE), duration_s=60.0).metrics()
    for key in ("t_conv_ye", "rms_ye", "rms_xe", "chatter_tau_r", "peak_tau_r"):
        assert pair[key] == pytest.approx(sim[key], rel=0.01), key
    ages = np.loadtxt(out / "autopilot.csv", delimiter=",", skiprows=1,
                      usecols=RECORD_COLUMNS.index("age"))
    assert np.all(ages == pytest.approx(0.04, abs=1e-6))  # TIMESYNC, asked on the first state: known at once


def test_a_stalled_vehicles_clock_retakes_the_commands_times_and_does_not_hold_the_last_one() -> None:
    """Busy computers: a resume's first state, read 68 ms late at x4, was taken as 0.28 s old, but the
    SITL had stalled too, so the next states came stamped 20 ms apart with their commands due before the first one's.
    Holding that saturated first command until the stamps passed its time spun the paper's hull (surge u fell from
    1.9 to -1.4 m/s here, as in the failed suite's run). The vehicle's time is the fresh state's: the first command
    is taken to have acted from one period before it, and the laws steer on."""
    m = load(PAPER, ['controller.preset="real-boat"', 'estimator.sensors="rtk"'])
    assert m.estimator.state_age_s is None  # the measured age
    sim = VesselSim(m.vessel, Environment(Disturbance(), m.vessel), VesselState(0.0, 20.0, 1.5, 1.9, 0.0, 0.0))
    c = PathFollowingController(m, rate_hz=50.0)
    c.warm()
    taus, u = [], []
    for k in range(300):
        t = 0.02 * k
        s = sim.state.as_tuple()
        taus.append(c.step(t, *s, age_s=0.28 if k == 0 else 0.0))
        if k == 1:
            assert c.diag.t == pytest.approx(0.02) and c.diag.h == pytest.approx(0.02)
            assert [t0 for t0, _, _ in c.history.commands] == pytest.approx([0.0, 0.02])
        u.append(s[3])
        sim.advance(*taus[-1], 0.02)
    assert taus[0][1] < -100.0 and taus[1] != taus[0] and abs(taus[1][1]) < 50.0, taus[:3]
    assert c.rewinds == 1
    assert min(u) > 1.8, min(u)


def test_a_rewind_moves_the_last_command_to_one_period_before_the_fresh_state_and_drops_the_superseded() -> None:
    pred = Predictor(load(PAPER).vessel)
    for cmd in [(1.00, 1.0, -1.0), (1.02, 2.0, -2.0), (1.30, 3.0, -3.0), (1.32, 4.0, -4.0)]:
        pred.sent(*cmd)
    pred.rewind(1.06, 0.02)  # the vehicle is at 1.06: the command sent last acted from 1.04; the one before it never
    assert list(pred.commands) == [(1.00, 1.0, -1.0), (1.02, 2.0, -2.0), pytest.approx((1.04, 4.0, -4.0))]
    pred.rewind(1.03, 0.02)  # not before the command ahead of it
    assert list(pred.commands) == [(1.00, 1.0, -1.0), (1.02, 4.0, -4.0)]
    pred.rewind(1.5, 0.02)  # the clock is not behind: nothing moves
    assert list(pred.commands) == [(1.00, 1.0, -1.0), (1.02, 4.0, -4.0)]
