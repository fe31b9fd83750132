"""The declared parameters of a fleet node: a table of ParamSpec rows, declared and checked.

Parameters are declared from a table of :class:`ParamSpec` (name, default,
description, range, read-only), so ``ros2 param describe`` documents each one
and ranges are enforced by rclpy. Cross-parameter checks (array lengths, a
positive definite M) run once after declaration by rebuilding the node's core
configuration; a failure raises :class:`ConfigError`, which the node's ``main``
(:mod:`fleet_ros.node_main`) turns into a clear message and exit status 2
before the node joins the run.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node

from fleet_core.errors import FleetError
from fleet_core import layouts
from fleet_core.flat import ParamDecl
from fleet_core.timing import CONTROL_PERIOD_PARAM


T = TypeVar("T")


class ConfigError(FleetError, ValueError):
    """A node's parameters are inconsistent; the message names the parameter."""


@dataclass(frozen=True)
class ParamSpec(ParamDecl):
    """One declared parameter: a :class:`fleet_core.params.ParamDecl` with its rclpy descriptor.

    ``low``/``high`` become a FloatingPointRange or IntegerRange (inclusive);
    ``read_only`` parameters fix the physics of a run and cannot change once
    the node is up (``ros2 param set`` is refused with a reason).
    """

    @staticmethod
    def of(decls: Iterable[ParamDecl]) -> tuple["ParamSpec", ...]:
        """The specs of declarations made in fleet_core (fleet_core.params)."""
        return tuple(ParamSpec(**asdict(d)) for d in decls)

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.low is not None and self.high is not None:
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(self.high), step=0)]
            elif isinstance(self.default, float):
                d.floating_point_range = [FloatingPointRange(
                    from_value=float(self.low), to_value=float(self.high), step=0.0)]
        return d


#: Parameters every fleet node has besides use_sim_time.
COMMON_PARAMS = ParamSpec.of((CONTROL_PERIOD_PARAM,))  # control_period (fleet_core.timing.CONTROL_PERIOD)


#: Whether a node publishes its derived values (fleet_core.layouts.DERIVED_LEAVES; the scenario's publish_derived).
PUBLISH_DERIVED = ParamSpec.of((layouts.PUBLISH_DERIVED,))[0]


def communication_params() -> tuple[ParamSpec, ...]:
    """The communication policy (fleet_core.params.COMMUNICATION_PARAMS): one rule per kind of message."""
    from fleet_core.params import COMMUNICATION_PARAMS

    return ParamSpec.of(COMMUNICATION_PARAMS)


def declare(node: Node, specs: Iterable[ParamSpec]) -> dict[str, Any]:
    """Declare every spec on ``node`` and return the values (overrides applied).

    Raises:
        ConfigError: an override (parameter file, --ros-args -p) has the wrong
            type or lies outside the declared range; the message names it.
    """
    specs = list(specs)
    try:
        node.declare_parameters("", [(s.name, s.default, s.descriptor()) for s in specs])
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        raise ConfigError(f"{node.get_fully_qualified_name()}: invalid parameter: {exc}") from exc
    return {s.name: node.get_parameter(s.name).value for s in specs}


def build_config(node: Node, build: Callable[[dict[str, Any]], T], values: dict[str, Any]) -> T:
    """Rebuild the core configuration from parameters; wrap failures in ConfigError."""
    try:
        return build(values)
    except (ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"{node.get_fully_qualified_name()}: invalid parameters: {exc}") from exc
