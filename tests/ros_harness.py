"""Shared helpers for the tests that start real ROS 2 runs (``scripts/run.py``).

* :func:`claim_domain` -- every test runs on its own ROS_DOMAIN_ID, handed out
  here (never written in a test): ``claim_domain(request.node.nodeid)``, or the
  ``ros_domain`` fixture of conftest.py. A test that needs a second domain claims
  it with a second owner, ``f"{request.node.nodeid}#2"``. See :data:`TEST_DOMAINS`.
* :func:`run_cli` -- run the CLI to completion as a subprocess, with a deadline.
* :class:`LiveRun` -- a run started in the background (e.g. ``--rate 0.5`` and a
  large ``--steps`` so it stays alive while a test inspects it); leaving the
  ``with`` block always stops it and checks that no process is left behind.
* :class:`RosProbe` -- a node on a private ``rclpy.Context`` in one domain, with
  bounded polling of the ROS graph and bounded service calls (what ros2cli does).
* :func:`wait_until` -- poll a predicate with a deadline (the only way these
  tests wait: never a bare sleep as synchronisation).

Process hygiene: every subprocess is started with ``start_new_session=True``.
The run CLI puts each node process into its own process group and stops them
itself on SIGINT/SIGTERM; if the CLI does not stop in time, everything the
harness has seen below it (snapshots of ``/proc``) is SIGKILLed by pid --
only processes this harness started, identified by pid and start time.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, TypeVar

from fleet_bringup.domain_lock import DOMAIN_LOCK_DIR, MAX_DOMAIN, RUN_DOMAINS, try_lock  # pure Python

REPO_ROOT = Path(__file__).resolve().parents[1]
RUN_PY = REPO_ROOT / "scripts" / "run.py"
SCENARIOS = REPO_ROOT / "scenarios"
PAPER_SCENARIO = SCENARIOS / "paper_example.yaml"
CYCLIC_SCENARIO = SCENARIOS / "cyclic_example.yaml"

#: The tests' ROS_DOMAIN_IDs, in the order they are handed out: Fast DDS's valid 0..232 without 0 (ROS's
#: default), first those outside 120..199 (RUN_DOMAINS: where scripts/run.py picks a free one when --domain is
#: not given), then those: a domain handed out is locked machine-wide like a run's, so a run or another pytest
#: session on this machine never shares it either way.
TEST_DOMAINS = (*range(1, RUN_DOMAINS.start), *range(RUN_DOMAINS.stop, MAX_DOMAIN + 1), *RUN_DOMAINS)
#: Exit statuses of scripts/run.py.
EXIT_OK, EXIT_FAILURE, EXIT_BAD_INPUT = 0, 1, 2
EXIT_SIGINT, EXIT_SIGTERM = 128 + signal.SIGINT, 128 + signal.SIGTERM

#: Deadline for a run CLI to stop after SIGINT/SIGTERM: the supervisor lets the
#: recorder catch up (<= 10 s), then grants its children a 10 s grace period.
STOP_TIMEOUT_S = 60.0

T = TypeVar("T")

class DomainsExhausted(RuntimeError):
    """Every domain of a :class:`DomainPool` is handed out or held by another process."""


def _ranges(domains: Sequence[int]) -> str:
    """``1..119, 200..232`` for the domains 1, 2, ..., 119, 200, ..., 232 (in their order)."""
    runs: list[list[int]] = []
    for d in domains:
        if runs and d == runs[-1][1] + 1:
            runs[-1][1] = d
        else:
            runs.append([d, d])
    return ", ".join(f"{a}..{b}" if a != b else str(a) for a, b in runs)


class DomainPool:
    """Hands each owner (a test's node id) its own ROS_DOMAIN_ID from ``domains``, in their order: the same
    owner gets the same domain back, two owners never share one. With ``lock_dir``, each domain handed out is
    locked there (fleet_bringup.domain_lock, the lock scripts/run.py takes) until the process ends, and one
    another process holds is skipped."""

    def __init__(self, domains: Sequence[int], *, lock_dir: Path | None = None) -> None:
        bad = [d for d in domains if not 0 <= d <= MAX_DOMAIN]
        if bad or len(set(domains)) != len(domains) or not domains:
            raise ValueError(f"a domain pool holds distinct ROS_DOMAIN_IDs in 0..{MAX_DOMAIN}, got {list(domains)}")
        self.domains = tuple(domains)
        self.lock_dir = lock_dir
        self._owners: dict[str, int] = {}
        self._next = 0  # domains before it are handed out or were held by another process
        self._busy: list[int] = []
        self._locks: list[IO[str]] = []

    def claim(self, owner: str) -> int:
        """``owner``'s domain: the one it got before, else the next free one."""
        if owner in self._owners:
            return self._owners[owner]
        while self._next < len(self.domains):
            domain = self.domains[self._next]
            self._next += 1
            if self._lock(domain):
                self._owners[owner] = domain
                return domain
            self._busy.append(domain)
        busy = f", {len(self._busy)} held by other processes ({_ranges(self._busy)})" if self._busy else ""
        raise DomainsExhausted(f"{owner}: no ROS_DOMAIN_ID left in the tests' pool {_ranges(self.domains)}: "
                               f"{len(self._owners)} handed out in this session{busy}")

    def _lock(self, domain: int) -> bool:
        if self.lock_dir is None:
            return True
        lock = try_lock(domain, self.lock_dir)
        if lock is None:
            return False
        self._locks.append(lock)
        return True


_session_pool: DomainPool | None = None


def claim_domain(owner: str) -> int:
    """The ROS_DOMAIN_ID of the test ``owner`` (its node id) for this pytest session, from :data:`TEST_DOMAINS`."""
    global _session_pool
    if _session_pool is None:
        _session_pool = DomainPool(TEST_DOMAINS, lock_dir=DOMAIN_LOCK_DIR)
    return _session_pool.claim(owner)


def wait_until(predicate: Callable[[], T | None], timeout: float, *, interval: float = 0.05,
               what: str | Callable[[], str] = "condition") -> T:
    """Poll ``predicate`` until it returns something truthy (returned) or ``timeout`` s pass."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            text = what() if callable(what) else what
            raise AssertionError(f"timed out after {timeout:g} s waiting for {text}")
        time.sleep(interval)  # polling interval, not synchronisation


# --- processes -----------------------------------------------------------------------


@dataclass(frozen=True)
class ProcInfo:
    """One process as /proc shows it."""

    pid: int
    ppid: int
    pgid: int
    start: int  # start time in clock ticks since boot: (pid, start) identifies a process
    state: str
    args: tuple[str, ...]

    @property
    def cmdline(self) -> str:
        return " ".join(self.args)


def proc_info(pid: int) -> ProcInfo | None:
    """The process ``pid``, or None when it does not exist (any more)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    # the command name (field 2) may hold spaces and parentheses: split after the last ')'
    rest = stat[stat.rindex(")") + 2:].split()
    args = tuple(a.decode(errors="replace") for a in raw.split(b"\0") if a)
    return ProcInfo(pid=pid, ppid=int(rest[1]), pgid=int(rest[2]), start=int(rest[19]), state=rest[0], args=args)


def all_processes() -> list[ProcInfo]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            info = proc_info(int(entry))
            if info is not None:
                out.append(info)
    return out


def descendants(pid: int) -> list[ProcInfo]:
    """Every living process below ``pid`` (children, grandchildren, ...)."""
    procs = all_processes()
    by_parent: dict[int, list[ProcInfo]] = {}
    for p in procs:
        by_parent.setdefault(p.ppid, []).append(p)
    out: list[ProcInfo] = []
    todo = [pid]
    while todo:
        for child in by_parent.get(todo.pop(), []):
            out.append(child)
            todo.append(child.pid)
    return out


def alive(p: ProcInfo) -> bool:
    """Is this very process (same pid and start time) still there, not a zombie?"""
    now = proc_info(p.pid)
    return now is not None and now.start == p.start and now.state != "Z"


def processes_mentioning(text: str) -> list[ProcInfo]:
    """Living processes whose command line contains ``text`` (e.g. a run directory)."""
    me = os.getpid()
    return [p for p in all_processes() if p.pid != me and p.state != "Z" and text in p.cmdline]


def kill_processes(procs: Iterable[ProcInfo]) -> list[ProcInfo]:
    """SIGKILL each of ``procs`` still alive (checked by pid and start time); return those."""
    killed = []
    for p in procs:
        if alive(p):
            try:
                os.kill(p.pid, signal.SIGKILL)
                killed.append(p)
            except ProcessLookupError:
                pass
    return killed


def cli_env(domain: int | None) -> dict[str, str]:
    """The environment for a run CLI: this one, plus the test's domain on localhost only."""
    env = dict(os.environ)
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    if domain is not None:
        env["ROS_DOMAIN_ID"] = str(domain)
    return env


def cli_argv(scenario: Path | str | None, args: Sequence[str]) -> list[str]:
    return [sys.executable, str(RUN_PY), *([str(scenario)] if scenario is not None else []), *map(str, args)]


@dataclass
class CliResult:
    argv: list[str]
    returncode: int
    stdout: str
    stderr: str
    wall_s: float

    def describe(self) -> str:
        tail = "\n".join(self.stderr.splitlines()[-40:])
        return f"$ {' '.join(self.argv)}\nexit status {self.returncode} after {self.wall_s:.1f} s\nstderr (tail):\n{tail}"


def _stop_tree(proc: subprocess.Popen[Any], sig: int = signal.SIGTERM, timeout: float = STOP_TIMEOUT_S) -> None:
    """Stop a CLI and everything below it: ``sig`` first (the CLI stops its nodes), SIGKILL after."""
    seen = descendants(proc.pid)
    if proc.poll() is None:
        try:
            os.kill(proc.pid, sig)
        except ProcessLookupError:
            pass
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            seen += [p for p in descendants(proc.pid) if p not in seen]
            try:
                proc.wait(timeout=0.2)
            except subprocess.TimeoutExpired:
                pass
    if proc.poll() is None:
        seen += descendants(proc.pid)
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # the CLI's own session / group
        except ProcessLookupError:
            pass
    kill_processes(seen)
    proc.wait(timeout=30)


def run_cli(scenario: Path | str | None, args: Sequence[str], *, domain: int | None, timeout: float,
            cwd: Path | None = None) -> CliResult:
    """Run ``scripts/run.py scenario args...`` to its end; fail the test after ``timeout`` s."""
    argv = cli_argv(scenario, args)
    t0 = time.monotonic()
    proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=cli_env(domain), cwd=cwd or REPO_ROOT, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _stop_tree(proc)
        out, err = proc.communicate()
        result = CliResult(argv, proc.returncode, out.decode(errors="replace"), err.decode(errors="replace"),
                           time.monotonic() - t0)
        raise AssertionError(f"run CLI did not finish within {timeout:g} s\n{result.describe()}") from None
    finally:
        if proc.poll() is None:
            _stop_tree(proc, signal.SIGKILL)
    return CliResult(argv, proc.returncode, out.decode(errors="replace"), err.decode(errors="replace"),
                     time.monotonic() - t0)


class LiveRun:
    """A run CLI in the background; the ``with`` block guarantees it is stopped.

    ``run_dir`` must not exist (the CLI creates it); the CLI's stdout/stderr go
    to ``<run_dir>.stdout`` / ``<run_dir>.stderr`` next to it. On leaving the
    block a still-running CLI gets ``stop_signal`` (SIGINT, as Ctrl-C) and must
    exit within ``STOP_TIMEOUT_S``; then no process whose command line
    mentions the run directory may be left (else they are killed and the test
    fails).
    """

    def __init__(self, scenario: Path | str, run_dir: Path, *, domain: int, args: Sequence[str] = (),
                 stop_signal: int = signal.SIGINT) -> None:
        self.scenario = Path(scenario)
        self.run_dir = Path(run_dir).resolve()
        self.domain = domain
        self.argv = cli_argv(scenario, ["--run-dir", str(self.run_dir), "--domain", str(domain), *args])
        self.stop_signal = stop_signal
        self.stdout_path = self.run_dir.with_name(self.run_dir.name + ".stdout")
        self.stderr_path = self.run_dir.with_name(self.run_dir.name + ".stderr")
        self.proc: subprocess.Popen[bytes] | None = None
        self.returncode: int | None = None
        self.seen: list[ProcInfo] = []  # every process observed below the CLI

    # --- lifecycle ---

    def __enter__(self) -> LiveRun:
        self.run_dir.parent.mkdir(parents=True, exist_ok=True)
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err,
                                         env=cli_env(self.domain), cwd=self.run_dir.parent,
                                         start_new_session=True)
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        assert self.proc is not None
        try:
            if self.proc.poll() is None:
                self.snapshot()
                self.stop(self.stop_signal)
        finally:
            if self.proc.poll() is None:
                _stop_tree(self.proc, signal.SIGKILL)
            kill_processes(self.seen)
            left = processes_mentioning(str(self.run_dir))
            kill_processes(left)
            if left and exc_type is None:
                raise AssertionError("processes left behind by the run:\n"
                                     + "\n".join(f"  {p.pid}: {p.cmdline}" for p in left))

    # --- inspection ---

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stderr(self) -> str:
        try:
            return self.stderr_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def describe(self) -> str:
        tail = "\n".join(self.stderr().splitlines()[-40:])
        status = "running" if self.running() else f"exit status {self.proc.returncode if self.proc else None}"
        return f"$ {' '.join(self.argv)}\n{status}\nstderr (tail):\n{tail}"

    def snapshot(self) -> list[ProcInfo]:
        """The processes below the CLI now (remembered for the cleanup)."""
        now = descendants(self.pid) if self.running() else []
        self.seen += [p for p in now if p not in self.seen]
        return now

    def children(self) -> list[ProcInfo]:
        """The CLI's direct children (the node processes)."""
        return [p for p in self.snapshot() if p.ppid == self.pid]

    def node_process(self, *needles: str) -> ProcInfo:
        """The one child process whose command line contains every needle."""
        matches = [p for p in self.children() if all(n in p.cmdline for n in needles)]
        if len(matches) != 1:
            raise AssertionError(f"expected one child process matching {needles}, found "
                                 f"{[m.cmdline for m in matches]}\n{self.describe()}")
        return matches[0]

    def progress_step(self) -> int:
        """The last step the CLI's progress lines reported (-1 before the first)."""
        found = re.findall(r"\bstep\s+(\d+)\s*/\s*\d+", self.stderr())
        return int(found[-1]) if found else -1

    def wait_for_children(self, n: int, timeout: float = 60.0) -> list[ProcInfo]:
        def enough() -> list[ProcInfo]:
            if not self.running():
                raise AssertionError(f"the run ended before starting {n} node processes\n{self.describe()}")
            kids = self.children()
            return kids if len(kids) >= n else []
        return wait_until(enough, timeout, what=lambda: f"{n} node processes\n{self.describe()}")

    def wait_for_progress(self, step: int, timeout: float) -> int:
        """Poll the progress lines until they report ``step`` or more."""
        def reached() -> int:
            if not self.running():
                raise AssertionError(f"the run ended before step {step}\n{self.describe()}")
            self.snapshot()
            s = self.progress_step()
            return s if s >= step else 0
        return wait_until(reached, timeout, interval=0.1, what=lambda: f"step {step}\n{self.describe()}")

    # --- control ---

    def send_signal(self, sig: int) -> None:
        assert self.proc is not None
        self.snapshot()
        self.proc.send_signal(sig)

    def wait(self, timeout: float) -> int:
        """Wait for the CLI to exit by itself; its exit status."""
        assert self.proc is not None
        deadline = time.monotonic() + timeout
        while self.proc.poll() is None:
            if time.monotonic() >= deadline:
                raise AssertionError(f"the run CLI did not exit within {timeout:g} s\n{self.describe()}")
            self.snapshot()
            try:
                self.proc.wait(timeout=0.2)
            except subprocess.TimeoutExpired:
                pass
        self.returncode = self.proc.returncode
        return self.returncode

    def stop(self, sig: int = signal.SIGINT, timeout: float = STOP_TIMEOUT_S) -> int:
        """Interrupt the run (as Ctrl-C does for SIGINT) and wait for the CLI's exit status."""
        if self.running():
            self.send_signal(sig)
        return self.wait(timeout)


