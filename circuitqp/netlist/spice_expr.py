"""Safe evaluation of SPICE parameter expressions (``.param``, ``{expr}``, ``'expr'``, ``.func``).

Never ``eval``: the text is parsed with :mod:`ast` and only numbers, parameter names, ``+ - * / % ** ^``,
comparisons, ``&& || !`` and a whitelist of functions are evaluated, all in floating point (so ``9^9^9`` overflows
to an error instead of building a huge integer). Numbers take SPICE suffixes (``2*1k``, ``1meg/3``). Names are
case-insensitive. Every failure is a NetlistError naming ``where`` (file:line).

    evaluate("2*r0 + 1k", {"r0": 500.0}, where="deck.cir:4")  ->  2000.0
"""
from __future__ import annotations

import ast
import math
import re

from circuitqp.errors import NetlistError

MAX_LENGTH = 2000        # characters in one expression
MAX_DEPTH = 200          # nesting of the expression tree
MAX_CALL_DEPTH = 20      # .func calling .func

_NUMBER = re.compile(r"(?<![A-Za-z0-9_.])((?:\d+\.?\d*|\.\d+)(?:e[+-]?\d+)?)(meg|mil|[tgkmunpf])?[a-z_]*", re.I)
_SCALE = {"t": 1e12, "g": 1e9, "meg": 1e6, "k": 1e3, "m": 1e-3, "u": 1e-6, "n": 1e-9, "p": 1e-12, "f": 1e-15,
          "mil": 25.4e-6}


def _u(x):
    return 1.0 if x > 0 else 0.0


def _pwr(x, y):
    return math.copysign(abs(x) ** y, x)


def _limit(x, a, b):
    lo, hi = min(a, b), max(a, b)
    return min(max(x, lo), hi)


FUNCTIONS = {
    "sqrt": math.sqrt, "exp": math.exp, "ln": math.log, "log": math.log, "log10": math.log10,
    "sin": math.sin, "cos": math.cos, "tan": math.tan, "asin": math.asin, "acos": math.acos, "atan": math.atan,
    "atan2": math.atan2, "sinh": math.sinh, "cosh": math.cosh, "tanh": math.tanh, "asinh": math.asinh,
    "acosh": math.acosh, "atanh": math.atanh, "abs": abs, "min": min, "max": max, "pow": math.pow, "pwr": _pwr,
    "floor": math.floor, "ceil": math.ceil, "int": math.trunc, "nint": round, "sgn": lambda x: float((x > 0) - (x < 0)),
    "u": _u, "limit": _limit, "ternary_fcn": lambda c, a, b: a if c else b, "hypot": math.hypot,
}
CONSTANTS = {"pi": math.pi}
_ARITY = {"atan2": 2, "pow": 2, "pwr": 2, "limit": 3, "ternary_fcn": 3, "hypot": 2}

_BIN = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
        ast.Div: lambda a, b: a / b, ast.Mod: math.fmod, ast.Pow: math.pow}
_CMP = {ast.Eq: lambda a, b: a == b, ast.NotEq: lambda a, b: a != b, ast.Lt: lambda a, b: a < b,
        ast.LtE: lambda a, b: a <= b, ast.Gt: lambda a, b: a > b, ast.GtE: lambda a, b: a >= b}


def _number(m) -> str:
    mant, suf = m.group(1), (m.group(2) or "").lower()
    v = float(mant) * _SCALE[suf] if suf else float(mant)
    return repr(v) if math.isfinite(v) else "1e999"


def _prepare(text: str, where: str) -> str:
    s = str(text).strip().lower()
    if len(s) > MAX_LENGTH:
        raise NetlistError(f"{where}: expression longer than {MAX_LENGTH} characters")
    if "?" in s:
        raise NetlistError(f"{where}: the ternary operator 'c ? a : b' is not supported; use ternary_fcn(c, a, b)")
    if any(ch in s for ch in "[]{}\"'`\\;:@#$\n\r"):
        bad = next(ch for ch in s if ch in "[]{}\"'`\\;:@#$\n\r")
        raise NetlistError(f"{where}: character {bad!r} is not allowed in an expression")
    s = _NUMBER.sub(_number, s)
    s = s.replace("^", "**").replace("&&", " and ").replace("||", " or ")
    s = re.sub(r"!(?!=)", " not ", s)
    return s


