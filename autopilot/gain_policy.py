"""Which gains a run flies, beyond the mission's own: the policy for a boat that closes its own yaw-rate loop
(ArduPilot GUIDED: the laws' beta1 is its yaw-rate target), the hulls such a boat cannot hold, and the safe
gains the limit-cycle guard falls back to (autopilot/supervisor.py). Pure: a mission's sections in, sections
out, and what changed in words. The measurements behind each number are in docs/real-boat.md ("GUIDED") and
docs/performance.md ("A guard against limit cycles").
"""

from __future__ import annotations

from dataclasses import replace

from mission.schema import Controller, FTGains, Guidance, ObserverGains, Vessel, preset_gains


def _changes_said(ft: FTGains, new_ft: FTGains, obs: ObserverGains, new_obs: ObserverGains) -> str:
    """What a gain change did, in words: "k1 6 -> 1, phi 0 -> 640, observer phi 0 -> 0.001"."""
    said = [f"{k} {getattr(ft, k):g} -> {getattr(new_ft, k):g}" for k in ("k1", "k2", "phi")
            if getattr(ft, k) != getattr(new_ft, k)]
    if new_obs.phi != obs.phi:
        said.append(f"observer phi {obs.phi:g} -> {new_obs.phi:g}")
    return ", ".join(said)


# [1/s] the heading gain k1 of (22) where the boat closes its own yaw-rate loop (ArduPilot GUIDED). Rover's rate
# loop rejects the yaw disturbance slowly, and a firmer heading takes that up: on the blueboat through ArduPilot
# 2 converged fastest, 3 swung the yaw-rate target at its bound. On a hull directionally unstable at the run's u_d
# the firmer gain swings too, and the paper's 0.05 follows, so GUIDED_K1 only on a hull that is stable there
# (Vessel.straight_line_stability). The runs: docs/real-boat.md, "GUIDED".
GUIDED_K1 = 2.0
# [m] the LOS look-ahead Delta of (12) with GUIDED_K1, where the mission has the paper's 10 m. With 10 m the
# harbour's sway gust took the blueboat just past the 0.1 m band in some runs, and 7 m swung at the target's
# bound; 8.5 m converged in every run, in real time too (the runs: docs/real-boat.md, "GUIDED").
GUIDED_DELTA = 8.5
# [1/s] the fastest Vessel.divergence_rate at u_d that GUIDED flies (the autopilot refuses faster unless told
# --allow-unstable-hull). A boat's own yaw-rate loop (ArduPilot's ATC_STR_RAT_*) has none of the laws' model terms
# (22)-(28), the Munk moment (m11 - m22) u v above all, so the hull's own departure from straight is what that
# loop must outrun: the blueboat (0.10 1/s at 2 m/s) follows through ArduPilot, the paper's hull (2.64 1/s)
# diverges, and even at 0.20 1/s it swung until the guard handed it back. The runs: docs/real-boat.md, "GUIDED
# and the paper's hull".
GUIDED_MAX_DIVERGENCE_RATE = 0.15


def guided_refusal(vessel: Vessel, u_d: float) -> str | None:
    """Why a boat that closes its own yaw-rate loop (ArduPilot GUIDED) should not fly this hull at u_d [m/s]; None
    where it may (GUIDED_MAX_DIVERGENCE_RATE)."""
    rate = vessel.divergence_rate(u_d)
    if rate <= GUIDED_MAX_DIVERGENCE_RATE:
        return None
    return (f"this hull is directionally unstable at u_d {u_d:g} m/s: left alone a straight run departs at "
            f"{rate:.2f} 1/s (e-folds in {1.0 / rate:.2f} s; d22 d33 + m11 (m11 - m22) u_d^2 = "
            f"{vessel.straight_line_stability(u_d):.3g}), faster than GUIDED's {GUIDED_MAX_DIVERGENCE_RATE:g} 1/s: "
            "the boat's own yaw-rate loop has not the laws' model terms to hold it (measured on the paper's hull: it "
            "diverged or swung at every speed tried, 0.3-2 m/s). Fly MANUAL (--vehicle ardupilot-rover); GUIDED "
            f"refuses this hull down to {vessel.speed_for_divergence_rate(GUIDED_MAX_DIVERGENCE_RATE):.2f} m/s")


