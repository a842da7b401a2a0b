"""Mutated mission files, for tests/test_mission_fuzz.py and tools/bench/faults.py.

:func:`mutate` makes a hostile variant of a mission's text the way the fault campaign did: extreme
numbers (1e300, 1.8e308, 5e-324, -1), formulas that divide by zero or chain thousands of operators or
nest functions deeply, deeply nested arrays, null bytes and other control characters, random bytes cut in or
out. :func:`outcome` says what loading (and, optionally, a few seconds of closed loop) made of it:
``"ok"``, ``"error"`` (a clean MissionError), ``"ran"``, ``"diverged"`` (a clean DivergedError), or
``"traceback: <type>: <message>"``, which is a defect.
"""

from __future__ import annotations

import random
import re
import traceback

from mission.load import MissionError, loads

NUMBERS = ("1e300", "-1e300", "1.8e308", "5e-324", "0", "-1", "1e-12", "0.0", "1e9", "-0.0", "2e-7", "12345678901")
FORMULAS = (
    "1/0", "log(0)", "sqrt(-1)", "exp(1000)", "1/(t-1)", "1/(theta-3)", "acos(2)", "tan(pi/2)", "theta**1000",
    "0*theta", "1e308*theta", "theta/0", "t/0", "1.8e308", "asin(theta)", "log(-theta)", "(-1)**0.5",
    "atan2(0, 0)", "exp(exp(exp(theta)))", "sinh(1000*t)",
)
INTEGERS = ("-1", "0", "2**70", "18446744073709551616", "99999999999999999999")
_NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e-?\d+)?(?![\w.])")
_STRING = re.compile(r'"[^"\n]*"')


def _chain(rng: random.Random) -> str:
    var = rng.choice(("theta", "t"))
    return var + "".join(rng.choice("+-*") + "1" for _ in range(rng.randrange(100, 999)))


def _nested(rng: random.Random) -> str:
    var = rng.choice(("theta", "t"))
    depth = rng.randrange(5, 70)
    funcs = [rng.choice(("sin", "cos", "exp", "sqrt", "abs", "tanh", "log")) for _ in range(depth)]
    return "".join(f"{f}(" for f in funcs) + var + ")" * depth


def mutate(text: str, rng: random.Random) -> str:
    """One to three hostile edits of a mission's text."""
    for _ in range(rng.randrange(1, 4)):
        kind = rng.randrange(9)
        numbers = list(_NUMBER.finditer(text))
        strings = list(_STRING.finditer(text))
        if kind <= 2 and numbers:  # an extreme number where a number was
            m = rng.choice(numbers)
            text = text[: m.start()] + rng.choice(NUMBERS + INTEGERS) + text[m.end():]
        elif kind == 3 and strings:  # a hostile formula where a string was
            m = rng.choice(strings)
            body = rng.choice((rng.choice(FORMULAS), _chain(rng), _nested(rng)))
            text = text[: m.start()] + f'"{body}"' + text[m.end():]
        elif kind == 4:  # deeply nested arrays
            depth = rng.choice((10, 100, 1000, 5000))
            text += f"\nnested = {'[' * depth}1{']' * depth}\n"
        elif kind == 5 and strings:  # control characters in a string (a path, a name)
            m = rng.choice(strings)
            bad = rng.choice(("\\u0000", "\\u0007", "\\u001b[2J", "\\t", "\\ud7ff"))
            text = text[: m.start() + 1] + bad + text[m.start() + 1:]
        elif kind == 6:  # random bytes cut in
            i = rng.randrange(len(text) + 1)
            text = text[:i] + "".join(chr(rng.randrange(1, 0x2FF)) for _ in range(rng.randrange(1, 8))) + text[i:]
        elif kind == 7 and text:  # a piece cut out
            i = rng.randrange(len(text))
            text = text[:i] + text[i + rng.randrange(1, 40):]
        else:  # a known section with hostile content appended
            section = rng.choice(("disturbance.gust", "start", "vessel", "run", "safety", "path", "disturbance"))
            key = rng.choice(("seed", "x", "y", "u", "m11", "d33", "rate_hz", "duration_s", "max_range_m",
                              "radius", "d_r", "sigma_u", "tau_s", "theta0"))
            value = rng.choice((*NUMBERS, *INTEGERS, f'"{rng.choice(FORMULAS)}"'))
            text += f"\n[{section}]\n{key} = {value}\n"
    return text


def outcome(text: str, run_s: float = 0.0) -> str:
    """What loading (and run_s seconds of closed loop, if it loads) makes of text (see the module doc)."""
    try:
        mission = loads(text, source="fuzz.toml")
    except MissionError:
        return "error"
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt):
            raise
        return f"traceback: {type(exc).__name__}: {str(exc)[:120]} @ {_where(exc)}"
    if run_s <= 0.0:
        return "ok"
    from tools.sim import DivergedError, simulate

    try:
        simulate(mission, duration_s=run_s, record=False)
    except DivergedError:
        return "diverged"
    except BaseException as exc:
        if isinstance(exc, KeyboardInterrupt):
            raise
        return f"traceback: {type(exc).__name__}: {str(exc)[:120]} @ {_where(exc)}"
    return "ran"


def _where(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    return f"{tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno}" if tb else "?"
