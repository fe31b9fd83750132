"""Scenario -> flat ROS parameters -> core objects is the identity (fleet_core.params)."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet_core import params as P
from fleet_core.controller import GAIN_FIELDS
from fleet_core.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", sorted(p.stem for p in (ROOT / "scenarios").glob("*.yaml")))
def test_round_trip_of_every_node_configuration(name: str) -> None:
    sc = load_scenario(ROOT / "scenarios" / f"{name}.yaml")
    assert P.leader_from_parameters(P.leader_parameters(sc)) == sc.leader
    for i, f in enumerate(sc.followers):
        plant = P.plant_from_parameters(P.plant_parameters(sc, i))
        assert plant.plant == f.plant
        assert plant.eta0 == f.eta0 and plant.v0 == f.v0
        assert plant.integrator == sc.integrator
        assert P.quantizer_from_parameters(P.quantizer_parameters(sc, i)).specs == f.quantizer
        ctrl = P.controller_from_parameters(P.controller_parameters(sc, i))
        ref = sc.law(i)
        assert ctrl.law.cbar1 == ref.cbar1 and ctrl.law.cbar2 == ref.cbar2
        assert ctrl.law.in_weights == ref.in_weights and ctrl.law.h == ref.h
        assert ctrl.neighbours == tuple(sc.followers[k].name for k, _ in sc.graph.in_neighbours(i))
        assert ctrl.thetahat0 == f.thetahat0
        assert ctrl.alpha_sweeps == (1 if sc.graph.is_acyclic else sc.graph.jacobi_sweeps())


def test_other_trajectories_round_trip(paper_scenario) -> None:  # type: ignore[no-untyped-def]
    from fleet_core.leader import CircleTrajectory, LineTrajectory, WaypointTrajectory

    for tr in (LineTrajectory((0.0, 1.0, 0.0), (0.1, 0.2, 0.0)),
               CircleTrajectory((1.0, 2.0), 3.0, -0.05, 0.5),
               WaypointTrajectory((0.0, 10.0, 20.0), ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 1.5)))):
        sc = paper_scenario
        object.__setattr__(sc, "leader", tr)
        assert P.leader_from_parameters(P.leader_parameters(sc)) == tr


def test_bad_parameter_sets_name_the_parameter() -> None:
    sc = load_scenario(ROOT / "scenarios" / "paper_example.yaml")
    p = P.plant_parameters(sc, 0)
    p["M"] = [1.0, 2.0]
    with pytest.raises(ValueError, match="M: expected 9 numbers"):
        P.plant_from_parameters(p)
    c = P.controller_parameters(sc, 1)
    c["neighbour_weights"] = [1.0, 2.0, 3.0][:0] or [0.0]
    c["neighbours"] = ["a", "b"]
    with pytest.raises(ValueError, match="neighbour_weights"):
        P.controller_from_parameters(c)
    lp = P.leader_parameters(sc)
    lp["trajectory.kind"] = "spiral"
    with pytest.raises(ValueError, match="trajectory.kind: unknown 'spiral'"):
        P.leader_from_parameters(lp)


# --- the tables of trajectory kinds, disturbance kinds and integrators: every entry reaches its node ----------


def test_every_trajectory_kind_parses_and_writes_only_declared_parameters(paper_scenario) -> None:  # type: ignore[no-untyped-def]
    """Each kind of fleet_core.leader.TRAJECTORY_KINDS: its docs example section parses, the leader node's flat
    parameters it writes are all declared (TRAJECTORY_PARAMS) and read back to the same trajectory."""
    from fleet_core.leader import TRAJECTORY_KINDS, TRAJECTORY_PARAMS, trajectory_kind_of
    from fleet_core.scenario import parse_scenario

    examples = {"sinusoid": paper_scenario.document["leader"],
                "line": {"kind": "line", "start": [0, 1, 0], "velocity": [0.1, 0.2, 0]},
                "circle": {"kind": "circle", "center": [1, 2], "radius": 3, "rate": -0.05, "phase": 0.5},
                "waypoints": {"kind": "waypoints", "times": [0, 10, 20], "points": [[0, 0, 0], [1, 0, 0], [1, 1, 1.5]]}}
    assert set(examples) == set(TRAJECTORY_KINDS), "a new trajectory kind: give it an example here"
    declared = {d.name for d in TRAJECTORY_PARAMS}
    for name, section in examples.items():
        doc = dict(paper_scenario.document)
        doc["leader"] = section
        sc = parse_scenario(doc)
        assert trajectory_kind_of(sc.leader).name == name
        flat = P.leader_parameters(sc)
        assert set(flat) - {"control_period"} <= declared, sorted(set(flat) - declared)
        assert P.leader_from_parameters(flat) == sc.leader
    with pytest.raises(P.ParameterError, match="trajectory.kind: unknown 'spiral', expected one of: sinusoid"):
        P.leader_from_parameters({"trajectory.kind": "spiral"})


def test_every_disturbance_kind_and_integrator_reaches_the_plant_node(paper_scenario) -> None:  # type: ignore[no-untyped-def]
    from fleet_core.integrators import INTEGRATOR_PARAMS, INTEGRATORS
    from fleet_core.scenario import parse_scenario
    from fleet_core.signals import DISTURBANCE_KINDS, signal_kind_decls

    declared = {d.name for d in (*INTEGRATOR_PARAMS, *signal_kind_decls("disturbance", ""))}
    for dist in DISTURBANCE_KINDS:
        for method in INTEGRATORS:
            doc = dict(paper_scenario.document)
            doc["integrator"] = {"method": method}
            if dist != paper_scenario.document["disturbance"]["kind"]:
                doc["disturbance"] = {"kind": dist}
            sc = parse_scenario(doc)
            flat = P.plant_parameters(sc, 0)
            assert {k for k in flat if k.startswith(("integrator.", "disturbance."))} <= declared
            back = P.plant_from_parameters(flat)
            assert back.plant == sc.followers[0].plant and back.integrator == sc.integrator
    bad = P.plant_parameters(paper_scenario, 0)
    bad["disturbance.kind"] = "gusts"
    with pytest.raises(P.ParameterError, match="disturbance.kind: unknown 'gusts', expected one of: none, sinusoid"):
        P.plant_from_parameters(bad)


@pytest.mark.parametrize("name", [f.name for f in GAIN_FIELDS])
def test_every_gain_field_is_one_declaration(name: str, paper_scenario) -> None:  # type: ignore[no-untyped-def]
    """fleet_core.controller.GAIN_FIELDS: the scenario check, the controller's flat parameter and its declared
    ParamDecl (range, default) come from one Field."""
    import copy

    from fleet_core.controller import GAIN_FIELDS, GAIN_PARAMS
    from fleet_core.errors import ScenarioError
    from fleet_core.scenario import parse_scenario

    f = next(g for g in GAIN_FIELDS if g.name == name)
    flat = P.controller_parameters(paper_scenario, 0)
    decl = next(d for d in GAIN_PARAMS if d.name == f"gains.{name}")
    assert type(decl.default) is type(flat[decl.name])  # a parameter file's value has the declared type
    assert (decl.low, decl.high) == ((None, None) if f.size else f.bounds())
    doc = copy.deepcopy(dict(paper_scenario.document))
    doc["followers"][1]["gains"][name] = [1.0, -1.0, 1.0] if f.size else -1.0
    with pytest.raises(ScenarioError) as err:
        parse_scenario(doc)
    where = f"followers[1].gains.{name}" + ("[1]" if f.size else "")
    assert any(p == where and "must be > 0" in why for p, why in err.value.problems), err.value.problems
    flat[decl.name] = [1.0, 0.0, 1.0] if f.size else 0.0
    with pytest.raises(P.ParameterError, match=rf"gains.{name}: must be > 0"):
        P.controller_from_parameters(flat)


def _follower_fields() -> list[tuple[str, str, object, str, str]]:
    """(field path in followers[1], bad value, node ("plant" / "controller"), flat key, reason) of each field of a
    follower declared once outside the kinds' tables."""
    return [
        ("theta", float("inf"), "plant", "theta", "must be finite"),
        ("initial.eta", [0.0, "1/0", 0.0], "plant", "initial.eta", "cannot read"),
        ("thrusters.lag", -0.5, "plant", "thrusters.lag", "must be >= 0"),
        ("thrusters.saturation", [1.0, -2.0, 1.0], "plant", "thrusters.saturation", "must be > 0"),
    ]


