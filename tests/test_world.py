"""The truthful world: [plant] (the true hull), [sensors] (what the vessel reports), --set, metrics from truth,
and one world for asv-sim and the SITL pair."""

from __future__ import annotations

import itertools
import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import PAPER

from mission.load import MissionError, load
from mission.schema import Disturbance, Sensors
from sitl.environment import Environment
from sitl.sensors import SensorModel
from sitl.vessel import VesselSim, VesselState
from tools.run import main as run_main
from tools.sim import simulate

WORLD = ["sensors.preset=rtk", "sensors.latency_s=0.02", "plant.m11=33.5", "plant.d11_q=0.5",
         "plant.tau_u_lag_s=0.05", "sensors.dropout=0.05", "sensors.rate_hz=25", "sensors.seed=3"]


def test_a_mission_that_names_the_ideal_world_runs_exactly_as_one_that_does_not(tmp_path: Path) -> None:
    m = load(PAPER)
    v = m.vessel
    explicit = tmp_path / "explicit.toml"
    explicit.write_text(PAPER.read_text() + f"\n[plant]\nm11 = {v.m11}\nd33 = {v.d33}\nd11_q = 0.0\n"
                        '\n[sensors]\npreset = "ideal"\nlatency_s = 0.0\n')
    a = simulate(m, duration_s=40.0).metrics()
    b = simulate(load(explicit), duration_s=40.0).metrics()
    a.pop("wall_time"), b.pop("wall_time")
    assert a == b
    assert a["rms_ye_measured"] == a["rms_ye"] and a["sat_frac"] == 0.0


def test_latency_is_the_issues_limit_cycle_and_the_metrics_come_from_truth() -> None:
    """40 ms of state latency: the paper's controller falls into its torque-limit cycle (the issue measured
    522 mm and 42 N m); white noise alone leaves the true error below the believed one."""
    late = simulate(load(PAPER, ["sensors.latency_s=0.04", "estimator.state_age_s=0"])).metrics()  # taken as fresh
    assert late["rms_ye"] > 0.3 and late["chatter_tau_r"] > 20.0 and late["sat_frac"] > 0.05, late
    noisy = simulate(load(PAPER, ["sensors.preset=rtk"])).metrics()
    assert noisy["rms_ye"] != noisy["rms_ye_measured"]  # the truth is not what the autopilot believed
    assert noisy["chatter_tau_r"] > 100 * simulate(load(PAPER)).metrics()["chatter_tau_r"]


@pytest.mark.slow
def test_the_pair_in_lockstep_measures_what_asv_sim_measures_in_a_truthful_world(tmp_path: Path) -> None:
    """Noise, latency, a lower output rate, dropouts, a heavier hull with quadratic damping and a thruster lag:
    the same seed gives the same world in both harnesses (measured: every metric within 0.1 %)."""
    out = tmp_path / "run"
    args = [str(PAPER), "--lockstep", "--duration", "60", "--out", str(out), "--rerun", "off"]
    assert run_main(args + [f"--set={s}" for s in WORLD]) == 0
    pair = json.loads((out / "metrics.json").read_text())
    sim = simulate(load(PAPER, WORLD), duration_s=60.0).metrics()
    for key, value in sim.items():
        if key in ("wall_time", "steps", "sim_time") or value is None:
            continue
        assert pair[key] == pytest.approx(value, rel=0.01, abs=1e-4), key
    assert abs(pair["steps"] - sim["steps"]) <= 2
    kept = (out / "mission.toml").read_text()
    assert "latency_s = 0.02" in kept and "m11 = 33.5" in kept and "--set sensors.preset=rtk" in kept
    assert load(out / "mission.toml").sensors == load(PAPER, WORLD).sensors


