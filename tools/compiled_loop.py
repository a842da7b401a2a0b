"""asv-sim's closed loop, compiled: the same laws and the same vessel, at machine speed.

:func:`tools.sim.simulate` runs the plain case here: ideal sensors, no latency compensation, a path of
closed formulas (a formula path, a line, an arc or circle, a lemniscate, a Lissajous curve), a spline (a
QGroundControl plan's) or segments of these, no ``[[maneuver]]``, no live view. Everything else (and every
run this loop cannot finish plainly) goes through the interpreted loop, which stays the reference.

Nothing is written twice. Each law's arithmetic is a pure function in its own module:
:func:`autopilot.guidance.los_law`, :func:`autopilot.observer.observer_axis`,
:func:`autopilot.surge.itsm_surge_law`, :func:`autopilot.heading.ft_heading_law` with
:func:`autopilot.differentiator.levant_step`, the baselines' laws in :mod:`autopilot.baselines`. The
controller's classes call them interpreted; here Numba compiles the same functions
(``register_jitable``), composed as :meth:`autopilot.controller.PathFollowingController.step` composes
them, with the vessel's :func:`sitl.kernel.rk4_held` and the path as arrays
(:class:`mission.paths.PathTable`, evaluated by :func:`mission.paths.eval_table`: formulas as programs for
:func:`mission.expr.run_program`, a spline's polynomial pieces through :func:`mission.paths.cubic_piece`,
which SplinePath.eval calls too). tests/test_compiled_loop.py checks that both loops give the same rows;
on the shipped missions they agree to the bit.

A tick that is not plain (a state or command that is not finite, u <= 0 once under way, a path error
past ``[run] max_cross_track_m``, a path that cannot be evaluated) stops this loop; :func:`run` then
returns None and the caller runs the mission interpreted, which says what happened in its own words.

Compiled once per machine (``cache=True``). Numba tracks only this file's changes for its cache, not the
modules it compiles in (the laws, the vessel's kernel, the divergence rules' constants):
:func:`_invalidate_stale_cache` drops the cached machine code when any of them changed.
"""

from __future__ import annotations

import hashlib
import math
import sys
import time
from pathlib import Path

import numba
import numpy as np
from numba.extending import register_jitable

from autopilot import (
    angles,
    baselines,
    differentiator,
    discrete,
    divergence,
    guidance,
    heading,
    observer,
    predictor,
    surge,
)
from autopilot.divergence import U_MOVING
from autopilot.estimator import StateEstimator
from mission import expr, paths
from mission.schema import Mission
from sitl import kernel
from sitl.environment import Environment
from sitl.kernel import rk4_held
from sitl.sensors import SensorModel
from sitl.vessel import VesselSim, VesselState

# the pure functions of other modules that run_block compiles in
COMPILED_IN = (angles.wrap, discrete.sig, discrete.sign, discrete.super_twisting_implicit,
               discrete.super_twisting_layered, discrete.soft_threshold, discrete.pole_matched_gain,
               differentiator.levant_step, heading.model_terms_28, heading.ft_heading_law, surge.itsm_surge_law,
               observer.model_forces, observer.surge_sway_accelerations, observer.observer_axis, guidance.los_law,
               baselines.dsc_heading_law, baselines.pid_heading_law, baselines.pi_surge_law, expr.run_program,
               expr._program_function, paths.cubic_piece, paths.bisect_right, paths.eval_table)
for _f in COMPILED_IN:
    register_jitable(_f)
# every file whose code or constants run_block's machine code holds, besides this one: those functions' modules,
# the vessel's kernel and the divergence rules (U_MOVING)
LAW_MODULES = tuple(sorted({sys.modules[f.__module__] for f in COMPILED_IN} | {kernel, divergence},
                           key=lambda m: m.__name__))