class Evaluator:
    """Evaluates expressions against parameters ``params`` (name -> float) and functions ``funcs``
    (name -> (arg names, ast body, where defined))."""

    def __init__(self, params: dict | None = None, funcs: dict | None = None):
        self.params = dict(params or {})
        self.funcs = dict(funcs or {})

    def child(self, extra: dict) -> "Evaluator":
        """A new evaluator with ``extra`` parameters on top of these (subcircuit scope)."""
        out = Evaluator(self.params, self.funcs)
        out.params.update(extra)
        return out

    def parse(self, text: str, where: str) -> ast.AST:
        s = _prepare(text, where)
        if not s:
            raise NetlistError(f"{where}: empty expression")
        try:
            tree = ast.parse(s, mode="eval")
        except (SyntaxError, ValueError, RecursionError, MemoryError, OverflowError):
            raise NetlistError(f"{where}: cannot parse the expression {str(text)[:60]!r}") from None
        return tree.body

    def evaluate(self, text: str, where: str) -> float:
        """The finite float value of ``text`` (NetlistError naming ``where`` otherwise)."""
        return self.value(self.parse(text, where), where)

    def value(self, node: ast.AST, where: str, scope: dict | None = None, calls: int = 0) -> float:
        try:
            v = self._eval(node, where, scope or {}, calls, 0)
        except NetlistError:
            raise
        except RecursionError:
            raise NetlistError(f"{where}: expression nested too deeply") from None
        except (ZeroDivisionError, OverflowError, ValueError, TypeError) as exc:
            raise NetlistError(f"{where}: expression cannot be evaluated ({exc or type(exc).__name__})") from None
        v = float(v)
        if not math.isfinite(v):
            raise NetlistError(f"{where}: expression value {v} is not finite")
        return v

    def _eval(self, node, where, scope, calls, depth):
        if depth > MAX_DEPTH:
            raise NetlistError(f"{where}: expression nested more than {MAX_DEPTH} deep")
        d = depth + 1
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise NetlistError(f"{where}: {node.value!r} is not a number")
            return float(node.value)
        if isinstance(node, ast.Name):
            key = node.id
            if key in scope:
                return scope[key]
            if key in self.params:
                return self.params[key]
            if key in CONSTANTS:
                return CONSTANTS[key]
            raise NetlistError(f"{where}: unknown parameter {key!r}")
        if isinstance(node, ast.BinOp) and type(node.op) in _BIN:
            a = self._eval(node.left, where, scope, calls, d)
            b = self._eval(node.right, where, scope, calls, d)
            if isinstance(node.op, ast.Pow) and a < 0 and b != int(b):
                raise NetlistError(f"{where}: negative number to a fractional power")
            return float(_BIN[type(node.op)](a, b))
        if isinstance(node, ast.UnaryOp):
            v = self._eval(node.operand, where, scope, calls, d)
            if isinstance(node.op, ast.USub):
                return -v
            if isinstance(node.op, ast.UAdd):
                return v
            if isinstance(node.op, ast.Not):
                return 0.0 if v else 1.0
        if isinstance(node, ast.BoolOp):
            vals = [self._eval(v, where, scope, calls, d) for v in node.values]
            ok = all(vals) if isinstance(node.op, ast.And) else any(vals)
            return 1.0 if ok else 0.0
        if isinstance(node, ast.Compare) and all(type(op) in _CMP for op in node.ops):
            left = self._eval(node.left, where, scope, calls, d)
            for op, right in zip(node.ops, node.comparators):
                r = self._eval(right, where, scope, calls, d)
                if not _CMP[type(op)](left, r):
                    return 0.0
                left = r
            return 1.0
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and not node.keywords:
            name = node.func.id
            args = [self._eval(a, where, scope, calls, d) for a in node.args]
            if name in self.funcs:
                pnames, body, _ = self.funcs[name]
                if len(args) != len(pnames):
                    raise NetlistError(f"{where}: function {name} takes {len(pnames)} argument(s), got {len(args)}")
                if calls >= MAX_CALL_DEPTH:
                    raise NetlistError(f"{where}: .func calls nested more than {MAX_CALL_DEPTH} deep "
                                       f"(recursive .func {name}?)")
                return self._eval(body, where, dict(zip(pnames, args)), calls + 1, d)
            if name in FUNCTIONS:
                want = _ARITY.get(name, None if name in ("min", "max") else 1)
                if (want is None and not args) or (want is not None and len(args) != want):
                    raise NetlistError(f"{where}: function {name} got {len(args)} argument(s)")
                return float(FUNCTIONS[name](*args))
            raise NetlistError(f"{where}: unknown function {name!r}")
        raise NetlistError(f"{where}: unsupported expression element {type(node).__name__}")

    def define_func(self, name: str, argnames: list, body: str, where: str) -> None:
        """Register ``.func name(args) body``."""
        name = name.lower()
        if not re.match(r"^[a-z_][a-z0-9_]*$", name) or any(not re.match(r"^[a-z_][a-z0-9_]*$", a) for a in argnames):
            raise NetlistError(f"{where}: .func name and arguments must be identifiers")
        if name in FUNCTIONS:
            raise NetlistError(f"{where}: .func {name} would hide the built-in function")
        self.funcs[name] = ([a.lower() for a in argnames], self.parse(body, where), where)
