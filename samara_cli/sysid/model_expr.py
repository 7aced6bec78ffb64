"""The expression grammar of the model file: named constants over the table's means and
matrix entries linear in the parameters.

Grammar (a recursive-descent parser; nothing is ever passed to ``eval``)::

    expr   := term (("+" | "-") term)*
    term   := unary (("*" | "/") unary)*
    unary  := ("+" | "-") unary | power
    power  := atom ("**" unary)?            (right-associative, binds tighter than unary minus
                                             on its left: -x**2 = -(x**2), as in Python)
    atom   := NUMBER | NAME | NAME "(" expr ")" | "(" expr ")"

Functions: ``mean`` (of columns: its argument is evaluated over the record's rows, names in
it are columns), ``sin``, ``cos``, ``tan``, ``sqrt``. Names outside ``mean`` are constants
(earlier entries of ``[constants]``, or ``pi``), or in a matrix entry the model's parameters.
Anything else — attribute access, indexing, calls of other names, keywords, strings,
comparisons — is a syntax error naming the position.

An entry is *affine* in the parameters, Σₖ cₖ θₖ + c₀ with coefficients cₖ free of
parameters (:func:`affine`): ``"qSb*(ci3*Cl_beta + ci4*Cn_beta)"`` gives
{Cl_beta: qSb·ci3, Cn_beta: qSb·ci4}; ``"k1*b2V*CY_r - cos(alpha0)"`` gives
{CY_r: k1·b2V, constant: −cos(alpha0)}. A product of two parameters, a parameter in a
denominator, an exponent or a function argument is an error.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

__all__ = ["FUNCTIONS", "Node", "affine", "columns", "evaluate", "names", "parse", "unparse", "ExpressionError"]

FUNCTIONS: dict[str, Callable[[float], float]] = {"sin": math.sin, "cos": math.cos, "tan": math.tan, "sqrt": math.sqrt}
#: named constants every expression knows
BUILTINS = {"pi": math.pi}
_TOKEN = re.compile(r"\s*(?:(?P<num>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_][A-Za-z0-9_]*)"
                    r"|(?P<op>\*\*|[-+*/()]))")


class ExpressionError(ValueError):
    """An expression outside the grammar, or one that cannot be evaluated (unknown name,
    division by zero, a function outside its domain)."""


@dataclass(frozen=True)
class Node:
    """An expression tree node: ``kind`` is ``"num"`` (``value``), ``"name"`` (``name``),
    ``"neg"`` (``args[0]``), ``"+" "-" "*" "/" "**"`` (two ``args``) or ``"call"`` (``name``
    and one ``args``)."""

    kind: str
    value: float = 0.0
    name: str = ""
    args: tuple[Node, ...] = ()


def _tokens(text: str) -> list[tuple[str, str, int]]:
    out: list[tuple[str, str, int]] = []
    pos = 0
    while pos < len(text):
        if text[pos:].strip() == "":
            break
        m = _TOKEN.match(text, pos)
        if not m:
            raise ExpressionError(f"unexpected {text[pos:].lstrip()[:10]!r} at position {pos} in {text!r}")
        kind = m.lastgroup
        assert kind is not None
        out.append((kind, m.group(kind), m.start(kind)))
        pos = m.end()
    return out


class _Parser:
    def __init__(self, text: str) -> None:
        self.text, self.toks, self.i = text, _tokens(text), 0

    def peek(self) -> tuple[str, str, int] | None:
        return self.toks[self.i] if self.i < len(self.toks) else None

    def fail(self, what: str) -> ExpressionError:
        t = self.peek()
        where = f"at position {t[2]}" if t else "at the end"
        return ExpressionError(f"{what} {where} in {self.text!r}")

    def take(self, op: str) -> bool:
        t = self.peek()
        if t is not None and t[0] == "op" and t[1] == op:
            self.i += 1
            return True
        return False

    def expr(self) -> Node:
        node = self.term()
        while True:
            if self.take("+"):
                node = Node("+", args=(node, self.term()))
            elif self.take("-"):
                node = Node("-", args=(node, self.term()))
            else:
                return node

    def term(self) -> Node:
        node = self.unary()
        while True:
            if self.take("*"):
                node = Node("*", args=(node, self.unary()))
            elif self.take("/"):
                node = Node("/", args=(node, self.unary()))
            else:
                return node

    def unary(self) -> Node:
        if self.take("-"):
            return Node("neg", args=(self.unary(),))
        if self.take("+"):
            return self.unary()
        return self.power()

    def power(self) -> Node:
        base = self.atom()
        if self.take("**"):
            return Node("**", args=(base, self.unary()))
        return base

    def atom(self) -> Node:
        t = self.peek()
        if t is None:
            raise self.fail("expected a number, a name or '('")
        kind, text, _ = t
        if kind == "num":
            self.i += 1
            return Node("num", value=float(text))
        if kind == "name":
            self.i += 1
            if self.take("("):
                if text not in FUNCTIONS and text != "mean":
                    raise ExpressionError(f"unknown function {text!r} in {self.text!r} "
                                          f"(allowed: mean, {', '.join(FUNCTIONS)})")
                arg = self.expr()
                if not self.take(")"):
                    raise self.fail("expected ')'")
                return Node("call", name=text, args=(arg,))
            if text in FUNCTIONS or text == "mean":
                raise ExpressionError(f"function {text!r} needs an argument in parentheses in {self.text!r}")
            return Node("name", name=text)
        if self.take("("):
            node = self.expr()
            if not self.take(")"):
                raise self.fail("expected ')'")
            return node
        raise self.fail(f"unexpected {text!r}")


@lru_cache(maxsize=4096)
def parse(text: str) -> Node:
    """The tree of an expression (raises :class:`ExpressionError` outside the grammar)."""
    if not isinstance(text, str):
        raise ExpressionError(f"an expression must be a string, got {text!r}")
    p = _Parser(text)
    node = p.expr()
    if p.peek() is not None:
        raise p.fail("unexpected text")
    return node


def names(node: Node, inside_mean: bool = False) -> tuple[set[str], set[str]]:
    """(names outside ``mean``, column names inside ``mean``) of a tree."""
    outer: set[str] = set()
    cols: set[str] = set()
    if node.kind == "name":
        (cols if inside_mean else outer).add(node.name)
    for a in node.args:
        o, c = names(a, inside_mean or (node.kind == "call" and node.name == "mean"))
        outer |= o
        cols |= c
    return outer, cols


def columns(node: Node) -> set[str]:
    """The columns an expression averages."""
    return names(node)[1]


_BINARY: dict[str, Callable[[float, float], float]] = {
    "+": lambda a, b: a + b, "-": lambda a, b: a - b, "*": lambda a, b: a * b, "/": lambda a, b: a / b,
    "**": lambda a, b: a ** b}


def evaluate(node: Node | str, env: Mapping[str, float],
             data: Mapping[str, npt.NDArray[np.float64]] | None = None) -> float:
    """Value of an expression.

    Parameters
    ----------
    node : Node or str
    env : mapping
        Values of the names outside ``mean`` (constants; :data:`BUILTINS` are known).
    data : mapping, optional
        Columns of the record, for ``mean`` (the mean over its rows).

    Raises
    ------
    ExpressionError
        An unknown name or column, a division by zero, a function outside its domain, or a
        result that is not finite.
    """
    tree = parse(node) if isinstance(node, str) else node
    out = _eval(tree, env, data)
    if not math.isfinite(out):
        raise ExpressionError(f"{unparse(tree)} is not finite ({out})")
    return out


def _eval(node: Node, env: Mapping[str, float], data: Mapping[str, npt.NDArray[np.float64]] | None) -> float:
    k = node.kind
    if k == "num":
        return node.value
    if k == "name":
        if node.name in env:
            return float(env[node.name])
        if node.name in BUILTINS:
            return BUILTINS[node.name]
        raise ExpressionError(f"unknown name {node.name!r} (not a constant defined before it)")
    if k == "neg":
        return -_eval(node.args[0], env, data)
    if k == "call":
        if node.name == "mean":
            col = _eval_array(node.args[0], data, env)
            return float(np.mean(col))
        x = _eval(node.args[0], env, data)
        try:
            return FUNCTIONS[node.name](x)
        except (ValueError, OverflowError):
            raise ExpressionError(f"{node.name}({x:g}) is not defined") from None
    a, b = _eval(node.args[0], env, data), _eval(node.args[1], env, data)
    try:
        out = _BINARY[k](a, b)
    except ZeroDivisionError:
        raise ExpressionError(f"division by zero in {unparse(node)}") from None
    except OverflowError:
        raise ExpressionError(f"overflow in {unparse(node)}") from None
    if isinstance(out, complex):
        raise ExpressionError(f"{unparse(node)} is not real")
    return float(out)


def _eval_array(node: Node, data: Mapping[str, npt.NDArray[np.float64]] | None,
                env: Mapping[str, float]) -> npt.NDArray[np.float64]:
    """Element-wise value over the record's rows (names are columns, else constants)."""
    k = node.kind
    if k == "num":
        return np.asarray(node.value, dtype=float)
    if k == "name":
        if data is not None and node.name in data:
            return np.asarray(data[node.name], dtype=float)
        if data is None:
            raise ExpressionError(f"mean({node.name}) needs the data")
        raise ExpressionError(f"no column {node.name!r} for mean()")
    if k == "neg":
        return -_eval_array(node.args[0], data, env)
    if k == "call":
        if node.name == "mean":
            raise ExpressionError("mean() inside mean()")
        ufunc = {"sin": np.sin, "cos": np.cos, "tan": np.tan, "sqrt": np.sqrt}[node.name]
        out: npt.NDArray[np.float64] = ufunc(_eval_array(node.args[0], data, env))
        return out
    a, b = _eval_array(node.args[0], data, env), _eval_array(node.args[1], data, env)
    with np.errstate(all="ignore"):
        res: npt.NDArray[np.float64] = {"+": np.add, "-": np.subtract, "*": np.multiply, "/": np.divide,
                                        "**": np.power}[k](a, b)
    return res