# The interpreted loop's hot spot in a truthful world (two thirds of a realistic run's time, profiled): the
# latency predictor's RK4 over each interval. The same pure function, compiled; tools.sim gives it to the
# controller's predictor. (Numba caches it beside autopilot/predictor.py, and recompiles when that changes.)
register_jitable(predictor._lagged)
register_jitable(predictor.model_rates)
integrate_piece = numba.njit(cache=True)(predictor.integrate_piece)

KINDS = {"ft": 0, "dsc": 1, "pid": 2}
BLOCK_TICKS = 1024  # ticks per call: the disturbance samples of one block are evaluated at once
ROW_WIDTH = 23  # tools.sim.CSV_COLUMNS
OK, END_OF_PATH, NOT_PLAIN = 0, 1, 2

# The controller's state, one float array (the attributes of the law objects of autopilot/controller.py)
# (MX, d_hat, Pi and f_prev three each; a time that is NaN: no tick yet; a flag: 0.0 or 1.0)
(S_THETA, S_MX, S_DHAT, S_PI, S_FPREV, S_INT_U, S_ZU0, S_SURGE_STARTED, S_ZETA1, S_ZETA2, S_BETA1, S_BETA2,
 S_FILTER_STARTED, S_INT_R, S_TAU_U, S_TAU_R, S_T_LAWS, S_T_MEAS, S_MOVING) = (
    0, 1, 4, 7, 10, 13, 14, 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26)
STATE_SIZE = 27

# The parameters, one float array in this order (run_block unpacks it by these names)
PARAMS = ("m11", "m22", "m33", "d11", "d22", "d33", "tau_u_max", "tau_r_max", "u_d", "Delta", "k0", "u_min",
          "mu1", "mu2", "phi_obs", "k1", "k2", "s1", "s2", "gamma", "rho1", "rho2", "l1", "l2", "phi", "c",
          "gamma1", "eps1", "eps2", "gamma2", "T_f", "Kp", "Ki", "Kd", "Kp_u", "Ki_u", "plant_tau_u_max",
          "plant_tau_r_max", "h_nominal", "theta_max", "bound")


def plain(mission: Mission, kind: str) -> bool:
    """Whether this loop can run the mission: ideal sensors, the state used as it is (no estimator, no age,
    no output delay, no actuator lags in the model), a path that is a table (Path.table: formulas, splines and
    segments of them), no [[maneuver]], a known law."""
    est = mission.estimator
    return (kind in KINDS and SensorModel(mission.sensors).ideal and mission.path.path.table() is not None
            and not mission.maneuvers and not StateEstimator(est, mission.vessel).active and not est.state_age_s
            and not est.output_delay_s and not est.tau_u_lag_s and not est.tau_r_lag_s and not est.position_lag_s
            and not est.velocity_lag_s)


def params(mission: Mission, kind: str, rate_hz: float) -> np.ndarray:
    p, cfg, plant = mission.vessel, mission.controller, mission.plant
    g = {"ft": cfg.ft, "dsc": cfg.dsc, "pid": cfg.pid}[kind]
    theta_max = mission.path.theta_max
    values = {
        "m11": p.m11, "m22": p.m22, "m33": p.m33, "d11": p.d11, "d22": p.d22, "d33": p.d33,
        "tau_u_max": p.tau_u_max, "tau_r_max": p.tau_r_max, "u_d": mission.u_d,
        "Delta": cfg.guidance.Delta, "k0": cfg.guidance.k0, "u_min": 0.1,
        "mu1": cfg.observer.mu1, "mu2": cfg.observer.mu2, "phi_obs": cfg.observer.phi,
        "plant_tau_u_max": plant.tau_u_max, "plant_tau_r_max": plant.tau_r_max, "h_nominal": 1.0 / rate_hz,
        "theta_max": math.inf if theta_max is None else theta_max, "bound": mission.run.max_cross_track_m,
    }
    if kind == "dsc":  # its surge law is (36)-(40) with exponents 1 (autopilot/baselines.py)
        values["gamma1"] = values["gamma2"] = 1.0
    for name in PARAMS:
        if name not in values and hasattr(g, name):
            values[name] = getattr(g, name)
    return np.array([float(values.get(name, 0.0)) for name in PARAMS])


