"""Replay: a fresh controller fed a bag's recorded inputs reproduces the recorded outputs bit for bit.

Issue 4, items 3 and 4. Each test records or takes a bag (a run of
``scripts/run.py`` made here, or the committed fixture
``tests/fixtures/paper_example_3s``), starts ONE fresh controller process on a
new ROS domain, plays only that controller's input topics with
``scripts/play.py`` (lockstep flow control on the controller's ``thetahat``),
collects every output the controller publishes (a subscriber in this
process) and compares the decoded float values and stamps with the recorded
ones using ``==`` (not the CDR bytes: padding bytes differ).

Isolation: every test (and the recording) has its own ROS_DOMAIN_ID (the
``ros_domain`` fixture, ros_harness.claim_domain: locked machine-wide like a
run's, so a concurrent run of this file takes other domains instead of
talking to this one's nodes); discovery is LOCALHOST; each process runs in
its own process group and is killed by its pgid in a ``finally``; every wait
is bounded (deadlines, ``timeout=``); nothing sleeps to synchronise.
"""

from __future__ import annotations

import importlib
import importlib.util
import operator
import os
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
import yaml

rclpy = pytest.importorskip("rclpy", reason="rclpy not importable: run scripts/bootstrap.sh and source scripts/env.sh")

from fleet_bag import open_bag  # noqa: E402
from ros_harness import claim_domain  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = REPO / "scripts"
SCENARIO = REPO / "scenarios" / "paper_example.yaml"
FIXTURE = REPO / "tests" / "fixtures" / "paper_example_3s"
RECORD_STEPS = 250
REGENERATE = "python tools/make_fixture.py"

WAIT_S = 120.0  # bound of every wait for a process or for messages
QUIET_S = 2.0  # window in which a message that should not come would have arrived

VECTOR3 = ("geometry_msgs/msg/Vector3Stamped", ("vector.x", "vector.y", "vector.z"))
TWIST = ("geometry_msgs/msg/TwistStamped", tuple(f"twist.{a}.{c}" for a in ("linear", "angular") for c in "xyz"))
ACCEL = ("geometry_msgs/msg/AccelStamped", tuple(f"accel.{a}.{c}" for a in ("linear", "angular") for c in "xyz"))
WRENCH = ("geometry_msgs/msg/WrenchStamped", tuple(f"wrench.{a}.{c}" for a in ("force", "torque") for c in "xyz"))

#: thetahat, thetahat_dot, kappa: a JointState, the values in position (names in name)
NAMED = ("sensor_msgs/msg/JointState", ("position[0]", "position[1]", "position[2]"))

#: Every output of a controller (acyclic graph), with its type and float fields.
OUTPUTS = {"alpha": TWIST, "alpha_dot": ACCEL, "tau": WRENCH, "e1": VECTOR3, "e2": VECTOR3, "thetahat": NAMED}


def field_getter(path: str) -> Callable[[Any], Any]:
    """Getter of a leaf path, ``position[1]`` for an element of a sequence field."""
    base, _, index = path.partition("[")
    get = operator.attrgetter(base)
    return (lambda msg: get(msg)[int(index[:-1])]) if index else get

#: What each follower's controller subscribes to in the paper example (B = diag(1, 0, 1), a_21 = 1).
INPUTS = {
    "vessel_1": ["/vessel_1/q_eta", "/vessel_1/q_vbar", "/leader/p0", "/leader/p0_dot"],
    "vessel_2": ["/vessel_2/q_eta", "/vessel_2/q_vbar",
                 "/vessel_1/q_eta", "/vessel_1/q_vbar", "/vessel_1/alpha", "/vessel_1/alpha_dot"],
    "vessel_3": ["/vessel_3/q_eta", "/vessel_3/q_vbar", "/leader/p0", "/leader/p0_dot"],
}

Row = tuple[Any, ...]  # (stamp_ns, float fields ...)


# ------------------------------------------------------------------------------ processes
def ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update({"ROS_DOMAIN_ID": str(domain), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                "PYTHONUNBUFFERED": "1"})
    env.pop("ROS_LOCALHOST_ONLY", None)
    env.pop("ROS_STATIC_PEERS", None)
    return env


