"""One controller tick: measurement (t, x, y, psi, u, v, r) -> (tau_u, tau_r).

Composes the laws, each in its own module:

1. observer (8)-(10) over the last interval, with the command that was
   actually applied (saturated) -> d_hat;
2. surge law (36)-(40) -> tau_u (saturated, anti-windup inside);
3. LOS guidance (4), (12), (13), theta update -> psi_d, psi_d_dot (the
   latter using u_dot, v_dot from (2) with this tau_u and d_hat);
4. heading law (16), (20)-(28) -> tau_r, saturated.

Kinds: "ft" (the paper), "dsc" and "pid" (:mod:`autopilot.baselines`).

The command the observer sees is the one actually applied: the output stage
may cut it further (thrust allocation, a speed limit) and says so with
:meth:`set_applied`. With ``vehicle_inner_loops=True`` (ArduPilot GUIDED:
the boat runs its own speed and turn-rate loops) nothing this controller
computes is applied: the observer is fed zero, so d_hat is the lumped
force on the hull (the boat's own thrust plus the disturbance), the model
terms of psi_d_dot use that lumped force alone, and the output is the
heading loop's filtered virtual control beta1 (a yaw-rate target) and u_d.

Time: the step h is the difference of measurement times. A repeated or
older timestamp returns the last command unchanged (a duplicated or
reordered datagram must not step the laws); a gap longer than
``max_gap_s`` restarts the observer's momentum estimate (keeping d_hat)
and steps the laws with the nominal h. Diagnostics of the last tick are in
``self.diag``, an object updated in place (no allocation per tick).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from autopilot.baselines import DSCHeading, PIDHeading, PISurge
from autopilot.estimator import StateEstimator
from autopilot.guidance import LOSGuidance
from autopilot.heading import FiniteTimeHeading
from autopilot.maneuver import ManeuverProgram
from autopilot.observer import DisturbanceObserver, surge_sway_accelerations
from autopilot.predictor import Predictor
from autopilot.surge import ITSMSurge
from mission.schema import CONTROLLER_KINDS, Mission

WARM_INTERVALS = 4  # nominal periods whose filter gains a real-time run computes before it steers


@dataclass(slots=True)
class Diagnostics:
    """What the last tick computed; SI units, angles in rad."""

    t: float = 0.0
    h: float = 0.0
    theta: float = 0.0
    x_e: float = 0.0
    y_e: float = 0.0
    psi_F: float = 0.0
    psi_d: float = 0.0
    psi_d_dot: float = 0.0
    u_tar: float = 0.0
    z1: float = 0.0
    z2: float = 0.0
    alpha: float = 0.0
    beta1: float = 0.0
    beta1_dot: float = 0.0
    zeta1: float = 0.0
    zeta2: float = 0.0
    u_d: float = 0.0
    z_u: float = 0.0
    S_u: float = 0.0
    d_hat_u: float = 0.0
    d_hat_v: float = 0.0
    d_hat_r: float = 0.0
    tau_u: float = 0.0
    tau_r: float = 0.0
    saturated: bool = False
    age: float = 0.0  # [s] t - the measurement's stamp: how far the state was carried forward


class PathFollowingController:
    """The autopilot's control math for one mission; owns every law's state."""

    def __init__(
        self,
        mission: Mission,
        *,
        kind: str | None = None,
        rate_hz: float | None = None,
        discretization: str | None = None,
        max_gap_s: float = 0.5,
        vehicle_inner_loops: bool = False,
        integrate: Callable[..., tuple] | None = None,
    ) -> None:
        """integrate: the latency predictor's integration (autopilot/predictor.py, integrate_piece), or the same
        function compiled (asv-sim)."""
        cfg = mission.controller
        self.kind = kind or cfg.kind
        if self.kind not in CONTROLLER_KINDS:
            raise ValueError(f"controller kind must be one of {', '.join(CONTROLLER_KINDS)}, got {self.kind!r}")
        disc = discretization or cfg.discretization
        if disc not in ("implicit", "explicit"):
            raise ValueError(f"discretization must be 'implicit' or 'explicit', got {disc!r}")
        implicit = disc == "implicit"
        self.discretization = disc
        self.rate_hz = rate_hz or mission.run.rate_hz
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz!r}")
        self.h_nominal = 1.0 / self.rate_hz
        self.max_gap_s = max(max_gap_s, 2.0 * self.h_nominal)
        p = mission.vessel
        self.vessel = p
        self.u_d = mission.u_d
        m = (p.m11, p.m22, p.m33)
        self.observer = DisturbanceObserver(m, (p.d11, p.d22, p.d33), cfg.observer.mu1, cfg.observer.mu2, implicit,
                                            cfg.observer.phi)
        self.guidance = LOSGuidance(mission.path.path.eval, cfg.guidance.Delta, cfg.guidance.k0, mission.theta_start())
        self.heading: FiniteTimeHeading | DSCHeading | PIDHeading
        self.surge: ITSMSurge | PISurge
        if self.kind == "ft":
            g = cfg.ft
            self.heading = FiniteTimeHeading(
                m, p.d33, k1=g.k1, k2=g.k2, s1=g.s1, s2=g.s2, gamma=g.gamma,
                rho1=g.rho1, rho2=g.rho2, l1=g.l1, l2=g.l2, implicit=implicit, phi=g.phi,
            )
            self.surge = ITSMSurge(
                p.m11, p.m22, p.d11, c=g.c, gamma1=g.gamma1, eps1=g.eps1, eps2=g.eps2, gamma2=g.gamma2,
                tau_u_max=p.tau_u_max,
            )
        elif self.kind == "dsc":
            g2 = cfg.dsc
            self.heading = DSCHeading(m, p.d33, k1=g2.k1, k2=g2.k2, s1=g2.s1, s2=g2.s2, T_f=g2.T_f)
            self.surge = ITSMSurge(
                p.m11, p.m22, p.d11, c=g2.c, gamma1=1.0, eps1=g2.eps1, eps2=g2.eps2, gamma2=1.0,
                tau_u_max=p.tau_u_max,
            )
        else:
            g3 = cfg.pid
            self.heading = PIDHeading(Kp=g3.Kp, Ki=g3.Ki, Kd=g3.Kd, tau_r_max=p.tau_r_max)
            self.surge = PISurge(Kp=g3.Kp_u, Ki=g3.Ki_u, tau_u_max=p.tau_u_max)
        self.vehicle_inner_loops = vehicle_inner_loops
        # [[maneuver]]: flown open loop (autopilot/maneuver.py); the laws run beside it for the record
        self.program = ManeuverProgram(mission.maneuvers) if mission.maneuvers else None
        if self.program is not None and vehicle_inner_loops:
            raise ValueError("a [[maneuver]] is flown open loop, in thrust and moment: use the MANUAL profile "
                             "(--vehicle ardupilot-rover), not GUIDED, whose speed and turn-rate loops are the boat's")
        est = mission.estimator
        self.state_age_s = est.state_age_s  # None: the caller's measured age
        self.output_delay_s = est.output_delay_s
        self.position_lag_s, self.velocity_lag_s = est.position_lag_s, est.velocity_lag_s
        # the commands and when each acts: the observer's input and the prediction's
        self.history = Predictor(p, tau_u_lag_s=est.tau_u_lag_s, tau_r_lag_s=est.tau_r_lag_s, integrate=integrate)
        self.estimator = StateEstimator(est, p)
        self.diag = Diagnostics(u_d=self.u_d, theta=self.guidance.theta)
        self._t_prev: float | None = None  # the laws' last time (the time their command acts)
        self._t_meas: float | None = None  # the last measurement's stamp
        self._estimate: tuple[float, float, float, float, float, float] | None = None
        self._tau = (0.0, 0.0)
        self.rewinds = 0  # states whose command would have acted before the last one's (the vehicle's clock behind)

    def warm(self, intervals: int = WARM_INTERVALS) -> None:
        """Before the first tick of a real-time run: the filter's gains for 1 to ``intervals`` nominal periods
        (a state every tick, or one or more missed), so that no early tick stalls on a Riccati solve."""
        self.estimator.warm(tuple(k * self.h_nominal for k in range(1, intervals + 1)))

    @property
    def theta(self) -> float:
        return self.guidance.theta

    @property
    def d_hat(self) -> tuple[float, float, float]:
        """The observer's disturbance estimate (d_u [N], d_v [N], d_r [N m]) as it stands: (8)-(10) last stepped."""
        d = self.observer.d_hat
        return (float(d[0]), float(d[1]), float(d[2]))

    def set_applied(self, tau_u: float, tau_r: float) -> None:
        """What the boat was actually given after the last step [N, N m]; the observer's next input."""
        if not self.vehicle_inner_loops:
            self._tau = (tau_u, tau_r)
            cmds = self.history.commands
            if cmds:
                t_act, _, _ = cmds.pop()
                cmds.append((t_act, tau_u, tau_r))

    def step(self, t: float, x: float, y: float, psi: float, u: float, v: float, r: float,
             age_s: float = 0.0) -> tuple[float, float]:
        """One tick on the measurement stamped t [s], age_s [s] old now (its receiver's best knowledge);
        returns the saturated (tau_u [N], tau_r [N m]).

        1. The measurement is filtered (autopilot/estimator.py) and the observer (8)-(10) steps to t, with
           the commands that acted over the interval: both at the measurement's own time.
        2. The estimate is carried forward (autopilot/predictor.py) to t_a = t + age + output_delay_s, when
           this command will act, through the nominal model, d_hat and the commands already sent.
        3. The laws run at t_a on that state: ``diag.t`` is t_a. With an exact, fresh state (ideal sensors,
           no delay) steps 1-2 change nothing."""
        t_prev = self._t_meas
        if t_prev is not None and t <= t_prev:
            return self._tau  # duplicate or reordered measurement
        age = self.state_age_s if self.state_age_s is not None else max(0.0, age_s)
        t_a = t + age + self.output_delay_s
        if self._t_prev is not None and t_a <= self._t_prev:
            # Its command would act before the last one's. A command sent later cannot act earlier: the vehicle's
            # clock is behind the one the last command's time came from (a sped-up SITL the machine stalled, which
            # does not catch up; a shorter TIMESYNC round trip). Holding the last command until the stamps pass
            # its time held a saturated yaw moment 0.18 s at x4 and spun the paper's hull (docs/performance.md,
            # "The first ticks"). The vehicle's time is this state's: the commands recorded as acting from t_a on
            # acted earlier, and the laws step one nominal period on it.
            self.history.rewind(t_a, self.h_nominal)
            self._t_prev = t_a - self.h_nominal
            self.rewinds += 1
        if self.position_lag_s or self.velocity_lag_s:
            x, y, u, v = self._unlag(x, y, psi, u, v, r)
        meas = (x, y, psi, u, v, r)
        hist, obs = self.history, self.observer
        restart = t_prev is not None and t - t_prev > self.max_gap_s
        if t_prev is None or restart:
            # nothing is known of the unmeasured interval: start (again) on this measurement, keep d_hat
            s = meas
            obs.reset(u, v, r)
            hist.mean_command(t, t)  # forget the commands before
        else:
            h_m = t - t_prev
            if self.estimator.active:
                est = self.estimator  # its prediction runs on its own disturbance estimate, not d_hat
                s = est.correct(hist.predict(t_prev, self._estimate, t, tuple(est.a)), meas, h_m)
            else:
                s = meas
            tau_u_prev, tau_r_prev = hist.mean_command(t_prev, t)
            obs.step(s[3], s[4], s[5], tau_u_prev, tau_r_prev, h_m)
        self._t_meas, self._estimate = t, s
        d_hat = obs.d_hat
        if t_a > t:
            s = hist.predict(t, s, t_a, tuple(d_hat))
        out = self._step(t_a, *s, d_hat, restart)
        hist.sent(t_a, *self._tau)
        self.diag.age = t_a - t
        return out

    def _unlag(self, x: float, y: float, psi: float, u: float, v: float, r: float) -> tuple[float, float, float, float]:
        """The position and the body velocity brought forward to the heading's time ([estimator] position_lag_s,
        velocity_lag_s): the velocity over ground of velocity_lag_s ago, turned into the body frame by the heading
        of now, is (u, v); in the body frame its derivative is (u_dot - r v, v_dot + r u), with u_dot, v_dot from
        (2) on the last command and d_hat; the position then moves on that velocity for position_lag_s."""
        p, d_hat = self.vessel, self.observer.d_hat
        lag = self.velocity_lag_s
        if lag:
            u_dot, v_dot = surge_sway_accelerations(p.m11, p.m22, p.d11, p.d22, u, v, r, self._tau[0], d_hat[0],
                                                    d_hat[1])
            u, v = u + lag * (u_dot - r * v), v + lag * (v_dot + r * u)
        lag = self.position_lag_s
        if lag:
            c, s = math.cos(psi), math.sin(psi)
            x, y = x + lag * (u * c - v * s), y + lag * (u * s + v * c)
        return x, y, u, v

    def _step(self, t: float, x: float, y: float, psi: float, u: float, v: float, r: float,
              d_hat: list[float], restart: bool) -> tuple[float, float]:
        """The laws at time t [s] on the state given, with the observer's d_hat; returns the saturated
        (tau_u [N], tau_r [N m])."""
        t_prev = self._t_prev
        h = self.h_nominal if t_prev is None or restart else t - t_prev
        self._t_prev = t
        p = self.vessel
        d_hat_u, d_hat_v, d_hat_r = d_hat
        u_d = self.u_d
        tau_u, z_u, S_u = self.surge.step(u, v, r, u_d, 0.0, d_hat_u, h)
        tau_u_model = 0.0 if self.vehicle_inner_loops else tau_u  # GUIDED: d_hat_u already holds the thrust
        u_dot, v_dot = surge_sway_accelerations(p.m11, p.m22, p.d11, p.d22, u, v, r, tau_u_model, d_hat_u, d_hat_v)
        psi_d, psi_d_dot, x_e, y_e, psi_F, theta, u_tar = self.guidance.step(x, y, psi, u, v, u_dot, v_dot, h)
        tau_r, z1, z2, alpha, beta1, beta1_dot = self.heading.step(psi, r, psi_d, psi_d_dot, u, v, d_hat_r, h)
        limit = p.tau_r_max
        saturated = False
        if tau_r > limit:
            tau_r, saturated = limit, True
        elif tau_r < -limit:
            tau_r, saturated = -limit, True
        if self.program is not None:
            tau_u, tau_r = self.program(t, psi)
            saturated = False
        self._tau = (0.0, 0.0) if self.vehicle_inner_loops else (tau_u, tau_r)
        dg = self.diag
        dg.t, dg.h, dg.theta, dg.x_e, dg.y_e, dg.psi_F, dg.psi_d, dg.psi_d_dot, dg.u_tar = (
            t, h, theta, x_e, y_e, psi_F, psi_d, psi_d_dot, u_tar,
        )
        dg.z1, dg.z2, dg.alpha, dg.beta1, dg.beta1_dot = z1, z2, alpha, beta1, beta1_dot
        heading = self.heading
        if isinstance(heading, FiniteTimeHeading):
            dg.zeta1, dg.zeta2 = heading.zeta1, heading.zeta2
        dg.z_u, dg.S_u = z_u, S_u
        dg.d_hat_u, dg.d_hat_v, dg.d_hat_r = d_hat_u, d_hat_v, d_hat_r
        dg.tau_u, dg.tau_r = tau_u, tau_r
        dg.saturated = saturated or abs(tau_u) >= p.tau_u_max
        return tau_u, tau_r