@numba.njit(cache=True)
def run_block(st: np.ndarray, hull: np.ndarray, cs: np.ndarray, cp: np.ndarray, kind: int, implicit: bool,
              segmented: bool, p_start: np.ndarray, p_offset: np.ndarray, p_kind: np.ndarray, p_a: np.ndarray,
              p_b: np.ndarray, ops: np.ndarray, consts: np.ndarray, starts: np.ndarray, stack: np.ndarray,
              knots: np.ndarray, coef: np.ndarray, samples: np.ndarray,
              n: int, h_sub: float, k0: int, ticks: int, dt: float, rows: np.ndarray) -> tuple:
    """``ticks`` controller periods from tick k0: the laws on the exact state at t = k dt, then the vessel over
    dt with the command held (samples[j]: the disturbance's time part over period j). st, cs updated in
    place; rows[j] the metrics row of tick k0 + j. Returns (ticks done, OK | END_OF_PATH | NOT_PLAIN)."""
    (m11, m22, m33, d11, d22, d33, tau_u_max, tau_r_max, u_d, Delta, k0_gain, u_min, mu1, mu2, phi_obs, k1, k2, s1,
     s2, gamma, rho1, rho2, l1, l2, phi, c, gamma1, eps1, eps2, gamma2, T_f, Kp, Ki, Kd, Kp_u, Ki_u, plant_u_max,
     plant_r_max, h_nominal, theta_max, bound) = cp  # PARAMS
    phi_axes = (m11 * phi_obs, m22 * phi_obs, m33 * phi_obs)  # the observer's boundary layer per axis
    g_ft = (m11, m22, m33, d33, k1, k2, s1, s2, gamma, rho1, rho2, l1, l2, phi)
    g_surge = (m11, m22, d11, c, gamma1, eps1, eps2, gamma2, tau_u_max)
    g_dsc = (m11, m22, m33, d33, k1, s1, T_f)
    c11, c22, cn, ce = hull[11], hull[12], hull[13], hull[14]
    for j in range(ticks):
        t = (k0 + j) * dt
        x, y, psi, u, v, r = st[0], st[1], st[2], st[3], st[4], st[5]
        # autopilot/divergence.py, Divergence.state: on the true state
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(psi) and math.isfinite(u)
                and math.isfinite(v) and math.isfinite(r)):
            return j, NOT_PLAIN
        if u > U_MOVING:
            cs[S_MOVING] = 1.0
        elif u <= 0.0 and cs[S_MOVING] != 0.0:
            return j, NOT_PLAIN
        # PathFollowingController.step: the observer (8)-(10) to t, with the command held since the last tick
        f_new = observer.model_forces(m11, m22, d11, d22, d33, u, v, r)
        if math.isnan(cs[S_T_MEAS]):
            cs[S_MX], cs[S_MX + 1], cs[S_MX + 2] = m11 * u, m22 * v, m33 * r
            cs[S_PI], cs[S_PI + 1], cs[S_PI + 2] = 0.0, 0.0, 0.0
        else:
            h_m = t - cs[S_T_MEAS]
            mom = (m11 * u, m22 * v, m33 * r)
            tau = (cs[S_TAU_U], 0.0, cs[S_TAU_R])
            for i in range(3):
                cs[S_MX + i], cs[S_DHAT + i], cs[S_PI + i] = observer.observer_axis(
                    implicit, mom[i], cs[S_MX + i], cs[S_DHAT + i], cs[S_PI + i], cs[S_FPREV + i], f_new[i],
                    tau[i], h_m, mu1, mu2, phi_axes[i])
        cs[S_FPREV], cs[S_FPREV + 1], cs[S_FPREV + 2] = f_new
        cs[S_T_MEAS] = t
        d_hat_u, d_hat_v, d_hat_r = cs[S_DHAT], cs[S_DHAT + 1], cs[S_DHAT + 2]
        # PathFollowingController._step: the laws at t
        h = h_nominal if math.isnan(cs[S_T_LAWS]) else t - cs[S_T_LAWS]
        cs[S_T_LAWS] = t
        if kind == 2:
            tau_u, _, cs[S_INT_U] = baselines.pi_surge_law(Kp_u, Ki_u, tau_u_max, cs[S_INT_U], u, u_d, h)
        else:
            tau_u, _, _, cs[S_INT_U], cs[S_ZU0] = surge.itsm_surge_law(
                g_surge, cs[S_INT_U], cs[S_ZU0], cs[S_SURGE_STARTED] != 0.0, u, v, r, u_d, 0.0, d_hat_u, h)
            cs[S_SURGE_STARTED] = 1.0
        u_dot, v_dot = observer.surge_sway_accelerations(m11, m22, d11, d22, u, v, r, tau_u, d_hat_u, d_hat_v)
        theta = cs[S_THETA]
        xd, yd, dx, dy, ddx, ddy = paths.eval_table(theta, segmented, p_start, p_offset, p_kind, p_a, p_b, ops,
                                                    consts, starts, stack, knots, coef)
        if not (math.isfinite(xd) and math.isfinite(yd) and math.isfinite(dx) and math.isfinite(dy)
                and math.isfinite(ddx) and math.isfinite(ddy)) or dx * dx + dy * dy == 0.0:
            return j, NOT_PLAIN
        psi_d, psi_d_dot, x_e, y_e, psi_F, theta_dot, _ = guidance.los_law(
            xd, yd, dx, dy, ddx, ddy, x, y, psi, u, v, u_dot, v_dot, Delta, k0_gain, u_min)
        cs[S_THETA] = theta + h * theta_dot
        if kind == 0:
            k2h = discrete.pole_matched_gain(k2, h) if implicit else k2
            tau_r, _, _, alpha, _, cs[S_ZETA1], cs[S_ZETA2], beta1, cs[S_BETA2] = heading.ft_heading_law(
                g_ft, implicit, k2h, cs[S_ZETA1], cs[S_ZETA2], cs[S_BETA1], cs[S_BETA2],
                cs[S_FILTER_STARTED] != 0.0, psi, r, psi_d, psi_d_dot, u, v, d_hat_r, h)
        elif kind == 1:
            kin = discrete.pole_matched_gain(k2 + s2, h)
            tau_r, _, _, alpha, beta1, _ = baselines.dsc_heading_law(
                g_dsc, kin, math.exp(-h / T_f), cs[S_BETA1], cs[S_FILTER_STARTED] != 0.0, psi, r, psi_d,
                psi_d_dot, u, v, d_hat_r)
        else:
            tau_r, _, cs[S_INT_R] = baselines.pid_heading_law(Kp, Ki, Kd, tau_r_max, cs[S_INT_R], psi, r, psi_d,
                                                              h)
            alpha = beta1 = psi_d_dot
        cs[S_BETA1] = beta1
        cs[S_FILTER_STARTED] = 1.0
        if tau_r > tau_r_max:
            tau_r = tau_r_max
        elif tau_r < -tau_r_max:
            tau_r = -tau_r_max
        cs[S_TAU_U], cs[S_TAU_R] = tau_u, tau_r
        # Divergence.step
        if not (abs(y_e) <= bound and abs(x_e) <= bound and math.isfinite(tau_u) and math.isfinite(tau_r)):
            return j, NOT_PLAIN
        # VesselSim.advance: the plant's actuator limits, then RK4 over dt
        d0, d1, d2 = samples[j, 0, 0], samples[j, 0, 1], samples[j, 0, 2]
        if cn != 0.0 or ce != 0.0:
            cos_psi, sin_psi = math.cos(psi), math.sin(psi)
            d0 += c11 * (cos_psi * cn + sin_psi * ce)
            d1 += c22 * (-sin_psi * cn + cos_psi * ce)
        rk4_held(st, hull, min(max(tau_u, -plant_u_max), plant_u_max), min(max(tau_r, -plant_r_max), plant_r_max),
                 samples, j, n, h_sub)
        row = rows[j]
        row[0], row[1], row[2], row[3], row[4], row[5], row[6] = t, x, y, psi, u, v, r
        row[7], row[8], row[9], row[10], row[11], row[12], row[13] = theta, x_e, y_e, psi_d, psi_F, alpha, beta1
        row[14], row[15], row[16], row[17], row[18] = tau_u, tau_r, d0, d1, d2
        row[19], row[20], row[21], row[22] = d_hat_u, d_hat_v, d_hat_r, y_e
        if cs[S_THETA] >= theta_max:
            return j + 1, END_OF_PATH
    return ticks, OK