class Processes:
    """Child processes, each in its own process group (session), stopped by pgid."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: list[tuple[str, subprocess.Popen[bytes], Path]] = []

    def start(self, name: str, argv: Sequence[str], env: dict[str, str]) -> subprocess.Popen[bytes]:
        log = self.log_dir / f"{name}.log"
        with open(log, "wb") as f:
            proc = subprocess.Popen(list(argv), stdout=f, stderr=subprocess.STDOUT, env=env, cwd=REPO,
                                    start_new_session=True)
        self.procs.append((name, proc, log))
        return proc

    def log(self, name: str) -> str:
        for n, _p, log in self.procs:
            if n == name:
                return log.read_text(encoding="utf-8", errors="replace")
        return ""

    def check_alive(self, *names: str) -> None:
        """Fail with the log if one of ``names`` has exited."""
        for n, p, _log in self.procs:
            if n in names and p.poll() is not None:
                pytest.fail(f"{n} exited with status {p.returncode} too early:\n{self.log(n)}")

    def stop_all(self) -> None:
        for _n, p, _log in self.procs:
            if p.poll() is None:
                _killpg(p.pid, signal.SIGINT)
        for _n, p, _log in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
            _killpg(p.pid, signal.SIGKILL)  # whatever is left of the group
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass


def _killpg(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass


def run_bounded(argv: Sequence[str], env: dict[str, str], timeout: float = WAIT_S) -> subprocess.CompletedProcess[str]:
    """Run a child in its own process group to completion (killed by pgid on timeout)."""
    proc = subprocess.Popen(list(argv), stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=REPO,
                            start_new_session=True, text=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate(timeout=10)
        pytest.fail(f"{argv} did not finish within {timeout:g} s:\n{out}\n{err}")
    finally:
        _killpg(proc.pid, signal.SIGKILL)
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


def play_argv(bag: Path, *args: str) -> list[str]:
    return [sys.executable, str(SCRIPTS / "play.py"), str(bag), *args]


def controller_argv(namespace: str, params_file: Path) -> list[str]:
    return [sys.executable, "-m", "vessel_controller.node", "--ros-args", "-r", f"__ns:={namespace}",
            "-r", "__node:=controller", "--params-file", str(params_file)]


# ------------------------------------------------------------------------------ collecting
def _get_class(msgtype: str) -> Any:
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class Collector:
    """A subscriber node in this process, in its own rclpy context on ``domain``."""

    def __init__(self, domain: int, topics: dict[str, tuple[str, Sequence[str]]], *, best_effort: Sequence[str] = ()):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("replay_collector", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.rows: dict[str, list[Row]] = {t: [] for t in topics}
        # keep_last with a depth far above any message count here: nothing is dropped, and
        # no KEEP_ALL resource limit (max_samples) applies
        reliable = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                              history=HistoryPolicy.KEEP_LAST, depth=100_000)
        besteffort = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
                                history=HistoryPolicy.KEEP_LAST, depth=100_000)
        self.subs = []
        for topic, (msgtype, fields) in topics.items():
            getters = [field_getter(f) for f in fields]
            rows = self.rows[topic]

            def callback(msg: Any, rows: list[Row] = rows, getters: Sequence[Callable[[Any], Any]] = getters) -> None:
                t = msg.header.stamp if hasattr(msg, "header") else msg.clock
                rows.append((t.sec * 1_000_000_000 + t.nanosec, *(float(g(msg)) for g in getters)))

            self.subs.append(self.node.create_subscription(
                _get_class(msgtype), topic, callback, besteffort if topic in best_effort else reliable))

    def spin_until(self, done: Callable[[], bool], what: str, procs: Processes, watch: Sequence[str],
                   timeout: float = WAIT_S) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                counts = {t: len(r) for t, r in self.rows.items()}
                logs = "\n".join(f"--- {n}:\n{procs.log(n)[-3000:]}" for n in watch)
                pytest.fail(f"timed out after {timeout:g} s waiting for {what}; received {counts}\n{logs}")
            self.executor.spin_once(timeout_sec=0.05)
            procs.check_alive(*(n for n in watch if n != "player"))

    def spin_quiet(self, seconds: float = QUIET_S) -> None:
        """Spin for ``seconds`` (a deadline, not a count of spins): what arrives in that window arrives."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def call(self, service: str, timeout: float = 30.0) -> Any:
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, service)
        try:
            deadline = time.monotonic() + timeout
            while not client.service_is_ready():
                assert time.monotonic() < deadline, f"service {service} did not appear within {timeout:g} s"
                self.executor.spin_once(timeout_sec=0.05)
            future = client.call_async(Trigger.Request())
            while not future.done():
                assert time.monotonic() < deadline, f"no answer from {service} within {timeout:g} s"
                self.executor.spin_once(timeout_sec=0.05)
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


