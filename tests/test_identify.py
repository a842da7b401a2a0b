"""System identification (tools/identify.py): the paper hull's m11..d33 recovered from maneuvers flown in
process on this project's vessel (sitl/vessel.py), with sensor noise; bad logs named."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from autopilot.maneuver import ManeuverProgram
from mission.load import load
from mission.schema import Maneuver, Vessel
from sitl.vessel import VesselSim, VesselState
from tools.identify import NAMES, IdentifyError, Record, identify, load_record

MANEUVERS = Path(__file__).resolve().parent.parent / "mission" / "examples" / "maneuvers.toml"
PAPER_HULL = Vessel()  # Section 5: m11 25.8, m22 33.8, m33 2.76, d11 0.72, d22 0.86, d33 1.9


class _Constant:
    """A constant disturbance (a steady current or wind), body frame."""

    depends_on_heading = False

    def __init__(self, d: tuple[float, float, float]) -> None:
        self.d = d

    def __call__(self, t: float, psi: float) -> tuple[float, float, float]:
        return self.d


def maneuvers(hull: Vessel, bias: tuple[float, float, float], seconds: float | None = None, rate_hz: float = 50.0,
              noise: float = 0.0, seed: int = 1) -> Record:
    """mission/examples/maneuvers.toml's program flown open loop on hull (the commands held between samples);
    u, v, r logged with white noise of noise (m/s, and noise/4 rad/s)."""
    program = ManeuverProgram(load(MANEUVERS).maneuvers)
    sim = VesselSim(hull, _Constant(bias), VesselState(0, 0, 0, 1.0, 0, 0))  # type: ignore[arg-type]
    h = 1.0 / rate_hz
    n = round((seconds or program.duration_s) * rate_hz)
    rng = np.random.default_rng(seed)
    out = np.empty((n, 5))
    for k in range(n):
        s = sim.state
        tau_u, tau_r = program(k * h, s.psi)
        out[k] = (s.u, s.v, s.r, tau_u, tau_r)
        sim.advance(tau_u, tau_r, h)
    t = np.arange(n) * h
    if noise:
        out[:, 0:2] += rng.normal(0.0, noise, (n, 2))
        out[:, 2] += rng.normal(0.0, noise / 4, n)
    return Record(t, out[:, 0], out[:, 1], out[:, 2], out[:, 3], out[:, 4], "maneuvers")


@pytest.mark.parametrize(("noise", "bias"), [
    (0.0, (0.3, 0.2, 0.1)),
    pytest.param(0.02, (0.3, 0.2, 0.1), marks=pytest.mark.slow),  # 0.02 m/s: rtk's
    pytest.param(0.02, (0.0, 0.0, 0.0), marks=pytest.mark.slow),  # calm water: capped at 30 iterations, 27 % off
])
def test_the_paper_hull_is_recovered_from_five_minutes_of_maneuvers(noise: float, bias: tuple) -> None:
    truth = dataclasses.astuple(PAPER_HULL)[:6]
    fit = identify(maneuvers(PAPER_HULL, bias, noise=noise))
    for name, value, true in zip(NAMES, fit.theta, truth, strict=False):
        tol = 0.10 if name in ("m22", "d22") else 0.05  # sway is excited only through turning
        assert value == pytest.approx(true, rel=tol), (name, value, true, fit)
    assert fit.theta[6:] == pytest.approx(bias, abs=0.05)
    assert all(se < 0.02 * th for se, th in zip(fit.stderr[:6], fit.theta[:6], strict=True)), fit.stderr  # the biases are not taken for damping
    assert max(fit.nrmse.values()) < 0.25, fit.nrmse  # over the 5 s pieces, from smoothed noisy first states
    assert fit.poor() == []


def test_a_log_without_excitation_is_named() -> None:
    rec = maneuvers(PAPER_HULL, (0.0, 0.0, 0.0), seconds=20.0)
    still = dataclasses.replace(rec, tau_r=np.zeros_like(rec.tau_r), r=np.zeros_like(rec.r))
    with pytest.raises(IdentifyError, match="no excitation in yaw"):
        identify(still)
    with pytest.raises(IdentifyError, match="at least 200"):
        identify(rec.slice(0, 50))


def test_a_record_without_the_columns_is_named(tmp_path: Path) -> None:
    (tmp_path / "autopilot.csv").write_text("time_usec,u,v\n0,1,0\n")
    with pytest.raises(IdentifyError, match=r"needs the columns .*tau_u"):
        load_record(tmp_path)
    with pytest.raises(IdentifyError, match="cannot read"):
        load_record(tmp_path / "nothing.csv")


# ------------------------------------------------------------------ the maneuvers themselves


def test_the_zigzag_reverses_at_its_switch_heading_and_the_program_ends() -> None:
    m = load(MANEUVERS)
    program = ManeuverProgram(m.maneuvers)
    assert program.duration_s == 300.0
    assert program(0.0, 0.0) == (2.0, 0.0) and program(35.0, 0.0) == (0.5, 0.0)  # speed steps, 30 s each
    zig = program.starts[1]
    assert program(zig, 0.3) == (1.5, 1.0)  # starts to starboard, from its own initial heading 0.3 rad
    assert program(zig + 1, 0.3 + math.radians(19)) == (1.5, 1.0)
    assert program(zig + 2, 0.3 + math.radians(21)) == (1.5, -1.0)  # turned 20 deg: reversed
    assert program(zig + 3, 0.3) == (1.5, -1.0)
    assert program(zig + 4, 0.3 - math.radians(21)) == (1.5, 1.0)
    assert program(program.starts[2] + 1, 2.0) == (2.0, 0.6)  # the turning circle
    bits = {program(program.starts[3] + 3.0 * k + 0.1, 0.0) for k in range(20)}
    assert bits == {(1.0, 1.0), (1.0, -1.0)}  # prbs: both signs
    assert program(300.0, 0.0) == (0.0, 0.0)


@pytest.mark.parametrize(("table", "message"), [
    ('kind = "spin"\nduration_s = 10', r"\[maneuver.0\].kind: must be one of zigzag"),
    ('kind = "zigzag"\nsurge_N = 1', r"\[maneuver.0\].duration_s: missing"),
    ('kind = "zigzag"\nduration_s = 10\nmoment_Nm = 500', r"\[maneuver.0\].moment_Nm: must be within \+-150"),
    ('kind = "speed_steps"\nsteps_N = []', r"\[maneuver.0\].steps_N: must be a non-empty list"),
    ('kind = "turning_circle"\nduration_s = 10\nswitch_deg = 5', r"\[maneuver.0\]: unknown key 'switch_deg'"),
])
def test_a_bad_maneuver_is_named(table: str, message: str) -> None:
    from mission.load import MissionError, loads

    text = MANEUVERS.read_text().split("\n[[maneuver]]")[0] + "\n[[maneuver]]\n" + table + "\n"
    with pytest.raises(MissionError, match=message):
        loads(text, "m.toml")


@pytest.mark.slow
def test_a_weakly_excited_log_is_reported_poorly_identified_not_fitted_silently() -> None:
    """Speed steps and a 0.005 N m pseudo-random moment: nothing turns the hull, so nothing of sway or yaw is
    identifiable; every such parameter is flagged, and the model is seen not to reproduce the log."""
    program = ManeuverProgram((Maneuver("speed_steps", 120.0, steps_N=(2.0, 0.5, 1.5, 1.0), step_s=30.0),
                               Maneuver("prbs", 60.0, surge_N=1.0, moment_Nm=0.005, bit_s=3.0, seed=3)))
    sim = VesselSim(PAPER_HULL, _Constant((0.0, 0.0, 0.0)), VesselState(0, 0, 0, 1.0, 0, 0))  # type: ignore[arg-type]
    rng = np.random.default_rng(1)
    rows = []
    for k in range(9000):
        s = sim.state
        tau_u, tau_r = program(0.02 * k, s.psi)
        rows.append((s.u + rng.normal(0, 0.02), s.v + rng.normal(0, 0.02), s.r + rng.normal(0, 0.005), tau_u, tau_r))
        sim.advance(tau_u, tau_r, 0.02)
    a = np.array(rows)
    fit = identify(Record(np.arange(9000) * 0.02, *a.T))
    assert {"m22", "m33", "d22", "d33"} <= set(fit.poor()), (fit.theta, fit.stderr)