def run(mission: Mission, kind: str, discretization: str, rate_hz: float, duration_s: float,
        record: bool = True) -> tuple[np.ndarray, str, float] | None:
    """The closed loop of :func:`tools.sim.simulate` for a :func:`plain` mission: (rows, ended_by, wall time
    [s]), rows an array (ticks, 23) in tools.sim.CSV_COLUMNS order (empty unless ``record``); None where a tick
    was not plain (the caller runs it interpreted)."""
    dt = 1.0 / rate_hz
    steps = round(duration_s * rate_hz)
    s0 = mission.start
    start = VesselState(s0.x, s0.y, s0.psi, s0.u, s0.v, s0.r)
    # the vessel of the interpreted loop: its hull array, its sub-steps and its disturbance samples
    sim = VesselSim(mission.plant, Environment(mission.disturbance, mission.plant), start, mission.run.max_substep_s)
    st = np.array([*start.as_tuple(), 0.0, 0.0])  # rk4_held's state: and the thrusters' lag states
    cs = np.zeros(STATE_SIZE)
    cs[S_THETA] = mission.theta_start()
    cs[S_T_LAWS] = cs[S_T_MEAS] = math.nan
    cp = params(mission, kind, rate_hz)
    tab = mission.path.path.table()
    assert tab is not None  # plain()
    stack = np.zeros(tab.depth)
    out = np.empty((steps if record else 0, ROW_WIDTH))
    block_rows = np.empty((min(BLOCK_TICKS, steps), ROW_WIDTH))
    wall0 = time.perf_counter()
    t_start, k, ended_by = 0.0, 0, "duration"
    while k < steps:
        ticks = min(BLOCK_TICKS, steps - k)
        # the periods' start times as VesselSim accumulates them (t += dt), then its RK4 sample times
        t_starts = np.cumsum(np.concatenate(([t_start], np.full(ticks - 1, dt))))
        samples, n, h_sub = sim.time_part(t_starts, dt)
        done, status = run_block(st, sim.hull, cs, cp, KINDS[kind], discretization == "implicit", tab.segmented,
                                 tab.start, tab.offset, tab.kind, tab.a, tab.b, tab.ops, tab.consts, tab.starts,
                                 stack, tab.knots, tab.coef, samples, n, h_sub, k, ticks, dt, block_rows)
        if status == NOT_PLAIN:
            return None
        if record:
            out[k:k + done] = block_rows[:done]
        k += done
        t_start = t_starts[-1] + dt
        if status == END_OF_PATH:
            ended_by = "end of path"
            break
    wall = time.perf_counter() - wall0
    return (out[:k] if record else out), ended_by, wall


def _invalidate_stale_cache() -> None:
    """Drop run_block's cached machine code if a module it compiles in has changed since it was cached."""
    cache = getattr(run_block, "_cache", None)
    path = getattr(cache, "_cache_path", None)
    if path is None:
        return
    digest = hashlib.sha256()
    for module in LAW_MODULES:
        digest.update(Path(module.__file__).read_bytes())
    stamp = Path(path) / "compiled_loop.laws.sha256"
    try:
        if stamp.exists() and stamp.read_text() == digest.hexdigest():
            return
        cache.flush()
        stamp.write_text(digest.hexdigest())
    except OSError:
        pass  # a read-only cache: numba itself then compiles in memory


_invalidate_stale_cache()
