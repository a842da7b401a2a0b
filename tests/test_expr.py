"""The safe formula language: grammar, whitelist, errors with columns, exact derivatives."""

from __future__ import annotations

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mission.expr import MAX_DEPTH, Formula, FormulaError, parse, to_text


@pytest.mark.parametrize(
    ("text", "theta", "expected"),
    [
        ("10*sin(0.1*theta) + theta", 3.0, 10 * math.sin(0.3) + 3.0),
        ("-theta**2", 3.0, -9.0),  # ** binds tighter than unary minus, as in Python
        ("2**3**2", 0.0, 512.0),  # right-associative
        ("(1 + theta) / 2 - 3", 5.0, 0.0),
        ("atan2(theta, 1)", 1.0, math.pi / 4),
        ("pi + e", 0.0, math.pi + math.e),
        ("sqrt(abs(theta)) + exp(0) + log(e)", -4.0, 4.0),
        ("1.5e2 + .5 + 2.", 0.0, 152.5),
        ("sinh(theta) - cosh(theta) + tanh(0) + tan(0) + asin(0) + acos(1) + atan(0)", 0.7, -math.exp(-0.7)),
    ],
)
def test_evaluates_like_python(text: str, theta: float, expected: float) -> None:
    assert Formula.parse(text, "theta")(theta) == pytest.approx(expected, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize(
    ("text", "message", "column"),
    [
        ("10*sin(0.1*thetta)", "unknown name 'thetta'", 12),
        ("theta.real", "attribute access is not allowed", 6),
        ("__import__('os')", "unexpected character", 12),
        ("__import__(1)", "calling '__import__' is not allowed", 1),
        ("open(1)", "calling 'open' is not allowed", 1),
        ("theta^2", "use ** for powers", 6),
        ("sin theta", "needs arguments", 1),
        ("sin(1, 2)", "takes 1 argument", 1),
        ("atan2(1)", "takes 2 arguments", 1),
        ("(theta + 1", "expected ')'", 11),
        ("theta theta", "missing operator", 7),
        ("1 +", "found end of formula", 4),
        ("", "empty formula", 1),
        ("t", "unknown name 't' (the variable here is 'theta')", 1),
        ("1..2", "malformed number '1..2'", 1),
        ("lambda: 1", "unexpected character ':'", 7),
    ],
)
def test_rejects_with_column(text: str, message: str, column: int) -> None:
    with pytest.raises(FormulaError, match=re.escape(message)) as info:
        parse(text, "theta")
    assert info.value.column == column


def test_huge_constant_exponent_is_refused_not_computed() -> None:
    with pytest.raises(FormulaError, match=r"exponent .* too large"):
        parse("2**2**2**2**2", "theta")
    with pytest.raises(FormulaError, match=r"exponent .* too large"):
        parse("theta**100000", "theta")


def test_nesting_and_length_are_bounded() -> None:
    with pytest.raises(FormulaError, match="nested deeper"):
        parse("(" * (MAX_DEPTH + 5) + "theta" + ")" * (MAX_DEPTH + 5), "theta")
    with pytest.raises(FormulaError, match="longer than"):
        parse("theta+" * 1000 + "1", "theta")


def test_not_a_string() -> None:
    with pytest.raises(FormulaError, match="must be a string"):
        parse(3, "theta")  # type: ignore[arg-type]


def test_domain_errors_surface_at_evaluation() -> None:
    f = Formula.parse("log(theta)", "theta")
    with pytest.raises(ValueError):
        f(-1.0)
    g = Formula.parse("theta**0.5", "theta")
    with pytest.raises(ValueError):  # math.pow, never a complex number
        g(-1.0)


def test_paper_path_derivatives_simplify() -> None:
    x = Formula.parse("10*sin(0.1*theta) + theta", "theta")
    assert to_text(x.derivative().tree) == "(cos((0.1 * theta)) + 1.0)"
    assert Formula.parse("theta", "theta").derivative().derivative().is_constant


SMOOTH = [
    "10*sin(0.1*theta) + theta",
    "theta**3 - 2*theta",
    "exp(0.1*theta) * cos(theta)",
    "atan2(sin(theta), 2 + cos(theta))",
    "sqrt(1 + theta**2)",
    "log(2 + sin(theta)) / (3 + cos(theta))",
    "tanh(theta) + sinh(0.2*theta) - cosh(0.1*theta)",
    "asin(0.5*sin(theta)) + acos(0.3*cos(theta)) + atan(theta)",
    "tan(0.2*theta)",
    "(2 + sin(theta))**(1 + 0.1*cos(theta))",
    "abs(theta - 100)",
]


@settings(max_examples=40, deadline=None)
@given(theta=st.floats(-5.0, 5.0))
@pytest.mark.parametrize("text", SMOOTH)
def test_derivatives_match_finite_differences(text: str, theta: float) -> None:
    f = Formula.parse(text, "theta")
    df = f.derivative()
    ddf = df.derivative()
    step = 1e-5
    fd1 = (f(theta + step) - f(theta - step)) / (2 * step)
    fd2 = (f(theta + step) - 2 * f(theta) + f(theta - step)) / step**2
    assert df(theta) == pytest.approx(fd1, rel=1e-6, abs=1e-6)
    assert ddf(theta) == pytest.approx(fd2, rel=1e-3, abs=1e-3)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="theta0123456789.+-*/()^, sincoexpqrlgab_", max_size=40))
def test_random_text_never_crashes_the_parser(text: str) -> None:
    """Any text either parses into something callable or raises FormulaError."""
    try:
        f = Formula.parse(text, "theta")
    except FormulaError:
        return
    try:
        f(0.5)
    except (ValueError, OverflowError, ZeroDivisionError):
        pass
