"""A live run seen through the ROS graph API, as ros2cli sees it.

While a slow run is live (``--rate 0.5``, far more steps than the test lasts;
stopped with SIGINT when the test ends), a probe node on its own rclpy
context in the run's domain checks

* each controller subscribes exactly to ``Topology.controller_inputs(i)``
  (plus ``/clock``, which use_sim_time adds to every node) and so to no raw
  state topic (``/*/eta``, ``/*/vbar``, ``/*/v``); it publishes exactly its
  outputs of the topic table;
* every topic of the graph is in ``TOPIC_TABLE`` with that type, and is
  published by the node kind the table names;
* parameters read back through the parameter services (``ros2 param get`` /
  ``describe`` / ``set``): the values of the generated params file, the
  descriptions, and a refused change of a read-only parameter.

Each test starts its own run on its own ROS_DOMAIN_ID (ros_harness.claim_domain).
"""

from __future__ import annotations

import signal

from pathlib import Path
from typing import Any

import pytest
import yaml

pytest.importorskip("rclpy", reason="needs the ROS 2 venv: scripts/bootstrap.sh && . scripts/env.sh")

from fleet_core.scenario import load_scenario  # noqa: E402
from fleet_ros.topics import TOPIC_TABLE  # noqa: E402

from ros_harness import (  # noqa: E402
    CYCLIC_SCENARIO, EXIT_SIGINT, PAPER_SCENARIO, LiveRun, RosProbe, claim_domain, expected_node_fqns, flatten,
    topology_of_scenario,
)

pytestmark = pytest.mark.timeout(300)

#: Topics rclpy gives every node: the parameter events and log publishers, and
#: the /clock subscription of use_sim_time (every fleet node runs on sim time).
INFRA_PUBLISHED = {"/parameter_events", "/rosout"}
INFRA_SUBSCRIBED = {"/clock", "/parameter_events"}
RAW_STATE_LEAVES = ("eta", "vbar", "v")
#: Slow enough to stay alive for the whole test, far longer than it lasts.
LIVE_ARGS = ["--rate", "0.5", "--steps", "1000000", "--no-report", "--quiet"]
DISCOVERY_TIMEOUT_S = 90.0


def row_of(topic: str, followers: tuple[str, ...]) -> Any:
    """The TOPIC_TABLE row of a concrete topic name, or None."""
    for info in TOPIC_TABLE:
        if "{ns}" in info.name:
            if any(info.name.format(ns=ns) == topic for ns in followers):
                return info
        elif info.name == topic:
            return info
    return None


def controller_outputs(ns: str, cyclic: bool, mode: str = "lockstep") -> set[str]:
    """What the topic table says a controller publishes in namespace ``ns`` in a run mode."""
    out = set()
    for info in TOPIC_TABLE:
        if mode not in info.modes:
            continue
        if info.publisher == "controller" and (cyclic or not info.name.endswith("_sweep")):
            out.add(info.name.format(ns=ns))
    return out


@pytest.fixture
def live_run(request: pytest.FixtureRequest, tmp_path: Path) -> Any:
    """Factory: start a live run of a scenario in a grouping on the test's domain (``.domain``); stopped at
    teardown."""
    runs: list[LiveRun] = []

    def start(scenario: Path, group: str) -> LiveRun:
        domain = claim_domain(request.node.nodeid)
        live = LiveRun(scenario, tmp_path / f"run_{group}", domain=domain, args=[*LIVE_ARGS, "--group", group])
        runs.append(live.__enter__())
        return live

    yield start
    for live in runs:
        try:
            status = live.stop()  # SIGINT, as Ctrl-C
            assert status == EXIT_SIGINT, live.describe()
        finally:
            live.__exit__(None, None, None)