def recorded_rows(bag_path: Path, topic: str, fields: Sequence[str]) -> list[Row]:
    bases = sorted({f.partition("[")[0] for f in fields})
    arrays = open_bag(bag_path).read_arrays(topic, ["stamp_ns", *bases])
    cols = [arrays["stamp_ns"].tolist()]
    for f in fields:
        base, _, index = f.partition("[")
        cols.append(arrays[base][:, int(index[:-1])].tolist() if index else arrays[base].tolist())
    return [tuple(r) for r in zip(*cols)]


def as_bits(rows: list[Row]) -> list[Row]:
    """Rows with each float replaced by its float64 bit pattern (so -0.0 != 0.0)."""
    return [(r[0], *struct.unpack(f"<{len(r) - 1}Q", struct.pack(f"<{len(r) - 1}d", *r[1:]))) for r in rows]


def first_difference(got: list[Row], want: list[Row]) -> str:
    for i, (g, w, gb, wb) in enumerate(zip(got, want, as_bits(got), as_bits(want))):
        if gb != wb:
            return f"message {i}: replayed {g} != recorded {w}"
    return f"replayed {len(got)} messages, recorded {len(want)}"


def fixture_hint(source: str) -> str:
    if source != "fixture":
        return "the bag was recorded by this test from the current code: a replay/determinism bug"
    make_fixture = _load_make_fixture()
    recorded = yaml.safe_load((FIXTURE / "fixture.yaml").read_text(encoding="utf-8"))
    now = make_fixture.source_hash()
    if recorded.get("source_sha256") != now:
        return (f"the controller code changed since the fixture was made (source hash {now[:12]} != "
                f"{str(recorded.get('source_sha256'))[:12]} in {FIXTURE / 'fixture.yaml'}): "
                f"regenerate it with `{REGENERATE}` (after scripts/bootstrap.sh) and commit it")
    return (f"the fixture was made from this very code (same source hash), so this is a replay bug; if the "
            f"installed copy is stale run scripts/bootstrap.sh, else regenerate with `{REGENERATE}`")


