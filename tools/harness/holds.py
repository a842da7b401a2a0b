"""The station-keeping law (autopilot/station.py) holding a point in process, on this project's vessel model:
what tests/test_holding.py asserts on and what ``python -m tools.bench.station`` prints."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.observer import DisturbanceObserver
from autopilot.station import StationKeeper
from mission.load import load
from sitl.environment import Environment
from sitl.vessel import VesselSim, VesselState

SETTLE_S = 60.0  # [s] the figures start after this much of the hold


@dataclass
class Held:
    """After SETTLE_S: the distances from the point [m], |tau_u| [N] and how far the boat turned [rad], each
    tick; the ahead/astern reversals; the whole track (x, y [m]) and the keeper as it ended."""

    distances: list[float]
    thrust: list[float]
    turned: float
    reversals: int
    track: np.ndarray
    keeper: StationKeeper


def hold(name: str, sets: list[str] | tuple[str, ...], current: float, u0: float, seconds: float) -> Held:
    """The origin held for seconds [s] on the mission's hull and disturbance (its formulas and gusts, and sets),
    plus a current north [m/s], from u0 [m/s] at a heading of 0.3 rad, the observer (8)-(10) stepped at the
    mission's rate with the command applied, as the holding mode steps it."""
    m = load(name, [*sets, f"disturbance.current.north={current}"])
    v, p, ob = m.vessel, m.plant, m.controller.observer
    sim = VesselSim(p, Environment(m.disturbance, p), VesselState(0.0, 0.0, 0.3, u0, 0.0, 0.0), m.run.max_substep_s)
    obs = DisturbanceObserver((v.m11, v.m22, v.m33), (v.d11, v.d22, v.d33), ob.mu1, ob.mu2,
                              m.controller.discretization == "implicit", ob.phi)
    keeper = StationKeeper(v.m11, v.m22, v.m33, v.d33, v.tau_u_max, v.tau_r_max, 0.0, 0.0, 0.3)
    h, tau = 1.0 / m.run.rate_hz, (0.0, 0.0)
    dist, thrust, turned, track, before = [], [], 0.0, [], 0
    for k in range(int(seconds / h)):
        s = sim.state
        d_hat = obs.step(s.u, s.v, s.r, tau[0], tau[1], h)
        tau_u, tau_r = keeper.step(s.x, s.y, s.psi, s.u, s.v, s.r, d_hat, h)
        sim.advance(tau_u, tau_r, h)
        tau = sim.tau_applied
        track.append((s.x, s.y))
        if k * h < SETTLE_S:
            before = keeper.reversals
            continue
        dist.append(math.hypot(s.x, s.y))
        thrust.append(abs(tau_u))
        turned += abs(s.r) * h
    return Held(dist, thrust, turned, keeper.reversals - before, np.array(track), keeper)
