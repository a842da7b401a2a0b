"""Standard path shapes with exact derivatives, in local NED [m] (x north, y east).

Each shape is a :class:`mission.paths.Path`: ``eval(theta)`` gives the
point and its first and second derivatives in theta, in closed form. From
these follow psi_F, the curvature, the length and the closest point.

- :class:`LinePath` from a start point, along a heading, theta in [0, L] [m];
- :class:`ArcPath` a circular arc (a circle when sweep = 2 pi; a circle
  also goes on past its range, lap after lap), theta = arc length [m];
- :class:`LemniscatePath` the figure-eight of Gerono, x = a cos t, y = a sin t cos t;
- :class:`LissajousPath` x = A sin(a t + delta), y = B sin(b t);
- :class:`SplinePath` a C2 cubic spline through waypoints (scipy's
  CubicSpline, natural ends, parametrized by chord length [m]). Its
  pieces are evaluated in plain floats (about 1 us), fast enough per tick;
- :class:`SegmentsPath` shapes joined end to start, with the tangent
  required to be continuous at every joint.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from fractions import Fraction

import numpy as np

from mission.expr import Bin, Call, Neg, Node, Num, Var
from mission.paths import Path, PathError, PathTable, TableBuilder, cubic_piece

Eval = tuple[float, float, float, float, float, float]
THETA = Var("theta")  # the variable of a shape's formula trees (Path.trees)


class LinePath(Path):
    """p(theta) = p0 + theta (cos chi, sin chi), theta in [0, length]."""

    def __init__(self, x0: float, y0: float, heading: float, length: float) -> None:
        if not length > 0:
            raise PathError(f"a line needs length > 0, got {length!r}")
        self.x0, self.y0, self.c, self.s = x0, y0, math.cos(heading), math.sin(heading)
        self.theta_range = (0.0, float(length))

    def eval(self, theta: float) -> Eval:
        return self.x0 + theta * self.c, self.y0 + theta * self.s, self.c, self.s, 0.0, 0.0

    def trees(self) -> tuple[Node, ...]:
        return (Bin("+", Num(self.x0), Bin("*", THETA, Num(self.c))),
                Bin("+", Num(self.y0), Bin("*", THETA, Num(self.s))), Num(self.c), Num(self.s), Num(0.0), Num(0.0))


class ArcPath(Path):
    """A circular arc about (xc, yc) of radius R from angle phi0 [rad, from north], turning by sweep [rad].

    sweep > 0 turns clockwise seen from above (north to east); theta is the
    arc length, in [0, R |sweep|]. A full circle (|sweep| = 2 pi) is
    periodic and may be followed past its range.
    """

    def __init__(self, xc: float, yc: float, radius: float, phi0: float, sweep: float) -> None:
        if not radius > 0:
            raise PathError(f"an arc needs radius > 0, got {radius!r}")
        if sweep == 0:
            raise PathError("an arc needs a sweep other than 0")
        self.xc, self.yc, self.R, self.phi0 = xc, yc, radius, phi0
        self.sgn = 1.0 if sweep > 0 else -1.0
        self.periodic = abs(sweep) >= 2 * math.pi - 1e-12
        self.theta_range = (0.0, radius * abs(sweep)) if not self.periodic else None
        self.period = 2 * math.pi * radius if self.periodic else None

    def eval(self, theta: float) -> Eval:
        R, sg = self.R, self.sgn
        phi = self.phi0 + sg * theta / R
        c, s = math.cos(phi), math.sin(phi)
        return self.xc + R * c, self.yc + R * s, -sg * s, sg * c, -c / R, -s / R

    def trees(self) -> tuple[Node, ...]:
        R, sg = self.R, self.sgn
        phi = Bin("+", Num(self.phi0), Bin("/", Bin("*", Num(sg), THETA), Num(R)))
        c, s = Call("cos", (phi,)), Call("sin", (phi,))
        return (Bin("+", Num(self.xc), Bin("*", Num(R), c)), Bin("+", Num(self.yc), Bin("*", Num(R), s)),
                Bin("*", Num(-sg), s), Bin("*", Num(sg), c), Bin("/", Neg(c), Num(R)), Bin("/", Neg(s), Num(R)))


class LemniscatePath(Path):
    """The lemniscate of Gerono: x = xc + a cos t, y = yc + a sin t cos t; |p'| > 0 everywhere."""

    def __init__(self, xc: float, yc: float, a: float) -> None:
        if not a > 0:
            raise PathError(f"a lemniscate needs a > 0, got {a!r}")
        self.xc, self.yc, self.a = xc, yc, a
        self.theta_range = None
        self.period = 2 * math.pi

    def eval(self, t: float) -> Eval:
        a = self.a
        c, s = math.cos(t), math.sin(t)
        c2, s2 = math.cos(2 * t), math.sin(2 * t)
        return self.xc + a * c, self.yc + 0.5 * a * s2, -a * s, a * c2, -a * c, -2.0 * a * s2

    def trees(self) -> tuple[Node, ...]:
        a = self.a
        c, s = Call("cos", (THETA,)), Call("sin", (THETA,))
        two_t = Bin("*", Num(2.0), THETA)
        c2, s2 = Call("cos", (two_t,)), Call("sin", (two_t,))
        return (Bin("+", Num(self.xc), Bin("*", Num(a), c)), Bin("+", Num(self.yc), Bin("*", Num(0.5 * a), s2)),
                Bin("*", Num(-a), s), Bin("*", Num(a), c2), Bin("*", Num(-a), c), Bin("*", Num(-2.0 * a), s2))


