"""Flat ROS parameter values: what a node's parameter can hold, the declaration of one, and reading them back.

A ROS parameter is a scalar or a flat array of one type; every node's
configuration is a ``dict[str, ParamValue]`` (fleet_core.params builds them
from a scenario). :class:`ParamDecl` declares one parameter, ROS-free
(fleet_ros.node_params.ParamSpec adds its rclpy descriptor). The readers
raise :class:`~fleet_core.errors.ParameterError` naming the parameter. The
kinds' tables (quantizers, trajectories, signals, integrators) write and read
their own parameters with these.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Union

from .errors import ParameterError
from .kinds import Field

ParamValue = Union[bool, int, float, str, list[float], list[int], list[str]]
Params = dict[str, ParamValue]


@dataclass(frozen=True)
class ParamDecl:
    """One declared parameter of a node, ROS-free: name, default, description, range, read-only."""

    name: str
    default: ParamValue
    description: str
    low: float | int | None = None
    high: float | int | None = None
    read_only: bool = True

    @staticmethod
    def of_field(name: str, f: Field, default: ParamValue | None = None, description: str = "",
                 read_only: bool = True) -> "ParamDecl":
        """The declaration of a parameter that holds field ``f``: a scalar with its range (closed), or an array
        of ``f.size`` numbers (ROS arrays have no range: the node's rebuild checks each); ``default``: the
        field's own."""
        if default is None:
            default = [f.cast(f.default or 0.0)] * f.size if f.size else f.cast(f.default or 0.0)
        lo, hi = (None, None) if f.size else (f.bounds() or (None, None))
        if f.integer and lo is not None and hi is not None:
            lo, hi = int(lo), int(hi)
        return ParamDecl(name, default, description or f.description, lo, hi, read_only)


def seq(p: Mapping[str, ParamValue], key: str) -> Sequence[object]:
    """Parameter ``key`` as an array."""
    value = p.get(key)
    if not isinstance(value, (list, tuple)):
        raise ParameterError(f"{key}: expected an array, got {value!r}")
    return value


def vec(p: Mapping[str, ParamValue], key: str, n: int = 3) -> tuple[float, ...]:
    """Parameter ``key`` as ``n`` floats."""
    values = seq(p, key)
    if len(values) != n:
        raise ParameterError(f"{key}: expected {n} numbers, got {len(values)}")
    return tuple(float(x) for x in values)  # type: ignore[arg-type]


def floats(p: Mapping[str, ParamValue], key: str) -> tuple[float, ...]:
    """Parameter ``key`` as floats, any number of them."""
    return tuple(float(x) for x in seq(p, key))  # type: ignore[arg-type]


def number(p: Mapping[str, ParamValue], key: str) -> float:
    """Parameter ``key`` as a float."""
    value = p.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{key}: expected a number, got {value!r}")
    return float(value)


def field_value(p: Mapping[str, ParamValue], key: str, f: Field) -> float | tuple[float, ...]:
    """Parameter ``key`` holding field ``f``: :func:`field_vector` if it has a size, else :func:`field_number`."""
    return field_vector(p, key, f) if f.size else field_number(p, key, f)


def field_vector(p: Mapping[str, ParamValue], key: str, f: Field) -> tuple[float, ...]:
    """Parameter ``key`` as ``f.size`` floats, each checked against the range of field ``f``."""
    got = vec(p, key, f.size)
    why = next((w for w in map(f.problem, got) if w is not None), None)
    if why is not None:
        raise ParameterError(f"{key}: {why}")
    return got


def field_number(p: Mapping[str, ParamValue], key: str, f: Field) -> float:
    """Parameter ``key`` as a number checked against the range of field ``f`` (an int for an integer field)."""
    got = integer(p, key) if f.integer else number(p, key)
    why = f.problem(got)
    if why is not None:
        raise ParameterError(f"{key}: {why}")
    return got


def integer(p: Mapping[str, ParamValue], key: str) -> int:
    """Parameter ``key`` as an int."""
    value = p.get(key)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParameterError(f"{key}: expected an integer, got {value!r}")
    return value
