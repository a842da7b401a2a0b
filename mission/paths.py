"""Curve-parametrized paths p(theta) = (x_d, y_d) in local NED [m].

x is north, y is east. Every path gives, at a path parameter theta, the point
and its exact first and second derivatives with respect to theta; from these
follow the path angle psi_F = atan2(y_d', x_d') (paper eq. (3) with the
derivatives taken in theta, docs/design.md §2.4), the signed curvature, the
length over a range and the closest point. :class:`Path` holds what every
path shares; :class:`FormulaPath` is the mission formula kind, and
:mod:`mission.shapes` the standard shapes. ``theta_range`` is the path's own
range (lo, hi), or None where the path goes on (formulas, closed curves).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mission.expr import Formula, Node, count_nodes, to_program

MAX_PATH_NODES = 1500  # terms of x, y and their first two derivatives together (0.1 us each per evaluation)


class PathError(ValueError):
    """A path that cannot be evaluated where it is used."""


class Path:
    """What every path gives; subclasses define ``eval`` and ``theta_range``."""

    theta_range: tuple[float, float] | None = None
    period: float | None = None  # for closed curves: theta per lap

    def __init_subclass__(cls, **kwargs: object) -> None:
        """Every subclass's eval raises PathError, never a bare math error (cos of an infinite angle on an arc
        of radius 1e-300): the loader and the loops turn a PathError into a clean message or a divergence."""
        super().__init_subclass__(**kwargs)
        raw = cls.__dict__.get("eval")
        if raw is None or getattr(raw, "guarded", False):
            return

        def eval(self: Path, theta: float) -> tuple[float, float, float, float, float, float]:
            try:
                return raw(self, theta)
            except PathError:
                raise
            except (ValueError, OverflowError, ZeroDivisionError) as exc:
                raise PathError(f"path cannot be evaluated at theta={theta:g}: {exc}") from exc

        eval.guarded = True  # type: ignore[attr-defined]
        eval.__doc__ = raw.__doc__
        cls.eval = eval  # type: ignore[method-assign]

    def eval(self, theta: float) -> tuple[float, float, float, float, float, float]:
        """(x_d, y_d, x_d', y_d', x_d'', y_d'') at theta; ' is d/dtheta."""
        raise NotImplementedError

    def point(self, theta: float) -> tuple[float, float]:
        x, y, *_ = self.eval(theta)
        return x, y

    def trees(self) -> tuple[Node, ...] | None:
        """x_d, y_d and their first two derivatives as formula trees, computing what :meth:`eval` computes in the
        same order, or None for a path that is not six closed formulas (a spline, segments)."""
        return None

    def program(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, int] | None:
        """:meth:`trees` as one program for :func:`mission.expr.run_program` (the compiled loop's path): (ops,
        consts, starts, depth), formula i in rows starts[i] .. starts[i + 1] - 1, depth the stack it needs; None
        where there are no trees."""
        trees = self.trees()
        if trees is None:
            return None
        ops: list[tuple[int, int]] = []
        consts: list[float] = []
        starts, depth = [0], 1
        for tree in trees:
            depth = max(depth, to_program(tree, ops, consts))
            starts.append(len(ops))
        return (np.array(ops, dtype=np.int64).reshape(-1, 2), np.array([*consts, 0.0]), np.array(starts), depth)

    def psi_F(self, theta: float) -> float:
        """Path angle [rad], eq. (3): atan2(y_d', x_d')."""
        _, _, dx, dy, _, _ = self.eval(theta)
        return math.atan2(dy, dx)

    def curvature(self, theta: float) -> float:
        """Signed curvature [1/m]: (x'y'' - y'x'') / |p'|^3."""
        _, _, dx, dy, ddx, ddy = self.eval(theta)
        speed = math.hypot(dx, dy)
        if speed == 0.0:
            raise PathError(f"path is degenerate (|p'(theta)| = 0) at theta={theta:g}")
        return (dx * ddy - dy * ddx) / (speed * speed * speed)

    def length(self, lo: float, hi: float, samples: int = 4001) -> float:
        """Arc length [m] from lo to hi (Simpson's rule on |p'|)."""
        n = samples if samples % 2 else samples + 1
        h = (hi - lo) / (n - 1)
        total = 0.0
        for k in range(n):
            _, _, dx, dy, _, _ = self.eval(lo + k * h)
            w = 1 if k in (0, n - 1) else (4 if k % 2 else 2)
            total += w * math.hypot(dx, dy)
        return total * h / 3.0

    def survey(self, lo: float, hi: float, samples: int = 4001) -> tuple[float, float, float]:
        """(min |p'|, theta of the largest |curvature|, that curvature) over [lo, hi].

        Raises PathError where |p'| vanishes (a degenerate path) or the path
        cannot be evaluated.
        """
        min_speed, worst_theta, worst_k = math.inf, lo, 0.0
        prev: tuple[float, float] | None = None
        for k in range(samples):
            th = lo + (hi - lo) * k / (samples - 1)
            _, _, dx, dy, ddx, ddy = self.eval(th)
            speed = math.hypot(dx, dy)
            if not math.isfinite(speed) or speed < 1e-9:
                raise PathError(f"path is degenerate (|p'(theta)| = {speed:.3g}) at theta={th:g}")
            # a cusp (p' passing through 0 between samples) shows as the tangent turning back
            if prev is not None and prev[0] * dx + prev[1] * dy < 0.0:
                raise PathError(f"path is degenerate (|p'(theta)| = 0, a cusp) near theta={th:g}")
            prev = (dx, dy)
            min_speed = min(min_speed, speed)
            kappa = (dx * ddy - dy * ddx) / (speed * speed * speed)  # not **3: OverflowError
            if abs(kappa) > abs(worst_k):
                worst_theta, worst_k = th, kappa
        return min_speed, worst_theta, worst_k

    def closest_theta(self, x: float, y: float, lo: float, hi: float, samples: int = 2001) -> float:
        """The theta in [lo, hi] whose point is closest to (x, y).

        A grid search followed by golden-section refinement around the best
        grid point: robust for paths that come back near themselves.
        """
        if not hi > lo:
            raise PathError(f"search range is empty: [{lo:g}, {hi:g}]")
        step = (hi - lo) / (samples - 1)
        best_k, best_d = 0, math.inf
        for k in range(samples):
            px, py = self.point(lo + k * step)
            ex, ey = px - x, py - y
            d = ex * ex + ey * ey  # (not **2, which raises OverflowError where this is inf)
            if d < best_d:
                best_k, best_d = k, d
        a = max(lo, lo + (best_k - 1) * step)
        b = min(hi, lo + (best_k + 1) * step)
        g = (math.sqrt(5.0) - 1.0) / 2.0

        def dist(th: float) -> float:
            px, py = self.point(th)
            ex, ey = px - x, py - y
            return ex * ex + ey * ey

        c, d_ = b - g * (b - a), a + g * (b - a)
        for _ in range(60):
            if dist(c) < dist(d_):
                b = d_
            else:
                a = c
            c, d_ = b - g * (b - a), a + g * (b - a)
        return 0.5 * (a + b)