class LissajousPath(Path):
    """x = xc + A sin(a t + delta), y = yc + B sin(b t)."""

    def __init__(self, xc: float, yc: float, A: float, B: float, a: float, b: float, delta: float) -> None:
        if not (A > 0 and B > 0 and a > 0 and b > 0):
            raise PathError(f"a Lissajous curve needs A, B, a, b > 0, got {(A, B, a, b)!r}")
        self.xc, self.yc, self.A, self.B, self.a, self.b, self.delta = xc, yc, A, B, a, b, delta
        self.theta_range = None
        ratio = a / b  # closed when a / b is rational; the period is then 2 pi q / a for ratio p / q
        frac = Fraction(ratio).limit_denominator(64)
        self.period = 2 * math.pi * frac.numerator / a if abs(float(frac) - ratio) < 1e-9 else None

    def eval(self, t: float) -> Eval:
        A, B, a, b = self.A, self.B, self.a, self.b
        u, w = a * t + self.delta, b * t
        return (self.xc + A * math.sin(u), self.yc + B * math.sin(w), A * a * math.cos(u), B * b * math.cos(w),
                -A * a * a * math.sin(u), -B * b * b * math.sin(w))

    def trees(self) -> tuple[Node, ...]:
        A, B, a, b = self.A, self.B, self.a, self.b
        u, w = Bin("+", Bin("*", Num(a), THETA), Num(self.delta)), Bin("*", Num(b), THETA)
        return (Bin("+", Num(self.xc), Bin("*", Num(A), Call("sin", (u,)))),
                Bin("+", Num(self.yc), Bin("*", Num(B), Call("sin", (w,)))),
                Bin("*", Num(A * a), Call("cos", (u,))), Bin("*", Num(B * b), Call("cos", (w,))),
                Bin("*", Num(-A * a * a), Call("sin", (u,))), Bin("*", Num(-B * b * b), Call("sin", (w,))))


