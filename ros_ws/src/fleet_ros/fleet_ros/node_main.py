"""How a process that hosts fleet nodes runs: the executor, spinning, the Jazzy shutdown pattern, main().

A node process initialises rclpy with its own SIGINT/SIGTERM handlers
(:func:`ros_session`), asks the kernel for a signal when its parent dies
(:func:`die_with_parent`), spins its nodes on the fleet's executor until a
signal or a node finishes (:func:`run_nodes`) and exits with the nodes'
status; a :class:`fleet_ros.node_params.ConfigError` becomes a clear message
and exit status 2 before the node joins the run. On the way out it closes its
part (fleet_ros.recording) before it tears down DDS, and that teardown is
bounded (:data:`TEARDOWN_LIMIT_S`); a slow stop writes the stacks into the log.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.utilities import ok, try_shutdown

from .node_params import ConfigError
from .registry import PARENT_DEATH_SIGNAL_ENV, PARENT_PID_ENV
from .recording import close_part, open_part
from .spare import Spare, is_spare, with_arguments

EXIT_CONFIG_ERROR = 2
#: A process still stopping this long [s] after SIGINT/SIGTERM writes every thread's Python stack into its log
#: (stderr), and again each period after: a slow stop says where it is.
STOP_REPORT_S = 4.0
#: Once its part is closed, what is left of a process's stop (destroying its nodes' DDS entities, the participant:
#: Fast DDS may wait there on a saturated or lossy link) gets this long [s]; then it writes its stacks and exits
#: (status 1) with nothing lost, well inside the grace period before fleet_bringup.processes kills it (10 s).
TEARDOWN_LIMIT_S = 4.0
#: A future nobody completes: bounds spin_until_future_complete by its timeout.
_NEVER = Future()


def make_executor() -> Any:
    """The executor the fleet spins on.

    rclpy's EventsExecutor dispatches a cross-process message in about a
    third of the SingleThreadedExecutor's time; its ``spin()`` hangs in
    rclpy 7.1.6, so :func:`spin` drives it with ``spin_once``.
    FLEET_EXECUTOR=single selects the SingleThreadedExecutor.
    """
    if os.environ.get("FLEET_EXECUTOR", "events") == "single":
        return SingleThreadedExecutor()
    from rclpy.experimental.events_executor import EventsExecutor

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
        while ok() and not should_stop():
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
    stop_at: list[float] = []

    def on_signal(signum: int, _frame: object) -> None:
        if not stop:
            stop_at.append(time.monotonic())
            faulthandler.dump_traceback_later(STOP_REPORT_S, repeat=True)
        stop.append(signum)

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    die_with_parent(stop)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        yield stop
    finally:
        try_shutdown()
        faulthandler.cancel_dump_traceback_later()
        if stop_at and (took := time.monotonic() - stop_at[0]) > 1.0:
            print(f"stopping took {took:.3f} s", file=sys.stderr, flush=True)
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run_nodes(factories: Sequence[Callable[[], Node]], args: list[str] | None = None,
              setup: Callable[[list[Node]], Any] | None = None) -> int:
    """main() of a process hosting one or more nodes (see :func:`ros_session`); ``setup(nodes)`` runs once
    they all exist, before they spin (fleet_runtime.container links the on-board chains there)."""
    nodes: list[Node] = []
    status = 0
    with ros_session(args) as stop:
        spare = Spare(args) if is_spare() else None
        try:
            if spare is not None:  # run.py --respawn: a process started ahead, waiting to become its node
                extra = spare.wait(stop)
                if extra is None:
                    return 0  # dismissed
                factories = [with_arguments(f, extra) for f in factories]
            open_part()  # run.py --recording parts: this process records what it publishes
            for factory in factories:
                nodes.append(factory())
            if spare is not None:
                spare.close()  # only now: the last node of a context takes its DDS participant with it
            if setup is not None:
                setup(nodes)
            spin(nodes, should_stop=lambda: bool(stop) or any(getattr(n, "finished", False) for n in nodes))
            status = max((int(getattr(n, "exit_status", 0)) for n in nodes), default=0)
        except ConfigError as exc:
            print(f"error: {exc}", file=sys.stderr)
            status = EXIT_CONFIG_ERROR
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            if spare is not None:
                spare.close()
            for n in nodes:
                closer = getattr(n, "close", None)
                if closer is not None:
                    closer()
            # the part is complete before DDS is torn down (a process killed while destroying its writers has
            # recorded every message all the same), and the teardown after it is bounded
            close_part()
            faulthandler.dump_traceback_later(TEARDOWN_LIMIT_S, exit=True)
            for n in nodes:
                n.destroy_node()
    return status


def profiled(run: Callable[[], int]) -> int:
    """Run under cProfile (CPU time of the main thread) when FLEET_PROFILE names a directory (stats per
    process there); with
    FLEET_PROFILE_ONLY (comma-separated node names, e.g. /vessel_1/controller) only the processes
    hosting one of them (benchmarks/bench_free.py --profile: the profiler's cost on one process only)."""
    out = os.environ.get("FLEET_PROFILE")
    only = [n for n in os.environ.get("FLEET_PROFILE_ONLY", "").split(",") if n]
    if not out or (only and not any(n in arg for n in only for arg in sys.argv)):
        return run()
    import cProfile
    import time

    prof = cProfile.Profile(time.thread_time)  # CPU of the Python thread, not wall time (idle spins count 0)
    try:
        return int(prof.runcall(run))
    finally:
        prof.dump_stats(os.path.join(out, f"{os.getpid()}.prof"))


class Main(Protocol):
    """A console script's entry point: ``main()`` or ``main(args)``."""

    def __call__(self, args: list[str] | None = None) -> None: ...


def main_for(factory: Callable[[], Node]) -> Main:
    """A console-script entry point running one node."""

    def main(args: list[str] | None = None) -> None:
        sys.exit(profiled(lambda: run_nodes([factory], args)))

    return main
