"""The limit-cycle guard: the detector on made-up commands, the metric on a run, and the autopilot's response over
the wire (lockstep pair on 127.0.0.1): the safe gains, then a hand-back where a law has none."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from conftest import PAPER

from autopilot.gain_policy import safe_gains
from mission.analysis.oscillation import MAX_GAP_S, SPAN_S, LimitCycleDetector, scan
from mission.load import load
from tools.run import main as run_main
from tools.sim import simulate

H = 0.02  # [s] a 50 Hz tick


def _square(period_s: float, seconds: float, amplitude: float = 1.0) -> tuple[list[float], list[float]]:
    t = [k * H for k in range(round(seconds / H))]
    return t, [amplitude * (1.0 if math.sin(2 * math.pi * ti / period_s) >= 0 else -1.0) for ti in t]


def test_a_bang_bang_swing_is_seen_once_it_has_lasted_and_a_turn_is_not() -> None:
    t, q = _square(1.0, 20.0)
    episodes, seconds, onset = scan(t, q)
    # reversals every 0.5 s from 0.5 s: four or more spanning SPAN_S first at 2.5 s; in it to the last, 19.5 s
    assert episodes == 1 and onset == pytest.approx(0.5 + SPAN_S, abs=2 * H)
    assert seconds == pytest.approx(19.5 - onset, abs=2 * H)
    # slow cycles are seen too (the blueboat's in GUIDED under ArduPilot: 4.8 s, measured); one of 6.5 s is not
    assert scan(*_square(4.8, 40.0))[0] == 1
    assert scan(*_square(6.5, 40.0))[0] == 0
    # below the limit, or one-sided at it (a long turn), or three swings that stop: nothing
    assert scan(*_square(1.0, 20.0, amplitude=0.85))[0] == 0
    assert scan(t, [1.0] * len(t))[0] == 0
    t3, q3 = _square(1.0, 1.6)
    assert scan(t3 + [1.6 + k * H for k in range(500)], q3 + [0.0] * 500)[0] == 0
    # it ends MAX_GAP_S after the last reversal, and NaN is no command
    d = LimitCycleDetector()
    for ti, qi in zip(t, q, strict=True):
        d.update(ti, qi)
    assert d.onset is not None
    assert d.update(19.5 + MAX_GAP_S / 2, math.nan) and not d.update(19.5 + MAX_GAP_S + 0.1, 0.0)


def test_the_metric_sees_the_papers_gains_cycle_on_a_stale_state_and_not_on_a_fresh_one() -> None:
    fresh = simulate(load(PAPER), rate_hz=50.0).metrics()
    assert fresh["limit_cycles"] == 0 and fresh["limit_cycle_s"] == 0.0
    stale = simulate(load(PAPER, ["sensors.latency_s=0.04", "estimator.state_age_s=0"]), rate_hz=50.0).metrics()
    assert stale["limit_cycles"] >= 1 and stale["limit_cycle_s"] > 60.0, stale


def test_the_safe_gains_are_the_real_boat_ones_with_a_softer_heading_then_softer_still() -> None:
    m = load(PAPER)
    c, said = safe_gains(m.controller, m.vessel)
    assert (c.ft.k1, c.ft.k2, c.ft.phi, c.observer.phi) == (1.0, 60.0, 640.0, 0.001) and "k1 0.05 -> 1" in said
    c2, said2 = safe_gains(c, m.vessel)
    assert (c2.ft.k1, c2.ft.k2) == (0.5, 60.0) and said2 == "k1 1 -> 0.5"
    harbour = load("harbour")  # the real-boat preset's k1 6
    assert safe_gains(harbour.controller, harbour.vessel)[0].ft.k1 == 1.0
    blue = load("blueboat")  # the hull-scaled 0.869
    assert safe_gains(blue.controller, blue.vessel)[0].ft.k1 == pytest.approx(0.869 / 6, abs=1e-4)
    assert safe_gains(blue.controller, blue.vessel, inner=True)[1] == "k1 0.869 -> 0.4345"
    assert safe_gains(load(PAPER, ["controller.kind=pid"]).controller, m.vessel) is None


@pytest.mark.slow
def test_the_autopilot_puts_a_cycling_run_on_the_safe_gains_and_it_converges(tmp_path: Path) -> None:
    """The paper's gains on a 40 ms old state taken as fresh: 513 mm in a cycle without the guard."""
    out = tmp_path / "run"
    assert run_main([str(PAPER), "--lockstep", "--duration", "80", "--out", str(out), "--rerun", "off",
                     "--set", "sensors.latency_s=0.04", "--set", "estimator.state_age_s=0"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    log = (out / "autopilot.log").read_text()
    assert m["guard_alarms"] >= 1 and 0.0 < m["safe_gains_at"] < 10.0, m
    assert "failsafe: limit cycle" in log and "the safe gains (k1 0.05 -> 1" in log, log
    assert m["t_conv_ye"] is not None and m["rms_ye"] < 0.04, m
    assert m["ended_by"].startswith("duration reached"), m


@pytest.mark.slow
def test_a_cycling_law_without_safe_gains_is_handed_back(tmp_path: Path) -> None:
    """PID on the motorboat's first-guess hull swings at its moment limit from the start (sat_frac 0.89)."""
    out = tmp_path / "run"
    assert run_main(["motorboat", "--lockstep", "--controller", "pid", "--duration", "30", "--out", str(out),
                     "--rerun", "off"]) == 3
    m = json.loads((out / "metrics.json").read_text())
    assert m["guard_alarms"] == 1 and m["safe_gains_at"] is None, m
    assert "pid has no safe gains" in m["ended_by"], m
