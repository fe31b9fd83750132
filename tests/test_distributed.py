"""The distributed fleet (scripts/run.py on ROS 2) against the in-process simulator.

* A lockstep run reproduces ``fleet_core.simulator.simulate`` bit for bit, in
  every process grouping, on the acyclic paper example and on the cyclic one.
* The bag holds every message of every step, is a rosbag2 v9 MCAP bag and
  carries the scenario as an attachment.
* SIGINT / SIGTERM mid-run leave a readable bag whose completed steps are all
  complete (exit 130 / 143); a killed node fails the run (exit 1) with a
  message naming it and its log tail, and leaves no process behind; a bad
  scenario is refused (exit 2) before anything starts.

Every test has its own ROS_DOMAIN_ID (ros_harness.claim_domain).
Needs the project venv (``scripts/bootstrap.sh && . scripts/env.sh``).
"""

from __future__ import annotations

import os
import re
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

pytest.importorskip("rclpy", reason="needs the ROS 2 venv: scripts/bootstrap.sh && . scripts/env.sh")

from fleet_analysis.series import VECTOR_TOPICS, load_run  # noqa: E402
from fleet_bag import open_bag  # noqa: E402
from fleet_core.scenario import load_scenario  # noqa: E402
from fleet_core.simulator import LEADER_SERIES, SCALAR_SERIES, VECTOR_SERIES, simulate  # noqa: E402

from ros_harness import (  # noqa: E402
    CYCLIC_SCENARIO, EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK, EXIT_SIGINT, EXIT_SIGTERM, PAPER_SCENARIO, LiveRun,
    RosProbe, alive, claim_domain, processes_mentioning, run_cli, topology_of_scenario,
)

pytestmark = pytest.mark.timeout(600)

ALL_SERIES = VECTOR_SERIES + SCALAR_SERIES + LEADER_SERIES
from fleet_ros.topics import SAMPLE_LEAVES as PLANT_STATE_LEAVES  # noqa: E402  (K + 1 messages each)
#: A complete run: generous for a loaded 2-core machine (about 15 s each when idle).
RUN_TIMEOUT_S = 240.0


# --- checks ------------------------------------------------------------------------------


def bits_differ(name: str, got: Any, want: Any) -> str | None:
    """None if ``got`` and ``want`` are the same float64 bit patterns (-0.0 != 0.0, NaN == NaN)."""
    got, want = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    if got.shape != want.shape:
        return f"{name}: shape {got.shape}, simulator {want.shape}"
    bad = np.argwhere(got.view(np.uint64) != want.view(np.uint64))
    if not len(bad):
        return None
    return (f"{name}: {len(bad)} elements differ bitwise, first at {tuple(bad[0])}: "
            f"{got[tuple(bad[0])]!r} vs {want[tuple(bad[0])]!r}")


def assert_bit_identical(run: Any, reference: Any, steps: int) -> None:
    """Every series of the recorded run, and the samples at t_K, equal the in-process simulation bit for bit."""
    assert run.steps == steps
    missing = set(ALL_SERIES) - set(run.series)
    assert not missing, f"series missing from the recorded run: {sorted(missing)}"
    differ = [d for name in ALL_SERIES if (d := bits_differ(name, run.series[name], reference.series[name]))]
    assert np.asarray(run.t).view(np.uint64).tolist() == np.asarray(reference.t).view(np.uint64).tolist(), "t"
    # the plant state at t_K (the result of the last step, sample K of eta and v) is the
    # simulator's final state; load_run's series stop at t_(K-1)
    period_ns = run.scenario.period_ns
    for i, ns in enumerate(run.names):
        for leaf, cols in (("eta", slice(0, 3)), ("v", slice(3, 6))):
            topic, fields = f"/{ns}/{leaf}", VECTOR_TOPICS[leaf][1]
            arrays = run.bag.read_arrays(topic, ["stamp_ns", *fields])
            assert len(arrays["stamp_ns"]) > steps, f"{topic}: no sample at t_K"
            assert int(arrays["stamp_ns"][steps]) == steps * period_ns, f"{topic}: sample {steps} is not t_K"
            final = [arrays[f][steps] for f in fields]
            d = bits_differ(f"{topic} at t_K", final, reference.final_state[i, cols])
            if d:
                differ.append(d)
    assert not differ, "recorded run differs from simulate():\n" + "\n".join(differ)


