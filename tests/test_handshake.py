"""The handshake's steps against scripted vehicles (autopilot/handshake.py), without a link."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import pytest

from autopilot.handshake import measure_state_rate
from autopilot.loop import LoopConfig, Stop


@dataclass
class _Ap:
    """What measure_state_rate reads of the loop: its config, its clock, the states as they come."""

    stamps_ms: list[int]  # the vehicle's stamps, one per tick of 10 ms wall time (None: no new state that tick)
    cfg: LoopConfig = field(default_factory=lambda: LoopConfig(rate_hz=50.0, lockstep=False))
    t: float = 0.0
    states_seen: int = 0
    latest: SimpleNamespace | None = None
    state_hz: float | None = None
    said: list[str] = field(default_factory=list)

    @property
    def gate(self) -> _Ap:  # the loop keeps these in its state gate (autopilot/state_gate.py)
        return self

    def clock(self) -> float:
        return self.t

    def say(self, text: str, *_: object, **__: object) -> None:
        self.said.append(text)

    def tick(self) -> None:
        self.t += 0.01
        if self.stamps_ms:
            ms = self.stamps_ms.pop(0)
            if ms is not None:
                self.states_seen += 1
                self.latest = SimpleNamespace(time_usec=ms * 1000)


def _measure(ap: _Ap) -> None:
    steps = measure_state_rate(ap, {"ATTITUDE": 50.0, "LOCAL_POSITION_NED": 50.0})
    for _ in steps:
        ap.tick()


def _switch_at(old_ms: int, new_from_ms: int, n: int) -> list[int | None]:
    """A tlog from a busy computer: one state of the old 1 Hz stream, then the new 50 Hz stream from the old stream's
    next send (one per 20 ms: every other 10 ms tick)."""
    out: list[int | None] = [old_ms] + [None] * 99  # the 1 s wait for the old stream's next send
    for k in range(n):
        out += [new_from_ms + 20 * k, None]
    return out


def test_the_rate_is_measured_after_the_new_interval_applies() -> None:
    """time_boot_ms 36037, then 37036, 37056, ... every 20 ms: read as 6.4 Hz before (the mean from the old
    stream's last state), refused; it is 50 Hz."""
    ap = _Ap(_switch_at(36037, 37036, 40))
    _measure(ap)
    assert ap.state_hz == pytest.approx(50.0, rel=0.01)
    assert any("state at 50.0 Hz" in s for s in ap.said), ap.said


def test_a_40_hz_stream_on_50_hz_steps_reads_40_hz() -> None:
    ms = [20 * k for k in range(60) if k % 5 != 4]  # 4 of every 5 physics steps
    ap = _Ap([x for m in ms for x in (m, None)])
    _measure(ap)
    assert ap.state_hz == pytest.approx(40.0, rel=0.06)


def test_a_stream_that_stays_at_1_hz_is_refused() -> None:
    ap = _Ap([x for k in range(5) for x in [1000 * k] + [None] * 99])
    with pytest.raises(Stop, match="below the 10 Hz the laws need"):
        _measure(ap)
    assert ap.state_hz is not None and ap.state_hz < 2.0