def test_sensor_noise_wander_latency_rate_and_dropout_are_what_they_say() -> None:
    cfg = Sensors(position_sigma_m=0.1, heading_sigma_rad=0.01, velocity_sigma_mps=0.05, yaw_rate_sigma_radps=0.02,
                  latency_s=0.04, dropout=0.2, seed=1)
    s = SensorModel(cfg)
    got = []
    for k in range(20000):
        t = 0.02 * k
        s.sample(t, (0.0, 0.0, 0.0, 2.0, 0.0, 0.0))
        m = s.released(t)
        if m is not None:
            assert m.t == pytest.approx(t - 0.04)  # stamped with its sample time, released 40 ms later
            got.append(m)
    assert len(got) / 20000 == pytest.approx(0.8, abs=0.01)  # 20 % dropped
    assert statistics.pstdev(m.x for m in got) == pytest.approx(0.1, rel=0.03)
    assert statistics.pstdev(m.psi for m in got) == pytest.approx(0.01, rel=0.03)
    assert statistics.pstdev(m.u for m in got) == pytest.approx(0.05, rel=0.03)
    assert statistics.pstdev(m.r for m in got) == pytest.approx(0.02, rel=0.03)
    again = SensorModel(cfg)  # seeded: the same world twice
    first = [(again.sample(0.02 * k, (0.0,) * 6), again.released(0.02 * k))[1] for k in range(50)]
    assert [m.x for m in first if m is not None] == [m.x for m in got[:len([f for f in first if f])]]
    # output rate and Gauss-Markov wander
    w = SensorModel(Sensors(rate_hz=10.0, position_wander_sigma_m=1.0, position_wander_tau_s=5.0, seed=2))
    out = [w.released(0.02 * k) for k in range(100_000) if w.sample(0.02 * k, (0.0,) * 6) or True]
    taken = [m for m in out if m is not None]
    assert len(taken) == pytest.approx(20_000, abs=2)  # 10 Hz over 2,000 s of 50 Hz steps
    xs = [m.x for m in taken]
    assert statistics.pstdev(xs) == pytest.approx(1.0, rel=0.15)
    lag1 = sum(a * b for a, b in itertools.pairwise(xs)) / sum(a * a for a in xs)
    assert lag1 == pytest.approx(math.exp(-0.1 / 5.0), abs=0.01)  # correlated over tau, sample to sample


def test_a_lagging_position_and_velocity_are_the_true_ones_of_then() -> None:
    """A steady turn (u = 2 m/s, r = 0.2 rad/s): the position is the true one 37.5 ms earlier, interpolated between
    the 20 ms steps; the velocity is the NED velocity of 17.5 ms earlier in the body frame of now, so the turn shows
    as a sway of -u sin(r lag); the heading and the yaw rate are those of now."""
    s = SensorModel(Sensors(position_lag_s=0.0375, velocity_lag_s=0.0175))
    R, u, r = 10.0, 2.0, 0.2

    def state(t: float) -> tuple[float, ...]:
        psi = r * t
        return (R * math.sin(psi), R * (1.0 - math.cos(psi)), psi, u, 0.0, r)

    for k in range(60):
        t = 0.02 * k
        s.sample(t, state(t))
        m = s.released(t)
        assert m is not None and m.t == t and m.psi == pytest.approx(state(t)[2], abs=1e-6) and m.r == pytest.approx(r)
    t = 0.02 * 59
    a, b = state(t - 0.04), state(t - 0.02)  # 37.5 ms back lies between these two steps
    w = (0.0375 - 0.02) / 0.02
    assert m.x == pytest.approx(b[0] + w * (a[0] - b[0]), abs=1e-5)
    assert m.y == pytest.approx(b[1] + w * (a[1] - b[1]), abs=1e-5)
    assert m.v == pytest.approx(-u * math.sin(r * 0.0175), rel=1e-3)  # the interpolated chord: to 1e-3
    assert m.u == pytest.approx(u * math.cos(r * 0.0175), rel=1e-5)
    assert not Sensors(position_lag_s=0.03).ideal and not Sensors(velocity_lag_s=0.01).ideal