def step_topic_counts(scenario: Any, steps: int) -> dict[str, int]:
    """Messages every per-step topic holds after ``steps`` complete steps."""
    topo = topology_of_scenario(scenario)
    counts = {t: steps + 1 if t.rsplit("/", 1)[-1] in PLANT_STATE_LEAVES else steps
              for t in topo.per_step_topics()}
    if topo.cyclic:
        sweeps = scenario.graph.jacobi_sweeps()
        for ns in topo.followers:
            counts[f"/{ns}/alpha_sweep"] = counts[f"/{ns}/alpha_dot_sweep"] = steps * (sweeps - 1)
    return counts


def assert_steps_complete(bag: Any, scenario: Any, steps: int, *, exact: bool) -> None:
    """Each per-step topic holds steps 0..steps-1 in order, once each (plant states: 0..steps).

    ``exact``: nothing beyond (a finished run); else later, incomplete steps may follow.
    """
    period_ns = scenario.period_ns
    sweeps = scenario.graph.jacobi_sweeps()
    problems = []
    for topic, want in step_topic_counts(scenario, steps).items():
        info = bag.topics.get(topic)
        if info is None:
            problems.append(f"{topic}: missing")
            continue
        if info.count < want or (exact and info.count != want):
            problems.append(f"{topic}: {info.count} messages, expected {'' if exact else '>= '}{want}")
            continue
        k = bag.read_arrays(topic, ["stamp_ns"])["stamp_ns"][:want] // period_ns
        if topic.endswith("_sweep"):
            ref = np.repeat(np.arange(steps), sweeps - 1)
        else:
            ref = np.arange(want)
        if not np.array_equal(k, ref):
            first = int(np.flatnonzero(k != ref)[0])
            problems.append(f"{topic}: message {first} is step {int(k[first])}, expected {int(ref[first])}")
    assert not problems, "bag incomplete:\n" + "\n".join(problems)


def assert_complete_bag(run_dir: Path, scenario: Any, steps: int) -> None:
    """The bag of a finished run: every message of every step, rosbag2 metadata, attachments."""
    bag_dir = run_dir / "bag"
    bag = open_bag(bag_dir)
    assert not bag.truncated, "the MCAP file of a finished run was not closed"
    topo = topology_of_scenario(scenario)
    types = dict(topo.topics())
    # every recorded topic is a topic of the run, with the type of the topic table
    assert set(bag.topics) <= set(types), f"unexpected topics: {sorted(set(bag.topics) - set(types))}"
    for name, info in bag.topics.items():
        assert info.msgtype == types[name], f"{name}: recorded as {info.msgtype}, topic table says {types[name]}"
    assert_steps_complete(bag, scenario, steps, exact=True)
    # not per step: /clock is best effort, /lockstep/recorded reports the recorder's progress
    for topic in ("/clock", "/lockstep/recorded"):
        if topic in bag.topics:
            assert bag.topics[topic].count <= steps, f"{topic}: {bag.topics[topic].count} messages > {steps} steps"

    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == sum(t.count for t in bag.topics.values())
    listed = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert listed == {name: info.count for name, info in bag.topics.items()}
    for rel in meta["relative_file_paths"]:
        assert (bag_dir / rel).is_file(), f"metadata.yaml lists {rel}, which does not exist"

    assert "scenario.yaml" in bag.attachments, f"attachments: {sorted(bag.attachments)}"
    recorded = load_scenario_text(bag.attachments["scenario.yaml"].decode("utf-8"), run_dir)
    assert recorded.to_yaml() == scenario.to_yaml()


def load_scenario_text(text: str, where: Path) -> Any:
    path = where.with_name(where.name + ".recorded-scenario.yaml")
    path.write_text(text, encoding="utf-8")
    return load_scenario(path)


def assert_nothing_left(run_dir: Path) -> None:
    left = processes_mentioning(str(run_dir))
    assert not left, "processes left behind:\n" + "\n".join(f"  {p.pid}: {p.cmdline}" for p in left)


# --- runs to the end ---------------------------------------------------------------------


