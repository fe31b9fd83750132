"""What every fleet node shares: declared parameters, spinning, the Jazzy main().

Parameters are declared from a table of :class:`ParamSpec` (name, default,
description, range, read-only), so ``ros2 param describe`` documents each one
and ranges are enforced by rclpy. Cross-parameter checks (array lengths, a
positive definite M) run once after declaration by rebuilding the node's core
configuration; a failure raises :class:`ConfigError`, which ``main`` turns
into a clear message and exit status 2 before the node joins the run.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from fleet_core.errors import FleetError

from .registry import PARENT_DEATH_SIGNAL_ENV, PARENT_PID_ENV

EXIT_CONFIG_ERROR = 2
#: A future nobody completes: bounds spin_until_future_complete by its timeout.
_NEVER = Future()


class ConfigError(FleetError, ValueError):
    """A node's parameters are inconsistent; the message names the parameter."""


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter.

    ``low``/``high`` become a FloatingPointRange or IntegerRange (inclusive);
    ``read_only`` parameters fix the physics of a run and cannot change once
    the node is up (``ros2 param set`` is refused with a reason).
    """

    name: str
    default: Any
    description: str
    low: float | int | None = None
    high: float | int | None = None
    read_only: bool = True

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




def make_executor() -> Any:
    """The executor the fleet spins on.

    rclpy's EventsExecutor dispatches a cross-process message in about a
    third of the SingleThreadedExecutor's time; its ``spin()`` hangs in
    rclpy 7.1.6, so :func:`spin` drives it with ``spin_once``.
    FLEET_EXECUTOR=single selects the SingleThreadedExecutor.
    """
    if os.environ.get("FLEET_EXECUTOR", "events") == "single":
        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor

    return EventsExecutor()


def spin_for(executor: Any, timeout_sec: float) -> None:
    """Process events for up to ``timeout_sec``.

    With the EventsExecutor this stays inside its C++ event loop for the
    whole slice (a future that never completes bounds it), instead of
    returning to Python after every single message as ``spin_once`` does.
    """
    if hasattr(executor, "spin_until_future_complete") and not isinstance(executor, SingleThreadedExecutor):
        executor.spin_until_future_complete(_NEVER, timeout_sec=timeout_sec)
    else:
        executor.spin_once(timeout_sec=timeout_sec)


def spin(nodes: Sequence[Node], executor: Any = None, should_stop: Callable[[], bool] = lambda: False) -> None:
    """Spin ``nodes`` until shutdown or ``should_stop()`` (checked every 0.1 s)."""
    executor = executor or make_executor()
    for n in nodes:
        executor.add_node(n)
    try:
        while rclpy.ok() and not should_stop():
            spin_for(executor, 0.1)
    finally:
        for n in nodes:
            executor.remove_node(n)
        if hasattr(executor, "shutdown"):
            executor.shutdown()


def die_with_parent(stop: list[int]) -> None:
    """Ask Linux (prctl PR_SET_PDEATHSIG) for the signal in $FLEET_PARENT_DEATH_SIGNAL when the
    parent dies, even by SIGKILL; done here, in the child itself, so that the parent, which has
    DDS threads, needs no ``preexec_fn`` between fork and exec. A parent already gone puts the
    signal into ``stop`` at once. No-op without the variable or off Linux.
    """
    name = os.environ.get(PARENT_DEATH_SIGNAL_ENV)
    if not name:
        return
    sig = signal.Signals[name if name.startswith("SIG") else f"SIG{name}"]
    try:
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(sig), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the supervisor's own cleanup still applies
        return
    parent = os.environ.get(PARENT_PID_ENV, "")
    if parent.isdigit() and os.getppid() != int(parent):
        stop.append(int(sig))


@contextlib.contextmanager
def ros_session(args: list[str] | None) -> Iterator[list[int]]:
    """rclpy initialised with the Jazzy shutdown pattern; yields the list of signals received.

    SIGINT and SIGTERM only append to that list, which the caller's spin loop
    checks between callbacks: rclpy's own handler raises KeyboardInterrupt
    wherever the interpreter happens to be, which could cut a bag write in half.
    On exit rclpy is shut down and the previous handlers are back.
    """
    stop: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        stop.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    die_with_parent(stop)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        yield stop
    finally:
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run_nodes(factories: Sequence[Callable[[], Node]], args: list[str] | None = None) -> int:
    """main() of a process hosting one or more nodes (see :func:`ros_session`)."""
    nodes: list[Node] = []
    status = 0
    with ros_session(args) as stop:
        try:
            for factory in factories:
                nodes.append(factory())
            spin(nodes, should_stop=lambda: bool(stop) or any(getattr(n, "finished", False) for n in nodes))
            status = max((int(getattr(n, "exit_status", 0)) for n in nodes), default=0)
        except ConfigError as exc:
            print(f"error: {exc}", file=sys.stderr)
            status = EXIT_CONFIG_ERROR
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            for n in nodes:
                closer = getattr(n, "close", None)
                if closer is not None:
                    closer()
                n.destroy_node()
    return status


def profiled(run: Callable[[], int]) -> int:
    """Run under cProfile when FLEET_PROFILE names a directory (stats per process there)."""
    out = os.environ.get("FLEET_PROFILE")
    if not out:
        return run()
    import cProfile

    prof = cProfile.Profile()
    try:
        return int(prof.runcall(run))
    finally:
        prof.dump_stats(os.path.join(out, f"{os.getpid()}.prof"))


def main_for(factory: Callable[[], Node]) -> Callable[[list[str] | None], None]:
    """A console-script entry point running one node."""

    def main(args: list[str] | None = None) -> None:
        sys.exit(profiled(lambda: run_nodes([factory], args)))

    return main