@pytest.mark.parametrize("path, bad, node, key, reason", _follower_fields())
def test_every_follower_field_is_one_declaration(path: str, bad: object, node: str, key: str, reason: str,
                                                 paper_scenario) -> None:  # type: ignore[no-untyped-def]
    """theta, initial.*, thrusters.*: the scenario check and the plant node's parameter (its declared default,
    type and range) come from one Field (fleet_core.vessel, fleet_core.thrusters, fleet_core.params.PLANT_PARAMS)."""
    import copy

    from fleet_core.errors import ScenarioError
    from fleet_core.scenario import parse_scenario

    doc = copy.deepcopy(dict(paper_scenario.document))
    fdoc = doc["followers"][1]
    if path.startswith("thrusters."):
        fdoc["thrusters"] = {"lag": 0.1, "saturation": [5.0, 5.0, 5.0]}
    good = parse_scenario(copy.deepcopy(doc))
    flat = P.plant_parameters(good, 1)
    decl = next(d for d in P.PLANT_PARAMS if d.name == key)
    assert type(decl.default) is type(flat[key])
    section, _, leaf = path.rpartition(".")
    (fdoc[section] if section else fdoc)[leaf] = bad
    with pytest.raises(ScenarioError) as err:
        parse_scenario(doc)
    assert any(p.startswith(f"followers[1].{path}") and reason in why for p, why in err.value.problems), \
        err.value.problems
    if isinstance(bad, list) and all(isinstance(x, float) for x in bad):
        flat[key] = bad
        with pytest.raises(P.ParameterError, match=rf"{key}: must be >= 0"):  # 0 stands for no limit there
            P.plant_from_parameters(flat)
    elif isinstance(bad, float):
        flat[key] = bad
        with pytest.raises(P.ParameterError, match=rf"{key}: {reason}"):
            P.plant_from_parameters(flat)