class SplinePath(Path):
    """A natural cubic spline (C2) through waypoints, parametrized by chord length [m]."""

    def __init__(self, points: Sequence[tuple[float, float]]) -> None:
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise PathError(f"a spline needs at least 2 waypoints (north, east), got {len(pts)}")
        if not np.all(np.isfinite(pts)):
            raise PathError("waypoints must be finite")
        chords = np.hypot(*np.diff(pts, axis=0).T)
        if np.any(chords < 1e-6):
            i = int(np.argmin(chords))
            raise PathError(f"waypoints {i} and {i + 1} coincide: a spline through them is degenerate")
        s = np.concatenate([[0.0], np.cumsum(chords)])
        from scipy.interpolate import CubicSpline  # here: 0.4-0.7 s to import, and every mission loads this module

        if len(pts) == 2:  # a straight line, exactly: both end slopes are the chord's
            slope = (pts[1] - pts[0]) / s[1]
            spline = CubicSpline(s, pts, bc_type=((1, slope), (1, slope)))
        else:
            spline = CubicSpline(s, pts, bc_type="natural")
        self.knots = s.tolist()
        # coefficients per piece, highest power first: c[k, i, axis] (read once: each read of spline.c copies it)
        self.coef = np.transpose(spline.c, (1, 0, 2)).tolist()
        self.theta_range = (0.0, float(s[-1]))
        self.waypoints = pts

    def eval(self, theta: float) -> Eval:
        knots = self.knots
        i = min(max(bisect.bisect_right(knots, theta) - 1, 0), len(knots) - 2)
        (a3x, a3y), (a2x, a2y), (a1x, a1y), (a0x, a0y) = self.coef[i]
        return cubic_piece(a3x, a3y, a2x, a2y, a1x, a1y, a0x, a0y, theta - knots[i])

    def add_parts(self, builder: TableBuilder) -> bool:
        builder.spline(self.knots, self.coef)
        return True


class SegmentsPath(Path):
    """Shapes with finite ranges joined end to start; theta runs through them in turn.

    Each joint must meet in position (within ``tol_m``) and tangent direction
    (within ``tol_rad``): the path is then G1 and its path angle continuous.
    """

    def __init__(self, segments: Sequence[Path], tol_m: float = 1e-3, tol_rad: float = 1e-3) -> None:
        if not segments:
            raise PathError("segments: at least one segment is needed")
        self.segments = list(segments)
        self.starts: list[float] = []
        self.offsets: list[float] = []
        total = 0.0
        for k, seg in enumerate(self.segments):
            if seg.theta_range is None:
                raise PathError(f"segment {k + 1}: a segment needs a finite range (not a full circle or a curve)")
            lo, hi = seg.theta_range
            self.starts.append(total)
            self.offsets.append(lo)
            if k:
                prev = self.segments[k - 1]
                _, phi = prev.theta_range  # type: ignore[misc]
                px, py, pdx, pdy, _, _ = prev.eval(phi)
                qx, qy, qdx, qdy, _, _ = seg.eval(lo)
                gap = math.hypot(qx - px, qy - py)
                if gap > tol_m:
                    raise PathError(f"segment {k + 1} starts {gap:.3g} m from where segment {k} ends")
                turn = abs(math.remainder(math.atan2(qdy, qdx) - math.atan2(pdy, pdx), 2 * math.pi))
                if turn > tol_rad:
                    raise PathError(f"segment {k + 1}: the tangent jumps by {math.degrees(turn):.3g} deg at the joint "
                                    f"with segment {k} (it must be continuous)")
            total += hi - lo
        self.theta_range = (0.0, total)

    def table(self) -> PathTable | None:
        """Its segments' parts, each from its start; None if one cannot be a part (a segment of segments)."""
        builder = TableBuilder()
        if not all(seg.add_parts(builder) for seg in self.segments):
            return None
        return builder.table(True, self.starts, self.offsets)

    def eval(self, theta: float) -> Eval:
        k = min(max(bisect.bisect_right(self.starts, theta) - 1, 0), len(self.segments) - 1)
        return self.segments[k].eval(theta - self.starts[k] + self.offsets[k])
