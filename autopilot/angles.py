"""Angles in radians. Every angle difference in the project goes through :func:`wrap`."""

from __future__ import annotations

import math

_TWO_PI = 2.0 * math.pi


def wrap(angle: float) -> float:
    """The angle in [-pi, pi) equivalent to ``angle`` [rad]."""
    return (angle + math.pi) % _TWO_PI - math.pi
