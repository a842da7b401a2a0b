"""A limit cycle at the steering limit, seen from the commands alone (the truth is never available on a boat).

A sampled sliding-mode law that is too firm for its loop's delay (a state older than it was told, a slower
thruster, a CPU stall) settles into a bang-bang oscillation: the steering command swings from one limit to
the other, from several times a second to once every few seconds (measured: the paper's gains on a 40 ms old
state taken as fresh, the real-boat k1 on a hull with 0.145 of the paper hull's yaw authority, 0.1 s thruster
lag; docs/performance.md, "Gains for real boats"). A path's own turns saturate the command once, in one
direction, and come off it.

:class:`LimitCycleDetector` counts *reversals*: a tick at the limit (|q| >= AT_LIMIT, q the command over its
limit) of the other sign than the previous tick at the limit. A chain of reversals each within MAX_GAP_S of
the one before (a swing of up to twice that period), at least REVERSALS of them spanning at least SPAN_S, is a
limit cycle; it ends when MAX_GAP_S passes without one. Used online by the autopilot (autopilot/supervisor.py:
the safe gains, then a hand-back) and offline on a record's tau_r (mission/analysis/metrics.py: limit_cycles,
limit_cycle_s).
"""

from __future__ import annotations

from collections.abc import Iterable

AT_LIMIT = 0.9  # |command| / limit at or above which a tick counts as at the limit
MAX_GAP_S = 3.0  # [s] between reversals of one chain: swings of up to 6 s period (measured: the blueboat at k1 6,
# 3.1 s; at k1 0.87 in GUIDED under ArduPilot 4.6.2, 3.2-4.8 s)
REVERSALS = 4  # reversals in a chain: two full swings
SPAN_S = 2.0  # [s] from a chain's first reversal to its latest: a fresh law's first swings settle sooner


class LimitCycleDetector:
    """Feed (t [s], q = command / limit) once a tick; ``update`` says whether a limit cycle is on. ``episodes``
    counts the cycles begun, ``onset`` is when the current one was detected (None when none is on), and
    ``total_s`` the time spent in them (from each onset to its last reversal)."""

    __slots__ = ("_chain", "_first", "_last", "_last_sign", "episodes", "onset", "total_s")

    def __init__(self) -> None:
        self.episodes = 0
        self.total_s = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget the history (new gains: a new loop), keeping the counts."""
        self._last_sign = 0
        self._chain = 0  # reversals in the current chain
        self._first = self._last = 0.0  # its first and latest reversal [s]
        self.onset: float | None = None

    def update(self, t: float, q: float) -> bool:
        if abs(q) >= AT_LIMIT:  # (False for NaN: not a command)
            sign = 1 if q > 0.0 else -1
            if self._last_sign and sign != self._last_sign:
                if self._chain and t - self._last <= MAX_GAP_S:
                    self._chain += 1
                else:
                    self._chain, self._first = 1, t
                if self.onset is not None:
                    self.total_s += t - self._last
                self._last = t
            self._last_sign = sign
        if self._chain and t - self._last > MAX_GAP_S:
            self._chain = 0
            self.onset = None  # the chain broke: over
        elif self.onset is None and self._chain >= REVERSALS and self._last - self._first >= SPAN_S:
            self.onset = self._last
            self.episodes += 1
        return self.onset is not None


def scan(t: Iterable[float], q: Iterable[float]) -> tuple[int, float, float | None]:
    """A record's commands over their limit: (episodes, seconds in them, the first onset or None)."""
    d = LimitCycleDetector()
    first = None
    for ti, qi in zip(t, q, strict=True):
        if d.update(float(ti), float(qi)) and first is None:
            first = d.onset
    return d.episodes, d.total_s, first