def inner_loop_gains(controller: Controller, vessel: Vessel, u_d: float) -> tuple[Controller, str] | None:
    """The heading side of the laws for a boat that closes its own yaw-rate loop (ArduPilot GUIDED: the laws' beta1 is
    its yaw-rate target) at surge speed u_d [m/s]: no boundary layers, and k1 GUIDED_K1 with the look-ahead
    GUIDED_DELTA on a hull directionally stable at u_d (Vessel.straight_line_stability), else the paper's, where
    the mission has the real-boat preset's own (and the paper's Delta).
    Those are chosen for this autopilot's yaw-rate loop (k2 60, at 50 Hz). Through ArduPilot 4.6.2's rate
    controller, the blueboat at 2 m/s, 120 s (docs/performance.md, "They are the default"): the real-boat gains
    swung +/-2 rad/s of target, 1.8 m off the path, in a 4.8 s cycle, and so did k1 0.05 with the boundary
    layers (rms_ye 0.93-1.09 m, handed back by the limit-cycle guard): the boundary layers' linear zone is what
    cycles there. Without them the rate loop's slow rejection of the yaw disturbance (its gain 0.68, its lag
    0.5 s, measured) is what is left, and a firmer heading takes it up: GUIDED_K1 above. None where nothing
    changes (another preset, or gains the mission set)."""
    if controller.kind != "ft" or controller.preset != "real-boat":
        return None
    rb, paper_ft, paper_obs = preset_gains("real-boat", vessel), FTGains(), ObserverGains()
    ft, obs, guidance = controller.ft, controller.observer, controller.guidance
    changes = {}
    stable = vessel.straight_line_stability(u_d) > 0.0
    if ft.k1 == rb["ft"]["k1"]:
        changes["k1"] = GUIDED_K1 if stable else paper_ft.k1
    if ft.phi == rb["ft"]["phi"]:
        changes["phi"] = paper_ft.phi
    new_obs = replace(obs, phi=paper_obs.phi) if obs.phi == rb["observer"]["phi"] else obs
    new_guidance = (replace(guidance, Delta=GUIDED_DELTA)
                    if changes.get("k1") == GUIDED_K1 and guidance.Delta == Guidance().Delta else guidance)
    if not changes and new_obs is obs:
        return None
    new_ft = replace(ft, **changes)
    said = _changes_said(ft, new_ft, obs, new_obs)
    if new_guidance is not guidance:
        said += f", Delta {guidance.Delta:g} -> {new_guidance.Delta:g}"
    return replace(controller, ft=new_ft, observer=new_obs, guidance=new_guidance), said


def safe_gains(controller: Controller, vessel: Vessel, inner: bool = False) -> tuple[Controller, str] | None:
    """The gains the autopilot falls back to on a limit cycle (mission/analysis/oscillation.py), and what changed, in
    words; None for a law that has none (the dsc and pid baselines). The real-boat preset's k2 and boundary
    layers with a sixth of its heading gain k1 (the paper's hull: 1.0), or, where the run already has those,
    its k1 halved. Measured in process against the paper's gains (paper.toml) and the real-boat ones: on a
    40 ms old state taken as fresh 22.3 mm where the paper's cycled at 513 mm; in the realistic world with its
    0.1 s thruster lags untold 61.9 mm and no cycle, where the paper's reached 194 mm with 60 N m of chatter and
    the real-boat k1 6 diverged; on the blueboat (k1 0.145) 17.5 mm, harbour 8.1 mm, paper-robust 40.7 mm,
    none cycling (tests/test_limit_cycle.py, docs/performance.md, "A guard against limit cycles"). ``inner``: the
    boat closes its own yaw-rate loop (inner_loop_gains): k1 halved only."""
    if controller.kind != "ft":
        return None
    ft, obs = controller.ft, controller.observer
    rb = preset_gains("real-boat", vessel)
    want = {"k1": round(rb["ft"]["k1"] / 6.0, 4), "k2": min(ft.k2, rb["ft"]["k2"]), "phi": max(ft.phi, rb["ft"]["phi"])}
    if inner or (ft.k1 <= want["k1"] and ft.k2 <= rb["ft"]["k2"] and ft.phi >= rb["ft"]["phi"]
                 and obs.phi >= rb["observer"]["phi"]):
        want = {"k1": round(ft.k1 / 2.0, 4), "k2": ft.k2, "phi": ft.phi}
    new_ft = replace(ft, **want)
    new_obs = obs if inner else replace(obs, phi=max(obs.phi, rb["observer"]["phi"]))
    return replace(controller, ft=new_ft, observer=new_obs), _changes_said(ft, new_ft, obs, new_obs)