@dataclass(frozen=True)
class FormulaPath(Path):
    """A path given by formulas x(theta), y(theta); derivatives are symbolic."""

    x: Formula
    y: Formula

    def __post_init__(self) -> None:
        dx = self.x.derivative()
        dy = self.y.derivative()
        ddx, ddy = dx.derivative(), dy.derivative()
        nodes = sum(count_nodes(f.tree) for f in (self.x, self.y, dx, dy, ddx, ddy))
        if nodes > MAX_PATH_NODES:  # each tick evaluates all six; checking a path evaluates them ~10^4 times
            raise PathError(f"the path's formulas and their first two derivatives come to {nodes} terms (limit "
                            f"{MAX_PATH_NODES}, about {MAX_PATH_NODES * 0.1e-3:g} ms a tick): simplify the formula")
        object.__setattr__(self, "_fns", (self.x.f, self.y.f, dx.f, dy.f, ddx.f, ddy.f))
        object.__setattr__(self, "_trees", (self.x.tree, self.y.tree, dx.tree, dy.tree, ddx.tree, ddy.tree))

    def trees(self) -> tuple[Node, ...]:
        return self._trees  # type: ignore[attr-defined,no-any-return]

    @classmethod
    def from_text(cls, x: str, y: str) -> FormulaPath:
        return cls(Formula.parse(x, "theta"), Formula.parse(y, "theta"))

    def eval(self, theta: float) -> tuple[float, float, float, float, float, float]:
        """(x_d, y_d, x_d', y_d', x_d'', y_d'') at theta; ' is d/dtheta.

        Raises PathError on a domain error (e.g. log of a negative number).
        """
        fx, fy, fdx, fdy, fddx, fddy = self._fns  # type: ignore[attr-defined]
        try:
            return fx(theta), fy(theta), fdx(theta), fdy(theta), fddx(theta), fddy(theta)
        except (ValueError, OverflowError, ZeroDivisionError) as exc:
            raise PathError(f"path cannot be evaluated at theta={theta:g}: {exc}") from exc