def _load_make_fixture() -> Any:
    spec = importlib.util.spec_from_file_location("make_fixture", REPO / "tools" / "make_fixture.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def assert_replay_equal(collector: Collector, bag: Path, out_ns: str, recorded_ns: str, hint: str) -> None:
    for leaf, (_msgtype, fields) in OUTPUTS.items():
        got = collector.rows[f"/{out_ns}/{leaf}"]
        want = recorded_rows(bag, f"/{recorded_ns}/{leaf}", fields)
        assert as_bits(got) == as_bits(want), (f"/{out_ns}/{leaf} differs from the recorded /{recorded_ns}/{leaf}: "
                             f"{first_difference(got, want)}. {hint}")


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    """A run of the paper example recorded by run.py (--group all) on its own domain."""
    run_dir = tmp_path_factory.mktemp("replay") / "run"
    domain = claim_domain(f"{request.node.nodeid}::recorded_run")
    argv = [sys.executable, str(SCRIPTS / "run.py"), str(SCENARIO), "--steps", str(RECORD_STEPS),
            "--run-dir", str(run_dir), "--domain", str(domain), "--group", "all", "--no-report", "--quiet"]
    res = run_bounded(argv, ros_env(domain), timeout=300)
    assert res.returncode == 0, f"run.py failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"
    return run_dir


def _source(request: pytest.FixtureRequest, source: str) -> Path:
    if source == "recorded":
        return request.getfixturevalue("recorded_run")  # type: ignore[no-any-return]
    assert (FIXTURE / "bag" / "metadata.yaml").is_file(), f"fixture {FIXTURE} is missing: run `{REGENERATE}`"
    return FIXTURE


@pytest.fixture
def procs(ros_domain: int, tmp_path: Path) -> Iterator[Processes]:
    """The test's child processes on its domain; all stopped (by pgid) at its end."""
    p = Processes(tmp_path)
    try:
        yield p
    finally:
        p.stop_all()


# ------------------------------------------------------------------------------ tests
@pytest.mark.timeout(400)
@pytest.mark.parametrize("source", ["recorded", "fixture"])
@pytest.mark.parametrize("vessel", ["vessel_1", "vessel_2", "vessel_3"])
def test_fresh_controller_reproduces_recorded_outputs(request: pytest.FixtureRequest, ros_domain: int,
                                                      procs: Processes, source: str, vessel: str) -> None:
    run_dir = _source(request, source)
    bag = run_dir / "bag"
    domain = ros_domain
    env = ros_env(domain)
    steps = open_bag(bag).topics[f"/{vessel}/tau"].count
    assert steps > 0
    collector = Collector(domain, {f"/{vessel}/{leaf}": spec for leaf, spec in OUTPUTS.items()})
    try:
        procs.start("controller", controller_argv(f"/{vessel}", run_dir / "params" / f"{vessel}.controller.yaml"),
                    env)
        # both no-loss paths of the player: lockstep flow control on the recorded bag;
        # on the fixture (300 steps, below the controller's reader depth) none, only
        # --wait-subscribers + whole-topic transient_local history + acknowledgement before exit
        flow = ["--sync", f"/{vessel}/thetahat"] if source == "recorded" else []
        player = procs.start("player", play_argv(
            bag, "--topics", *INPUTS[vessel], "--rate", "0", "--wait-subscribers", "1", *flow, "--timeout", "60"),
            env)
        collector.spin_until(lambda: all(len(r) >= steps for r in collector.rows.values()),
                             f"{steps} messages on each output of /{vessel}/controller", procs,
                             ["controller", "player"])
        assert player.wait(timeout=WAIT_S) == 0, f"player failed:\n{procs.log('player')}"
        procs.check_alive("controller")
        assert_replay_equal(collector, bag, vessel, vessel, fixture_hint(source))
    finally:
        collector.close()


@pytest.mark.timeout(400)
def test_replay_with_remap_into_other_namespaces(recorded_run: Path, ros_domain: int, procs: Processes,
                                                 tmp_path: Path) -> None:
    """vessel_2's inputs remapped: its own into /replay, vessel_1's into /ghost; a controller
    /replay/controller with in-neighbour ghost must reproduce /vessel_2's recorded outputs.
    The player syncs on /replay/thetahat, whose type and recorded answers it finds by
    undoing the namespace rule (/vessel_2/thetahat)."""
    bag = recorded_run / "bag"
    env = ros_env(ros_domain)
    steps = open_bag(bag).topics["/vessel_2/tau"].count
    doc = yaml.safe_load((recorded_run / "params" / "vessel_2.controller.yaml").read_text(encoding="utf-8"))
    params = doc["/vessel_2/controller"]["ros__parameters"]
    params["neighbours"] = ["ghost"]
    params_file = tmp_path / "replay.controller.yaml"
    params_file.write_text(yaml.safe_dump({"/replay/controller": {"ros__parameters": params}}), encoding="utf-8")
    collector = Collector(ros_domain, {f"/replay/{leaf}": spec for leaf, spec in OUTPUTS.items()})
    try:
        procs.start("controller", controller_argv("/replay", params_file), env)
        player = procs.start("player", play_argv(
            bag, "--topics", *INPUTS["vessel_2"], "--remap", "/vessel_2/:=/replay/",
            "/vessel_1/q_eta:=/ghost/q_eta", "/vessel_1/q_vbar:=/ghost/q_vbar", "/vessel_1/:=/ghost/",
            "--rate", "0", "--wait-subscribers", "1", "--sync", "/replay/thetahat", "--window", "1",
            "--timeout", "60"), env)
        collector.spin_until(lambda: all(len(r) >= steps for r in collector.rows.values()),
                             f"{steps} messages on each output of /replay/controller", procs, ["controller", "player"])
        assert player.wait(timeout=WAIT_S) == 0, f"player failed:\n{procs.log('player')}"
        assert_replay_equal(collector, bag, "replay", "vessel_2", fixture_hint("recorded"))
    finally:
        collector.close()


@pytest.mark.timeout(300)
def test_start_paused_play_next_resume_and_clock(ros_domain: int, procs: Processes) -> None:
    bag = FIXTURE / "bag"
    assert (bag / "metadata.yaml").is_file(), f"fixture {FIXTURE} is missing: run `{REGENERATE}`"
    topic = "/vessel_2/q_eta"
    want = recorded_rows(bag, topic, VECTOR3[1])
    log_times = set(open_bag(bag).read_arrays(topic, ["log_time_ns"])["log_time_ns"].tolist())
    collector = Collector(ros_domain, {topic: VECTOR3, "/clock": ("rosgraph_msgs/msg/Clock", ())},
                          best_effort=["/clock"])
    try:
        player = procs.start("player", play_argv(
            bag, "--topics", topic, "--rate", "0", "--clock", "--start-paused", "--wait-subscribers", "1",
            "--timeout", "60"), ros_env(ros_domain))
        assert collector.call("/player/is_paused").success
        deadline = time.monotonic() + WAIT_S
        while not (res := collector.call("/player/play_next")).success:
            # refused only while the player still waits for this subscriber to match
            assert res.message.startswith("not playing (waiting"), res.message
            assert time.monotonic() < deadline, f"play_next refused for {WAIT_S:g} s: {res.message}"
        collector.spin_until(lambda: len(collector.rows[topic]) >= 1, f"the first message on {topic}", procs,
                             ["player"])
        assert collector.call("/player/is_paused").success  # still paused after play_next
        collector.spin_quiet()  # a second group would arrive in this window
        assert as_bits(collector.rows[topic]) == as_bits(want[:1]), \
            "play_next must publish exactly the first log-time group"
        assert collector.call("/player/resume").success
        collector.spin_until(lambda: len(collector.rows[topic]) >= len(want), f"all of {topic}", procs, ["player"])
        assert player.wait(timeout=WAIT_S) == 0, f"player failed:\n{procs.log('player')}"
        assert as_bits(collector.rows[topic]) == as_bits(want)
        clock = [r[0] for r in collector.rows["/clock"]]
        assert clock, "no /clock message arrived"
        assert clock == sorted(clock) and set(clock) <= log_times, "/clock must advance through the log times"
    finally:
        collector.close()


@pytest.mark.timeout(200)
def test_bad_input(ros_domain: int, tmp_path: Path) -> None:
    env = ros_env(ros_domain)
    bag = FIXTURE / "bag"

    def play(*args: str) -> subprocess.CompletedProcess[str]:
        return run_bounded([sys.executable, str(SCRIPTS / "play.py"), *args], env, timeout=60)

    missing = tmp_path / "no_such_bag"
    res = play(str(missing))
    assert res.returncode == 2 and str(missing) in res.stderr, res.stderr

    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "bag_0.mcap").write_bytes(b"this is not an MCAP file" * 10)
    res = play(str(corrupt))
    assert res.returncode == 2 and "bag_0.mcap" in res.stderr, res.stderr

    broken_meta = tmp_path / "broken_meta"
    broken_meta.mkdir()
    (broken_meta / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed", encoding="utf-8")
    res = play(str(broken_meta))
    assert res.returncode == 2 and "metadata.yaml" in res.stderr, res.stderr

    res = play(str(bag), "--topics", "/vessel_2/q_eta", "/vessel_9/q_eta")
    assert res.returncode == 2 and "/vessel_9/q_eta" in res.stderr, res.stderr
    res = play(str(bag), "--exclude", "/nope")
    assert res.returncode == 2 and "/nope" in res.stderr, res.stderr
    res = play(str(bag), "--remap", "/vessel_7/q_eta:=/x/q_eta")
    assert res.returncode == 2 and "/vessel_7/q_eta" in res.stderr, res.stderr
    res = play(str(bag), "--remap", "/vessel_1/q_eta:=/bad//name")
    assert res.returncode == 2 and "/bad//name" in res.stderr, res.stderr
    res = play(str(bag), "--rate", "-1")
    assert res.returncode == 2 and "--rate" in res.stderr, res.stderr

    # nobody subscribes on this domain: a bounded wait, then a clear error and status 1
    res = play(str(bag), "--topics", "/vessel_2/q_eta", "--wait-subscribers", "1", "--timeout", "1")
    assert res.returncode == 1 and "waiting for subscribers" in res.stderr and "/vessel_2/q_eta" in res.stderr, \
        res.stderr


def test_fixture_is_small_and_complete() -> None:
    assert (FIXTURE / "fixture.yaml").is_file(), f"fixture {FIXTURE} is missing: run `{REGENERATE}`"
    size = sum(f.stat().st_size for f in FIXTURE.rglob("*") if f.is_file())
    assert size < 5 * 1024 * 1024, f"fixture {FIXTURE} is {size} bytes (limit 5 MB)"
    info = yaml.safe_load((FIXTURE / "fixture.yaml").read_text(encoding="utf-8"))
    bag = open_bag(FIXTURE / "bag")
    assert not bag.truncated
    for vessel in INPUTS:
        assert bag.topics[f"/{vessel}/tau"].count == info["steps"]
        assert (FIXTURE / "params" / f"{vessel}.controller.yaml").is_file()
