"""The state gate (autopilot/state_gate.py) on its own: what it believes, holds and ignores, state by state."""

from __future__ import annotations

import math
from types import SimpleNamespace

from autopilot.mavlink_io import StateIn
from autopilot.state_gate import FAST_CLOCK_STATES, StateGate
from autopilot.vehicle import PROFILES


def _gate(speedup: float = 1.0) -> tuple[StateGate, list[str]]:
    said: list[str] = []
    cfg = SimpleNamespace(speedup=speedup, stale_s=0.25)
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