_PREC = {"+": 1, "-": 1, "*": 2, "/": 2, "neg": 3, "**": 4}


def unparse(node: Node) -> str:
    """Text of a tree (fully parenthesised where precedence needs it; ``parse(unparse(t))``
    evaluates as ``t``)."""
    k = node.kind
    if k == "num":
        return repr(node.value) if node.value >= 0 else f"({node.value!r})"
    if k == "name":
        return node.name
    if k == "call":
        return f"{node.name}({unparse(node.args[0])})"
    if k == "neg":
        inner = unparse(node.args[0])
        return f"-({inner})" if node.args[0].kind in ("+", "-", "neg") else f"-{_wrap(node.args[0], 3)}"
    a, b = node.args
    if k == "**":
        return f"{_wrap(a, 5)}**{_wrap(b, 5)}"
    right = _PREC[k] + (1 if k in ("-", "/") else 0)
    return f"{_wrap(a, _PREC[k])} {k} {_wrap(b, right)}"


def _wrap(node: Node, prec: int) -> str:
    text = unparse(node)
    p = _PREC.get(node.kind, 9)
    return f"({text})" if p < prec else text


# -- affine forms in the parameters -----------------------------------------------------

_ONE = Node("num", value=1.0)


def _mul(a: Node, b: Node) -> Node:
    if a.kind == "num" and a.value == 1.0:
        return b
    if b.kind == "num" and b.value == 1.0:
        return a
    return Node("*", args=(a, b))


