"""Angle wrapping and the closed-form implicit solvers (they must solve their inclusions)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from autopilot.angles import wrap
from autopilot.discrete import pole_matched_gain, sig, soft_threshold, super_twisting_implicit

finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(st.floats(-1e4, 1e4))
def test_wrap_range_and_equivalence(a: float) -> None:
    w = wrap(a)
    assert -math.pi <= w < math.pi
    k = (a - w) / (2 * math.pi)
    assert k == pytest.approx(round(k), abs=1e-9)


@pytest.mark.parametrize(
    ("a", "expected"),
    [(0.0, 0.0), (math.pi, -math.pi), (-math.pi, -math.pi), (3 * math.pi / 2, -math.pi / 2), (-7.0, -7.0 + 2 * math.pi)],
)
def test_wrap_values(a: float, expected: float) -> None:
    assert wrap(a) == pytest.approx(expected)


def test_heading_difference_across_north_is_small() -> None:
    assert wrap(math.radians(359) - math.radians(1)) == pytest.approx(math.radians(-2))


def test_sig() -> None:
    assert sig(-4.0, 0.5) == -2.0
    assert sig(8.0, 1 / 3) == pytest.approx(2.0)
    assert sig(0.0, 0.5) == 0.0


@given(w=finite, h=st.floats(1e-4, 0.1), k1=st.floats(0.0, 500.0), k2=st.floats(1e-3, 1e4))
def test_super_twisting_implicit_solves_its_inclusion(w: float, h: float, k1: float, k2: float) -> None:
    e, s = super_twisting_implicit(w, h, k1, k2)
    assert -1.0 <= s <= 1.0
    if e != 0.0:
        assert s == math.copysign(1.0, e)  # s in sign(e)
    residual = e + h * k1 * sig(e, 0.5) + h * h * k2 * s - w
    assert abs(residual) <= 1e-9 * max(1.0, abs(w))


def test_super_twisting_implicit_hand_values() -> None:
    # h = 0.1, k1 = 10, k2 = 100: h^2 k2 = 1; |w| <= 1 sticks at zero
    assert super_twisting_implicit(0.5, 0.1, 10.0, 100.0) == (0.0, pytest.approx(0.5))
    # w = 3: m^2 + m + 1 = 3 -> m = 1, e = 1
    e, s = super_twisting_implicit(3.0, 0.1, 10.0, 100.0)
    assert (e, s) == (pytest.approx(1.0), 1.0)


@given(w=finite, a=st.floats(0.0, 1e3))
def test_soft_threshold_solves_its_inclusion(w: float, a: float) -> None:
    x, s = soft_threshold(w, a)
    assert -1.0 <= s <= 1.0
    if x != 0.0:
        assert s == math.copysign(1.0, x)
    assert x + a * s == pytest.approx(w, abs=1e-9 * max(1.0, abs(w)))


def test_pole_matched_gain() -> None:
    k, h = 120.0, 0.02
    g = pole_matched_gain(k, h)
    assert 1.0 - g * h == pytest.approx(math.exp(-k * h))  # exact decay per step
    assert pole_matched_gain(k, 1e-7) == pytest.approx(k, rel=1e-5)  # continuous limit
