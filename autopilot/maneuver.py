"""Open-loop maneuvers for system identification (ITTC standard maneuvers; Fossen's handbook, ch. 14).

A mission's ``[[maneuver]]`` tables (mission/schema.py Maneuver) are flown one after the other; each gives
(tau_u [N], tau_r [N m]) from the time since the program started and the measured heading:

- ``zigzag``: thrust surge_N; moment +moment_Nm until the heading has turned switch_deg from the heading at
  the maneuver's start, then -moment_Nm until it has turned switch_deg the other way, and so on (the Kempf
  zigzag, with the moment in place of a rudder angle);
- ``turning_circle``: surge_N and moment_Nm held;
- ``speed_steps``: each of steps_N held step_s seconds, no moment;
- ``prbs``: surge_N; the moment +-moment_Nm, its sign drawn afresh every bit_s seconds (seeded).

After the last maneuver: no thrust, no moment. The path-following laws still run beside it (guidance,
observer), so the record and the view show what they would do; only the command is the program's.
"""

from __future__ import annotations

import math
import random

from autopilot.angles import wrap
from mission.schema import Maneuver


class ManeuverProgram:
    def __init__(self, maneuvers: tuple[Maneuver, ...]) -> None:
        self.maneuvers = maneuvers
        self.starts: list[float] = []
        t = 0.0
        for m in maneuvers:
            self.starts.append(t)
            t += m.duration_s
        self.duration_s = t
        self._t0: float | None = None
        self._index = -1
        self._psi0 = 0.0
        self._sign = 1.0
        self._bits: list[float] = []

    def __call__(self, t: float, psi: float) -> tuple[float, float]:
        """The command at time t [s] (the first call's t is the program's 0) with the heading psi [rad]."""
        if self._t0 is None:
            self._t0 = t
        tp = t - self._t0
        k = self._current(tp)
        if k is None:
            return 0.0, 0.0
        m = self.maneuvers[k]
        if k != self._index:  # a maneuver begins: its heading reference, its first sign
            self._index, self._psi0, self._sign = k, psi, 1.0
            if m.kind == "prbs":
                rng = random.Random(m.seed)
                self._bits = [rng.choice((-1.0, 1.0)) for _ in range(int(m.duration_s / m.bit_s) + 1)]
        local = tp - self.starts[k]
        if m.kind == "zigzag":
            turned = wrap(psi - self._psi0)
            if self._sign * turned >= math.radians(m.switch_deg):
                self._sign = -self._sign
            return m.surge_N, self._sign * m.moment_Nm
        if m.kind == "turning_circle":
            return m.surge_N, m.moment_Nm
        if m.kind == "speed_steps":
            return m.steps_N[min(len(m.steps_N) - 1, int(local / m.step_s))], 0.0
        return m.surge_N, self._bits[min(len(self._bits) - 1, int(local / m.bit_s))] * m.moment_Nm  # prbs

    def _current(self, tp: float) -> int | None:
        if tp >= self.duration_s:
            return None
        k = 0
        while k + 1 < len(self.starts) and tp >= self.starts[k + 1]:
            k += 1
        return k
