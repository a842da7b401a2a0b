"""Sampled-data building blocks for the paper's sign()-based laws.

The paper is continuous-time. Forward (explicit) Euler of its set-valued
sign() terms chatters numerically and, at 50 Hz, diverges (docs/design.md §3).
The implicit (backward) Euler scheme keeps sign() set-valued,
sign(0) = [-1, 1], and solves the one-step equation exactly in closed form
(Acary & Brogliato, Syst. Control Lett. 59, 2010; Brogliato, Polyakov &
Efimov, IEEE TAC 65, 2020). On the sliding set the solution sits exactly on
zero and the sign() term takes the value in [-1, 1] that keeps it there, so
there is no numerical chattering at any step size.

Functions here are pure and scalar (plain floats; the per-tick path stays
in the math module, docs/design.md §3).
"""

from __future__ import annotations

import math


def sig(x: float, a: float) -> float:
    """sig^a(x) = |x|^a sign(x) (paper, Lemma 3.1)."""
    return math.copysign(abs(x) ** a, x) if x else 0.0


def sign(x: float) -> float:
    """sign(x) with sign(0) = 0 (the single-valued selection, explicit schemes)."""
    return (x > 0.0) - (x < 0.0)


def super_twisting_implicit(w: float, h: float, k1: float, k2: float) -> tuple[float, float]:
    """Solve e + h k1 sig^(1/2)(e) + h^2 k2 s = w with s in sign(e).

    This is one backward-Euler step of the super-twisting pair
    e_dot = -k1 sig^(1/2)(e) + q, q_dot = -k2 sign(e), with q eliminated:
    e_{k+1} = e_k + h q_k - h k1 sig^(1/2)(e_{k+1}) - h^2 k2 s_{k+1} and
    w = e_k + h q_k. Returns (e_{k+1}, s_{k+1}); the caller updates
    q_{k+1} = q_k - h k2 s_{k+1}.

    Closed form: if |w| <= h^2 k2 then e = 0 and s = w / (h^2 k2) in [-1, 1];
    else e = sign(w) m^2 with m >= 0 the root of m^2 + h k1 m + h^2 k2 = |w|,
    written without cancellation as m = 2 (|w| - h^2 k2) / (h k1 + sqrt(...)).
    """
    c = h * h * k2
    aw = abs(w)
    if aw <= c:
        return 0.0, (w / c if c > 0.0 else 0.0)
    b = h * k1
    rest = aw - c
    m = 2.0 * rest / (b + math.sqrt(b * b + 4.0 * rest))
    s = 1.0 if w > 0.0 else -1.0
    return s * m * m, s


def super_twisting_layered(w: float, h: float, k1: float, k2: float, phi: float) -> tuple[float, float]:
    """:func:`super_twisting_implicit` with a boundary layer of half-width phi > 0: within |e| <= phi,
    k1 sig^(1/2)(e) and k2 sign(e) are replaced by their secants at phi, k1 e / sqrt(phi) and k2 e / phi
    (continuous at |e| = phi), so the step is linear there, e (1 + h k1 / sqrt(phi) + h^2 k2 / phi) = w,
    and s = e / phi. Outside it, the exact set-valued step. phi <= 0: the exact step everywhere."""
    if phi > 0.0:
        e = w / (1.0 + h * k1 / math.sqrt(phi) + h * h * k2 / phi)
        if abs(e) <= phi:
            return e, e / phi
    return super_twisting_implicit(w, h, k1, k2)


def soft_threshold(w: float, a: float) -> tuple[float, float]:
    """Solve x + a s = w with s in sign(x), a >= 0; returns (x, s).

    One backward-Euler step of x_dot = ... - rho sign(x) (a = h rho):
    x = 0 when |w| <= a (s = w / a), else x = w - a sign(w).
    """
    if abs(w) <= a:
        return 0.0, (w / a if a > 0.0 else 0.0)
    s = 1.0 if w > 0.0 else -1.0
    return w - a * s, s


def pole_matched_gain(k: float, h: float) -> float:
    """The gain that makes x_dot = -k x exact under zero-order hold at step h.

    (1 - exp(-k h)) / h: with it, x_{k+1} = exp(-k h) x_k, whereas the plain
    gain gives 1 - k h, which is unstable once k h > 2 (k2 = 120 at 50 Hz
    gives 2.4; docs/design.md §3). Tends to k as h -> 0.
    """
    return -math.expm1(-k * h) / h
