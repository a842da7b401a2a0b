"""The state gate (autopilot/state_gate.py) on its own: what it believes, holds and ignores, state by state."""

from __future__ import annotations

import math
from types import SimpleNamespace

from autopilot.mavlink_io import StateIn
from autopilot.state_gate import CLOCK_MEASURE_S, FAST_CLOCK_STATES, StateGate
from autopilot.vehicle import PROFILES


def _gate(speedup: float = 1.0, lockstep: bool = False) -> tuple[StateGate, list[str]]:
    said: list[str] = []
    cfg = SimpleNamespace(speedup=speedup, stale_s=0.25, lockstep=lockstep)
    gate = StateGate(cfg, PROFILES["ardupilot-rover"], None, lambda text, *a, **kw: said.append(text),
                     lambda now, usec: None)
    return gate, said


def _state(t: float, u: float = 2.0) -> StateIn:
    """The boat heading north at u [m/s], at vehicle time t [s]."""
    return StateIn(round(t * 1e6), u * t, 0.0, 0.0, u, 0.0, 0.0)


def test_a_vehicle_whose_clock_runs_fast_is_believed_once_its_stream_agrees_and_the_cause_said() -> None:
    """The Rover personality sped up, the autopilot not told: every state was "stamped 1.000 s after the last
    state, 0.250 s of wall time later" (x4) and ignored, for good, since the last believed state never changed.
    A steady stream that agrees with itself is believed after FAST_CLOCK_STATES, at the clock's measured rate,
    with the cause named; then the states go on being believed."""
    gate, said = _gate()
    believed = []
    for k in range(40):  # a 1 Hz stream of vehicle time at 8x: a state every 0.125 s of wall time
        gate.offer(_state(float(k)), now=0.125 * k)
        believed.append(gate.latest.time_usec if gate.latest is not None else None)
    assert believed[0] == 0 and believed[-1] == 39_000_000, believed
    first = next(k for k, b in enumerate(believed) if b == k * 1_000_000 and k > 0)
    assert first <= FAST_CLOCK_STATES + 2, believed
    assert math.isclose(gate.clock_rate, 8.0, rel_tol=0.01), gate.clock_rate
    text = next(s for s in said if "clock runs" in s)
    assert "8.0x wall time" in text and "--speedup 8" in text, text
    assert all(b == k * 1_000_000 for k, b in enumerate(believed) if k >= first), believed  # none lost after


def test_a_fast_clock_dense_enough_to_pass_the_gate_is_measured_from_the_stream_and_said() -> None:
    """The Rover personality at x8 whose 50 Hz stream is asked for before its 1 Hz one ever leaves a gap: every
    state passes the gate (a state every 2.5 ms of wall time, 20 ms of stamps), the fast-clock rule never trips,
    and the run went on at an eighth of the control rate, the cause unsaid (a flaky test's two endings). The
    believed stream's clock is measured over windows of CLOCK_MEASURE_S, and two that agree say the same words."""
    gate, said = _gate()
    for k in range(2000):
        gate.offer(_state(0.02 * k), now=0.0025 * k)
    assert gate.latest is not None and gate.latest.time_usec == round(0.02 * 1999 * 1e6)
    assert gate.implausible == 0 and gate.jumps == 0
    assert math.isclose(gate.clock_rate, 8.0, rel_tol=0.01), gate.clock_rate
    texts = [s for s in said if "clock runs" in s]
    assert len(texts) == 1 and "8.0x wall time" in texts[0] and "pass --speedup 8" in texts[0], said


def test_a_clock_as_told_a_late_first_state_or_lockstep_is_not_called_fast() -> None:
    """Measured from arrivals, a clock is said fast only past twice the speed-up told in two windows in a row: a
    real-time stream whose first 1.5 s of states were read at once by a stalled process (its first window 2.5x),
    a x5 SITL told --speedup 5, and a lockstep vehicle (whose clock is the autopilot's pace, 50x wall here) are
    each believed and left unsaid."""
    cases = [(1.0, False, lambda k: max(1.5, 0.02 * k)),  # the states of the first 1.5 s all read at once, late
             (5.0, False, lambda k: 0.004 * k), (1.0, True, lambda k: 0.0004 * k)]
    dt = 0.02  # [s] of vehicle time between states (50 Hz)
    for speedup, lockstep, wall in cases:
        gate, said = _gate(speedup, lockstep)
        k = 0
        while wall(k) < 2 * CLOCK_MEASURE_S + 2.0:
            gate.offer(_state(dt * k), now=wall(k))
            k += 1
        assert gate.latest is not None and gate.latest.time_usec == round(dt * (k - 1) * 1e6), (speedup, lockstep)
        assert not any("clock runs" in s for s in said), (speedup, lockstep, said)


def test_a_fast_stamped_forgery_is_not_believed_while_the_boats_own_states_go_on() -> None:
    """Forged states stamped ahead, even a steady stream of them, while the boat's own states keep coming (the
    believed stream is not quiet): never believed, and the clock's rate is not taken from them."""
    gate, said = _gate()
    for k in range(100):
        now = 0.02 * k
        gate.offer(_state(now), now=now)  # the boat's own, 50 Hz, at wall time
        gate.offer(StateIn(round((100.0 + 4.0 * now) * 1e6), 2.0 * now, 5.0, 0.0, 2.0, 0.0, 0.0), now=now + 0.001)
    assert gate.latest is not None and gate.latest.time_usec == round(0.02 * 99 * 1e6)
    assert gate.clock_rate == 1.0 and not any("clock runs" in s for s in said)
