"""First-order Levant differentiator used as a command filter, paper eq. (16).

With the typo fixed (docs/design.md §2.1: the first line is a derivative):

    beta1_dot = z
    z = -l1 |beta1 - alpha|^(1/2) sign(beta1 - alpha) + beta2        (16)
    beta2_dot = -l2 sign(beta2 - z)

Since beta2 - z = l1 sig^(1/2)(beta1 - alpha), sign(beta2 - z) =
sign(beta1 - alpha): this is a super-twisting loop on e = beta1 - alpha.
beta1 tracks alpha and z = beta1_dot tracks alpha_dot in finite time
(Levant 2003). Units follow alpha: here alpha is a yaw-rate command
[rad/s], so z is in rad/s^2; l1 [rad^(1/2)/s^(1/2) ...], l2 [rad/s^3].

Sampled implementation, input alpha_k at each tick, step h:

- implicit (default): backward Euler in e with the set-valued sign solved
  exactly (:func:`autopilot.discrete.super_twisting_implicit`), w =
  beta1_k + h beta2_k - alpha_k; beta1_dot is the step's own slope
  (beta1_{k+1} - beta1_k) / h, which equals z_{k+1} exactly.
- explicit: forward Euler, z from the current error; shown to chatter
  (tens of rad/s^2 at 1 kHz, divergence at 50 Hz; docs/design.md §3).

Boundary layer (``phi`` > 0; a deviation from (16) for noisy states, docs/performance.md,
"The robust autopilot"). Implicit (16) sits on its sliding set, beta1 =
alpha exactly, whenever alpha moves less than h^2 l2 per step: beta1_dot is
then the finite difference of alpha, and any noise in alpha reaches tau_r
through m33 beta1_dot amplified by 1/h (measured: l1, l2 from 25/150 to
200/4000 change nothing). Within |e| <= phi [rad/s] the two nonlinear terms
are replaced by their secants at phi, l1 sig^(1/2)(e) -> l1 e / sqrt(phi)
and l2 sign(e) -> l2 e / phi (continuous at |e| = phi): there (16) is a
linear second-order filter with natural frequency sqrt(l2 / phi) and damping
l1 / (2 sqrt(l2)), whose lag the compensators (23)-(24) take up as filter
error, as they are meant to. phi = 0 is the paper's (16).
"""

from __future__ import annotations

from autopilot.discrete import sig, sign, super_twisting_layered


def levant_step(beta1: float, beta2: float, started: bool, alpha: float, h: float, l1: float, l2: float,
                implicit: bool, phi: float) -> tuple[float, float, float]:
    """One tick of (16) on the state (beta1, beta2) with the input alpha: returns the new (beta1, beta2) and
    this tick's beta1_dot. Not started: the filter starts on alpha (beta1 = alpha, beta2 = 0, beta1_dot = 0).
    Pure (the in-process loop compiles it, tools/compiled_loop.py)."""
    if not started:
        return alpha, 0.0, 0.0
    if implicit:
        e, s = super_twisting_layered(beta1 + h * beta2 - alpha, h, l1, l2, phi)
        b1 = alpha + e
        return b1, beta2 - h * l2 * s, (b1 - beta1) / h
    e = beta1 - alpha
    z = -l1 * sig(e, 0.5) + beta2
    return beta1 + h * z, beta2 - h * l2 * sign(e), z


class LevantDifferentiator:
    """Eq. (16); owns beta1 (estimate of alpha) and beta2 (of alpha_dot)."""

    __slots__ = ("_started", "beta1", "beta2", "implicit", "l1", "l2", "phi")

    def __init__(self, l1: float, l2: float, implicit: bool = True, phi: float = 0.0) -> None:
        self.l1 = l1
        self.l2 = l2
        self.implicit = implicit
        self.phi = phi
        self.beta1 = 0.0
        self.beta2 = 0.0
        self._started = False

    def reset(self, alpha: float, alpha_dot: float = 0.0) -> None:
        self.beta1 = alpha
        self.beta2 = alpha_dot
        self._started = True

    def step(self, alpha: float, h: float) -> tuple[float, float]:
        """Feed alpha at this tick; returns (beta1, beta1_dot) for this tick."""
        self.beta1, self.beta2, beta1_dot = levant_step(
            self.beta1, self.beta2, self._started, alpha, h, self.l1, self.l2, self.implicit, self.phi)
        self._started = True
        return self.beta1, beta1_dot
