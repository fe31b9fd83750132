"""Fleet generators (fleet_core.fleet) and the fleet: section of scenario files."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from fleet_core.errors import ScenarioError
from fleet_core.fleet import adjacency, graph_edges
from fleet_core.scenario import expand_document, load_scenario, parse_scenario

REPO = Path(__file__).resolve().parents[1]
FLEET_10 = REPO / "scenarios" / "fleet_10_tree.yaml"
with open(FLEET_10, encoding="utf-8") as _fh:
    FLEET_DOC = yaml.safe_load(_fh)


@pytest.fixture
def doc():
    return copy.deepcopy(FLEET_DOC)


def problems(document):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(document, source="fleet.yaml")
    return info.value.problems


def has(problems_, path, fragment):
    assert any(p == path and fragment in r for p, r in problems_), problems_


# --- graph kinds, by hand ------------------------------------------------------------


def test_line_ring_star_tree_edges():
    assert graph_edges("line", 4) == [(0, 1), (1, 2), (2, 3)]
    assert graph_edges("ring", 4) == [(0, 1), (1, 2), (2, 3), (3, 0)]
    assert graph_edges("star", 4) == [(0, 1), (0, 2), (0, 3)]
    # binary tree: followers 2, 3 hear 1; 4, 5 hear 2; 6, 7 hear 3
    assert graph_edges("tree", 7, branching=2) == [(0, 1), (0, 2), (1, 3), (1, 4), (2, 5), (2, 6)]
    assert graph_edges("tree", 5, branching=4) == graph_edges("star", 5)
    assert graph_edges("tree", 4, branching=1) == graph_edges("line", 4)


def test_adjacency_receiver_rows_and_symmetric():
    A = adjacency(3, [(0, 1), (1, 2)], weight=2.0)
    assert A.tolist() == [[0, 0, 0], [2, 0, 0], [0, 2, 0]]  # A[i, k]: i receives from k
    S = adjacency(3, [(0, 1)], symmetric=True)
    assert S.tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 0]]


def test_random_graph_seeded_and_bounded():
    a = graph_edges("random", 12, p=0.3, seed=5)
    assert a == graph_edges("random", 12, p=0.3, seed=5)
    assert a != graph_edges("random", 12, p=0.3, seed=6)
    assert graph_edges("random", 6, p=0.0, seed=1) == []
    assert len(graph_edges("random", 6, p=1.0, seed=1)) == 30  # every ordered pair, no self loops
    assert all(src != dst for src, dst in a)


def test_k_nearest_by_hand():
    # four points on a line at x = 0, 1, 3, 7
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 0.0], [7.0, 0.0]])
    edges = graph_edges("k_nearest", 4, k=1, positions=pos)
    assert edges == [(1, 0), (0, 1), (1, 2), (2, 3)]
    edges2 = sorted(graph_edges("k_nearest", 4, k=2, positions=pos))
    assert edges2 == sorted([(1, 0), (2, 0), (0, 1), (2, 1), (1, 2), (0, 2), (2, 3), (1, 3)])


@pytest.mark.parametrize(("kind", "kwargs", "fragment"), [
    ("tree", {"branching": 0}, "branching: must be >= 1"),
    ("random", {"p": 1.5}, "p: must lie in [0, 1]"),
    ("k_nearest", {"k": 4, "positions": np.zeros((4, 2))}, "k: must lie in 1..3"),
    ("hexagon", {}, "kind: unknown 'hexagon'"),
])
def test_generator_errors_named(kind, kwargs, fragment):
    with pytest.raises(ValueError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
        graph_edges(kind, 4, **kwargs)


# --- expansion ---------------------------------------------------------------------------


def test_expansion_followers_graph_and_names(doc):
    sc = parse_scenario(doc)
    assert sc.N == 10
    assert [f.name for f in sc.followers] == [f"vessel_{i}" for i in range(1, 11)]
    assert np.array_equal(sc.graph.A, adjacency(10, graph_edges("tree", 10, branching=2)))
    assert sc.graph.b.tolist() == [1.0] + [0.0] * 9
    assert sc.graph.is_acyclic
    assert "fleet" not in sc.document and len(sc.document["followers"]) == 10


def test_spread_seeded_within_bounds_and_M_scaled_whole(doc):
    a, b = parse_scenario(copy.deepcopy(doc)), parse_scenario(copy.deepcopy(doc))
    assert [f.theta for f in a.followers] == [f.theta for f in b.followers]
    doc["fleet"]["spread"]["seed"] = 99
    c = parse_scenario(doc)
    assert [f.theta for f in a.followers] != [f.theta for f in c.followers]
    M0 = np.array(FLEET_DOC["fleet"]["template"]["M"], dtype=float)
    for f in a.followers:
        assert -2.0 <= f.theta <= 0.0  # theta -1 +- 1.0
        assert abs(f.eta0[0] - 0.7) <= 0.5 and abs(f.eta0[2] - 0.2) <= 0.2
        M = f.model.M_array
        factor = M[0, 0] / M0[0, 0]
        assert 0.8 <= factor <= 1.2
        np.testing.assert_allclose(M, M0 * factor, rtol=1e-15)
        assert all(0.8 * 8 <= c_ <= 1.2 * 8 for c_ in f.gains.C1)
    # one factor per vessel: not all the same
    assert len({f.model.M[0][0] for f in a.followers}) == 10


def test_expansion_round_trip(doc):
    sc = parse_scenario(doc)
    again = parse_scenario(yaml.safe_load(sc.to_yaml()))
    assert again.to_yaml() == sc.to_yaml()
    assert np.array_equal(again.graph.A, sc.graph.A)
    for f, g in zip(sc.followers, again.followers):
        assert f == g
    assert expand_document(copy.deepcopy(FLEET_DOC)) == dict(sc.document)


def test_leader_reaches_and_weights(doc):
    doc["fleet"]["graph"] = {"kind": "ring", "weight": 0.5}
    doc["fleet"]["leader"] = {"reaches": [1, 6], "weight": 2}
    sc = parse_scenario(doc)
    assert sc.graph.b.tolist() == [2.0, 0, 0, 0, 0, 2.0, 0, 0, 0, 0]
    assert sc.graph.A[0, 9] == 0.5 and not sc.graph.is_acyclic
    doc["fleet"]["leader"] = {"reaches": "all"}
    assert parse_scenario(doc).graph.b.tolist() == [1.0] * 10


def test_invalid_fleet_fields_are_named(doc):
    bad = copy.deepcopy(doc)
    bad["fleet"]["count"] = 0
    bad["fleet"]["graph"] = {"kind": "random", "p": 2}
    has(problems(bad), "fleet.count", "integer in 1..")
    bad = copy.deepcopy(doc)
    bad["fleet"]["graph"] = {"kind": "random", "p": 2, "seed": 1}
    has(problems(bad), "fleet.graph.p", "[0, 1]")
    bad = copy.deepcopy(doc)
    bad["fleet"]["graph"] = {"kind": "tree"}
    has(problems(bad), "fleet.graph.branching", "missing")
    bad = copy.deepcopy(doc)
    bad["fleet"]["graph"] = "mesh"
    has(problems(bad), "fleet.graph.kind", "unknown 'mesh'")
    bad = copy.deepcopy(doc)
    bad["fleet"]["leader"] = {"reaches": [0, 11]}
    has(problems(bad), "fleet.leader.reaches", "run 1..10")
    bad = copy.deepcopy(doc)
    del bad["fleet"]["spread"]["seed"]
    has(problems(bad), "fleet.spread.seed", "missing")
    bad = copy.deepcopy(doc)
    bad["fleet"]["spread"]["gains.C9"] = 0.1
    has(problems(bad), "fleet.spread.gains.C9", "no such field")
    bad = copy.deepcopy(doc)
    bad["followers"] = []
    has(problems(bad), "followers", "not allowed together with fleet")


def test_template_and_graph_errors_name_fleet_fields(doc):
    bad = copy.deepcopy(doc)
    bad["fleet"]["template"]["gains"]["C2"] = [1, -1, 1]
    has(problems(bad), "fleet.template.gains.C2[1]", "must be > 0, got -1.0 (in followers[0], followers[1], followers[2] and 7 more")
    bad = copy.deepcopy(doc)
    bad["fleet"]["graph"] = {"kind": "random", "p": 0.0, "seed": 3}
    has(problems(bad), "fleet.graph", "no path from the leader to: vessel_2")


def test_example_fleets_load():
    for name, n in (("fleet_10_tree", 10), ("fleet_30_knearest", 30), ("fleet_100_tree", 100)):
        sc = load_scenario(REPO / "scenarios" / f"{name}.yaml")
        assert sc.N == n


def test_simulate_expand_cli(tmp_path):
    out = subprocess.run([sys.executable, str(REPO / "scripts" / "simulate.py"), str(FLEET_10), "--expand"],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    assert parse_scenario(yaml.safe_load(out)).to_yaml() == load_scenario(FLEET_10).to_yaml()
    bad = copy.deepcopy(FLEET_DOC)
    bad["fleet"]["count"] = "many"
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "simulate.py"), str(path), "--expand"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "fleet.count" in proc.stderr


def test_runs_that_do_not_fit_are_refused_before_starting(tmp_path, monkeypatch):
    from fleet_bringup.capacity import distributed_need, distributed_processes, inprocess_need

    assert distributed_processes(10, "node") == (33, 32)      # 3 x 10 + leader + recorder, + supervisor
    assert distributed_processes(10, "vessel")[0] == 13
    assert distributed_processes(30, "all")[0] == 2
    assert distributed_need(10, "node", available_mb=1e6).fits
    need = distributed_need(100, "node", available_mb=1e6)
    assert not need.fits and "DDS participants" in need.problems[0]
    assert "MB of memory" in distributed_need(30, "vessel", available_mb=500).problems[0]
    assert not inprocess_need(100, 31416, available_mb=500).fits and inprocess_need(3, 31416).fits
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "run.py"), str(REPO / "scenarios" / "fleet_100_tree.yaml"),
                           "--group", "node", "--run-dir", str(run_dir)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "does not fit this machine" in proc.stderr and not run_dir.exists()