def test_the_autopilot_brings_a_lagging_position_and_velocity_to_the_stamp() -> None:
    """ArduPilot SITL's EKF3 lags (docs/real-boat.md) in the truthful world: the paper's hull is 12.9 mm off its
    path instead of 1.6 mm (measured); told the lags ([estimator]), the autopilot gets back to 2.2 mm. Told only
    the velocity's, it does worse than told neither (24 mm): the two lags partly cancel."""
    world = ["sensors.latency_s=0.0125", "sensors.position_lag_s=0.0375", "sensors.velocity_lag_s=0.0175"]
    told = ["estimator.position_lag_s=0.0375", "estimator.velocity_lag_s=0.0175"]
    plain = simulate(load(PAPER, world)).metrics()["rms_ye"]
    both = simulate(load(PAPER, world + told)).metrics()["rms_ye"]
    half = simulate(load(PAPER, [*world, told[1]])).metrics()["rms_ye"]
    assert both < 0.3 * plain, (both, plain)
    assert half > plain, (half, plain)
    fresh = simulate(load(PAPER, [world[0], *told])).metrics()["rms_ye"]  # told of lags that are not there
    assert fresh > 3 * both


def test_the_plant_integrates_quadratic_damping_and_thruster_lags() -> None:
    m = load(PAPER, ["plant.d11_q=2.0", "plant.tau_u_lag_s=0.5"])
    p = m.plant
    sim = VesselSim(p, Environment(Disturbance(), p), VesselState(0, 0, 0, 0.0, 0, 0))
    sim.advance(50.0, 0.0, 0.5)  # one lag time constant
    assert sim.tau_act[0] == pytest.approx(50.0 * (1 - math.exp(-1.0)), rel=1e-3)
    for _ in range(200):
        sim.advance(50.0, 0.0, 0.5)
    u_ss = (-p.d11 + math.sqrt(p.d11**2 + 4 * p.d11_q * 50.0)) / (2 * p.d11_q)  # d11 u + d11_q u^2 = tau
    assert sim.state.u == pytest.approx(u_ss, rel=1e-4)
    assert m.vessel.d11 == p.d11 and not hasattr(m.vessel, "d11_q")  # the controller's model is untouched


@pytest.mark.parametrize(("sets", "message"), [
    (["sensors.position_sigma_m=-0.1"], "[sensors].position_sigma_m: must be >= 0, got -0.1"),
    (["sensors.latency_s=200"], "[sensors].latency_s: must be below the run's 160 s, got 200.0"),
    (["sensors.rate_hz=0"], "[sensors].rate_hz: must be > 0 and at most [run] rate_hz = 50 Hz, got 0"),
    (["sensors.preset=lidar"], "[sensors].preset: must be one of ideal, rtk, gnss, ekf, got 'lidar'"),
    (["sensors.dropout=1"], "[sensors].dropout: must be in [0, 1), got 1"),
    (["sensors.position_lag_s=-0.01"], "[sensors].position_lag_s: must be >= 0, got -0.01"),
    (["sensors.velocity_lag_s=2"], "[sensors].velocity_lag_s: must be at most 1 s, got 2.0"),
    (["estimator.position_lag_s=1.5"], "[estimator].position_lag_s: must be in [0, 1] s, got 1.5"),
    (["plant.m11=abc"], "[plant].m11: must be a number, got str 'abc' (with --set plant.m11=abc)"),
    (["plant.mass=3"], "[plant]: unknown key 'mass'"),
    (["controller.ft.k2"], "--set 'controller.ft.k2': expected SECTION.KEY=VALUE"),
    (["speed.u_d.x=1"], "--set 'speed.u_d.x=1': speed.u_d is a value, not a table"),
])
def test_bad_world_input_names_the_key_and_the_value(sets: list[str], message: str) -> None:
    with pytest.raises(MissionError) as info:
        load(PAPER, sets)
    assert message in str(info.value)


@pytest.mark.parametrize("module", ["tools.sim", "sitl.cli", "autopilot.cli", "tools.run"])
def test_every_command_takes_set_and_names_a_bad_one(module: str) -> None:
    r = subprocess.run([sys.executable, "-m", module, str(PAPER), "--set", "sensors.latency_s=-1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "paper.toml: [sensors].latency_s: must be >= 0, got -1.0 (with --set sensors.latency_s=-1)" in r.stderr