# --- rclpy --------------------------------------------------------------------------


@contextmanager
def _discovery_env(domain: int) -> Iterator[None]:
    """ROS_DOMAIN_ID / localhost-only discovery in os.environ while a context initialises."""
    keys = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS")
    saved = {k: os.environ.get(k) for k in keys}
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    os.environ.pop("ROS_STATIC_PEERS", None)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class RosProbe:
    """A plain node on its own rclpy context in ``domain``, for looking at a live run.

    Use as a context manager; it spins only when asked (:meth:`spin_for`, the
    ``wait_*`` helpers, :meth:`call`), every wait bounded.
    """

    def __init__(self, domain: int, *, name: str = "test_probe", args: Sequence[str] | None = None,
                 parameter_services: bool = False) -> None:
        self.domain = domain
        self.name = name
        self.args = list(args) if args is not None else None
        self.parameter_services = parameter_services
        self.context: Any = None
        self.node: Any = None
        self.executor: Any = None
        self._extra_nodes: list[Any] = []

    def __enter__(self) -> RosProbe:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        self.context = Context()
        with _discovery_env(self.domain):
            rclpy.init(args=self.args, context=self.context, domain_id=self.domain,
                       signal_handler_options=SignalHandlerOptions.NO)
        try:
            self.node = rclpy.create_node(self.name, context=self.context, enable_rosout=False,
                                          start_parameter_services=self.parameter_services)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        import rclpy

        try:
            for n in [*self._extra_nodes, self.node]:
                if n is not None:
                    if self.executor is not None:
                        self.executor.remove_node(n)
                    n.destroy_node()
            if self.executor is not None:
                self.executor.shutdown(timeout_sec=5.0)
        finally:
            rclpy.try_shutdown(context=self.context)  # type: ignore[attr-defined]

    def create_node(self, name: str, **kwargs: Any) -> Any:
        """Another node on the probe's context (destroyed on exit)."""
        import rclpy

        n = rclpy.create_node(name, context=self.context, **kwargs)
        self._extra_nodes.append(n)
        return n

    # --- spinning ---

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def spin_until(self, predicate: Callable[[], T | None], timeout: float, *, what: str | Callable[[], str] = "condition",
                   interval: float = 0.05) -> T:
        """Spin the probe while polling ``predicate`` (callbacks run between polls)."""
        def poll() -> T | None:
            self.executor.spin_once(timeout_sec=interval)
            return predicate()
        return wait_until(poll, timeout, interval=0.0, what=what)

    # --- graph ---

    def nodes(self) -> set[str]:
        """Fully qualified names of the nodes in the graph (the probe's own excluded)."""
        own = {self.node.get_fully_qualified_name(), *(n.get_fully_qualified_name() for n in self._extra_nodes)}
        return {fqn(ns, name) for name, ns in self.node.get_node_names_and_namespaces()} - own

    def endpoints(self, kind: str, node_fqn: str) -> dict[str, list[str]] | None:
        """Topic -> types that ``node_fqn`` subscribes to (``kind='sub'``) or publishes
        (``'pub'``), or None while the node is not discovered."""
        from rclpy.node import NodeNameNonExistentError

        ns, _, name = node_fqn.rpartition("/")
        get = (self.node.get_subscriber_names_and_types_by_node if kind == "sub"
               else self.node.get_publisher_names_and_types_by_node)
        try:
            return {t: list(types) for t, types in get(name, ns or "/")}
        except NodeNameNonExistentError:
            return None

    def wait_for_nodes(self, fqns: Iterable[str], timeout: float) -> set[str]:
        want = set(fqns)
        return self.spin_until(lambda: self.nodes() if want <= self.nodes() else None, timeout,
                               what=lambda: f"nodes {sorted(want - self.nodes())} to appear in domain {self.domain}")

    def wait_for_endpoints(self, kind: str, node_fqn: str, topics: Iterable[str], timeout: float) -> dict[str, list[str]]:
        """Poll until ``node_fqn`` shows at least ``topics`` (discovery is gradual); all it shows."""
        want = set(topics)

        def ready() -> dict[str, list[str]] | None:
            got = self.endpoints(kind, node_fqn)
            return got if got is not None and want <= set(got) else None

        return self.spin_until(ready, timeout, what=lambda: (
            f"{node_fqn} to show {kind} endpoints {sorted(want)}; has {sorted(self.endpoints(kind, node_fqn) or [])}"))

    def wait_for_exact_endpoints(self, kind: str, node_fqn: str, topics: Iterable[str], timeout: float, *,
                                 ignore: Iterable[str] = ()) -> dict[str, list[str]]:
        """Poll until ``node_fqn`` shows exactly ``topics`` (besides ``ignore``): an endpoint a node destroyed
        after creating it (the on-board chain's replaced subscriptions) leaves the remote graph with a delay."""
        want, skip = set(topics), set(ignore)

        def ready() -> dict[str, list[str]] | None:
            got = self.endpoints(kind, node_fqn)
            return got if got is not None and set(got) - skip == want else None

        return self.spin_until(ready, timeout, what=lambda: (
            f"{node_fqn} to show exactly the {kind} endpoints {sorted(want)}; "
            f"has {sorted(set(self.endpoints(kind, node_fqn) or []) - skip)}"))

    def topics(self) -> dict[str, list[str]]:
        return {t: list(types) for t, types in self.node.get_topic_names_and_types()}

    # --- services ---

    def call(self, srv_type: Any, service: str, request: Any, timeout: float = 30.0) -> Any:
        """Call ``service`` once it is available, as ``ros2 service call`` / ``ros2 param`` do."""
        client = self.node.create_client(srv_type, service)
        try:
            self.spin_until(client.service_is_ready, timeout, what=f"service {service}")
            future = client.call_async(request)
            self.spin_until(future.done, timeout, what=f"a response from {service}")
            return future.result()
        finally:
            self.node.destroy_client(client)

    # --- topics ---

    def latest_step(self, topic: str, period_ns: int) -> Callable[[], int]:
        """Subscribe to a Clock topic (``/lockstep/tick``, ``/lockstep/recorded``); a getter
        of the largest step k (clock = k T) received so far, -1 before the first."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        last = [-1]

        def on_msg(msg: Any) -> None:
            ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
            last[0] = max(last[0], round(ns / period_ns))

        qos = QoSProfile(  # type: ignore[no-untyped-call]
            reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
            history=HistoryPolicy.KEEP_LAST, depth=10)
        self.node.create_subscription(Clock, topic, on_msg, qos)
        return lambda: last[0]


def fqn(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


# --- the run's expected interface ------------------------------------------------------


def topology_of_scenario(scenario: Any, *, visualization: bool = False) -> Any:
    """The fleet_ros Topology a run of ``scenario`` has (followers, in-neighbours, b_i > 0)."""
    from fleet_ros.topics import topology_of

    g = scenario.graph
    names = [f.name for f in scenario.followers]
    neighbours = [[names[k] for k, _ in g.in_neighbours(i)] for i in range(g.N)]
    return topology_of(names, neighbours, [bool(b > 0) for b in g.b], cyclic=not g.is_acyclic,
                       visualization=visualization, derived=scenario.publish_derived)


def expected_node_fqns(scenario: Any, *, record: bool = True, monitor: bool = True) -> set[str]:
    """Every node of a run of ``scenario`` except the supervisor's /lockstep (graph monitor: on by default)."""
    out = {"/leader/leader"}
    for f in scenario.followers:
        out |= {f"/{f.name}/vessel_sim", f"/{f.name}/quantizer", f"/{f.name}/controller"}
    if record:
        out.add("/recorder")
    if monitor:
        out.add("/monitor")
    return out


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested ROS parameter-file mappings as dotted names (``gains: {C1: ..}`` -> ``gains.C1``)."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def record_paper_run(run_dir: Path, domain: int, steps: int, *extra: str,
                     timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    """Record ``steps`` steps of the paper example with scripts/run.py (all nodes in one
    process) into ``run_dir``; fails the test unless it exits 0 within ``timeout``."""
    import importlib.util

    import pytest

    if importlib.util.find_spec("rclpy") is None:
        pytest.skip("rclpy not importable: run scripts/bootstrap.sh and source scripts/env.sh")
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run(
        [sys.executable, str(RUN_PY), str(PAPER_SCENARIO), "--steps", str(steps), "--domain", str(domain),
         "--group", "all", "--run-dir", str(run_dir), "--quiet", *extra],
        capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO_ROOT)
    assert proc.returncode == 0, f"run.py failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc


# --- checks shared by the free-running tests -----------------------------------------------


def assert_free_run_tracks(rep: Any, *, settle_s: float = 4.0, min_samples: int = 100, margin: float = 1.5) -> None:
    """Every follower of a free-running check report (fleet_analysis.check.analyse_free_run) tracks.

    After ``settle_s`` each follower has at least ``min_samples`` plant samples and a tracking error below
    ``margin`` times the lockstep (in-process) run's largest error after ``settle_s``.
    """
    for ns, (t, err) in rep.series.free.items():
        late = err[t >= settle_s]
        assert len(late) >= min_samples, f"{ns}: {len(late)} samples after {settle_s:g} s"
        lock_t, lock_err = rep.series.lockstep_t, rep.series.lockstep_err[:, rep.run.names.index(ns)]
        bound = margin * float(lock_err[lock_t >= settle_s].max())
        assert late.max() < bound, (f"{ns}: max error after {settle_s:g} s {late.max():.4f} m, "
                                    f"bound {bound:.4f} m")
