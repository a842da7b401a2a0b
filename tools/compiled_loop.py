"""asv-sim's closed loop, compiled: the same laws and the same vessel, at machine speed.

:func:`tools.sim.simulate` runs two cases here, on a path of closed formulas (a formula path, a line, an arc
or circle, a lemniscate, a Lissajous curve), a spline (a QGroundControl plan's) or segments of these, with no
``[[maneuver]]`` and no live view:

- the plain case (:func:`run`, :func:`run_block`): ideal sensors, no filter, no latency compensation; the
  laws on the exact state;
- the truthful world (:func:`run_world`, :func:`run_world_block`, below): ``[sensors]``, the ``[estimator]``'s
  filter and the latency predictor, tick for tick as the interpreted loop runs them.

Everything else (a sensor or estimator lag, and every run these loops cannot finish) goes through the
interpreted loop, which stays the reference.

Nothing is written twice. Each law's arithmetic is a pure function in its own module:
:func:`autopilot.guidance.los_law`, :func:`autopilot.observer.observer_axis`,
:func:`autopilot.surge.itsm_surge_law`, :func:`autopilot.heading.ft_heading_law` with
:func:`autopilot.differentiator.levant_step`, the baselines' laws in :mod:`autopilot.baselines`. The
controller's classes call them interpreted; here Numba compiles the same functions
(``register_jitable``), composed as :meth:`autopilot.controller.PathFollowingController.step` composes
them, with the vessel's :func:`sitl.rk4.rk4_held` and the path as arrays
(:class:`mission.paths.PathTable`, evaluated by :func:`mission.paths.eval_table`: formulas as programs for
:func:`mission.expr.run_program`, a spline's polynomial pieces through :func:`mission.paths.cubic_piece`,
which SplinePath.eval calls too). tests/test_compiled_loop.py checks that both loops give the same rows;
on the shipped missions they agree to the bit.

A tick that is not plain (a state or command that is not finite, u <= 0 once under way, a path error
past ``[run] max_cross_track_m``, a path that cannot be evaluated) stops this loop; :func:`run` then
returns None and the caller runs the mission interpreted, which says what happened in its own words.

Compiled once per machine (``cache=True``), in an explicit step, :func:`prepare`, that the loops call first.
Numba tracks only this file's changes for its cache, not the modules it compiles in (the laws, the vessel's
kernel, the divergence rules' constants): :func:`_invalidate_stale_cache` drops the cached machine code when
any of them changed.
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
    estimator,
    guidance,
    heading,
    observer,
    predictor,
    surge,
)
from autopilot.divergence import U_MOVING
from autopilot.estimator import StateEstimator
from mission import expr, paths
from mission.mavlink import wire
from mission.schema import Mission
from sitl import rk4 as kernel
from sitl import sensors
from sitl.environment import Environment
from sitl.rk4 import advance_held, start_disturbance
from sitl.sensors import SensorModel
from sitl.vessel import VesselSim, VesselState

# the pure functions of other modules that run_block compiles in
COMPILED_IN = (angles.wrap, discrete.sig, discrete.sign, discrete.super_twisting_implicit,
               discrete.super_twisting_layered, discrete.soft_threshold, discrete.pole_matched_gain,
               differentiator.levant_step, heading.model_terms_28, heading.ft_heading_law, surge.itsm_surge_law,
               observer.model_forces, observer.surge_sway_accelerations, observer.observer_axis,
               observer.observer_start, observer.observer_step, guidance.los_law,
               baselines.dsc_heading_law, baselines.pid_heading_law, baselines.pi_surge_law, expr.run_program,
               expr._program_function, paths.cubic_piece, paths.bisect_right, paths.eval_table,
               estimator.kalman_correct, guidance.errors_at, wire.yaw_to_quaternion, wire.quaternion_to_yaw,
               predictor._lagged, predictor._lag_mean, predictor.model_rates, predictor.integrate_piece,
               sensors.noisy, sensors.wander_step)
# every file whose code or constants run_block's machine code holds, besides this one: those functions' modules,
# the vessel's kernel and the divergence rules (U_MOVING)
LAW_MODULES = tuple(sorted({sys.modules[f.__module__] for f in COMPILED_IN} | {kernel, divergence},
                           key=lambda m: m.__name__))

# The interpreted loop's hot spot in a truthful world (two thirds of a realistic run's time, profiled): the
# latency predictor's RK4 over each interval. The same pure function, compiled; tools.sim gives it to the
# controller's predictor. (Numba caches it beside autopilot/predictor.py, and recompiles when that changes.)
# Compiled on its first call, after prepare().
integrate_piece = numba.njit(cache=True)(predictor.integrate_piece)

_prepared = False


def prepare() -> None:
    """The compile step, explicit: let Numba compile the laws' pure functions (COMPILED_IN) where the loops call
    them, and drop cached machine code that a changed law module made stale (:func:`_invalidate_stale_cache`).
    Importing this module does neither; :func:`run`, :func:`run_world` and tools.sim call this first (once per
    process; calling it again does nothing)."""
    global _prepared
    if _prepared:
        return
    for f in COMPILED_IN:
        register_jitable(f)
    _invalidate_stale_cache()
    _prepared = True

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


I_MU1, I_MU2, I_PHI_OBS, I_PLANT_U, I_PLANT_R, I_THETA_MAX, I_BOUND = (
    PARAMS.index(name) for name in ("mu1", "mu2", "phi_obs", "plant_tau_u_max", "plant_tau_r_max", "theta_max",
                                    "bound"))


def can_run(mission: Mission, kind: str) -> bool:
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


@register_jitable
def _observer_reset(cs: np.ndarray, m11: float, m22: float, m33: float, d11: float, d22: float, d33: float,
                    u: float, v: float, r: float) -> None:
    """DisturbanceObserver.reset on the state array: observer.observer_start, Pi = 0, d_hat kept."""
    mx, f = observer.observer_start(m11, m22, m33, d11, d22, d33, u, v, r)
    cs[S_MX], cs[S_MX + 1], cs[S_MX + 2] = mx
    cs[S_PI], cs[S_PI + 1], cs[S_PI + 2] = 0.0, 0.0, 0.0
    cs[S_FPREV], cs[S_FPREV + 1], cs[S_FPREV + 2] = f


@register_jitable
def _observer_step(cs: np.ndarray, implicit: bool, m11: float, m22: float, m33: float, d11: float, d22: float,
                   d33: float, u: float, v: float, r: float, tau_u: float, tau_r: float, h: float, mu1: float,
                   mu2: float, phi_axes: tuple) -> None:
    """DisturbanceObserver.step on the state array: observer.observer_step, (8)-(10) over h [s]."""
    mx, d_hat, pi, f = observer.observer_step(
        implicit, m11, m22, m33, d11, d22, d33, (cs[S_MX], cs[S_MX + 1], cs[S_MX + 2]),
        (cs[S_DHAT], cs[S_DHAT + 1], cs[S_DHAT + 2]), (cs[S_PI], cs[S_PI + 1], cs[S_PI + 2]),
        (cs[S_FPREV], cs[S_FPREV + 1], cs[S_FPREV + 2]), u, v, r, tau_u, tau_r, h, mu1, mu2, phi_axes)
    cs[S_MX], cs[S_MX + 1], cs[S_MX + 2] = mx
    cs[S_DHAT], cs[S_DHAT + 1], cs[S_DHAT + 2] = d_hat
    cs[S_PI], cs[S_PI + 1], cs[S_PI + 2] = pi
    cs[S_FPREV], cs[S_FPREV + 1], cs[S_FPREV + 2] = f


@register_jitable
def _advance(st: np.ndarray, hull: np.ndarray, samples: np.ndarray, j: int, n: int, h_sub: float, tau_u: float,
             tau_r: float, psi: float, plant_u_max: float, plant_r_max: float) -> tuple:
    """VesselSim.advance over period j (sitl.rk4.advance_held); returns the true disturbance at its start
    (sitl.rk4.start_disturbance at the heading psi), as VesselSim.d_start."""
    d = start_disturbance(samples, j, psi, hull)
    advance_held(st, hull, tau_u, tau_r, plant_u_max, plant_r_max, samples, j, n, h_sub)
    return d


@register_jitable
def _laws(cs: np.ndarray, cp: np.ndarray, kind: int, implicit: bool, segmented: bool, p_start: np.ndarray,
          p_offset: np.ndarray, p_kind: np.ndarray, p_a: np.ndarray, p_b: np.ndarray, ops: np.ndarray,
          consts: np.ndarray, starts: np.ndarray, stack: np.ndarray, knots: np.ndarray, coef: np.ndarray, t: float,
          x: float, y: float, psi: float, u: float, v: float, r: float, d_hat_u: float, d_hat_v: float,
          d_hat_r: float, restart: bool) -> tuple:
    """PathFollowingController._step: the laws at time t [s] on the state given, with the observer's d_hat (cs
    updated in place). Returns (ok, tau_u, tau_r saturated at [vessel] tau_r_max, theta, x_e, y_e, psi_d, psi_F,
    alpha, beta1); not ok where the path cannot be evaluated (the interpreted loop then says why).

    Its order of calls is written twice, here and in the controller, and why: every law is the same function
    (surge.itsm_surge_law, guidance.los_law, heading.ft_heading_law, ...), but the controller keeps each law's
    state in its own object and its per-tick path in plain floats, where this loop keeps them in the array cs;
    one composition over an array would slow the processes' tick (numpy scalars cost about 10x a float). The
    tests hold the two to the bit (tests/test_compiled_loop.py, every shipped mission and law)."""
    (m11, m22, m33, d11, d22, d33, tau_u_max, tau_r_max, u_d, Delta, k0_gain, u_min, _, _, _, k1, k2, s1,
     s2, gamma, rho1, rho2, l1, l2, phi, c, gamma1, eps1, eps2, gamma2, T_f, Kp, Ki, Kd, Kp_u, Ki_u, _,
     _, h_nominal, _, _) = cp  # PARAMS
    g_ft = (m11, m22, m33, d33, k1, k2, s1, s2, gamma, rho1, rho2, l1, l2, phi)
    g_surge = (m11, m22, d11, c, gamma1, eps1, eps2, gamma2, tau_u_max)
    g_dsc = (m11, m22, m33, d33, k1, s1, T_f)
    h = h_nominal if math.isnan(cs[S_T_LAWS]) or restart else t - cs[S_T_LAWS]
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
        return False, 0.0, 0.0, theta, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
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
    return True, tau_u, tau_r, theta, x_e, y_e, psi_d, psi_F, alpha, beta1


@numba.njit(cache=True)
def run_block(st: np.ndarray, hull: np.ndarray, cs: np.ndarray, cp: np.ndarray, kind: int, implicit: bool,
              segmented: bool, p_start: np.ndarray, p_offset: np.ndarray, p_kind: np.ndarray, p_a: np.ndarray,
              p_b: np.ndarray, ops: np.ndarray, consts: np.ndarray, starts: np.ndarray, stack: np.ndarray,
              knots: np.ndarray, coef: np.ndarray, samples: np.ndarray,
              n: int, h_sub: float, k0: int, ticks: int, dt: float, rows: np.ndarray) -> tuple:
    """``ticks`` controller periods from tick k0: the laws on the exact state at t = k dt, then the vessel over
    dt with the command held (samples[j]: the disturbance's time part over period j). st, cs updated in
    place; rows[j] the metrics row of tick k0 + j. Returns (ticks done, OK | END_OF_PATH | NOT_PLAIN)."""
    m11, m22, m33, d11, d22, d33 = cp[0], cp[1], cp[2], cp[3], cp[4], cp[5]  # PARAMS' first six
    mu1, mu2, phi_obs, plant_u_max, plant_r_max = cp[I_MU1], cp[I_MU2], cp[I_PHI_OBS], cp[I_PLANT_U], cp[I_PLANT_R]
    theta_max, bound = cp[I_THETA_MAX], cp[I_BOUND]
    phi_axes = (m11 * phi_obs, m22 * phi_obs, m33 * phi_obs)  # the observer's boundary layer per axis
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
        if math.isnan(cs[S_T_MEAS]):
            _observer_reset(cs, m11, m22, m33, d11, d22, d33, u, v, r)
        else:
            _observer_step(cs, implicit, m11, m22, m33, d11, d22, d33, u, v, r, cs[S_TAU_U], cs[S_TAU_R],
                           t - cs[S_T_MEAS], mu1, mu2, phi_axes)
        cs[S_T_MEAS] = t
        d_hat_u, d_hat_v, d_hat_r = cs[S_DHAT], cs[S_DHAT + 1], cs[S_DHAT + 2]
        # PathFollowingController._step: the laws at t
        ok, tau_u, tau_r, theta, x_e, y_e, psi_d, psi_F, alpha, beta1 = _laws(
            cs, cp, kind, implicit, segmented, p_start, p_offset, p_kind, p_a, p_b, ops, consts, starts, stack, knots,
            coef, t, x, y, psi, u, v, r, d_hat_u, d_hat_v, d_hat_r, False)
        if not ok:
            return j, NOT_PLAIN
        cs[S_TAU_U], cs[S_TAU_R] = tau_u, tau_r
        # Divergence.step
        if not (abs(y_e) <= bound and abs(x_e) <= bound and math.isfinite(tau_u) and math.isfinite(tau_r)):
            return j, NOT_PLAIN
        d0, d1, d2 = _advance(st, hull, samples, j, n, h_sub, tau_u, tau_r, psi, plant_u_max, plant_r_max)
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
    """The closed loop of :func:`tools.sim.simulate` for a :func:`can_run` mission: (rows, ended_by, wall time
    [s]), rows an array (ticks, 23) in tools.sim.CSV_COLUMNS order (empty unless ``record``); None where a tick
    was not plain (the caller runs it interpreted)."""
    prepare()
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
    assert tab is not None  # can_run()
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
    """Drop the loops' cached machine code if a module they compile in has changed since it was cached."""
    digest = hashlib.sha256()
    for module in LAW_MODULES:
        digest.update(Path(module.__file__).read_bytes())
    for loop in (run_block, run_world_block):
        cache = getattr(loop, "_cache", None)
        path = getattr(cache, "_cache_path", None)
        if path is None:
            continue
        stamp = Path(path) / f"compiled_loop.{loop.__name__}.laws.sha256"
        try:
            if stamp.exists() and stamp.read_text() == digest.hexdigest():
                continue
            cache.flush()
            stamp.write_text(digest.hexdigest())
        except OSError:
            pass  # a read-only cache: numba itself then compiles in memory


# ----------------------------------------------------------------------------------------------------------------
# The truthful world: [sensors], the [estimator]'s filter and the latency predictor, compiled too.
#
# tools.sim.simulate's interpreted loop, tick for tick: the vessel's states sampled by sitl/sensors.py's model
# (white noise, Gauss-Markov wander, rate, dropout, latency, float32 as ODOMETRY carries it), the measurement
# filtered (autopilot.estimator.kalman_correct, on the gains of StateEstimator.gains, which Python computes the
# first time an interval needs them) and carried forward by its age (autopilot/predictor.py: integrate_piece on
# the commands in flight, through the actuator lags), then the laws. The noise is CPython's own generator
# (random.Random: MT19937 and its gauss()), continued from the sensor model's seeded state, so the draws are the
# interpreted loop's to the bit. A sensor or estimator lag (position_lag_s, velocity_lag_s) is not compiled.

# Written twice, and why. The arithmetic of the world is shared: sensors.noisy and sensors.wander_step, the
# filter's kalman_correct, the predictor's integrate_piece, _lagged, _lag_mean and model_rates are the processes'
# own functions, compiled. What this section writes again is the bookkeeping around them: the sensor model's
# queue of measurements in flight (_sample, _released: a deque in sitl/sensors.py), the predictor's command
# history (_prune, _mean_command, _predict, _sent: a list in autopilot/predictor.py) and CPython's random
# generator (_genrand, _random, _gauss: random.Random, C code Numba cannot call). Numba compiles neither deques
# nor Python objects, so here they are fixed-size arrays; written over arrays in the processes too, they would
# slow the per-tick path (numpy scalars cost about 10x a float) and change no number. The tests hold the two to
# the bit: test_a_truthful_world_runs_compiled_with_the_interpreted_rows (every row of every world) and
# test_the_compiled_generator_goes_on_with_cpythons_random_to_the_bit (tests/test_compiled_loop.py).

NEED_GAIN = 3  # run_world_block's status: the filter needs the gains of an interval Python has not given yet
QUEUE_CAP = 512  # measurements in flight (latency_s / dt + 1 must fit)
COMMANDS_CAP = 256  # commands the predictor keeps
GAINS_MAX = 256  # intervals between measurements, in periods, that the gains table holds
SENSOR_EPS_S, COMMAND_EPS_S = sensors.EPS_S, predictor.EPS_S  # the two models' own time tolerances

# the world's parameters, one float array (WORLD_PARAMS order)
WORLD_PARAMS = ("period", "latency_s", "dropout", "position_sigma_m", "heading_sigma_rad", "velocity_sigma_mps",
                "yaw_rate_sigma_radps", "wander_sigma_m", "wander_tau_s", "state_age_s", "output_delay_s",
                "max_gap_s", "estimator", "max_step_s", "tau_u_lag_s", "tau_r_lag_s", "dt", "ideal")
# its state besides the controller's (cs): the sensor model's, the predictor's, the filter's
(W_NEXT_T, W_LAST_T, W_WANDER, W_GAUSS, W_HAS_GAUSS, W_DROPPED, W_T_REF, W_ACT, W_EST, W_A, W_NEED_H, W_PENDING,
 W_M) = (0, 1, 2, 4, 5, 6, 7, 8, 10, 16, 19, 20, 21)
WORLD_STATE = 21 + 13  # W_M: a measurement (t, x, y, psi, u, v, r) and its truth, held over a NEED_GAIN
# integer state: the queue's and the command buffer's ends
I_Q0, I_Q1, I_C0, I_C1 = 0, 1, 2, 3


@register_jitable
def _genrand(mt: np.ndarray) -> int:
    """CPython's genrand_uint32 (Modules/_randommodule.c): MT19937, state mt[0:624], index mt[624]."""
    if mt[624] >= 624:
        for kk in range(624):
            y = (mt[kk] & 0x80000000) | (mt[(kk + 1) % 624] & 0x7FFFFFFF)
            mt[kk] = mt[(kk + 397) % 624] ^ (y >> 1) ^ (0x9908B0DF if y & 1 else 0)
        mt[624] = 0
    y = mt[mt[624]]
    mt[624] += 1
    y ^= y >> 11
    y ^= (y << 7) & 0x9D2C5680
    y ^= (y << 15) & 0xEFC60000
    y ^= y >> 18
    return y


@register_jitable
def _random(mt: np.ndarray) -> float:
    """random.Random.random: 53 bits from two draws."""
    a = _genrand(mt) >> 5
    b = _genrand(mt) >> 6
    return (a * 67108864.0 + b) * (1.0 / 9007199254740992.0)


@register_jitable
def _gauss(mt: np.ndarray, ws: np.ndarray) -> float:
    """random.Random.gauss(0.0, 1.0), its second draw kept in ws[W_GAUSS] (ws[W_HAS_GAUSS]: whether one is)."""
    if ws[W_HAS_GAUSS] != 0.0:
        ws[W_HAS_GAUSS] = 0.0
        return 0.0 + ws[W_GAUSS] * 1.0
    x2pi = _random(mt) * (2.0 * math.pi)
    g2rad = math.sqrt(-2.0 * math.log(1.0 - _random(mt)))
    ws[W_GAUSS] = math.sin(x2pi) * g2rad
    ws[W_HAS_GAUSS] = 1.0
    return 0.0 + (math.cos(x2pi) * g2rad) * 1.0


@register_jitable
def _f32(x: float) -> float:
    """sitl.sensors.f32: x rounded to float32 (round to nearest even; past its range, infinite)."""
    return np.float64(np.float32(x))  # (float() of a float32 stays a float32 in Numba, and so would its arithmetic)


@register_jitable
def _sample(t: float, x: float, y: float, psi: float, u: float, v: float, r: float, wp: np.ndarray,
            ws: np.ndarray, mt: np.ndarray, queue: np.ndarray, ii: np.ndarray) -> None:
    """SensorModel.sample (sitl/sensors.py): the true state at t offered; a measurement queued for its release."""
    q = ii[I_Q1]
    if q == QUEUE_CAP:  # compacted: the queue's live part moved to its start
        q0 = ii[I_Q0]
        queue[:q - q0] = queue[q0:q]
        ii[I_Q0], ii[I_Q1], q = 0, q - q0, q - q0
    row = queue[q]
    if wp[17] != 0.0:  # ideal: the true state, released at once
        row[0], row[1], row[2], row[3], row[4], row[5], row[6], row[7] = t, t, x, y, psi, u, v, r
        row[8], row[9], row[10], row[11], row[12], row[13] = x, y, psi, u, v, r
        ii[I_Q1] = q + 1
        return
    period = wp[0]
    if period:
        if t < ws[W_NEXT_T] - SENSOR_EPS_S:
            return
        ws[W_NEXT_T] += period * max(1, math.floor((t - ws[W_NEXT_T]) / period + SENSOR_EPS_S) + 1)
    wander_sigma = wp[7]
    if wander_sigma:
        dt = t - ws[W_LAST_T] if not math.isnan(ws[W_LAST_T]) else math.inf
        a = math.exp(-dt / wp[8]) if math.isfinite(dt) else 0.0
        k = wander_sigma * math.sqrt(max(0.0, 1.0 - a * a))
        ws[W_WANDER] = sensors.wander_step(ws[W_WANDER], a, k, _gauss(mt, ws))
        ws[W_WANDER + 1] = sensors.wander_step(ws[W_WANDER + 1], a, k, _gauss(mt, ws))
    ws[W_LAST_T] = t
    nx = _gauss(mt, ws)
    ny = _gauss(mt, ws)
    npsi = _gauss(mt, ws)
    nu = _gauss(mt, ws)
    nv = _gauss(mt, ws)
    nr = _gauss(mt, ws)
    dropout = wp[2]
    if dropout != 0.0 and _random(mt) < dropout:
        ws[W_DROPPED] += 1.0
        return
    mx, my, mpsi, mu, mv, mr = sensors.noisy(x, y, psi, u, v, r, nx, ny, npsi, nu, nv, nr, ws[W_WANDER],
                                             ws[W_WANDER + 1], wp[3], wp[4], wp[5], wp[6])
    w, _, _, z = wire.yaw_to_quaternion(mpsi)
    row[0], row[1] = t + wp[1], t
    row[2], row[3] = _f32(mx), _f32(my)
    row[4] = wire.quaternion_to_yaw((_f32(w), 0.0, 0.0, _f32(z)))  # sitl.sensors.wire_yaw
    row[5], row[6], row[7] = _f32(mu), _f32(mv), _f32(mr)
    row[8], row[9], row[10], row[11], row[12], row[13] = x, y, psi, u, v, r
    ii[I_Q1] = q + 1


@register_jitable
def _released(t: float, queue: np.ndarray, ii: np.ndarray) -> int:
    """SensorModel.released: the row of the newest measurement released by t (older ones with it superseded), or
    -1 (its row stays valid until the next sample)."""
    out = -1
    while ii[I_Q0] < ii[I_Q1] and queue[ii[I_Q0], 0] <= t + SENSOR_EPS_S:
        out = ii[I_Q0]
        ii[I_Q0] += 1
    return out


@register_jitable
def _prune(t: float, cmd: np.ndarray, ii: np.ndarray, ws: np.ndarray, Tu: float, Tr: float, lagged: bool) -> None:
    """Predictor._prune: the force at the oldest time still needed carried to t; superseded commands dropped."""
    t_ref = ws[W_T_REF]
    if lagged and not math.isnan(t_ref) and t > t_ref:
        fu, fr = ws[W_ACT], ws[W_ACT + 1]
        start, cu, cr = t_ref, 0.0, 0.0
        for i in range(ii[I_C0], ii[I_C1]):
            t0 = cmd[i, 0]
            if t0 >= t - COMMAND_EPS_S:
                break
            if t0 > start + COMMAND_EPS_S:
                fu, fr = predictor._lagged(fu, cu, t0 - start, Tu), predictor._lagged(fr, cr, t0 - start, Tr)
                start = t0
            cu, cr = cmd[i, 1], cmd[i, 2]
        ws[W_ACT], ws[W_ACT + 1] = predictor._lagged(fu, cu, t - start, Tu), predictor._lagged(fr, cr, t - start, Tr)
    if math.isnan(t_ref) or t > t_ref:
        ws[W_T_REF] = t
    while ii[I_C1] - ii[I_C0] > 1 and cmd[ii[I_C0] + 1, 0] <= t + COMMAND_EPS_S:
        ii[I_C0] += 1


@register_jitable
def _mean_command(a: float, b: float, cmd: np.ndarray, ii: np.ndarray, ws: np.ndarray, Tu: float, Tr: float,
                  lagged: bool) -> tuple:
    """Predictor.mean_command: the mean force (tau_u, tau_r) over [a, b]."""
    _prune(a, cmd, ii, ws, Tu, Tr, lagged)
    c0, c1 = ii[I_C0], ii[I_C1]
    if not b > a:
        if lagged:
            return ws[W_ACT], ws[W_ACT + 1]
        cu, cr = 0.0, 0.0
        for i in range(c0, c1):
            if cmd[i, 0] >= a - COMMAND_EPS_S:
                break
            cu, cr = cmd[i, 1], cmd[i, 2]
        return cu, cr
    su, sr, pieces = 0.0, 0.0, 0
    fu, fr = ws[W_ACT], ws[W_ACT + 1]
    start, cu, cr = a, 0.0, 0.0
    for i in range(c0, c1 + 1):
        last = i == c1 or cmd[i, 0] >= b - COMMAND_EPS_S
        end = b if last else cmd[i, 0]
        if last or end > start + COMMAND_EPS_S:
            pieces += 1
            if lagged:
                su += predictor._lag_mean(fu, cu, end - start, Tu)
                sr += predictor._lag_mean(fr, cr, end - start, Tr)
                fu, fr = predictor._lagged(fu, cu, end - start, Tu), predictor._lagged(fr, cr, end - start, Tr)
            else:
                su += (end - start) * cu
                sr += (end - start) * cr
            start = end
        if last:
            break
        cu, cr = cmd[i, 1], cmd[i, 2]
    if not lagged and pieces == 1:
        return cu, cr
    return su / (b - a), sr / (b - a)


@register_jitable
def _predict(t_m: float, s: tuple, t_a: float, d_u: float, d_v: float, d_r: float, cp: np.ndarray, wp: np.ndarray,
             cmd: np.ndarray, ii: np.ndarray, ws: np.ndarray, lagged: bool) -> tuple:
    """Predictor.predict: the state at t_a from the one measured at t_m, under the commands sent."""
    Tu, Tr = wp[14], wp[15]
    _prune(t_m, cmd, ii, ws, Tu, Tr, lagged)
    if not t_a > t_m:
        return s
    hull = (cp[0], cp[1], cp[2], cp[3], cp[4], cp[5], d_u, d_v, d_r)
    fu, fr = ws[W_ACT], ws[W_ACT + 1]
    start, cu, cr = t_m, 0.0, 0.0
    for i in range(ii[I_C0], ii[I_C1] + 1):
        last = i == ii[I_C1] or cmd[i, 0] >= t_a - COMMAND_EPS_S
        end = t_a if last else cmd[i, 0]
        if last or end > start + COMMAND_EPS_S:
            s = predictor.integrate_piece(s, end - start, cu, cr, fu, fr, Tu, Tr, lagged, wp[13], hull)
            fu, fr = predictor._lagged(fu, cu, end - start, Tu), predictor._lagged(fr, cr, end - start, Tr)
            start = end
        if last:
            break
        cu, cr = cmd[i, 1], cmd[i, 2]
    return s


@register_jitable
def _sent(t_act: float, tau_u: float, tau_r: float, cmd: np.ndarray, ii: np.ndarray) -> None:
    """Predictor.sent: a command that acts from t_act until the next one."""
    c = ii[I_C1]
    if c == COMMANDS_CAP:
        c0 = ii[I_C0]
        cmd[:c - c0] = cmd[c0:c]
        ii[I_C0], ii[I_C1], c = 0, c - c0, c - c0
    cmd[c, 0], cmd[c, 1], cmd[c, 2] = t_act, tau_u, tau_r
    ii[I_C1] = c + 1


@numba.njit(cache=True)
def run_world_block(st: np.ndarray, hull: np.ndarray, cs: np.ndarray, cp: np.ndarray, kind: int, implicit: bool,
                    segmented: bool, p_start: np.ndarray, p_offset: np.ndarray, p_kind: np.ndarray, p_a: np.ndarray,
                    p_b: np.ndarray, ops: np.ndarray, consts: np.ndarray, starts: np.ndarray, stack: np.ndarray,
                    knots: np.ndarray, coef: np.ndarray, samples: np.ndarray, n: int, h_sub: float, k0: int,
                    j0: int, ticks: int, wp: np.ndarray, ws: np.ndarray, mt: np.ndarray, queue: np.ndarray,
                    cmd: np.ndarray, ii: np.ndarray, gains: np.ndarray, have: np.ndarray, truth: np.ndarray,
                    rows: np.ndarray, r0: int) -> tuple:
    """tools.sim.simulate's interpreted loop, periods j0 .. ticks - 1 of the block from tick k0: the true state
    sampled by the sensor model, the newest released measurement (if any) filtered, carried forward by its age
    and steered on (PathFollowingController.step), then the vessel over dt with the command held. Each tick
    with a measurement writes rows[r] from r0 on, its last column (d_u) NaN where the row's time is not the
    tick's (the caller fills the disturbance in). Returns (ticks done, rows done, OK | END_OF_PATH | NOT_PLAIN |
    NEED_GAIN): NEED_GAIN stops before the filter of the tick it returns, whose measurement ws holds, and the
    caller gives the gains of the interval ws[W_NEED_H] and calls again from that tick."""
    m11, m22, m33, d11, d22, d33 = cp[0], cp[1], cp[2], cp[3], cp[4], cp[5]
    mu1, mu2, phi_obs, plant_u_max, plant_r_max = cp[I_MU1], cp[I_MU2], cp[I_PHI_OBS], cp[I_PLANT_U], cp[I_PLANT_R]
    theta_max, bound = cp[I_THETA_MAX], cp[I_BOUND]
    phi_axes = (m11 * phi_obs, m22 * phi_obs, m33 * phi_obs)
    state_age, delay, max_gap, filters, dt = wp[9], wp[10], wp[11], wp[12] != 0.0, wp[16]
    Tu, Tr = wp[14], wp[15]
    lagged = Tu > 0.0 or Tr > 0.0
    keep = truth.shape[0]  # steps of true states kept (tools.sim.TRUTH_KEEP)
    r_out = r0
    ideal = wp[17] != 0.0
    t_a = t_m = theta = x_e = y_e = psi_d = psi_F = alpha = beta1 = d_hat_u = d_hat_v = d_hat_r = 0.0
    for j in range(j0, ticks):
        k = k0 + j
        t = k * dt
        x, y, psi, u, v, r = st[0], st[1], st[2], st[3], st[4], st[5]
        if ws[W_PENDING] != 0.0:  # this tick's measurement, held over the gains' NEED_GAIN
            ws[W_PENDING] = 0.0
            q = -2
        else:
            # Divergence.state, on the true state
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(psi) and math.isfinite(u)
                    and math.isfinite(v) and math.isfinite(r)):
                return j, r_out - r0, NOT_PLAIN
            if u > U_MOVING:
                cs[S_MOVING] = 1.0
            elif u <= 0.0 and cs[S_MOVING] != 0.0:
                return j, r_out - r0, NOT_PLAIN
            tr = truth[k % keep]
            tr[0], tr[1], tr[2], tr[3], tr[4], tr[5] = x, y, psi, u, v, r
            _sample(t, x, y, psi, u, v, r, wp, ws, mt, queue, ii)
            q = _released(t, queue, ii)
            if q >= 0:
                for i in range(13):
                    ws[W_M + i] = queue[q, 1 + i]
        if q != -1:
            # PathFollowingController.step on the measurement stamped t_m, its age exact
            t_m = ws[W_M]
            meas = (ws[W_M + 1], ws[W_M + 2], ws[W_M + 3], ws[W_M + 4], ws[W_M + 5], ws[W_M + 6])
            t_prev = cs[S_T_MEAS]
            if not math.isnan(t_prev) and t_m <= t_prev:
                return j, r_out - r0, NOT_PLAIN  # a measurement out of order: not in process
            age = state_age if not math.isnan(state_age) else max(0.0, t - t_m)
            t_a = t_m + age + delay
            if not math.isnan(cs[S_T_LAWS]) and t_a <= cs[S_T_LAWS]:
                return j, r_out - r0, NOT_PLAIN  # the laws' time going back (a rewind): not in process
            restart = not math.isnan(t_prev) and t_m - t_prev > max_gap
            if math.isnan(t_prev) or restart:
                s = meas
                _observer_reset(cs, m11, m22, m33, d11, d22, d33, meas[3], meas[4], meas[5])
                _mean_command(t_m, t_m, cmd, ii, ws, Tu, Tr, lagged)  # forget the commands before
            else:
                h_m = t_m - t_prev
                if filters:
                    g = math.floor(h_m / dt + 0.5)
                    if not 0 < g < GAINS_MAX:
                        return j, r_out - r0, NOT_PLAIN
                    if not have[g]:
                        ws[W_NEED_H], ws[W_PENDING] = h_m, 1.0
                        return j, r_out - r0, NEED_GAIN
                    G = gains[g]
                    est = (ws[W_EST], ws[W_EST + 1], ws[W_EST + 2], ws[W_EST + 3], ws[W_EST + 4], ws[W_EST + 5])
                    pred = _predict(t_prev, est, t_m, ws[W_A], ws[W_A + 1], ws[W_A + 2], cp, wp, cmd, ii, ws,
                                    lagged)
                    s, ws[W_A], ws[W_A + 1], ws[W_A + 2] = estimator.kalman_correct(
                        ((G[0, 0, 0], G[0, 0, 1]), (G[0, 1, 0], G[0, 1, 1]), (G[0, 2, 0], G[0, 2, 1])),
                        ((G[1, 0, 0], G[1, 0, 1]), (G[1, 1, 0], G[1, 1, 1]), (G[1, 2, 0], G[1, 2, 1])),
                        ((G[2, 0, 0], G[2, 0, 1]), (G[2, 1, 0], G[2, 1, 1]), (G[2, 2, 0], G[2, 2, 1])),
                        ws[W_A], ws[W_A + 1], ws[W_A + 2], m11, m22, m33, pred, meas)
                else:
                    s = meas
                tau_u_prev, tau_r_prev = _mean_command(t_prev, t_m, cmd, ii, ws, Tu, Tr, lagged)
                # the observer over h_m, with the mean command
                _observer_step(cs, implicit, m11, m22, m33, d11, d22, d33, s[3], s[4], s[5], tau_u_prev, tau_r_prev,
                               h_m, mu1, mu2, phi_axes)
            cs[S_T_MEAS] = t_m
            ws[W_EST], ws[W_EST + 1], ws[W_EST + 2], ws[W_EST + 3], ws[W_EST + 4], ws[W_EST + 5] = s
            d_hat_u, d_hat_v, d_hat_r = cs[S_DHAT], cs[S_DHAT + 1], cs[S_DHAT + 2]
            if t_a > t_m:
                s = _predict(t_m, s, t_a, d_hat_u, d_hat_v, d_hat_r, cp, wp, cmd, ii, ws, lagged)
            ok, tau_u, tau_r, theta, x_e, y_e, psi_d, psi_F, alpha, beta1 = _laws(
                cs, cp, kind, implicit, segmented, p_start, p_offset, p_kind, p_a, p_b, ops, consts, starts, stack,
                knots, coef, t_a, s[0], s[1], s[2], s[3], s[4], s[5], d_hat_u, d_hat_v, d_hat_r, restart)
            if not ok:
                return j, r_out - r0, NOT_PLAIN
            _sent(t_a, tau_u, tau_r, cmd, ii)
            cs[S_TAU_U], cs[S_TAU_R] = tau_u, tau_r
            # Divergence.step, on the controller's own path errors
            if not (abs(y_e) <= bound and abs(x_e) <= bound and math.isfinite(tau_u) and math.isfinite(tau_r)):
                return j, r_out - r0, NOT_PLAIN
        tau_u, tau_r = cs[S_TAU_U], cs[S_TAU_R]  # held between measurements
        d0, d1, d2 = _advance(st, hull, samples, j, n, h_sub, tau_u, tau_r, psi, plant_u_max, plant_r_max)
        if q != -1 and len(rows):
            # the row: the truth at the time the laws' state refers to (tools.sim.simulate)
            if t_a == t_m:
                tx, ty, tpsi, tu, tv, tr_ = ws[W_M + 7], ws[W_M + 8], ws[W_M + 9], ws[W_M + 10], ws[W_M + 11], \
                    ws[W_M + 12]
            else:
                key = round(t_a / dt)
                if k - keep < key <= k:
                    tx, ty, tpsi, tu, tv, tr_ = truth[key % keep]
                else:
                    tx, ty, tpsi, tu, tv, tr_ = x, y, psi, u, v, r
            if ideal and t_a == t_m:
                ex, ey = x_e, y_e
            else:
                xd, yd, dxd, dyd, _, _ = paths.eval_table(theta, segmented, p_start, p_offset, p_kind, p_a, p_b,
                                                          ops, consts, starts, stack, knots, coef)
                ex, ey, _ = guidance.errors_at(xd, yd, dxd, dyd, tx, ty)
            row = rows[r_out]
            row[0], row[1], row[2], row[3], row[4], row[5], row[6] = t_a, tx, ty, tpsi, tu, tv, tr_
            row[7], row[8], row[9], row[10], row[11], row[12], row[13] = theta, ex, ey, psi_d, psi_F, alpha, beta1
            row[14], row[15] = tau_u, tau_r
            if t_a == t:
                row[16], row[17], row[18] = d0, d1, d2
            else:
                row[16], row[17], row[18] = math.nan, math.nan, math.nan
            row[19], row[20], row[21], row[22] = d_hat_u, d_hat_v, d_hat_r, y_e
            r_out += 1
        if cs[S_THETA] >= theta_max:
            return j + 1, r_out - r0, END_OF_PATH
    return ticks, r_out - r0, OK