@pytest.mark.parametrize(("scenario_path", "group"), [
    (PAPER_SCENARIO, "node"),
    (CYCLIC_SCENARIO, "vessel"),
], ids=["paper-node", "cyclic-vessel"])
def test_controllers_subscribe_exactly_to_their_inputs(scenario_path: Path, group: str, live_run: Any) -> None:
    scenario = load_scenario(scenario_path)
    topo = topology_of_scenario(scenario)
    live = live_run(scenario_path, group)
    raw_state = {f"/{ns}/{leaf}" for ns in topo.followers for leaf in RAW_STATE_LEAVES}
    with RosProbe(live.domain) as probe:
        probe.wait_for_nodes(expected_node_fqns(scenario) | {"/lockstep"}, DISCOVERY_TIMEOUT_S)
        assert live.running(), live.describe()
        for i, ns in enumerate(topo.followers):
            node = f"/{ns}/controller"
            inputs = set(topo.controller_inputs(i))
            assert not inputs & raw_state  # the interface itself allows no raw state
            subs = probe.wait_for_endpoints("sub", node, inputs | {"/clock"}, DISCOVERY_TIMEOUT_S)
            extra = set(subs) & INFRA_SUBSCRIBED
            assert "/clock" in extra, f"{node}: no /clock subscription although use_sim_time is on"
            assert set(subs) - INFRA_SUBSCRIBED == inputs, (
                f"{node} subscribes to {sorted(set(subs) - INFRA_SUBSCRIBED)}, its inputs are {sorted(inputs)}")
            assert not set(subs) & raw_state, f"{node} subscribes to raw state {sorted(set(subs) & raw_state)}"
            for topic in inputs:
                assert subs[topic] == [row_of(topic, topo.followers).type], f"{node} {topic}: {subs[topic]}"

            outputs = controller_outputs(ns, topo.cyclic)
            pubs = probe.wait_for_endpoints("pub", node, outputs, DISCOVERY_TIMEOUT_S)
            assert set(pubs) - INFRA_PUBLISHED == outputs, f"{node} publishes {sorted(pubs)}"
            for topic in outputs:
                assert pubs[topic] == [row_of(topic, topo.followers).type], f"{node} {topic}: {pubs[topic]}"
    assert live.running(), live.describe()


def test_free_running_controllers_subscribe_exactly_to_their_inputs(tmp_path: Path, request: Any) -> None:
    """Free-running mode on the graph with a cycle: the same inputs, the neighbours' alpha (not the sweep
    topics), the fleet clock's start and stop, no /clock; outputs as the topic table says for that mode."""
    from fleet_ros.topics import CONNECTIONS_TOPIC, START_TOPIC, STOP_TOPIC

    domain = claim_domain(request.node.nodeid)
    scenario = load_scenario(CYCLIC_SCENARIO)
    g = scenario.graph
    names = [f.name for f in scenario.followers]
    from fleet_ros.topics import topology_of

    topo = topology_of(names, [[names[k] for k, _ in g.in_neighbours(i)] for i in range(g.N)],
                       [bool(b > 0) for b in g.b], cyclic=True, mode="free")
    args = ["--mode", "free", "--duration", "600", "--group", "vessel", "--no-report", "--quiet"]
    with LiveRun(CYCLIC_SCENARIO, tmp_path / "free", domain=domain, args=args) as live, RosProbe(domain) as probe:
        probe.wait_for_nodes(expected_node_fqns(scenario) | {"/fleet_clock"}, DISCOVERY_TIMEOUT_S)
        for i, ns in enumerate(topo.followers):
            node = f"/{ns}/controller"
            inputs = set(topo.controller_inputs(i))
            assert not any(t.endswith("_sweep") for t in inputs)
            # --group vessel: the on-board chain (fleet_runtime.chain) hands the controller its own q by a direct
            # call, so it does not subscribe to its own q topics (they are still published, for the neighbours)
            own_q = {t for t in inputs if t.startswith(f"/{ns}/q_")}
            assert own_q, inputs
            inputs -= own_q
            clock_topics = {START_TOPIC, STOP_TOPIC}
            # (the chain destroys the subscriptions it replaces once the nodes exist: the graph shows them gone
            # a moment later, on a loaded machine seconds later)
            subs = probe.wait_for_exact_endpoints("sub", node, inputs | clock_topics, DISCOVERY_TIMEOUT_S,
                                                  ignore={"/parameter_events"})
            assert set(subs) - {"/parameter_events"} == inputs | clock_topics, f"{node} subscribes to {sorted(subs)}"
            outputs = controller_outputs(ns, topo.cyclic, "free")
            assert f"/{ns}/input_stamps" in outputs and not any(t.endswith("_sweep") for t in outputs)
            # besides its outputs: its status, and what its endpoints matched (the start waits for every edge)
            status = {"/diagnostics", CONNECTIONS_TOPIC}
            pubs = probe.wait_for_endpoints("pub", node, outputs | status, DISCOVERY_TIMEOUT_S)
            assert set(pubs) - INFRA_PUBLISHED == outputs | status, f"{node} publishes {sorted(pubs)}"
        assert live.running(), live.describe()
        assert live.stop(signal.SIGINT) == EXIT_SIGINT, live.describe()


