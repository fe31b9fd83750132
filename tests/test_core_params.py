"""Scenario -> flat ROS parameters -> core objects is the identity (fleet_core.params)."""

from __future__ import annotations

from pathlib import Path

import pytest

from fleet_core import params as P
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