def _add(a: Node | None, b: Node, sign: float = 1.0) -> Node:
    if a is None:
        return b if sign > 0 else Node("neg", args=(b,))
    return Node("+" if sign > 0 else "-", args=(a, b))


def affine(node: Node | str, is_parameter: Callable[[str], bool]) -> dict[str | None, Node]:
    """Coefficient trees of an expression affine in the parameters: {parameter: cₖ, None: c₀}
    (keys absent when zero). ``is_parameter(name)`` tells parameters from constants.

    Raises
    ------
    ExpressionError
        The expression is not affine in the parameters (a product of parameters, a
        parameter in a denominator, exponent, function argument or ``mean``).
    """
    tree = parse(node) if isinstance(node, str) else node
    return _affine(tree, is_parameter)


def _free(form: dict[str | None, Node]) -> Node | None:
    """The tree of a parameter-free form (None when it has parameters)."""
    if any(k is not None for k in form):
        return None
    return form.get(None, Node("num", value=0.0))


def _affine(node: Node, isp: Callable[[str], bool]) -> dict[str | None, Node]:
    k = node.kind
    if k == "num":
        return {None: node}
    if k == "name":
        return {node.name: _ONE} if isp(node.name) else {None: node}
    if k == "call":
        o, _ = names(node.args[0], node.name == "mean")
        bad = sorted(n for n in o if isp(n))
        if bad and node.name != "mean":
            raise ExpressionError(f"parameter {bad[0]!r} inside {node.name}(): the entry must be linear "
                                  "in the parameters")
        return {None: node}
    if k == "neg":
        return {p: Node("neg", args=(c,)) for p, c in _affine(node.args[0], isp).items()}
    a, b = _affine(node.args[0], isp), _affine(node.args[1], isp)
    if k in ("+", "-"):
        out: dict[str | None, Node] = dict(a)
        for p, c in b.items():
            out[p] = _add(out.get(p), c, 1.0 if k == "+" else -1.0)
        return out
    fa, fb = _free(a), _free(b)
    if k == "*":
        if fa is not None:
            return {p: _mul(fa, c) for p, c in b.items()}
        if fb is not None:
            return {p: _mul(c, fb) for p, c in a.items()}
        raise ExpressionError(f"{unparse(node)} multiplies parameters: the entry must be linear in the parameters")
    if k == "/":
        if fb is None:
            raise ExpressionError(f"{unparse(node)} divides by a parameter: the entry must be linear in the parameters")
        return {p: Node("/", args=(c, fb)) for p, c in a.items()}
    if fa is None or fb is None:      # "**"
        raise ExpressionError(f"{unparse(node)} raises a parameter to a power: the entry must be linear "
                              "in the parameters")
    return {None: node}
