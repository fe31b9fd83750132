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
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node

from fleet_core.errors import FleetError
from fleet_core.params import ParamDecl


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
COMMON_PARAMS = (
    ParamSpec("control_period", 0.01, "control period T [s]; stamps are k*T", 1e-6, 3600.0),
)


#: Whether a node publishes its derived values (fleet_core.layouts.DERIVED_LEAVES; the scenario's publish_derived).
PUBLISH_DERIVED = ParamSpec(
    "publish_derived", True, "publish the values nothing in the fleet reads (controller: e1, e2, thetahat; plant: "
    "v); false saves their messages, and check and report derive them from the recorded inputs")


def communication_params() -> tuple[ParamSpec, ...]:
    """The communication policy (fleet_core.params.communication_parameters): one rule per kind of message."""
    from fleet_core.communication import KINDS, MAX_INTERVAL, OWN_Q_MODES, RELIABILITIES, SEND_MODES

    out = [ParamSpec("communication.preset", "paper", "name of the preset the policy started from (for the logs)"),
           ParamSpec("communication.reliability", "reliable",
                     f"free mode: DDS reliability of the event-triggered topics: {' or '.join(RELIABILITIES)}"),
           ParamSpec("communication.own_q", "held",
                     f"what a controller holds of its own q: {' or '.join(OWN_Q_MODES)} (current: on board, the q "
                     "rules govern only what the out-neighbours hold)")]
    for kind in KINDS:
        every = kind in ("alpha", "alpha_dot", "p0", "p0_dot")
        out += [
            ParamSpec(f"communication.{kind}.send", "every_tick" if every else "on_change",
                      f"{kind}: when it goes out: {', '.join(SEND_MODES)} (fleet_core.communication)"),
            ParamSpec(f"communication.{kind}.threshold", [0.0, 0.0, 0.0],
                      f"{kind}, on_delta: absolute threshold per component"),
            ParamSpec(f"communication.{kind}.relative", 0.0, f"{kind}, on_delta: threshold relative to the value sent",
                      0.0, 10.0),
            ParamSpec(f"communication.{kind}.heartbeat", 0.0 if every else 1.0,
                      f"{kind}: seconds without a message after which the value goes out anyway (0: none)",
                      0.0, MAX_INTERVAL),
            ParamSpec(f"communication.{kind}.min_interval", 0.0, f"{kind}: least seconds between two messages",
                      0.0, MAX_INTERVAL),
        ]
    return tuple(out)


def sinusoid_params(prefix: str, unit: str) -> tuple[ParamSpec, ...]:
    """The parallel per-term arrays of a sum-of-sinusoids signal (fleet_core.params)."""
    return (
        ParamSpec(f"{prefix}.component", [0], "sinusoid, per term: component 0 (x), 1 (y) or 2 (psi)"),
        ParamSpec(f"{prefix}.amplitude", [0.0], f"sinusoid, per term: amplitude [{unit}]"),
        ParamSpec(f"{prefix}.frequency", [0.0], "sinusoid, per term: angular frequency [rad/s]"),
        ParamSpec(f"{prefix}.phase", [0.0], "sinusoid, per term: phase [rad]"),
        ParamSpec(f"{prefix}.function", ["sin"], "sinusoid, per term: sin or cos"),
    )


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


def build_config(node: Node, build: Callable[[dict[str, Any]], Any], values: dict[str, Any]) -> Any:
    """Rebuild the core configuration from parameters; wrap failures in ConfigError."""
    try:
        return build(values)
    except (ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"{node.get_fully_qualified_name()}: invalid parameters: {exc}") from exc
