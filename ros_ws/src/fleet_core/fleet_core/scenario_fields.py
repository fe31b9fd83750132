"""Reading the fields of a scenario document: problems with their field paths, and numbers.

:class:`FieldChecker` collects every (field path, reason) problem while a
document is read, so that one :class:`~fleet_core.errors.ScenarioError`
lists them all. Numbers may be written as YAML numbers or as arithmetic
strings over ``pi`` (``"100*pi"``, ``"pi/6"``): :func:`read_number`.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any

import numpy as np

from .kinds import Field, K, Kinds

_BINOPS: dict[type, Callable[[float, float], float]] = {
    ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
    ast.Div: operator.truediv, ast.Pow: operator.pow,
}


def _eval_expr(node: ast.AST) -> float:
    if isinstance(node, ast.Expression):
        return _eval_expr(node.body)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id == "pi":
        return math.pi
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        return _BINOPS[type(node.op)](_eval_expr(node.left), _eval_expr(node.right))
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _eval_expr(node.operand)
        return -value if isinstance(node.op, ast.USub) else value
    raise ValueError("only numbers, pi and + - * / ** are allowed")


class FieldChecker:
    """Collects (path, reason) problems while reading a document."""

    def __init__(self) -> None:
        self.problems: list[tuple[str, str]] = []

    def fail(self, path: str, reason: str) -> None:
        self.problems.append((path, reason))

    def mapping(self, value: Any, path: str, required: Sequence[str], optional: Sequence[str] = ()) -> dict[str, Any] | None:
        if not isinstance(value, Mapping):
            self.fail(path or "<document>", f"expected a mapping, got {type(value).__name__}")
            return None
        for key in required:
            if key not in value:
                self.fail(join_path(path, key), "missing")
        allowed = set(required) | set(optional)
        for key in value:
            if key not in allowed:
                self.fail(join_path(path, str(key)), f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return dict(value)

    def number(self, value: Any, path: str, *, positive: bool = False, unit_interval: bool = False) -> float | None:
        if isinstance(value, bool) or value is None:
            self.fail(path, f"expected a number, got {value!r}")
            return None
        if isinstance(value, (int, float)):
            try:
                out = float(value)
            except OverflowError:
                self.fail(path, "number too large for a float")
                return None
        elif isinstance(value, str):
            try:
                result = _eval_expr(ast.parse(value, mode="eval"))
            except (SyntaxError, ValueError, ZeroDivisionError, OverflowError, TypeError, RecursionError) as exc:
                self.fail(path, f"cannot read {value!r} as a number: {exc}")
                return None
            if not isinstance(result, float):  # e.g. (-8)**0.5 is complex
                self.fail(path, f"cannot read {value!r} as a number: not a real number")
                return None
            out = result
        else:
            self.fail(path, f"expected a number, got {type(value).__name__}")
            return None
        if not math.isfinite(out):
            self.fail(path, f"must be finite, got {out}")
            return None
        if positive and not out > 0:
            self.fail(path, f"must be > 0, got {out}")
            return None
        if unit_interval and not 0 < out < 1:
            self.fail(path, f"must lie in (0, 1), got {out}")
            return None
        return out

    def vector(self, value: Any, path: str, size: int | None = None, *, positive: bool = False) -> list[float] | None:
        if not isinstance(value, (list, tuple)):
            self.fail(path, f"expected a list of {size if size else 'some'} numbers, got {type(value).__name__}")
            return None
        if size is not None and len(value) != size:
            self.fail(path, f"expected {size} numbers, got {len(value)}")
            return None
        out = [self.number(x, f"{path}[{j}]", positive=positive) for j, x in enumerate(value)]
        if any(x is None for x in out):
            return None
        return [x for x in out if x is not None]

    def matrix(self, value: Any, path: str, rows: int | None, cols: int | None) -> np.ndarray | None:
        if not isinstance(value, (list, tuple)) or not all(isinstance(r, (list, tuple)) for r in value):
            self.fail(path, "expected a list of rows")
            return None
        if rows is not None and len(value) != rows:
            self.fail(path, f"expected {rows} rows, got {len(value)}")
            return None
        width = cols if cols is not None else len(value)
        data = []
        for j, row in enumerate(value):
            vec = self.vector(row, f"{path}[{j}]", width)
            if vec is None:
                return None
            data.append(vec)
        return np.array(data, dtype=np.float64)

    def field(self, value: Any, path: str, f: Field) -> float | tuple[float, ...] | None:
        """The value of declared field ``f``: :meth:`field_vector` if it has a size, else :meth:`field_number`."""
        return self.field_vector(value, path, f) if f.size else self.field_number(value, path, f)

    def field_vector(self, value: Any, path: str, f: Field) -> tuple[float, ...] | None:
        """A list of ``f.size`` numbers, each checked against the range of field ``f`` (a problem named
        ``path[j]``); None after reporting why not."""
        vec = self.vector(value, path, f.size)
        bad = [(j, why) for j, x in enumerate(vec or []) if (why := f.problem(x)) is not None]
        for j, why in bad:
            self.fail(f"{path}[{j}]", why)
        return None if vec is None or bad else tuple(vec)

    def field_number(self, value: Any, path: str, f: Field) -> float | None:
        """One number checked against the range of field ``f`` (an int for an integer field); None after
        reporting why not."""
        num = self.number(value, path)
        why = f.problem(num) if num is not None else None
        if why is not None:
            self.fail(path, why)
        return None if why is not None or num is None else f.cast(num)

    def kind_of(self, value: Any, path: str, table: Kinds[K]) -> K | None:
        """The entry of ``table`` a ``{kind: NAME, ...}`` section names (None after reporting why not)."""
        if not isinstance(value, Mapping) or "kind" not in value:
            self.fail(path, "expected a mapping with a kind")
            return None
        name = self.choice(value["kind"], join_path(path, "kind"), table)
        return None if name is None else table[name]

    def choice(self, value: Any, path: str, options: Collection[str]) -> str | None:
        if value not in options:
            self.fail(path, f"unknown {value!r}, expected one of: {', '.join(options)}")
            return None
        return str(value)


def read_number(value: Any) -> float:
    """A number as scenario files write them: a YAML number or an arithmetic string over pi.

    Raises:
        ValueError: not a finite real number (the reason says why).
    """
    ck = FieldChecker()
    out = ck.number(value, "value")
    if out is None:
        raise ValueError(ck.problems[0][1])
    return out


def join_path(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key

