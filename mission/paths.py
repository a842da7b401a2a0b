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

import hashlib
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mission.expr import Formula, Node, count_nodes, run_program, to_program

MAX_PATH_NODES = 1500  # terms of x, y and their first two derivatives together (0.1 us each per evaluation)


class PathError(ValueError):
    """A path that cannot be evaluated where it is used."""


PIECE_FORMULAS, PIECE_SPLINE = 0, 1  # PathTable.kind: six formula programs; a cubic spline's pieces


class PathTable(NamedTuple):
    """A path as arrays, for the compiled loop (tools/compiled_loop.py), which evaluates it with
    :func:`eval_table`: one part (a path of formulas, a spline), or the parts of a SegmentsPath, each starting at
    ``start[k]`` in theta with its own theta ``offset[k]`` there.

    A part of kind PIECE_FORMULAS is the six programs starts[a] .. starts[a + 6] of (ops, consts) (see
    :meth:`Path.program`); one of kind PIECE_SPLINE is the knots knots[a:b], with the coefficients of the piece
    from knot i in coef[i] (a3x, a3y, a2x, a2y, a1x, a1y, a0x, a0y; the last knot's row unused)."""

    segmented: bool
    start: np.ndarray  # [float] theta where each part starts (SegmentsPath.starts)
    offset: np.ndarray  # [float] the part's own theta there (SegmentsPath.offsets)
    kind: np.ndarray  # [int]
    a: np.ndarray  # [int]
    b: np.ndarray  # [int]
    ops: np.ndarray
    consts: np.ndarray
    starts: np.ndarray
    depth: int
    knots: np.ndarray
    coef: np.ndarray


class TableBuilder:
    """Collects the parts of a :class:`PathTable` (Path.add_parts)."""

    def __init__(self) -> None:
        self.kind: list[int] = []
        self.a: list[int] = []
        self.b: list[int] = []
        self.ops: list[tuple[int, int]] = []
        self.consts: list[float] = []
        self.starts, self.depth = [0], 1
        self.knots: list[float] = []
        self.coef: list[list[float]] = []

    def formulas(self, trees: tuple[Node, ...]) -> None:
        first = len(self.starts) - 1
        for tree in trees:
            self.depth = max(self.depth, to_program(tree, self.ops, self.consts))
            self.starts.append(len(self.ops))
        self.kind.append(PIECE_FORMULAS)
        self.a.append(first)
        self.b.append(first + len(trees))

    def spline(self, knots: list[float], coef: list[list[list[float]]]) -> None:
        first = len(self.knots)
        self.knots.extend(knots)
        for (a3x, a3y), (a2x, a2y), (a1x, a1y), (a0x, a0y) in coef:
            self.coef.append([a3x, a3y, a2x, a2y, a1x, a1y, a0x, a0y])
        self.coef.append([0.0] * 8)  # the last knot's: no piece starts there
        self.kind.append(PIECE_SPLINE)
        self.a.append(first)
        self.b.append(len(self.knots))

    def table(self, segmented: bool, start: list[float], offset: list[float]) -> PathTable:
        ints = np.int64
        return PathTable(segmented, np.array(start, dtype=float), np.array(offset, dtype=float),
                         np.array(self.kind, dtype=ints), np.array(self.a, dtype=ints), np.array(self.b, dtype=ints),
                         np.array(self.ops, dtype=ints).reshape(-1, 2), np.array([*self.consts, 0.0]),
                         np.array(self.starts, dtype=ints), self.depth, np.array(self.knots, dtype=float),
                         np.array(self.coef, dtype=float).reshape(-1, 8))


def cubic_piece(a3x: float, a3y: float, a2x: float, a2y: float, a1x: float, a1y: float, a0x: float, a0y: float,
                d: float) -> tuple[float, float, float, float, float, float]:
    """One cubic piece of a spline, d [m] past its knot (Horner): (x, y, x', y', x'', y''). SplinePath.eval and
    the compiled loop (:func:`eval_table`) both call it, so their numbers are the same to the bit."""
    return (((a3x * d + a2x) * d + a1x) * d + a0x, ((a3y * d + a2y) * d + a1y) * d + a0y,
            (3 * a3x * d + 2 * a2x) * d + a1x, (3 * a3y * d + 2 * a2y) * d + a1y,
            6 * a3x * d + 2 * a2x, 6 * a3y * d + 2 * a2y)


def bisect_right(a: np.ndarray, x: float, lo: int, hi: int) -> int:
    """Python's bisect.bisect_right(a, x, lo, hi), for Numba."""
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


