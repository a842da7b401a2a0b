"""What the vessel reports of its state: the mission's ``[sensors]`` applied to the true state, seeded.

One model for both harnesses: asv-sim (in process) and asv-sitl (over the wire) sample the same true
states through the same :class:`SensorModel` with the same seed, so they measure the same.

Per physics step the true state at vehicle time t is offered (:meth:`SensorModel.sample`). It is taken
at the output rate (``rate_hz``; every step without one), lost with probability ``dropout``, and
otherwise measured:

- position: true + white noise (``position_sigma_m`` per axis) + a first-order Gauss-Markov wander
  (``position_wander_sigma_m`` stationary, ``position_wander_tau_s`` correlation time), discretized
  exactly over the time between samples: w <- a w + sigma sqrt(1 - a^2) n, a = exp(-dt / tau);
- heading, u and v, r: true + white noise (``heading_sigma_rad``, ``velocity_sigma_mps``,
  ``yaw_rate_sigma_radps``); the heading is wrapped to (-pi, pi].
- ``position_lag_s``, ``velocity_lag_s``: the position, and the velocity over ground (north, east, then
  turned into the body by the heading of now), are the true ones of that much earlier, interpolated
  linearly between the states offered, as a navigation filter's GNSS-driven states lag its attitude.

A measurement keeps its sample time t as its stamp and is released ``latency_s`` later
(:meth:`SensorModel.released`): the state that leaves the vessel at time t is the one sampled at
t - latency_s. The noise is drawn for every sample, lost or not, so changing ``dropout`` does not
change the noise of the samples that get through. A measurement is rounded to float32, as ODOMETRY
carries it (the heading through its float32 quaternion), so that asv-sim's controller sees the very
numbers the pair's does. With an ideal ``[sensors]`` the measurement is the true state, released at
once. (Where the loop is near its stability edge, at 20-40 ms of latency or in noise, a run is
sensitive to the last bit: the pair's float32 commands and microsecond stamps still move rms_ye by 1-3 %
against asv-sim; the statistics agree, single runs differ that much.)
"""

from __future__ import annotations

import math
import random
import struct
from collections import deque
from typing import NamedTuple

from mission.mavlink.wire import quaternion_to_yaw, yaw_to_quaternion
from mission.schema import Sensors

EPS_S = 1e-9
_F32 = struct.Struct("<f")


def f32(x: float) -> float:
    """x rounded to float32, as a MAVLink float field carries it."""
    try:
        return _F32.unpack(_F32.pack(x))[0]
    except (OverflowError, struct.error):
        return math.copysign(math.inf, x) if not math.isnan(x) else x


def wire_yaw(psi: float) -> float:
    """psi as the autopilot reads it back from ODOMETRY: through a float32 quaternion."""
    return quaternion_to_yaw([f32(c) for c in yaw_to_quaternion(psi)])


def noisy(x: float, y: float, psi: float, u: float, v: float, r: float, nx: float, ny: float, npsi: float,
          nu: float, nv: float, nr: float, wx: float, wy: float, sp: float, sh: float, sv: float,
          sr: float) -> tuple[float, float, float, float, float, float]:
    """The measured state before its rounding to what ODOMETRY carries: the true one plus each axis's white
    noise (unit draws n, sigmas sp [m], sh [rad], sv [m/s], sr [rad/s]) and the position's wander (wx, wy [m]).
    Pure: asv-sim's compiled loop calls this very function."""
    return x + sp * nx + wx, y + sp * ny + wy, psi + sh * npsi, u + sv * nu, v + sv * nv, r + sr * nr


def wander_step(w: float, a: float, k: float, n: float) -> float:
    """One Gauss-Markov step of the wander, exact over the interval: a w + k n (a = exp(-dt / tau),
    k = sigma sqrt(1 - a^2), n a unit draw). Pure."""
    return a * w + k * n


class Measurement(NamedTuple):
    """A measured state, stamped with its sample time t [s]; ``truth`` is the true state then (evaluation)."""

    t: float
    x: float
    y: float
    psi: float
    u: float
    v: float
    r: float
    truth: tuple[float, float, float, float, float, float]