def can_run_world(mission: Mission, kind: str) -> bool:
    """Whether :func:`run_world` can run the mission: a known law, a path that is a table, no [[maneuver]], and
    no sensor or estimator lag (the rest of the truthful world, sensors, filter and latency, it runs)."""
    est, sen = mission.estimator, mission.sensors
    return (kind in KINDS and mission.path.path.table() is not None and not mission.maneuvers
            and not sen.position_lag_s and not sen.velocity_lag_s and not est.position_lag_s
            and not est.velocity_lag_s)


def run_world(mission: Mission, kind: str, discretization: str, rate_hz: float, duration_s: float,
              record: bool = True, truth_keep: int = 200,
              ticks_time: list[float] | None = None) -> tuple[np.ndarray, str, float] | None:
    """The interpreted loop of :func:`tools.sim.simulate` for a :func:`can_run_world` mission, compiled: (rows,
    ended_by, wall time [s]) as :func:`run` gives them, the same numbers; None where a tick left what this loop runs.
    truth_keep: the steps of true states a predicted row's truth is looked up in (tools.sim.TRUTH_KEEP).
    ticks_time: where given, the wall time [s] spent inside the compiled ticks (run_world_block) is appended to
    it, call by call (the rest of a run is its set-up in Python; tools/bench/eval.py reports the share)."""
    from autopilot.controller import PathFollowingController

    prepare()
    dt = 1.0 / rate_hz
    steps = round(duration_s * rate_hz)
    s0 = mission.start
    start = VesselState(s0.x, s0.y, s0.psi, s0.u, s0.v, s0.r)
    env = Environment(mission.disturbance, mission.plant)
    sim = VesselSim(mission.plant, env, start, mission.run.max_substep_s)
    st = np.array([*start.as_tuple(), 0.0, 0.0])
    cs = np.zeros(STATE_SIZE)
    cs[S_THETA] = mission.theta_start()
    cs[S_T_LAWS] = cs[S_T_MEAS] = math.nan
    cp = params(mission, kind, rate_hz)
    # what the controller derives from the mission: its gap, its predictor's settings, its filter (the gains)
    ctrl = PathFollowingController(mission, kind=kind, rate_hz=rate_hz, discretization=discretization)
    est, model = mission.estimator, SensorModel(mission.sensors)
    c = mission.sensors
    values = {"period": model.period, "latency_s": c.latency_s, "dropout": c.dropout,
              "position_sigma_m": c.position_sigma_m, "heading_sigma_rad": c.heading_sigma_rad,
              "velocity_sigma_mps": c.velocity_sigma_mps, "yaw_rate_sigma_radps": c.yaw_rate_sigma_radps,
              "wander_sigma_m": c.position_wander_sigma_m, "wander_tau_s": c.position_wander_tau_s,
              "state_age_s": math.nan if est.state_age_s is None else est.state_age_s,
              "output_delay_s": est.output_delay_s, "max_gap_s": ctrl.max_gap_s,
              "estimator": float(ctrl.estimator.active), "max_step_s": ctrl.history.max_step_s,
              "tau_u_lag_s": ctrl.history.lag[0], "tau_r_lag_s": ctrl.history.lag[1], "dt": dt,
              "ideal": float(model.ideal)}
    wp = np.array([float(values[name]) for name in WORLD_PARAMS])
    if c.latency_s / dt + 2 >= QUEUE_CAP:
        return None
    ws = np.zeros(WORLD_STATE)
    ws[W_LAST_T] = ws[W_T_REF] = math.nan
    _, words, gauss_next = model.rng.getstate()
    mt = np.array(words, dtype=np.int64)  # the 624 words and the index: the generator goes on where it is
    if gauss_next is not None:
        ws[W_GAUSS], ws[W_HAS_GAUSS] = gauss_next, 1.0
    queue = np.zeros((QUEUE_CAP, 14))
    cmd = np.zeros((COMMANDS_CAP, 3))
    ii = np.zeros(4, dtype=np.int64)
    gains = np.zeros((GAINS_MAX, 3, 3, 2))
    have = np.zeros(GAINS_MAX, dtype=np.bool_)
    truth = np.zeros((truth_keep, 6))
    tab = mission.path.path.table()
    assert tab is not None  # can_run_world()
    stack = np.zeros(tab.depth)
    out = np.empty((steps if record else 0, ROW_WIDTH))
    wall0 = time.perf_counter()
    t_start, k, r, ended_by = 0.0, 0, 0, "duration"
    while k < steps:
        ticks = min(BLOCK_TICKS, steps - k)
        t_starts = np.cumsum(np.concatenate(([t_start], np.full(ticks - 1, dt))))
        samples, n, h_sub = sim.time_part(t_starts, dt)
        j = 0
        while True:
            t_block = time.perf_counter()
            done, wrote, status = run_world_block(
                st, sim.hull, cs, cp, KINDS[kind], discretization == "implicit", tab.segmented, tab.start,
                tab.offset, tab.kind, tab.a, tab.b, tab.ops, tab.consts, tab.starts, stack, tab.knots, tab.coef,
                samples, n, h_sub, k, j, ticks, wp, ws, mt, queue, cmd, ii, gains, have, truth, out, r)
            if ticks_time is not None:
                ticks_time.append(time.perf_counter() - t_block)
            r += wrote
            if status != NEED_GAIN:
                break
            g = math.floor(ws[W_NEED_H] / dt + 0.5)
            gains[g] = np.array(ctrl.estimator.gains(ws[W_NEED_H]))  # as the interpreted filter computes them
            have[g] = True
            j = done
        if status == NOT_PLAIN:
            return None
        k += done
        t_start = t_starts[-1] + dt
        if status == END_OF_PATH:
            ended_by = "end of path"
            break
    rows = out[:r]
    late = np.isnan(rows[:, 16]) if record else np.zeros(0, dtype=bool)
    if late.any():  # the true disturbance at a predicted row's time (tools.sim: sim.env(dg.t, psi))
        rows[late, 16:19] = env.at(rows[late, 0], rows[late, 3])
    wall = time.perf_counter() - wall0
    return rows, ended_by, wall
