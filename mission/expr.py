"""Safe formulas: parse, differentiate symbolically, compile to closures.

Mission files give paths as formulas in ``theta`` and disturbances as formulas
in ``t``. User text is never handed to ``eval``/``exec`` or to Python's parser:
a small tokenizer and Pratt parser accept exactly this grammar ::

    expr   := expr ('+'|'-'|'*'|'/') expr | ('+'|'-') expr | expr '**' expr
            | number | name | call | '(' expr ')'
    call   := FUNC '(' expr ')' | 'atan2' '(' expr ',' expr ')'
    name   := the one free variable (``theta`` or ``t``) | 'pi' | 'e'
    FUNC   := sin cos tan asin acos atan sinh cosh tanh exp log sqrt abs

``**`` is right-associative and binds tighter than unary minus (``-x**2`` is
``-(x**2)``), as in Python. Anything else (attribute access, other names,
calls outside the whitelist, ``^``) is a :class:`FormulaError` naming the
column (1-based).

Derivatives are exact: :func:`diff` builds a new tree by the usual rules and
:func:`simplify` folds constants, so ``d/dtheta (10*sin(0.1*theta) + theta)``
compiles to ``cos(0.1*theta) + 1``. :func:`compile_expr` turns a tree into
nested closures over ``math`` functions: about 0.1 us a node, fast enough for
the per-tick path. Size and depth are bounded (``MAX_TEXT``, ``MAX_DEPTH``,
``MAX_NODES``) and huge constant exponents are refused, so a hostile file can
neither hang the loader nor exhaust memory.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

MAX_TEXT = 2000  # characters in one formula
MAX_DEPTH = 60  # nesting depth of the parse tree
MAX_TREE_DEPTH = 200  # depth of the tree itself: a chain theta+1+1+... of N operators is N deep
MAX_NODES = 20000  # nodes in a tree, derivatives included
MAX_CONST_EXPONENT = 1000.0  # |exponent| allowed in a constant power


class FormulaError(ValueError):
    """A formula that is not in the language, with its 1-based column."""

    def __init__(self, message: str, column: int | None = None) -> None:
        self.message = message
        self.column = column
        where = f" at column {column}" if column is not None else ""
        super().__init__(f"{message}{where}")


FUNCTIONS: dict[str, Callable[[float], float]] = {
    "sin": math.sin,
    "cos": math.cos,
    "tan": math.tan,
    "asin": math.asin,
    "acos": math.acos,
    "atan": math.atan,
    "sinh": math.sinh,
    "cosh": math.cosh,
    "tanh": math.tanh,
    "exp": math.exp,
    "log": math.log,
    "sqrt": math.sqrt,
    "abs": abs,
}
CONSTANTS = {"pi": math.pi, "e": math.e}


def _sign(x: float) -> float:
    return (x > 0.0) - (x < 0.0)


# Internal-only function: appears in derivatives of abs(), never parsed.
_INTERNAL = {"sign": _sign}


# --------------------------------------------------------------------------
# Tree
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Num:
    value: float


@dataclass(frozen=True)
class Var:
    name: str


@dataclass(frozen=True)
class Bin:
    op: str  # one of + - * / **
    a: Node
    b: Node


@dataclass(frozen=True)
class Neg:
    a: Node


@dataclass(frozen=True)
class Call:
    func: str
    args: tuple[Node, ...]


Node = Num | Var | Bin | Neg | Call


def count_nodes(n: Node) -> int:
    if isinstance(n, (Num, Var)):
        return 1
    if isinstance(n, Neg):
        return 1 + count_nodes(n.a)
    if isinstance(n, Bin):
        return 1 + count_nodes(n.a) + count_nodes(n.b)
    return 1 + sum(count_nodes(a) for a in n.args)


def tree_depth(n: Node) -> int:
    """The tree's depth, without recursion (a hostile chain may be deeper than Python's stack)."""
    deepest, stack = 0, [(n, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if isinstance(node, Neg):
            stack.append((node.a, d + 1))
        elif isinstance(node, Bin):
            stack += [(node.a, d + 1), (node.b, d + 1)]
        elif isinstance(node, Call):
            stack += [(a, d + 1) for a in node.args]
    return deepest


def to_text(n: Node) -> str:
    """Fully parenthesized text, for messages and tests."""
    if isinstance(n, Num):
        return repr(n.value)
    if isinstance(n, Var):
        return n.name
    if isinstance(n, Neg):
        return f"(-{to_text(n.a)})"
    if isinstance(n, Bin):
        return f"({to_text(n.a)} {n.op} {to_text(n.b)})"
    return f"{n.func}({', '.join(to_text(a) for a in n.args)})"


# --------------------------------------------------------------------------
# Tokenizer and parser
# --------------------------------------------------------------------------

_PUNCT = {"+", "-", "*", "/", "(", ")", ","}


def _tokenize(text: str) -> list[tuple[str, str, int]]:
    """Tokens as (kind, text, column); kinds: num, name, op, end."""
    tokens: list[tuple[str, str, int]] = []
    i, n = 0, len(text)
    while i < n:
        ch = text[i]
        col = i + 1
        if ch in " \t":
            i += 1
        elif ch.isdigit() or (ch == "." and i + 1 < n and text[i + 1].isdigit()):
            j = i
            while j < n and (text[j].isdigit() or text[j] == "."):
                j += 1
            if j < n and text[j] in "eE":
                k = j + 1
                if k < n and text[k] in "+-":
                    k += 1
                if k < n and text[k].isdigit():
                    j = k
                    while j < n and text[j].isdigit():
                        j += 1
            lexeme = text[i:j]
            if lexeme.count(".") > 1:
                raise FormulaError(f"malformed number {lexeme!r}", col)
            tokens.append(("num", lexeme, col))
            i = j
        elif ch.isalpha() or ch == "_":
            j = i
            while j < n and (text[j].isalnum() or text[j] == "_"):
                j += 1
            tokens.append(("name", text[i:j], col))
            i = j
        elif text.startswith("**", i):
            tokens.append(("op", "**", col))
            i += 2
        elif ch in _PUNCT:
            tokens.append(("op", ch, col))
            i += 1
        else:
            hint = " (use ** for powers)" if ch == "^" else ""
            raise FormulaError(f"unexpected character {ch!r}{hint}", col)
    tokens.append(("end", "", n + 1))
    return tokens


# Binding powers: (left, right). ** is right-associative.
_INFIX = {"+": (10, 11), "-": (10, 11), "*": (20, 21), "/": (20, 21), "**": (41, 40)}
_PREFIX_BP = 30  # unary minus: below **, above * /


class _Parser:
    def __init__(self, text: str, variable: str) -> None:
        self.tokens = _tokenize(text)
        self.pos = 0
        self.variable = variable

    def peek(self) -> tuple[str, str, int]:
        return self.tokens[self.pos]

    def take(self) -> tuple[str, str, int]:
        tok = self.tokens[self.pos]
        self.pos += 1
        return tok

    def expect(self, text: str) -> None:
        kind, lexeme, col = self.take()
        if lexeme != text or kind != "op":
            found = "end of formula" if kind == "end" else repr(lexeme)
            raise FormulaError(f"expected {text!r}, found {found}", col)

    def parse(self) -> Node:
        node = self.expr(0, 0)
        kind, lexeme, col = self.peek()
        if kind != "end":
            raise FormulaError(f"unexpected {lexeme!r}", col)
        return node

    def expr(self, min_bp: int, depth: int) -> Node:
        if depth > MAX_DEPTH:
            raise FormulaError(f"nested deeper than {MAX_DEPTH} levels", self.peek()[2])
        left = self.prefix(depth)
        while True:
            kind, lexeme, col = self.peek()
            if kind != "op" or lexeme not in _INFIX:
                if kind == "name" or kind == "num" or lexeme == "(":
                    raise FormulaError(f"missing operator before {lexeme!r}", col)
                return left
            lbp, rbp = _INFIX[lexeme]
            if lbp < min_bp:
                return left
            self.take()
            right = self.expr(rbp, depth + 1)
            left = Bin(lexeme, left, right)

    def prefix(self, depth: int) -> Node:
        kind, lexeme, col = self.take()
        if kind == "num":
            value = float(lexeme)
            if not math.isfinite(value):
                raise FormulaError(f"number {lexeme!r} is not finite", col)
            return Num(value)
        if kind == "op" and lexeme in ("-", "+"):
            operand = self.expr(_PREFIX_BP, depth + 1)
            return Neg(operand) if lexeme == "-" else operand
        if kind == "op" and lexeme == "(":
            node = self.expr(0, depth + 1)
            self.expect(")")
            return node
        if kind == "name":
            return self.name(lexeme, col, depth)
        found = "end of formula" if kind == "end" else repr(lexeme)
        raise FormulaError(f"expected a number, name or '(', found {found}", col)

    def name(self, lexeme: str, col: int, depth: int) -> Node:
        nxt = self.peek()
        if nxt[1] == "." and nxt[0] == "op":  # pragma: no cover - '.' is not a token
            raise FormulaError("attribute access is not allowed", nxt[2])
        is_call = nxt[0] == "op" and nxt[1] == "("
        if lexeme in FUNCTIONS or lexeme == "atan2":
            if not is_call:
                raise FormulaError(f"function {lexeme!r} needs arguments in ()", col)
            self.take()
            args = [self.expr(0, depth + 1)]
            while self.peek()[0] == "op" and self.peek()[1] == ",":
                self.take()
                args.append(self.expr(0, depth + 1))
            self.expect(")")
            want = 2 if lexeme == "atan2" else 1
            if len(args) != want:
                raise FormulaError(
                    f"{lexeme}() takes {want} argument{'s' if want > 1 else ''}, got {len(args)}",
                    col,
                )
            return Call(lexeme, tuple(args))
        if is_call:
            raise FormulaError(f"calling {lexeme!r} is not allowed (not a known function)", col)
        if lexeme == self.variable:
            return Var(lexeme)
        if lexeme in CONSTANTS:
            return Num(CONSTANTS[lexeme])
        raise FormulaError(
            f"unknown name {lexeme!r} (the variable here is {self.variable!r})", col
        )


def parse(text: str, variable: str) -> Node:
    """Parse ``text`` as a formula in the one free ``variable``; simplified."""
    if not isinstance(text, str):
        raise FormulaError(f"a formula must be a string, not {type(text).__name__}")
    if len(text) > MAX_TEXT:
        raise FormulaError(f"formula longer than {MAX_TEXT} characters")
    if "." in text:
        # '.' only ever belongs inside a number; anything else is attribute access.
        for i, ch in enumerate(text):
            if ch == "." and not (
                (i + 1 < len(text) and text[i + 1].isdigit())
                or (i > 0 and text[i - 1].isdigit())
            ):
                raise FormulaError("attribute access is not allowed", i + 1)
    if not text.strip():
        raise FormulaError("empty formula", 1)
    tree = _Parser(text, variable).parse()
    depth = tree_depth(tree)
    if depth > MAX_TREE_DEPTH:
        raise FormulaError(f"nests {depth} operations deep (limit {MAX_TREE_DEPTH}): a chain like theta+1+1+... "
                           "of that length is one; write it shorter")
    return simplify(tree)


# --------------------------------------------------------------------------
# Simplification (constant folding and 0/1 identities)
# --------------------------------------------------------------------------


def _fold(func: str, args: tuple[float, ...]) -> float | None:
    try:
        if func == "atan2":
            value = math.atan2(args[0], args[1])
        else:
            value = {**FUNCTIONS, **_INTERNAL}[func](args[0])
    except (ValueError, OverflowError):
        return None  # leave it to evaluation, which reports the domain error
    return value if math.isfinite(value) else None


def _pow(a: float, b: float) -> float:
    """a**b on reals, raising ValueError/OverflowError instead of going complex."""
    return math.pow(a, b)


def simplify(n: Node) -> Node:
    if isinstance(n, (Num, Var)):
        return n
    if isinstance(n, Neg):
        a = simplify(n.a)
        if isinstance(a, Num):
            return Num(-a.value)
        if isinstance(a, Neg):
            return a.a
        return Neg(a)
    if isinstance(n, Call):
        args = tuple(simplify(a) for a in n.args)
        if all(isinstance(a, Num) for a in args):
            value = _fold(n.func, tuple(a.value for a in args))  # type: ignore[union-attr]
            if value is not None:
                return Num(value)
        return Call(n.func, args)
    a, b = simplify(n.a), simplify(n.b)
    an = a.value if isinstance(a, Num) else None
    bn = b.value if isinstance(b, Num) else None
    op = n.op
    if op == "**" and bn is not None and abs(bn) > MAX_CONST_EXPONENT:
        raise FormulaError(f"exponent {bn:g} is too large (limit {MAX_CONST_EXPONENT:g})")
    if an is not None and bn is not None:
        try:
            value = {
                "+": lambda: an + bn,
                "-": lambda: an - bn,
                "*": lambda: an * bn,
                "/": lambda: an / bn,
                "**": lambda: _pow(an, bn),
            }[op]()
        except (ZeroDivisionError, ValueError, OverflowError):
            value = math.nan
        if math.isfinite(value):
            return Num(value)
        return Bin(op, a, b)
    if op == "+":
        if an == 0.0:
            return b
        if bn == 0.0:
            return a
        if isinstance(b, Neg):
            return simplify(Bin("-", a, b.a))
    elif op == "-":
        if bn == 0.0:
            return a
        if an == 0.0:
            return simplify(Neg(b))
        if isinstance(b, Neg):
            return simplify(Bin("+", a, b.a))
    elif op == "*":
        if an == 0.0 or bn == 0.0:
            return Num(0.0)
        if an == 1.0:
            return b
        if bn == 1.0:
            return a
        if an == -1.0:
            return simplify(Neg(b))
        if bn == -1.0:
            return simplify(Neg(a))
        if bn is not None:  # constants to the left: c*x
            return simplify(Bin("*", b, a))
        if an is not None and isinstance(b, Bin) and b.op == "*" and isinstance(b.a, Num):
            return simplify(Bin("*", Num(an * b.a.value), b.b))
        if an is not None and isinstance(b, Neg):
            return simplify(Bin("*", Num(-an), b.a))
        if isinstance(a, Neg):
            return simplify(Neg(Bin("*", a.a, b)))
        if isinstance(b, Neg):
            return simplify(Neg(Bin("*", a, b.a)))
    elif op == "/":
        if an == 0.0:
            return Num(0.0)
        if bn == 1.0:
            return a
        if bn is not None and bn != 0.0:
            return simplify(Bin("*", Num(1.0 / bn), a))
    elif op == "**":
        if bn == 0.0:
            return Num(1.0)
        if bn == 1.0:
            return a
    return Bin(op, a, b)


# --------------------------------------------------------------------------
# Symbolic derivative
# --------------------------------------------------------------------------


def _d(n: Node, var: str) -> Node:
    if isinstance(n, Num):
        return Num(0.0)
    if isinstance(n, Var):
        return Num(1.0 if n.name == var else 0.0)
    if isinstance(n, Neg):
        return Neg(_d(n.a, var))
    if isinstance(n, Bin):
        a, b = n.a, n.b
        da, db = _d(a, var), _d(b, var)
        if n.op in ("+", "-"):
            return Bin(n.op, da, db)
        if n.op == "*":
            return Bin("+", Bin("*", da, b), Bin("*", a, db))
        if n.op == "/":
            return Bin("/", Bin("-", Bin("*", da, b), Bin("*", a, db)), Bin("**", b, Num(2.0)))
        # power
        if isinstance(b, Num):
            return Bin("*", Bin("*", Num(b.value), Bin("**", a, Num(b.value - 1.0))), da)
        # d(a**b) = a**b * (b' ln a + b a'/a)
        return Bin(
            "*",
            n,
            Bin("+", Bin("*", db, Call("log", (a,))), Bin("/", Bin("*", b, da), a)),
        )
    # calls
    if n.func == "atan2":
        y, x = n.args
        dy, dx = _d(y, var), _d(x, var)
        return Bin(
            "/",
            Bin("-", Bin("*", x, dy), Bin("*", y, dx)),
            Bin("+", Bin("**", x, Num(2.0)), Bin("**", y, Num(2.0))),
        )
    (a,) = n.args
    da = _d(a, var)
    one = Num(1.0)
    outer: Node
    if n.func == "sin":
        outer = Call("cos", (a,))
    elif n.func == "cos":
        outer = Neg(Call("sin", (a,)))
    elif n.func == "tan":
        outer = Bin("+", one, Bin("**", Call("tan", (a,)), Num(2.0)))
    elif n.func == "asin":
        outer = Bin("/", one, Call("sqrt", (Bin("-", one, Bin("**", a, Num(2.0))),)))
    elif n.func == "acos":
        outer = Neg(Bin("/", one, Call("sqrt", (Bin("-", one, Bin("**", a, Num(2.0))),))))
    elif n.func == "atan":
        outer = Bin("/", one, Bin("+", one, Bin("**", a, Num(2.0))))
    elif n.func == "sinh":
        outer = Call("cosh", (a,))
    elif n.func == "cosh":
        outer = Call("sinh", (a,))
    elif n.func == "tanh":
        outer = Bin("-", one, Bin("**", Call("tanh", (a,)), Num(2.0)))
    elif n.func == "exp":
        outer = n
    elif n.func == "log":
        outer = Bin("/", one, a)
    elif n.func == "sqrt":
        outer = Bin("/", Num(0.5), n)
    elif n.func == "abs":
        outer = Call("sign", (a,))
    elif n.func == "sign":
        outer = Num(0.0)  # almost everywhere
    else:  # pragma: no cover - parser admits only the functions above
        raise FormulaError(f"no derivative for {n.func!r}")
    return Bin("*", outer, da)


def diff(n: Node, var: str) -> Node:
    """Exact derivative of ``n`` with respect to ``var``, simplified."""
    out = simplify(_d(n, var))
    if count_nodes(out) > MAX_NODES:
        raise FormulaError(f"derivative grows past {MAX_NODES} nodes; simplify the formula")
    return out


# --------------------------------------------------------------------------
# Compilation to closures
# --------------------------------------------------------------------------


def _affine(n: Node) -> tuple[float, float] | None:
    """(k, b) if n is k*x + b in the variable x (x, k*x, x + b, k*x + b, k*x - b), else None."""
    if isinstance(n, Var):
        return 1.0, 0.0
    if isinstance(n, Bin) and n.op == "*" and isinstance(n.a, Num) and isinstance(n.b, Var):
        return n.a.value, 0.0
    if isinstance(n, Bin) and n.op in ("+", "-") and isinstance(n.b, Num):
        inner = _affine(n.a)
        if inner is not None:
            return inner[0], inner[1] + (n.b.value if n.op == "+" else -n.b.value)
    return None


def compile_expr(n: Node) -> Callable[[float], float]:
    """A function ``f(value_of_the_variable) -> float``.

    Common shapes are fused into one closure (``c*f(k*x + b)``, ``f(k*x + b)``,
    ``k*x + b``) so the paper's formulas cost one call each.

    Raises ``ValueError``/``OverflowError``/``ZeroDivisionError`` at evaluation
    on a domain error (``log(-1)``, ``sqrt(-1)``, ``1/0``, overflow); callers
    turn those into their own errors with context.
    """
    if isinstance(n, Num):
        c = n.value
        return lambda x: c
    if isinstance(n, Var):
        return lambda x: x
    aff = _affine(n)
    if aff is not None:
        k, b = aff
        return lambda x: k * x + b
    if (isinstance(n, Bin) and n.op == "*" and isinstance(n.a, Num) and isinstance(n.b, Call)
            and n.b.func != "atan2" and _affine(n.b.args[0]) is not None):
        c = n.a.value
        func = {**FUNCTIONS, **_INTERNAL}[n.b.func]
        k, b = _affine(n.b.args[0])  # type: ignore[misc]
        return lambda x: c * func(k * x + b)
    if isinstance(n, Neg):
        fa = compile_expr(n.a)
        return lambda x: -fa(x)
    if isinstance(n, Call):
        if n.func == "atan2":
            fy, fx = (compile_expr(a) for a in n.args)
            atan2 = math.atan2
            return lambda x: atan2(fy(x), fx(x))
        func = {**FUNCTIONS, **_INTERNAL}[n.func]
        arg = n.args[0]
        if isinstance(arg, Var):
            return func
        aff = _affine(arg)
        if aff is not None:
            k, b = aff
            return lambda x: func(k * x + b)
        fa = compile_expr(arg)
        return lambda x: func(fa(x))
    op = n.op
    if isinstance(n.a, Num):
        c = n.a.value
        fb = compile_expr(n.b)
        bare = isinstance(n.b, Var)  # c op x: no inner call
        if op == "*":
            return (lambda x: c * x) if bare else (lambda x: c * fb(x))
        if op == "+":
            return (lambda x: c + x) if bare else (lambda x: c + fb(x))
        if op == "-":
            return (lambda x: c - x) if bare else (lambda x: c - fb(x))
        if op == "/":
            return (lambda x: c / x) if bare else (lambda x: c / fb(x))
        return lambda x: _pow(c, fb(x))
    fa = compile_expr(n.a)
    if isinstance(n.b, Num):
        c = n.b.value
        if op == "+":
            return lambda x: fa(x) + c
        if op == "-":
            return lambda x: fa(x) - c
        if op == "*":
            return lambda x: fa(x) * c
        if op == "/":
            return lambda x: fa(x) / c
        if c == 2.0:
            def square(x: float) -> float:
                v = fa(x)
                return v * v

            return square
        return lambda x: _pow(fa(x), c)
    fb = compile_expr(n.b)
    if op == "+":
        return lambda x: fa(x) + fb(x)
    if op == "-":
        return lambda x: fa(x) - fb(x)
    if op == "*":
        return lambda x: fa(x) * fb(x)
    if op == "/":
        return lambda x: fa(x) / fb(x)
    return lambda x: _pow(fa(x), fb(x))


_ARRAY_FUNCTIONS = {
    "sin": "sin", "cos": "cos", "tan": "tan", "asin": "arcsin", "acos": "arccos", "atan": "arctan",
    "sinh": "sinh", "cosh": "cosh", "tanh": "tanh", "exp": "exp", "log": "log", "sqrt": "sqrt", "abs": "abs",
    "sign": "sign",
}


def evaluate_array(n: Node, x: np.ndarray) -> np.ndarray:
    """The formula at every element of x, with numpy: the same operations in the same order as
    :func:`compile_expr`'s closures (sin, cos, exp, log and sqrt agree with ``math`` to the bit on x86-64;
    tanh and powers to an ulp or so). Where ``math`` raises (``log(-1)``, ``1/0``, overflow) the element is
    NaN or infinite instead; callers treat a non-finite element as the scalar code treats the exception.
    Call it under ``np.errstate(all="ignore")``."""
    if isinstance(n, Num):
        return np.full(x.shape, n.value)
    if isinstance(n, Var):
        return x
    aff = _affine(n)
    if aff is not None:
        return aff[0] * x + aff[1]
    if (isinstance(n, Bin) and n.op == "*" and isinstance(n.a, Num) and isinstance(n.b, Call)
            and n.b.func != "atan2" and _affine(n.b.args[0]) is not None):
        k, b = _affine(n.b.args[0])  # type: ignore[misc]
        return n.a.value * getattr(np, _ARRAY_FUNCTIONS[n.b.func])(k * x + b)
    if isinstance(n, Neg):
        return -evaluate_array(n.a, x)
    if isinstance(n, Call):
        if n.func == "atan2":
            return np.arctan2(evaluate_array(n.args[0], x), evaluate_array(n.args[1], x))
        return getattr(np, _ARRAY_FUNCTIONS[n.func])(evaluate_array(n.args[0], x))
    a = n.a.value if isinstance(n.a, Num) else evaluate_array(n.a, x)
    if n.op == "**" and isinstance(n.b, Num) and n.b.value == 2.0 and not isinstance(n.a, Num):
        return a * a
    b = n.b.value if isinstance(n.b, Num) else evaluate_array(n.b, x)
    if n.op == "+":
        return a + b
    if n.op == "-":
        return a - b
    if n.op == "*":
        return a * b
    if n.op == "/":
        return a / b
    return np.power(a, b)


# --------------------------------------------------------------------------
# Compilation to a program (for compiled code: tools/compiled_loop.py)
# --------------------------------------------------------------------------

# Opcodes of a formula program: rows (opcode, argument) run on a stack by :func:`run_program`.
OP_NUM, OP_VAR, OP_AFFINE, OP_NEG, OP_ADD, OP_SUB, OP_MUL, OP_DIV, OP_POW, OP_SQUARE, OP_ATAN2 = range(11)
OP_FUNC = 16  # OP_FUNC + PROGRAM_FUNCTIONS.index(name): a one-argument function
PROGRAM_FUNCTIONS = ("sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "tanh", "exp", "log", "sqrt",
                     "abs", "sign")
_BIN_OPS = {"+": OP_ADD, "-": OP_SUB, "*": OP_MUL, "/": OP_DIV, "**": OP_POW}


def to_program(n: Node, ops: list[tuple[int, int]], consts: list[float]) -> int:
    """Append the program of ``n`` to ``ops`` (its constants to ``consts``); returns the stack depth it needs.

    The program does the operations of :func:`compile_expr`'s closures in the same order (the same fused
    forms: ``k*x + b``, ``c*f(k*x + b)``, a square for ``**2``), so it gives the same numbers to the bit. Where
    a closure raises (``log(-1)``, ``1/0``, overflow) the program, compiled, gives NaN or an infinity instead
    (its caller treats a value that is not finite as that error)."""

    def num(c: float) -> None:
        ops.append((OP_NUM, len(consts)))
        consts.append(c)

    def affine(k: float, b: float) -> None:
        ops.append((OP_AFFINE, len(consts)))
        consts.extend((k, b))

    if isinstance(n, Num):
        num(n.value)
        return 1
    if isinstance(n, Var):
        ops.append((OP_VAR, 0))
        return 1
    aff = _affine(n)
    if aff is not None:
        affine(*aff)
        return 1
    if (isinstance(n, Bin) and n.op == "*" and isinstance(n.a, Num) and isinstance(n.b, Call)
            and n.b.func != "atan2" and _affine(n.b.args[0]) is not None):
        num(n.a.value)
        affine(*_affine(n.b.args[0]))  # type: ignore[misc]
        ops.extend(((OP_FUNC + PROGRAM_FUNCTIONS.index(n.b.func), 0), (OP_MUL, 0)))
        return 2
    if isinstance(n, Neg):
        depth = to_program(n.a, ops, consts)
        ops.append((OP_NEG, 0))
        return depth
    if isinstance(n, Call):
        if n.func == "atan2":
            dy = to_program(n.args[0], ops, consts)
            dx = to_program(n.args[1], ops, consts)
            ops.append((OP_ATAN2, 0))
            return max(dy, dx + 1)
        depth = to_program(n.args[0], ops, consts)  # a Var or an affine argument is one row, as in the closure
        ops.append((OP_FUNC + PROGRAM_FUNCTIONS.index(n.func), 0))
        return depth
    if isinstance(n.b, Num) and n.op == "**" and n.b.value == 2.0 and not isinstance(n.a, Num):
        depth = to_program(n.a, ops, consts)
        ops.append((OP_SQUARE, 0))
        return depth
    da = to_program(n.a, ops, consts)
    db = to_program(n.b, ops, consts)
    ops.append((_BIN_OPS[n.op], 0))
    return max(da, db + 1)


def run_program(ops: np.ndarray, consts: np.ndarray, start: int, end: int, x: float, stack: np.ndarray) -> float:
    """The value at x of the program in rows start..end-1 of ``ops`` (an int array (rows, 2)); ``stack`` is
    scratch space at least as deep as :func:`to_program` said. Plain Python that Numba compiles."""
    top = -1
    for i in range(start, end):
        op, arg = ops[i, 0], ops[i, 1]
        if op == OP_NUM:
            top += 1
            stack[top] = consts[arg]
        elif op == OP_VAR:
            top += 1
            stack[top] = x
        elif op == OP_AFFINE:
            top += 1
            stack[top] = consts[arg] * x + consts[arg + 1]
        elif op == OP_NEG:
            stack[top] = -stack[top]
        elif op == OP_SQUARE:
            stack[top] = stack[top] * stack[top]
        elif op < OP_FUNC:
            b = stack[top]
            top -= 1
            a = stack[top]
            if op == OP_ADD:
                stack[top] = a + b
            elif op == OP_SUB:
                stack[top] = a - b
            elif op == OP_MUL:
                stack[top] = a * b
            elif op == OP_DIV:
                stack[top] = a / b if b != 0.0 else math.nan
            elif op == OP_POW:
                stack[top] = math.pow(a, b) if a > 0.0 or b == math.floor(b) else math.nan
            else:
                stack[top] = math.atan2(a, b)
        else:
            stack[top] = _program_function(op - OP_FUNC, stack[top])
    return stack[0]


def _program_function(f: int, a: float) -> float:
    """PROGRAM_FUNCTIONS[f] at a, NaN outside its domain (where ``math`` raises)."""
    if f == 0:
        return math.sin(a) if math.isfinite(a) else math.nan
    if f == 1:
        return math.cos(a) if math.isfinite(a) else math.nan
    if f == 2:
        return math.tan(a) if math.isfinite(a) else math.nan
    if f == 3:
        return math.asin(a) if -1.0 <= a <= 1.0 else math.nan
    if f == 4:
        return math.acos(a) if -1.0 <= a <= 1.0 else math.nan
    if f == 5:
        return math.atan(a)
    if f == 6:
        return math.sinh(a)
    if f == 7:
        return math.cosh(a)
    if f == 8:
        return math.tanh(a)
    if f == 9:
        return math.exp(a)
    if f == 10:
        return math.log(a) if a > 0.0 else math.nan
    if f == 11:
        return math.sqrt(a) if a >= 0.0 else math.nan
    if f == 12:
        return abs(a)
    return 1.0 if a > 0.0 else (-1.0 if a < 0.0 else 0.0)


@dataclass(frozen=True)
class Formula:
    """A parsed formula with its source text, kept for messages."""

    text: str
    variable: str
    tree: Node
    f: Callable[[float], float]

    @classmethod
    def parse(cls, text: str, variable: str) -> Formula:
        try:
            tree = parse(text, variable)
            return cls(text, variable, tree, compile_expr(tree))
        except RecursionError:  # a safety net under MAX_TREE_DEPTH, when called from a deep stack
            raise FormulaError("nested too deeply to handle: write it shorter") from None

    def derivative(self) -> Formula:
        try:
            tree = diff(self.tree, self.variable)
            return Formula(f"d/d{self.variable}({self.text})", self.variable, tree, compile_expr(tree))
        except RecursionError:
            raise FormulaError("its derivative nests too deeply to handle: write it shorter") from None

    def __call__(self, value: float) -> float:
        return self.f(value)

    @property
    def is_constant(self) -> bool:
        return isinstance(self.tree, Num)