class SensorModel:
    def __init__(self, sensors: Sensors) -> None:
        self.cfg = sensors
        self.ideal = sensors.ideal
        self.rng = random.Random(sensors.seed)
        self.period = 1.0 / sensors.rate_hz if sensors.rate_hz else 0.0
        self.next_t = 0.0
        self.wander = [0.0, 0.0]
        self.last_t: float | None = None
        self.queue: deque[tuple[float, Measurement]] = deque()
        self.dropped = 0  # samples lost (dropout), for the view
        # the true states of the last max(lag) seconds, (t, x, y, v_n, v_e): the lagging position and velocity
        self.lag = max(sensors.position_lag_s, sensors.velocity_lag_s)
        self.history: deque[tuple[float, float, float, float, float]] = deque()

    def _lagged(self, t: float, lag: float, i: int) -> tuple[float, float]:
        """History columns i, i + 1 at t - lag, interpolated linearly (the oldest kept before the history)."""
        h, want = self.history, t - lag
        prev = h[0]
        for row in h:
            if row[0] >= want - EPS_S:
                if row is prev or row[0] - prev[0] <= EPS_S:
                    return row[i], row[i + 1]
                w = (want - prev[0]) / (row[0] - prev[0])
                return prev[i] + w * (row[i] - prev[i]), prev[i + 1] + w * (row[i + 1] - prev[i + 1])
            prev = row
        return prev[i], prev[i + 1]

    def sample(self, t: float, state: tuple[float, float, float, float, float, float]) -> None:
        """Offer the true state (x, y, psi, u, v, r) at vehicle time t [s]."""
        x, y, psi, u, v, r = state
        if self.ideal:
            self.queue.append((t, Measurement(t, x, y, psi, u, v, r, state)))
            return
        if self.lag:
            c, s = math.cos(psi), math.sin(psi)
            h = self.history
            h.append((t, x, y, u * c - v * s, u * s + v * c))
            while len(h) > 2 and h[1][0] <= t - self.lag - EPS_S:
                h.popleft()
            if self.cfg.position_lag_s:
                x, y = self._lagged(t, self.cfg.position_lag_s, 1)
            if self.cfg.velocity_lag_s:
                vn, ve = self._lagged(t, self.cfg.velocity_lag_s, 3)
                u, v = c * vn + s * ve, -s * vn + c * ve
        if self.period:
            if t < self.next_t - EPS_S:
                return
            self.next_t += self.period * max(1, math.floor((t - self.next_t) / self.period + EPS_S) + 1)
        c, g = self.cfg, self.rng.gauss
        if c.position_wander_sigma_m:
            dt = t - self.last_t if self.last_t is not None else math.inf
            a = math.exp(-dt / c.position_wander_tau_s) if math.isfinite(dt) else 0.0
            k = c.position_wander_sigma_m * math.sqrt(max(0.0, 1.0 - a * a))
            self.wander = [wander_step(w, a, k, g(0.0, 1.0)) for w in self.wander]
        self.last_t = t
        nx, ny = g(0.0, 1.0), g(0.0, 1.0)
        npsi, nu, nv, nr = g(0.0, 1.0), g(0.0, 1.0), g(0.0, 1.0), g(0.0, 1.0)
        lost = bool(c.dropout) and self.rng.random() < c.dropout
        if lost:
            self.dropped += 1
            return
        mx, my, mpsi, mu, mv, mr = noisy(x, y, psi, u, v, r, nx, ny, npsi, nu, nv, nr, self.wander[0],
                                         self.wander[1], c.position_sigma_m, c.heading_sigma_rad,
                                         c.velocity_sigma_mps, c.yaw_rate_sigma_radps)
        f = f32  # what leaves the vessel is float32 (ODOMETRY's fields): both harnesses use the same numbers
        m = Measurement(t, f(mx), f(my), wire_yaw(mpsi), f(mu), f(mv), f(mr), state)
        self.queue.append((t + c.latency_s, m))

    def released(self, t: float) -> Measurement | None:
        """The newest measurement released by vehicle time t (older ones released with it are superseded),
        or None if none is."""
        out = None
        q = self.queue
        while q and q[0][0] <= t + EPS_S:
            out = q.popleft()[1]
        return out