def eval_table(theta: float, segmented: bool, start: np.ndarray, offset: np.ndarray, kind: np.ndarray,
               a: np.ndarray, b: np.ndarray, ops: np.ndarray, consts: np.ndarray, starts: np.ndarray,
               stack: np.ndarray, knots: np.ndarray,
               coef: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """:meth:`Path.eval` of the path a :class:`PathTable` holds, in the same operations (SegmentsPath's and
    SplinePath's look-ups, :func:`mission.expr.run_program`, :func:`cubic_piece`); stack: scratch space at least
    ``depth`` deep. Plain Python that Numba compiles; NaN where the interpreted eval raises."""
    k, local = 0, theta
    if segmented:
        n = len(start)
        k = min(max(bisect_right(start, theta, 0, n) - 1, 0), n - 1)
        local = theta - start[k] + offset[k]
    first = a[k]
    if kind[k] == PIECE_FORMULAS:
        return (run_program(ops, consts, starts[first], starts[first + 1], local, stack),
                run_program(ops, consts, starts[first + 1], starts[first + 2], local, stack),
                run_program(ops, consts, starts[first + 2], starts[first + 3], local, stack),
                run_program(ops, consts, starts[first + 3], starts[first + 4], local, stack),
                run_program(ops, consts, starts[first + 4], starts[first + 5], local, stack),
                run_program(ops, consts, starts[first + 5], starts[first + 6], local, stack))
    last = b[k]
    i = min(max(bisect_right(knots, local, first, last) - 1, first), last - 2)
    c = coef[i]
    return cubic_piece(c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], local - knots[i])


SURVEYS_KEPT = 512  # results of the searches and surveys below, kept for the same path's next load
_SURVEYS: dict[tuple, object] = {}  # a campaign loads its mission once a run: the same numbers each time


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

    def add_parts(self, builder: TableBuilder) -> bool:
        """Adds this path to a :class:`PathTable` being built; False where it cannot be one (no formula trees)."""
        trees = self.trees()
        if trees is None:
            return False
        builder.formulas(trees)
        return True

    def table(self) -> PathTable | None:
        """This path as a :class:`PathTable` (the compiled loop's path), or None where it cannot be one."""
        builder = TableBuilder()
        return builder.table(False, [0.0], [0.0]) if self.add_parts(builder) else None

    def _kept(self, *args: object) -> tuple | None:
        """The key of a search's or survey's result: the numbers of this path's table (which give its eval to the
        bit, so that the same path loaded again, a campaign's next run, gets the same result) and the
        arguments; None for a path that is not a table."""
        key = self.__dict__.get("_table_digest")
        if key is None:
            tab = self.table()
            if tab is None:
                key = ""
            else:
                h = hashlib.sha256(repr((type(self).__name__, tab.segmented, tab.depth)).encode())
                for a in tab:
                    if isinstance(a, np.ndarray):
                        h.update(np.ascontiguousarray(a).tobytes())
                key = h.hexdigest()
            self.__dict__["_table_digest"] = key  # (a frozen dataclass's __dict__ too: not one of its fields)
        return (key, *args) if key else None

    @staticmethod
    def _keep(key: tuple | None, value: object) -> None:
        if key is not None:
            if len(_SURVEYS) >= SURVEYS_KEPT:
                _SURVEYS.pop(next(iter(_SURVEYS)))
            _SURVEYS[key] = value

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

    def arc_end(self, lo: float, want: float, step: float) -> float:
        """The theta reached from lo after want [m] of arc, walked in steps of step [m] (at most 1e7 of theta;
        stopped where |p'| vanishes, which survey() then names)."""
        key = self._kept("arc", lo, want, step)
        if key is not None and key in _SURVEYS:
            return _SURVEYS[key]  # type: ignore[return-value]
        th, length = lo, 0.0
        while length < want and th - lo < 1e7:
            _, _, dx, dy, _, _ = self.eval(th)
            speed = math.hypot(dx, dy)
            if speed < 1e-9:
                break
            th += step / speed
            length += step
        self._keep(key, th)
        return th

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
        key = self._kept("survey", lo, hi, samples)
        if key is not None and key in _SURVEYS:
            return _SURVEYS[key]  # type: ignore[return-value]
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
        self._keep(key, (min_speed, worst_theta, worst_k))
        return min_speed, worst_theta, worst_k

    def closest_theta(self, x: float, y: float, lo: float, hi: float, samples: int = 2001) -> float:
        """The theta in [lo, hi] whose point is closest to (x, y).

        A grid search followed by golden-section refinement around the best
        grid point: robust for paths that come back near themselves.
        """
        if not hi > lo:
            raise PathError(f"search range is empty: [{lo:g}, {hi:g}]")
        key = self._kept("closest", x, y, lo, hi, samples)
        if key is not None and key in _SURVEYS:
            return _SURVEYS[key]  # type: ignore[return-value]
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
        self._keep(key, 0.5 * (a + b))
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
