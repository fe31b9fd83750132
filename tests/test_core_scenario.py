"""Scenario files: the paper scenario's values, and every validation error with its path."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_allclose, assert_array_equal

from fleet_core.errors import ScenarioError
from fleet_core.scenario import load_scenario, parse_scenario, steps_for

PAPER_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper_example.yaml"
with open(PAPER_SCENARIO, encoding="utf-8") as _fh:
    PAPER_DOC = yaml.safe_load(_fh)


@pytest.fixture
def doc():
    """A deep copy of the parsed paper YAML, to break."""
    return copy.deepcopy(PAPER_DOC)


def problems_of(document):
    with pytest.raises(ScenarioError) as info:
        parse_scenario(document, source="test.yaml")
    err = info.value
    assert err.source == "test.yaml"
    assert str(err).startswith("invalid scenario test.yaml:")
    # every problem appears in the message as "path: reason"
    for path, reason in err.problems:
        assert f"{path}: {reason}" in str(err)
    return err.problems


def assert_problem(problems, path, fragment):
    hits = [reason for p, reason in problems if p == path]
    assert hits, f"no problem at {path!r}; got {problems}"
    assert any(fragment in r for r in hits), f"{path}: {hits} does not mention {fragment!r}"


# --- the paper scenario -----------------------------------------------------------------


def test_paper_scenario_values(paper_scenario):
    sc = paper_scenario
    assert sc.name == "paper_example" and sc.N == 3
    assert sc.control_period == 0.01 and sc.period_ns == 10_000_000
    assert sc.duration == 100 * math.pi
    assert sc.steps == 31416
    assert sc.integrator.method == "rk4" and sc.integrator.substeps == 1
    assert sc.variant == "paper"
    f1, f2, f3 = sc.followers
    assert [f.name for f in sc.followers] == ["vessel_1", "vessel_2", "vessel_3"]
    assert_array_equal(f1.model.M_array, [[14.97, 0, 0], [0, 14.95, 1.49], [0, 1.49, 4.8]])
    assert_array_equal(f2.model.M_array, [[9.99, 0, 0], [0, 9.98, 3.95], [0, 3.95, 4.8]])
    assert_array_equal(f3.model.M_array, [[14.99, 0, 0], [0, 15.05, 2.97], [0, 2.97, 5.94]])
    assert f3.model.coriolis == (15.05, 2.97, 14.99)
    assert f2.model.d11 == (-0.5, -2.0) and f2.model.d == (0.5, -2.0, 1.0)
    assert [f.theta for f in sc.followers] == [-2.0, 0.5, -1.0]
    assert f1.eta0 == (0.8, 1.0, 0.4) and f1.v0 == (0.5, 1.8, -0.1)
    assert f2.eta0 == (0.8, 1.5, 0.0) and f2.v0 == (-1.0, 0.2, -0.4)
    assert f3.eta0 == (0.9, 1.3, 0.1) and f3.v0 == (0.2, -0.1, 0.7)
    assert [f.thetahat0 for f in sc.followers] == [-1.9, 0.6, -0.8]
    assert [f.gains.C1 for f in sc.followers] == [(10, 8, 9), (7, 7, 6), (7, 9, 11)]
    assert [f.gains.C2 for f in sc.followers] == [(3, 1, 7), (3, 2, 7), (5, 6, 6)]
    assert all(f.gains.d_K == 0.05 and f.gains.d_1 == 0.05 for f in sc.followers)
    assert [f.gains.varsigma for f in sc.followers] == [1.5, 0.8, 0.6]
    assert [f.gains.gamma for f in sc.followers] == [0.3, 0.4, 0.5]
    for f in sc.followers:
        assert len(f.quantizer) == 6
        assert all(q.kind == "hysteresis" and q.chi0 == 0.02 and q.delta == 0.05 for q in f.quantizer)
    assert_array_equal(sc.graph.A, [[0, 0, 0], [1, 0, 0], [0, 0, 0]])
    assert_array_equal(sc.graph.b, [1, 0, 1])
    t = 7.5
    assert_allclose(sc.leader.p0(t), [math.sin(0.02 * t + 0.25 * math.pi), math.cos(0.02 * t + math.pi / 6),
                                      0.5 * math.sin(0.02 * t + 0.125 * math.pi)], rtol=1e-15)
    xi = f1.disturbance.value(t)
    assert_allclose(xi, [0.2 * math.sin(0.05 * t + 0.125 * math.pi), 0.1 * math.cos(0.01 * t),
                         0.01 * math.sin(0.02 * t) + 0.01 * math.cos(0.01 * t)], rtol=1e-15)
    assert f2.disturbance.value(t) == xi


def test_paper_scenario_round_trips_and_shortens(paper_scenario):
    again = parse_scenario(yaml.safe_load(paper_scenario.to_yaml()))
    assert again.steps == 31416 and again.followers == paper_scenario.followers
    short = paper_scenario.with_duration(1.0)
    assert short.steps == 100 and short.duration == 1.0
    assert short.followers == paper_scenario.followers


def test_steps_for():
    assert steps_for(100 * math.pi, 0.01) == 31416
    assert steps_for(1.0, 0.01) == 100           # 1.0 / 0.01 = 100.00000000000001 in floats
    assert steps_for(0.3, 0.1) == 3              # 2.9999999999999996
    assert steps_for(0.001, 0.01) == 1


# --- validation errors -------------------------------------------------------------------


def test_missing_key(doc):
    del doc["duration"]
    del doc["followers"][1]["gains"]["gamma"]
    probs = problems_of(doc)
    assert_problem(probs, "duration", "missing")
    assert_problem(probs, "followers[1].gains.gamma", "missing")


def test_unknown_key(doc):
    doc["colour"] = "red"
    doc["followers"][0]["mass"] = 3
    probs = problems_of(doc)
    assert_problem(probs, "colour", "unknown key (allowed: ")
    assert_problem(probs, "followers[0].mass", "unknown key")


def test_publish_derived(doc):
    """publish_derived: true by default, a bool or a named error; with_publish_derived flips it in the document."""
    sc = parse_scenario(doc)
    assert sc.publish_derived is True
    off = sc.with_publish_derived(False)
    assert off.publish_derived is False and off.document["publish_derived"] is False
    assert parse_scenario(dict(off.document)).publish_derived is False
    doc["publish_derived"] = "no"
    assert_problem(problems_of(doc), "publish_derived", "expected true or false, got 'no'")


def test_wrong_shape(doc):
    doc["followers"][1]["M"] = [[1, 0, 0], [0, 1, 0]]      # 2 x 3
    doc["followers"][0]["initial"]["eta"] = [0.8, 1.0]
    doc["followers"][2]["M"] = [[1, 0], [0, 1], [0, 0]]    # 3 x 2
    probs = problems_of(doc)
    assert_problem(probs, "followers[1].M", "expected 3 rows, got 2")
    assert_problem(probs, "followers[0].initial.eta", "expected 3 numbers, got 2")
    assert_problem(probs, "followers[2].M[0]", "expected 3 numbers, got 2")


def test_non_finite_numbers(doc):
    doc["followers"][0]["theta"] = yaml.safe_load(".nan")
    doc["followers"][1]["initial"]["thetahat"] = yaml.safe_load("-.inf")
    doc["followers"][2]["theta"] = "inf"          # not an allowed name in an expression
    doc["control_period"] = "1e400"               # a number, but not finite
    probs = problems_of(doc)
    assert_problem(probs, "followers[0].theta", "must be finite, got nan")
    assert_problem(probs, "followers[1].initial.thetahat", "must be finite, got -inf")
    assert_problem(probs, "followers[2].theta", "cannot read 'inf' as a number")
    assert_problem(probs, "control_period", "must be finite, got inf")


def test_M_not_symmetric(doc):
    doc["followers"][2]["M"][1][2] = 3.0          # m23 = 3.0, m32 = 2.97
    assert_problem(problems_of(doc), "followers[2].M", "must be symmetric (m23 = m32)")


def test_M_not_positive_definite(doc):
    doc["followers"][0]["M"] = [[14.97, 0, 0], [0, 1, 2], [0, 2, 1]]
    assert_problem(problems_of(doc), "followers[0].M", "must be positive definite (eigenvalues [-1.0,")


@pytest.mark.parametrize("delta,fragment", [(1.5, "must lie in (0, 1), got 1.5"), (1.0, "must lie in (0, 1)"),
                                            (0.0, "must lie in (0, 1), got 0.0"), (-0.1, "must lie in (0, 1)")])
def test_delta_outside_unit_interval(doc, delta, fragment):
    doc["quantizer"]["delta"] = delta
    assert_problem(problems_of(doc), "quantizer.delta", fragment)


def test_delta_per_component_and_follower_override(doc):
    doc["quantizer"]["delta"] = [0.05, 0.05, 0.05, 0.05, 0.05, 2.0]
    doc["followers"][1]["quantizer"] = {"kind": "logarithmic", "u_min": 0.01, "delta": 1.2}
    probs = problems_of(doc)
    assert_problem(probs, "quantizer.delta", "must lie in (0, 1)")
    assert_problem(probs, "followers[1].quantizer.delta", "must lie in (0, 1), got 1.2")


@pytest.mark.parametrize("chi0", [0, -0.02])
def test_chi0_not_positive(doc, chi0):
    doc["quantizer"]["chi0"] = chi0
    assert_problem(problems_of(doc), "quantizer.chi0", "must be > 0")


def test_non_positive_gains_period_duration(doc):
    doc["followers"][0]["gains"]["C1"] = [10, 0, 9]
    doc["followers"][1]["gains"]["gamma"] = -0.4
    doc["followers"][2]["gains"]["d_K"] = 0
    doc["followers"][2]["gains"]["C2"] = [5, 6, -6]
    doc["control_period"] = 0
    doc["duration"] = -1
    probs = problems_of(doc)
    assert_problem(probs, "followers[0].gains.C1[1]", "must be > 0, got 0.0")
    assert_problem(probs, "followers[1].gains.gamma", "must be > 0, got -0.4")
    assert_problem(probs, "followers[2].gains.d_K", "must be > 0")
    assert_problem(probs, "followers[2].gains.C2[2]", "must be > 0")
    assert_problem(probs, "control_period", "must be > 0, got 0.0")
    assert_problem(probs, "duration", "must be > 0, got -1.0")


def test_period_whole_nanoseconds_and_duration_at_least_one_period(doc):
    doc["control_period"] = 0.0100000001
    assert_problem(problems_of(doc), "control_period", "whole number of nanoseconds")
    doc = copy.deepcopy(PAPER_DOC)
    doc["duration"] = 0.001
    assert_problem(problems_of(doc), "duration", "must be at least one control period")


def test_unknown_quantizer_kind(doc):
    doc["quantizer"] = {"kind": "fancy", "chi0": 0.02}
    assert_problem(problems_of(doc), "quantizer.kind",
                   "unknown 'fancy', expected one of: identity, uniform, logarithmic, hysteresis")


def test_quantizer_missing_parameter(doc):
    doc["quantizer"] = {"kind": "uniform"}
    assert_problem(problems_of(doc), "quantizer.step", "missing")


def test_unknown_leader_kind(doc):
    doc["leader"] = {"kind": "spiral"}
    assert_problem(problems_of(doc), "leader.kind", "unknown 'spiral', expected one of: sinusoid, line")


def test_leader_variants_validate(doc):
    doc["leader"] = {"kind": "circle", "center": [0, 0], "radius": -1, "rate": 0.1}
    assert_problem(problems_of(doc), "leader.radius", "must be > 0")
    doc["leader"] = {"kind": "circle", "center": [0, 0], "radius": 1, "rate": 0}
    assert_problem(problems_of(doc), "leader.rate", "must be non-zero")
    doc["leader"] = {"kind": "waypoints", "times": [0, 2, 1], "points": [[0, 0, 0], [1, 0, 0], [2, 0, 0]]}
    assert_problem(problems_of(doc), "leader", "times: must be strictly increasing")
    doc["leader"] = {"kind": "line", "start": [0, 0, 0], "velocity": [1, 0]}
    assert_problem(problems_of(doc), "leader.velocity", "expected 3 numbers, got 2")


def test_unreachable_follower(doc):
    doc["graph"]["adjacency"] = [[0, 0, 0], [0, 0, 0], [0, 0, 0]]
    assert_problem(problems_of(doc), "graph", "no path from the leader to: vessel_2")
    doc["graph"]["adjacency"] = [[0, 0, 0], [1, 0, 0]]
    assert_problem(problems_of(doc), "graph.adjacency", "expected 3 rows, got 2")
    doc = copy.deepcopy(PAPER_DOC)
    doc["graph"]["leader_weights"] = [1, 0]
    assert_problem(problems_of(doc), "graph.leader_weights", "expected 3 numbers, got 2")


@pytest.mark.parametrize("text", ["100*pie", "__import__('os')", "1 +", "abs(-1)", "2 // 1"])
def test_bad_expression_string(doc, text):
    doc["duration"] = text
    assert_problem(problems_of(doc), "duration", f"cannot read {text!r} as a number")


def test_expressions_evaluate(doc):
    doc["duration"] = "2*pi/4 + 1 - -1 ** 2"     # -1 ** 2 = -(1 ** 2)
    doc["followers"][0]["initial"]["eta"] = ["pi/6", "-pi", "+0.5"]
    sc = parse_scenario(doc)
    assert sc.duration == 2 * math.pi / 4 + 1 + 1 ** 2
    assert sc.followers[0].eta0 == (math.pi / 6, -math.pi, 0.5)


@pytest.mark.parametrize("name", ["Vessel_1", "vessel-1", "1vessel", "", 7])
def test_bad_follower_name(doc, name):
    doc["followers"][0]["name"] = name
    assert_problem(problems_of(doc), "followers[0].name", "must match ^[a-z][a-z0-9_]*$")


def test_duplicate_names(doc):
    doc["followers"][2]["name"] = "vessel_1"
    assert_problem(problems_of(doc), "followers", "names must be unique, repeated: vessel_1")


def test_integrator_and_controller_fields(doc):
    doc["integrator"] = {"method": "euler", "substeps": 0}
    doc["controller"] = {"variant": "fancy"}
    probs = problems_of(doc)
    assert_problem(probs, "integrator.method", "unknown 'euler', expected one of: rk4, dop853")
    assert_problem(probs, "integrator.substeps", "must be an integer in 1..100000, got 0")
    assert_problem(probs, "controller.variant", "unknown 'fancy', expected one of: paper, frame_consistent")


def test_several_problems_reported_together(doc):
    del doc["name"]
    doc["followers"][1]["M"] = [[1, 0, 0], [0, 1, 0]]
    doc["quantizer"]["delta"] = 3
    doc["followers"][0]["name"] = "Bad Name"
    doc["control_period"] = "pi/0"
    probs = problems_of(doc)
    assert len(probs) >= 5
    assert_problem(probs, "name", "missing")
    assert_problem(probs, "followers[1].M", "expected 3 rows")
    assert_problem(probs, "quantizer.delta", "must lie in (0, 1)")
    assert_problem(probs, "followers[0].name", "must match")
    assert_problem(probs, "control_period", "cannot read 'pi/0'")


def test_document_not_a_mapping():
    assert problems_of([1, 2, 3]) == [("<document>", "expected a mapping, got list")]
    assert_problem(problems_of({"followers": []}), "followers", "expected a non-empty list")


def test_load_scenario_file_errors(tmp_path):
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ScenarioError, match="cannot read") as info:
        load_scenario(missing)
    assert info.value.problems[0][0] == "<file>"
    assert info.value.source == str(missing)
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nfollowers: [1, 2\n", encoding="utf-8")
    with pytest.raises(ScenarioError, match="not valid YAML") as info:
        load_scenario(bad)
    assert info.value.problems[0][0] == "<file>"
    ok = tmp_path / "ok.yaml"
    ok.write_text(yaml.safe_dump(PAPER_DOC), encoding="utf-8")
    assert load_scenario(ok).steps == 31416
    # a ScenarioError is a ValueError
    assert issubclass(ScenarioError, ValueError)


def test_problem_paths_with_identity_quantizer(doc):
    doc["quantizer"] = {"kind": "identity"}
    sc = parse_scenario(doc)
    assert all(q.kind == "identity" for f in sc.followers for q in f.quantizer)
    doc["quantizer"] = {"kind": "identity", "chi0": 0.02}
    assert_problem(problems_of(doc), "quantizer.chi0", "unknown key")
    assert np.isfinite(sc.duration)


@pytest.mark.parametrize("value, reason", [
    ("(-8)**0.5", "not a real number"),
    (10**400, "too large for a float"),
    ("2**5000", "cannot read"),
])
def test_numbers_that_are_not_real_floats_are_errors(value, reason) -> None:  # type: ignore[no-untyped-def]
    import copy

    import yaml as _yaml

    from fleet_core.errors import ScenarioError
    from fleet_core.scenario import parse_scenario

    doc = _yaml.safe_load((Path(__file__).resolve().parents[1] / "scenarios" / "paper_example.yaml").read_text())
    doc = copy.deepcopy(doc)
    doc["followers"][0]["theta"] = value
    with pytest.raises(ScenarioError, match=rf"followers\[0\]\.theta: .*{reason}"):
        parse_scenario(doc)