def test_control_period_and_thetahat_are_one_declaration(paper_scenario) -> None:  # type: ignore[no-untyped-def]
    """control_period (fleet_core.timing.CONTROL_PERIOD) and initial.thetahat (fleet_core.controller): the
    scenario check, every node's flat parameter and the declared ParamDecl come from one Field."""
    import copy

    from fleet_core.errors import ScenarioError
    from fleet_core.scenario import parse_scenario
    from fleet_core.timing import CONTROL_PERIOD, CONTROL_PERIOD_PARAM

    assert (CONTROL_PERIOD_PARAM.low, CONTROL_PERIOD_PARAM.high) == CONTROL_PERIOD.bounds()
    doc = copy.deepcopy(dict(paper_scenario.document))
    doc["control_period"] = 0.0
    with pytest.raises(ScenarioError) as err:
        parse_scenario(doc)
    assert ("control_period", "must be > 0, got 0.0") in err.value.problems
    for flat, build in ((P.plant_parameters(paper_scenario, 0), P.plant_from_parameters),
                        (P.controller_parameters(paper_scenario, 0), P.controller_from_parameters)):
        assert type(flat["control_period"]) is type(CONTROL_PERIOD_PARAM.default)
        flat["control_period"] = -1.0
        with pytest.raises(P.ParameterError, match="control_period: must be > 0"):
            build(flat)
    doc = copy.deepcopy(dict(paper_scenario.document))
    doc["followers"][0]["initial"]["thetahat"] = "pi/0"
    with pytest.raises(ScenarioError) as err:
        parse_scenario(doc)
    assert any(p == "followers[0].initial.thetahat" for p, _ in err.value.problems)
    decl = next(d for d in P.CONTROLLER_INITIAL_PARAMS if d.name == "initial.thetahat")
    assert type(decl.default) is type(P.controller_parameters(paper_scenario, 0)["initial.thetahat"])


def test_the_graph_fields_are_one_declaration(paper_scenario) -> None:  # type: ignore[no-untyped-def]
    """fleet_core.graph's fields: the scenario's graph check, the controller's row of the graph (flat parameters)
    and their ParamDecls (default, type, range) come from one declaration each."""
    import copy

    from fleet_core.errors import ScenarioError
    from fleet_core.graph import ALPHA_SWEEPS, FOLLOWERS, WEIGHT
    from fleet_core.scenario import parse_scenario

    flat = P.controller_parameters(paper_scenario, 0)
    decls = {d.name: d for d in P.GRAPH_PARAMS}
    assert set(decls) <= set(flat)
    for name, d in decls.items():
        assert type(d.default) is type(flat[name]), name
    assert (decls["followers"].low, decls["followers"].high) == FOLLOWERS.bounds()
    assert (decls["alpha_sweeps"].low, decls["alpha_sweeps"].high) == ALPHA_SWEEPS.bounds()
    assert (decls["leader_weight"].low, decls["leader_weight"].high) == WEIGHT.bounds()
    doc = copy.deepcopy(dict(paper_scenario.document))
    doc["graph"]["leader_weights"][0] = -1.0
    with pytest.raises(ScenarioError) as err:
        parse_scenario(doc)
    assert any(p == "graph" and "non-negative (>= 0)" in why for p, why in err.value.problems), err.value.problems
    for key, bad, why in (("leader_weight", -1.0, "must be >= 0"), ("followers", 0, "must be >= 1"),
                          ("alpha_sweeps", int(ALPHA_SWEEPS.high or 0) + 1, "must lie in")):
        wrong = dict(flat, **{key: int(bad) if isinstance(flat[key], int) else bad})
        with pytest.raises(P.ParameterError, match=f"{key}: {why}"):
            P.controller_from_parameters(wrong)