def finished_run(scenario: Path, steps: int, group: str, domain: int, tmp_path: Path, *extra: str) -> tuple[Path, Any]:
    """``run.py scenario --steps steps --group group`` into tmp_path/run, finished with exit 0, nothing left."""
    run_dir = tmp_path / "run"
    result = run_cli(scenario, ["--steps", str(steps), "--group", group, "--domain", str(domain),
                                "--run-dir", str(run_dir), *extra], domain=domain, timeout=RUN_TIMEOUT_S, cwd=tmp_path)
    assert result.returncode == EXIT_OK, result.describe()
    assert_nothing_left(run_dir)
    return run_dir, result


def lockstep_run(scenario: Path, steps: int, domain: int, tmp_path: Path) -> tuple[Path, Any]:
    """A lockstep run of ``steps`` steps, one process per vessel, to its end; (run directory, load_run of it)."""
    run_dir, _ = finished_run(scenario, steps, "vessel", domain, tmp_path, "--no-report")
    return run_dir, load_run(run_dir)


@pytest.mark.parametrize("group", ["node", "vessel", "all"])
def test_paper_example_distributed_is_bit_identical(group: str, tmp_path: Path, request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    scenario = load_scenario(PAPER_SCENARIO).with_duration(10)
    steps = scenario.steps
    assert steps == 1000
    run_dir = tmp_path / "run"
    result = run_cli(PAPER_SCENARIO, ["--duration", "10", "--group", group, "--domain", str(domain),
                                      "--run-dir", str(run_dir), "--no-report"],
                     domain=domain, timeout=RUN_TIMEOUT_S, cwd=tmp_path)
    assert result.returncode == EXIT_OK, result.describe()
    assert_nothing_left(run_dir)

    reference = simulate(scenario)
    run = load_run(run_dir)
    assert run.expected_steps == steps
    assert not run.truncated
    assert_bit_identical(run, reference, steps)
    assert_complete_bag(run_dir, scenario, steps)


def test_a_run_without_the_derived_topics_checks_whole_and_derives_them_bit_for_bit(
        tmp_path: Path, request: pytest.FixtureRequest) -> None:
    """--no-publish-derived: no e1, e2, thetahat or v is published (nor recorded); the bag holds every other
    per-step topic complete, check covers every step, and the values it derives are the in-process simulator's
    bit for bit (v = J(psi)^T vbar to rounding)."""
    domain = claim_domain(request.node.nodeid)
    scenario = load_scenario(PAPER_SCENARIO).with_publish_derived(False)
    steps = 300
    run_dir, result = finished_run(PAPER_SCENARIO, steps, "all", domain, tmp_path, "--no-publish-derived")
    assert "every invariant holds on the whole run" in result.stdout + result.stderr, result.describe()
    assert_complete_bag(run_dir, scenario, steps)  # the recorded scenario says publish_derived: false
    bag = open_bag(run_dir / "bag")
    derived = {f"/{ns}/{leaf}" for ns in ("vessel_1", "vessel_2", "vessel_3") for leaf in ("e1", "e2", "thetahat", "v")}
    assert not derived & set(bag.topics), sorted(derived & set(bag.topics))
    run = load_run(run_dir)
    reference = simulate(scenario, steps=steps)
    differ = [d for name in ALL_SERIES if name != "v"
              and (d := bits_differ(name, run.series[name], reference.series[name]))]
    assert not differ, "\n".join(differ)
    assert np.abs(run.series["v"] - reference.series["v"]).max() < 1e-13


def test_recording_by_parts_gives_the_same_bag(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    """--recording parts: every process records what it publishes, merged after the run. The bag is bit-identical
    to the in-process simulator, complete, and holds on every topic the very bytes the subscribing recorder
    records (it lacks only the recorder's own /lockstep/recorded, and holds every best-effort /clock message,
    some of which a subscriber can miss); the parts are gone once merged."""
    domain = claim_domain(request.node.nodeid)
    scenario = load_scenario(PAPER_SCENARIO)
    steps = 300
    bags = {}
    for recording in ("parts", "subscriber"):
        run_dir = tmp_path / recording
        result = run_cli(PAPER_SCENARIO, ["--steps", str(steps), "--group", "vessel", "--domain", str(domain),
                                          "--run-dir", str(run_dir), "--no-report", "--recording", recording],
                         domain=domain, timeout=RUN_TIMEOUT_S, cwd=tmp_path)
        assert result.returncode == EXIT_OK, result.describe()
        assert_nothing_left(run_dir)
        bags[recording] = open_bag(run_dir / "bag")
        if recording == "parts":  # the supervisor, the leader, 3 vessels and the graph monitor: one part each
            assert re.search(r"bag: merged \d+ parts \(\d+ messages, recorded where they were published\)",
                             result.stderr), result.describe()
    parts_dir = tmp_path / "parts"
    assert not (parts_dir / "parts").exists(), "the parts were not removed after the merge"
    run = load_run(parts_dir)
    assert not run.truncated
    assert_bit_identical(run, simulate(scenario, steps=steps), steps)
    assert_complete_bag(parts_dir, scenario, steps)
    parts, sub = bags["parts"], bags["subscriber"]
    assert set(sub.topics) - set(parts.topics) == {"/lockstep/recorded"}, sorted(set(sub.topics) ^ set(parts.topics))
    assert set(parts.topics) <= set(sub.topics)
    for topic in parts.topics:
        mine, theirs = ([d for _, _, d in b.raw_messages([topic])] for b in (parts, sub))
        if topic == "/clock":  # best effort: the subscribing recorder may miss some; a part records each one
            assert set(theirs) <= set(mine) and len(mine) == len(set(mine)) >= len(theirs), (len(mine), len(theirs))
        else:
            assert mine == theirs, topic
    assert parts.metadata["recording"] == "parts" and parts.metadata["scenario"] == sub.metadata["scenario"]
    assert set(parts.attachments) == set(sub.attachments)


def test_cyclic_example_distributed_is_bit_identical(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    scenario = load_scenario(CYCLIC_SCENARIO)
    assert not scenario.graph.is_acyclic and scenario.graph.jacobi_sweeps() > 1
    steps = 100
    run_dir, run = lockstep_run(CYCLIC_SCENARIO, steps, domain, tmp_path)
    assert_bit_identical(run, simulate(scenario, steps=steps), steps)
    # the recorded scenario is the full one; the bag says how many steps were asked for
    assert run.expected_steps == steps
    bag = open_bag(run_dir / "bag")
    assert not bag.truncated
    assert_steps_complete(bag, scenario, steps, exact=True)
    assert "scenario.yaml" in bag.attachments


# --- interrupted and failing runs ----------------------------------------------------------


@pytest.mark.parametrize(("sig", "group"), [
    (signal.SIGINT, "node"),
    (signal.SIGTERM, "vessel"),
], ids=["SIGINT-node", "SIGTERM-vessel"])
def test_interrupted_run_leaves_a_complete_bag(sig: int, group: str, tmp_path: Path,
                                               request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    scenario = load_scenario(PAPER_SCENARIO)
    run_dir = tmp_path / "run"
    # paced (2x real time) and far longer than the test: it only ends by the signal
    args = ["--steps", "100000", "--rate", "2", "--group", group, "--no-report"]
    with LiveRun(PAPER_SCENARIO, run_dir, domain=domain, args=args) as live, RosProbe(domain) as probe:
        recorded = probe.latest_step("/lockstep/recorded", scenario.period_ns)
        probe.spin_until(lambda: recorded() >= 50 or not live.running(), 120.0,
                         what=lambda: f"the recorder to hold 50 steps\n{live.describe()}")
        assert live.running(), live.describe()
        live.send_signal(sig)
        status = live.wait(timeout=60.0)
    assert status == (EXIT_SIGINT if sig == signal.SIGINT else EXIT_SIGTERM), live.describe()
    stderr = live.stderr()
    assert signal.Signals(sig).name in stderr, stderr
    assert_nothing_left(run_dir)

    run = load_run(run_dir)
    assert not run.truncated, "the recorder did not close the bag"
    assert (run_dir / "bag" / "metadata.yaml").is_file()
    assert run.steps >= 50
    m = re.search(r"after (\d+) complete steps", stderr)
    assert m, f"the CLI did not state how many steps completed:\n{stderr}"
    assert run.steps >= int(m.group(1)) > 0, stderr
    assert_steps_complete(run.bag, scenario, run.steps, exact=False)
    assert_bit_identical(run, simulate(scenario, steps=run.steps), run.steps)


def _wait_for_step(live: LiveRun, probe: RosProbe, scenario: object, step: int) -> list:  # type: ignore[type-arg]
    """Wait (bounded) until the live run has ticked ``step``; return its child processes."""
    tick = probe.latest_step("/lockstep/tick", scenario.period_ns)  # type: ignore[attr-defined]
    probe.spin_until(lambda: tick() >= step or not live.running(), 120.0,
                     what=lambda: f"step {step}\n{live.describe()}")
    assert live.running(), live.describe()
    return live.children()


def _assert_failed_naming(live: LiveRun, status: int, children: list, fqn: str,  # type: ignore[type-arg]
                          run_dir: Path) -> None:
    """Exit 1, the node named with the tail of its log, and no process left behind."""
    stderr = live.stderr()
    assert status == EXIT_FAILURE, live.describe()
    assert fqn in stderr, stderr
    log = live.run_dir / "logs" / (fqn.strip("/").replace("/", ".") + ".log")
    assert f"last lines of {log}" in stderr, stderr
    left = [c for c in children if alive(c)]
    assert not left, "left behind:\n" + "\n".join(f"  {c.pid}: {c.cmdline}" for c in left)
    assert_nothing_left(run_dir)


def test_killed_node_fails_the_run(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    scenario = load_scenario(PAPER_SCENARIO)
    run_dir = tmp_path / "run"
    args = ["--steps", "100000", "--rate", "2", "--group", "node", "--no-report"]
    with LiveRun(PAPER_SCENARIO, run_dir, domain=domain, args=args) as live, RosProbe(domain) as probe:
        # the recorder holds step 20 completely (so it has matched every publisher) before the kill
        recorded = probe.latest_step("/lockstep/recorded", scenario.period_ns)
        children = _wait_for_step(live, probe, scenario, 20)
        probe.spin_until(lambda: recorded() >= 20 or not live.running(), 120.0,
                         what=lambda: f"the recorder at step 20\n{live.describe()}")
        # one process per node: leader, 3 x (vessel_sim, quantizer, controller), recorder, graph monitor
        assert len(children) == 12, [c.cmdline for c in children]
        victim = live.node_process("vessel_controller", "__ns:=/vessel_2")
        os.kill(victim.pid, signal.SIGKILL)
        status = live.wait(timeout=60.0)
    _assert_failed_naming(live, status, children, "/vessel_2/controller", run_dir)
    # the others were stopped cleanly: the recorder closed a readable bag
    bag = open_bag(run_dir / "bag")
    assert not bag.truncated
    assert bag.topics["/lockstep/tick"].count >= 20


def test_bad_scenario_is_refused_before_anything_starts(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    doc = yaml.safe_load(PAPER_SCENARIO.read_text())
    doc["quantizer"]["delta"] = 1.5
    bad = tmp_path / "bad_delta.yaml"
    bad.write_text(yaml.safe_dump(doc), encoding="utf-8")
    run_dir = tmp_path / "run"
    result = run_cli(bad, ["--run-dir", str(run_dir), "--domain", str(domain), "--no-report"],
                     domain=domain, timeout=60.0, cwd=tmp_path)
    assert result.returncode == EXIT_BAD_INPUT, result.describe()
    assert "delta" in result.stderr, result.describe()
    # nothing was started: no run directory (so no logs, no parameter files, no bag)
    assert not run_dir.exists(), sorted(p.name for p in run_dir.rglob("*"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad_delta.yaml"]
    assert_nothing_left(run_dir)


def test_stuck_node_fails_the_run_naming_it(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    """A node that stops making progress (SIGSTOP) ends the run after --step-timeout, naming it."""
    domain = claim_domain(request.node.nodeid)
    scenario = load_scenario(PAPER_SCENARIO)
    run_dir = tmp_path / "run"
    args = ["--steps", "100000", "--group", "node", "--no-report", "--step-timeout", "3"]
    with LiveRun(PAPER_SCENARIO, run_dir, domain=domain, args=args) as live, RosProbe(domain) as probe:
        children = _wait_for_step(live, probe, scenario, 20)
        victim = live.node_process("quantizer_node", "__ns:=/vessel_3")
        os.kill(victim.pid, signal.SIGSTOP)
        try:
            status = live.wait(timeout=60.0)
        finally:
            if alive(victim):
                os.kill(victim.pid, signal.SIGCONT)
    assert "no step progress for 3 s" in live.stderr(), live.stderr()
    _assert_failed_naming(live, status, children, "/vessel_3/quantizer", run_dir)


def test_visualize_adds_odometry_derived_exactly_from_the_state(tmp_path: Path,
                                                                 request: pytest.FixtureRequest) -> None:
    """--visualize N: nav_msgs/Odometry per vessel every N steps, pose = eta (yaw quaternion), twist = v."""
    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "run"
    result = run_cli(PAPER_SCENARIO, ["--steps", "20", "--visualize", "5", "--group", "all", "--domain",
                                      str(domain), "--run-dir", str(run_dir), "--no-report"],
                     domain=domain, timeout=RUN_TIMEOUT_S, cwd=tmp_path)
    assert result.returncode == EXIT_OK, result.describe()
    bag = open_bag(run_dir / "bag")
    for ns in ("vessel_1", "vessel_2", "vessel_3"):
        info = bag.topics[f"/{ns}/odom"]
        assert info.msgtype == "nav_msgs/msg/Odometry"
        odom = [m for _, _, m in bag.messages([f"/{ns}/odom"])]
        assert [m.header.stamp.nanosec // 10_000_000 + 100 * m.header.stamp.sec for m in odom] == [0, 5, 10, 15, 20]
        eta = VECTOR_TOPICS["eta"][1]
        state = bag.read_arrays(f"/{ns}/eta", list(eta))
        vel = bag.read_arrays(f"/{ns}/v", list(VECTOR_TOPICS["v"][1]))
        for m, k in zip(odom, range(0, 21, 5)):
            assert m.header.frame_id == "world" and m.child_frame_id == f"{ns}/base_link"
            got = [m.pose.pose.position.x, m.pose.pose.position.y, m.twist.twist.linear.x, m.twist.twist.linear.y,
                   m.twist.twist.angular.z]
            want = [state[eta[0]][k], state[eta[1]][k], *(vel[f][k] for f in VECTOR_TOPICS["v"][1])]
            assert bits_differ(f"{ns} odom {k}", got, want) is None
            q = m.pose.pose.orientation
            assert (q.x, q.y) == (0.0, 0.0)
            assert abs(2 * np.arctan2(q.z, q.w) - state[eta[2]][k]) < 1e-12


def test_model_error_distributed_is_bit_identical(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    """plant_model and thrusters reach vessel_sim through its parameters: the lockstep run equals simulate()."""
    domain = claim_domain(request.node.nodeid)
    doc = yaml.safe_load(PAPER_SCENARIO.read_text(encoding="utf-8"))
    doc["followers"][0]["thrusters"] = {"saturation": [50, 50, 20], "lag": 0.05}
    doc["followers"][1]["plant_model"] = {"M": {"scale": 1.3}, "damping": {"scale": 0.7}}
    path = tmp_path / "model_error.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    scenario = load_scenario(path)
    steps = 300
    _, run = lockstep_run(path, steps, domain, tmp_path)
    reference = simulate(scenario, steps=steps)
    assert_bit_identical(run, reference, steps)
    # and the model error did act: not the run of the plain paper example
    plain = simulate(load_scenario(PAPER_SCENARIO), steps=steps)
    assert bits_differ("eta", reference.series["eta"], plain.series["eta"]) is not None


def _kind_chunks() -> list[list[str]]:
    from fleet_core.quantizers import QUANTIZER_KINDS

    n = len(yaml.safe_load(PAPER_SCENARIO.read_text(encoding="utf-8"))["followers"])
    kinds = list(QUANTIZER_KINDS)
    return [kinds[j:j + n] for j in range(0, len(kinds), n)]


@pytest.mark.parametrize("chunk", range(len(_kind_chunks())))
def test_every_quantizer_kind_reaches_its_node_and_is_bit_identical(chunk: int, tmp_path: Path,
                                                                    request: pytest.FixtureRequest) -> None:
    """Every kind of fleet_core.quantizers.QUANTIZER_KINDS (one per follower, with its example values) goes
    through the quantizer node's derived parameters: the lockstep run equals simulate() bit for bit."""
    from fleet_core.quantizers import QUANTIZER_KINDS

    domain = claim_domain(request.node.nodeid)
    kinds = _kind_chunks()[chunk]
    doc = yaml.safe_load(PAPER_SCENARIO.read_text(encoding="utf-8"))
    for i, f in enumerate(doc["followers"]):
        name = kinds[i % len(kinds)]
        f["quantizer"] = {"kind": name, **QUANTIZER_KINDS[name].example}
    path = tmp_path / "kinds.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    scenario = load_scenario(path)
    steps = 200
    _, run = lockstep_run(path, steps, domain, tmp_path)
    assert_bit_identical(run, simulate(scenario, steps=steps), steps)
