"""The truthful worlds the benchmarks measure and the tests check, as --set lists: the realistic world of a hull."""

from __future__ import annotations

from mission.schema import Vessel


def realistic(vessel: Vessel, u_d: float = 2.0) -> list[str]:
    """The realistic world of a hull (--set): rtk sensors, 40 ms of latency, the true hull 1.3x the model's mass
    and 2x its damping, quadratic damping in the paper hull's proportion to its linear damping (d11_q 1, d22_q 1,
    d33_q 0.5 on the paper's), 0.1 s thruster lags. Where that drag at u_d would take more than 60 % of the
    thrust (the blueboat: 154 of 100 N), the damping's error is scaled down to that: a world where the boat
    cannot make its speed tests its thrusters, not the gains."""
    paper = Vessel()
    lin = {k: 2.0 * getattr(vessel, k) for k in ("d11", "d22", "d33")}
    q = {"d11_q": vessel.d11 / paper.d11, "d22_q": vessel.d22 / paper.d22, "d33_q": 0.5 * vessel.d33 / paper.d33}
    drag = lin["d11"] * u_d + q["d11_q"] * u_d * u_d
    f = min(1.0, (0.6 * vessel.tau_u_max - vessel.d11 * u_d) / (drag - vessel.d11 * u_d))
    lin = {k: getattr(vessel, k) + f * (v - getattr(vessel, k)) for k, v in lin.items()}
    q = {k: f * v for k, v in q.items()}
    return ["sensors.preset=rtk", "sensors.latency_s=0.04",
            *(f"plant.{k}={round(1.3 * getattr(vessel, k), 6):g}" for k in ("m11", "m22", "m33")),
            *(f"plant.{k}={round(v, 6):g}" for k, v in {**lin, **q}.items()),
            "plant.tau_u_lag_s=0.1", "plant.tau_r_lag_s=0.1"]


REALISTIC = realistic(Vessel())  # the paper hull's