def test_topics_and_types_match_the_topic_table(live_run: Any) -> None:
    scenario = load_scenario(PAPER_SCENARIO)
    topo = topology_of_scenario(scenario)
    live = live_run(PAPER_SCENARIO, "vessel")
    run_topics = dict(topo.topics())
    with RosProbe(live.domain) as probe:
        probe.wait_for_nodes(expected_node_fqns(scenario) | {"/lockstep"}, DISCOVERY_TIMEOUT_S)
        def unpublished() -> list[str]:
            # a topic shows in the graph as soon as any endpoint of it is discovered (a subscriber
            # may come first): wait until each has its publisher too, then compare
            return sorted(t for t in run_topics if not probe.node.get_publishers_info_by_topic(t))

        def all_run_topics() -> dict[str, list[str]] | None:
            topics = probe.topics()
            return topics if set(run_topics) <= set(topics) and not unpublished() else None

        graph = probe.spin_until(all_run_topics, DISCOVERY_TIMEOUT_S,
                                 what=lambda: f"topics {sorted(set(run_topics) - set(probe.topics()))}, "
                                              f"publishers of {unpublished()}")
        for topic, types in graph.items():
            if topic in INFRA_PUBLISHED:
                continue
            row = row_of(topic, topo.followers)
            assert row is not None, f"{topic} ({types}) is not in TOPIC_TABLE"
            assert types == [row.type], f"{topic}: types {types}, TOPIC_TABLE says {row.type}"
        for topic, type_ in run_topics.items():
            assert graph[topic] == [type_]
            # published by the node kind of the table, in the topic's namespace
            row = row_of(topic, topo.followers)
            infos = probe.node.get_publishers_info_by_topic(topic)
            ns = "/" + topic.strip("/").split("/")[0] if topic.count("/") > 1 else "/"
            publishers = {(i.node_namespace, i.node_name) for i in infos}
            kind = row.publisher
            if kind in ("vessel_sim", "quantizer", "controller"):
                want = {(ns, kind)}
            elif kind == "leader":
                want = {("/leader", "leader")}
            else:  # lockstep, recorder: singletons in /
                want = {("/", kind)}
            assert publishers == want, f"{topic}: published by {sorted(publishers)}, TOPIC_TABLE says {kind}"
    assert live.running(), live.describe()


def test_parameters_through_the_parameter_services(live_run: Any) -> None:
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
    from rclpy.parameter import parameter_value_to_python

    scenario = load_scenario(PAPER_SCENARIO)
    live = live_run(PAPER_SCENARIO, "all")
    with RosProbe(live.domain) as probe:
        probe.wait_for_nodes(expected_node_fqns(scenario), DISCOVERY_TIMEOUT_S)
        for ns in ("vessel_1", "vessel_2"):
            node = f"/{ns}/controller"
            doc = yaml.safe_load((live.run_dir / "params" / f"{ns}.controller.yaml").read_text())
            assert list(doc) == [node]
            expected = flatten(doc[node]["ros__parameters"])

            # ros2 param list
            listed = probe.call(ListParameters, f"{node}/list_parameters", ListParameters.Request())
            assert set(expected) <= set(listed.result.names), sorted(set(expected) - set(listed.result.names))

            # ros2 param get, for every parameter of the file
            names = sorted(expected)
            got = probe.call(GetParameters, f"{node}/get_parameters", GetParameters.Request(names=names))
            assert len(got.values) == len(names)
            values = {n: parameter_value_to_python(v) for n, v in zip(names, got.values)}
            for name in names:
                want = expected[name]
                have = values[name]
                if isinstance(want, list):
                    have = list(have)
                assert have == want and type(have) is type(want), f"{node} {name}: {have!r}, params file {want!r}"
            assert isinstance(values["gains.C1"], list) and len(values["gains.C1"]) == 3
            assert values["leader_weight"] == (1.0 if ns == "vessel_1" else 0.0)

            # ros2 param describe
            desc = probe.call(DescribeParameters, f"{node}/describe_parameters",
                              DescribeParameters.Request(names=["gains.C1", "leader_weight"]))
            by_name = {d.name: d for d in desc.descriptors}
            assert set(by_name) == {"gains.C1", "leader_weight"}
            for d in by_name.values():
                assert d.description.strip(), f"{node} {d.name}: no description"
                assert d.read_only
            assert by_name["gains.C1"].type == ParameterType.PARAMETER_DOUBLE_ARRAY
            assert by_name["leader_weight"].type == ParameterType.PARAMETER_DOUBLE

            # ros2 param set on a read-only parameter: refused, value unchanged
            change = ParameterMsg(name="gains.C1", value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[1.0, 2.0, 3.0]))
            res = probe.call(SetParameters, f"{node}/set_parameters", SetParameters.Request(parameters=[change]))
            assert len(res.results) == 1
            assert not res.results[0].successful
            assert "read-only" in res.results[0].reason, res.results[0].reason
            again = probe.call(GetParameters, f"{node}/get_parameters", GetParameters.Request(names=["gains.C1"]))
            assert list(parameter_value_to_python(again.values[0])) == expected["gains.C1"]
    assert live.running(), live.describe()
