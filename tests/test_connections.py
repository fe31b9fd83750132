"""The edges of a free-running run and the fleet clock's book of which are matched (pure Python, no ROS graph).

* the paper example's edges: the plant's state to the quantizer, each controller's inputs (row i of A, b_i),
  tau to the plant, /fleet/start and /fleet/stop to every timed node, the recording;
* an edge is matched only when both its nodes report the other as a matched peer, matched after the other's
  process started (a killed instance's match does not count for the respawned one); an outside plant's side
  is not reported and counts through the fleet side alone;
* an edge left unmatched past the timeout is named with the side that is missing.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet_ros.edges import Edge, EdgeBook, run_edges
from ros_harness import PAPER_SCENARIO


def _paper_plan(tmp_path: Path) -> object:
    from fleet_bringup.rundir import prepare_run
    from fleet_core.scenario import load_scenario

    return prepare_run(load_scenario(PAPER_SCENARIO), tmp_path / "run", mode="free")


def test_the_paper_examples_edges_follow_its_graph(tmp_path: Path) -> None:
    import yaml

    plan = _paper_plan(tmp_path)
    params = yaml.safe_load((plan.run_dir / plan.clock_node.params_file).read_text())  # type: ignore[attr-defined]
    edges = {Edge.parse(e) for e in params["/fleet_clock"]["ros__parameters"]["edges"]}
    for ns in ("vessel_1", "vessel_2", "vessel_3"):
        assert Edge(f"/{ns}/tau", f"/{ns}/controller", f"/{ns}/vessel_sim") in edges
        assert Edge(f"/{ns}/eta", f"/{ns}/vessel_sim", f"/{ns}/quantizer") in edges
        assert Edge(f"/{ns}/q_vbar", f"/{ns}/quantizer", f"/{ns}/controller") in edges
        assert Edge(f"/{ns}/tau", f"/{ns}/controller", "/recorder") in edges
        assert Edge("/fleet/start", "/fleet_clock", f"/{ns}/controller") in edges
    # vessel_2 listens to vessel_1 (a_21 > 0): q and alpha of vessel_1 reach vessel_2's controller, not back
    assert Edge("/vessel_1/alpha", "/vessel_1/controller", "/vessel_2/controller") in edges
    assert Edge("/vessel_1/q_eta", "/vessel_1/quantizer", "/vessel_2/controller") in edges
    assert Edge("/vessel_2/alpha", "/vessel_2/controller", "/vessel_1/controller") not in edges
    # the leader reaches the followers with b_i > 0 (vessel_1 and vessel_3), and the recorder
    assert Edge("/leader/p0", "/leader/leader", "/vessel_1/controller") in edges
    assert Edge("/leader/p0", "/leader/leader", "/vessel_2/controller") not in edges
    assert Edge("/fleet/connected", "/fleet_clock", "/recorder") in edges
    # infrastructure topics with many publishers are no edges
    assert not any(e.topic in ("/diagnostics", "/fleet/connections") for e in edges)


def test_run_edges_without_recording_has_no_recorder(tmp_path: Path) -> None:
    plan = _paper_plan(tmp_path)
    edges = run_edges(plan.topology)  # type: ignore[attr-defined]
    assert edges and not any(e.subscriber == "/recorder" for e in edges)


def test_an_edge_is_matched_once_both_sides_report_the_other() -> None:
    e = Edge("/v/tau", "/v/controller", "/v/vessel_sim")
    book = EdgeBook([e])
    book.update("/v/controller", 100, {("pub", "/v/tau"): {"/v/vessel_sim": 300}}, now=1.0)
    assert not book.matched(e) and book.sides(e) == (None, None)  # the plant has not reported yet
    book.update("/v/vessel_sim", 200, {("sub", "/v/tau"): {}}, now=1.5)
    assert book.sides(e) == (300, None)
    assert book.overdue(3.0, 1.0) == ["/v/tau: /v/controller -> /v/vessel_sim not matched after 1 s "
                                      "(the subscription has not matched the publisher)"]
    assert book.overdue(2.0, 1.0) == []  # 0.5 s since both reported
    book.update("/v/vessel_sim", 200, {("sub", "/v/tau"): {"/v/controller": 450}}, now=2.0)
    assert book.matched(e)
    assert book.connect_s(e) == pytest.approx((450 - 200) / 1e9)
    assert book.overdue(10.0, 1.0) == []


def test_a_respawned_node_counts_only_matches_made_after_its_process_started() -> None:
    alpha = Edge("/v1/alpha", "/v1/controller", "/v2/controller")
    book = EdgeBook([alpha])
    book.update("/v1/controller", 100, {("pub", "/v1/alpha"): {"/v2/controller": 500}}, now=0.0)
    book.update("/v2/controller", 120, {("sub", "/v1/alpha"): {"/v1/controller": 510}}, now=0.0)
    assert book.matched(alpha)
    # /v1/controller restarts (a new process start): v2's match of the dead instance (510) no longer counts
    assert book.update("/v1/controller", 9_000, {("pub", "/v1/alpha"): {"/v2/controller": 9_100}}, now=5.0)
    assert book.sides(alpha) == (9_100, None) and not book.matched(alpha)
    book.update("/v2/controller", 120, {("sub", "/v1/alpha"): {"/v1/controller": 9_200}}, now=5.2)
    assert book.matched(alpha)
    assert book.connect_s(alpha) == pytest.approx((9_200 - 9_000) / 1e9)


def test_an_outside_plants_side_counts_through_the_fleet_side() -> None:
    tau = Edge("/v/tau", "/v/controller", "/v/*")
    odom = Edge("/v/plant/odom", "/v/*", "/v/plant_adapter")
    book = EdgeBook([tau, odom, Edge("/v/eta", "/v/plant_adapter", "/v/quantizer")])
    # the recorder and the fleet's own nodes of /v are not the outside plant
    book.update("/v/controller", 1, {("pub", "/v/tau"): {"/recorder": 5, "/v/plant_adapter": 6}}, now=0.0)
    book.update("/v/plant_adapter", 1, {("sub", "/v/plant/odom"): {"/v/my_sim": 7}}, now=0.0)
    assert not book.matched(tau) and book.matched(odom)
    assert book.overdue(30.0, 20.0) == ["/v/tau: /v/controller -> /v/* (the outside plant) not matched after 20 s "
                                        "(the publisher has not matched the subscription)"]
    book.update("/v/controller", 1, {("pub", "/v/tau"): {"/recorder": 5, "/v/bridge": 8}}, now=1.0)
    assert book.matched(tau) and book.sides(tau) == (8, True)


def test_edge_strings_round_trip_and_bad_ones_are_refused() -> None:
    e = Edge("/a/tau", "/a/controller", "/a/vessel_sim")
    assert Edge.parse(str(e)) == e
    with pytest.raises(ValueError, match="expected '<topic> <publisher node> <subscriber node>'"):
        Edge.parse("/a/tau /a/controller")
