"""Model error (fleet_core.thrusters, ``plant_model:`` / ``thrusters:``): hand-computed values, field paths,
bit-identity without them, and the plant parameters of a distributed run."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fleet_core.errors import ScenarioError
from fleet_core.integrators import IntegratorSpec, Plant, integrate_period
from fleet_core.params import plant_from_parameters, plant_parameters
from fleet_core.scenario import parse_scenario
from fleet_core.signals import SinusoidSignal
from fleet_core.simulator import simulate
from fleet_core.thrusters import NO_LIMIT, Thrusters, lag_response, saturate
from fleet_core.vessel import VesselModel

from ros_harness import PAPER_SCENARIO, REPO_ROOT


def _doc(**follower1: Any) -> dict[str, Any]:
    doc = yaml.safe_load(PAPER_SCENARIO.read_text(encoding="utf-8"))
    doc["followers"][1].update(follower1)
    return doc


def test_saturate_and_lag_response_hand_computed() -> None:
    assert saturate((5.0, -5.0, 0.5), (2.0, 3.0, NO_LIMIT)) == (2.0, -3.0, 0.5)
    # lag 0.1 s over h = 0.1 s from 0 towards 1: end 1 - e^-1 = 0.6321205588285577, mean 1 - (1 - e^-1) = e^-1
    mean, end = lag_response((0.0, 0.0, 2.0), (1.0, -2.0, 2.0), 0.1, 0.1)
    assert end == pytest.approx((1 - math.exp(-1), -2 * (1 - math.exp(-1)), 2.0), abs=1e-15)
    assert mean == pytest.approx((math.exp(-1), -2 * math.exp(-1), 2.0), abs=1e-15)
    assert lag_response((3.0, 3.0, 3.0), (1.0, 2.0, 3.0), 0.01, 0.0) == ((1.0, 2.0, 3.0), (1.0, 2.0, 3.0))


def test_thrusters_on_a_free_mass() -> None:
    """A unit mass, no damping: v after h under the lagged thrust = its integral over [0, h], by hand."""
    model = VesselModel.from_arrays(np.eye(3), (0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0, 0.0))
    plant = Plant(model, 0.0, SinusoidSignal.zero())
    spec = IntegratorSpec("rk4", 10)
    state = (0.0,) * 6
    lag, T = 0.5, 0.2
    th = Thrusters((1.0, NO_LIMIT, NO_LIMIT), lag)
    out, applied = th.integrate(plant, state, (0.0, 0.0, 0.0), (4.0, 0.0, 0.0), 0.0, T, spec)  # type: ignore[arg-type]
    # surge command 4 N saturated to 1 N; tau_a(t) = 1 - e^(-t/lag); v(T) = T - lag (1 - e^(-T/lag))
    assert applied[0] == pytest.approx(1 - math.exp(-T / lag), abs=1e-15)
    assert out[3] == pytest.approx(T - lag * (1 - math.exp(-T / lag)), abs=1e-15)
    # no lag: the saturated command at once, exactly integrate_period's
    out0, applied0 = Thrusters((1.0, NO_LIMIT, NO_LIMIT)).integrate(plant, state, (0.0, 0.0, 0.0),  # type: ignore[arg-type]
                                                                  (4.0, 0.0, 0.0), 0.0, T, spec)
    assert applied0 == (1.0, 0.0, 0.0)
    assert out0 == integrate_period(plant, state, (1.0, 0.0, 0.0), 0.0, T, spec)  # type: ignore[arg-type]


def test_fields_are_read_and_errors_name_them() -> None:
    sc = parse_scenario(_doc(plant_model={"M": {"scale": 1.2}, "damping": {"d": [1, 2, 3]}},
                             thrusters={"saturation": [10, 20, 5], "lag": 0.1}))
    f = sc.followers[1]
    assert f.plant_model is not None and f.thrusters == Thrusters((10.0, 20.0, 5.0), 0.1)
    assert f.plant_model.M[0][0] == pytest.approx(9.99 * 1.2) and f.plant_model.d == (1.0, 2.0, 3.0)
    assert f.plant_model.coriolis == f.model.coriolis and f.plant_model.d11 == f.model.d11
    assert f.plant.model is f.plant_model and sc.law(1).model is f.model  # the controller keeps its model
    bad = [
        ({"plant_model": {"mass": 2}}, "followers[1].plant_model.mass: unknown key"),
        ({"plant_model": {"M": {"scale": -1}}}, "followers[1].plant_model.M.scale: must be > 0"),
        ({"plant_model": {"M": [[1, 2, 0], [2, 1, 0], [0, 0, 1]]}}, "followers[1].plant_model.M: must be symmetric "
                                                                   "positive definite"),
        ({"plant_model": {"damping": {"d": [1, 2]}}}, "followers[1].plant_model.damping.d: expected 3 numbers"),
        ({"thrusters": {}}, "followers[1].thrusters: give saturation and/or lag"),
        ({"thrusters": {"saturation": [1, 0, 1]}}, "followers[1].thrusters.saturation[1]: must be > 0"),
        ({"thrusters": {"lag": -0.1}}, "followers[1].thrusters.lag: must be >= 0"),
    ]
    for fields, message in bad:
        with pytest.raises(ScenarioError) as exc:
            parse_scenario(_doc(**fields))
        assert message in str(exc.value), str(exc.value)


def test_no_model_error_fields_is_bit_identical_and_a_zero_mismatch_too() -> None:
    base = parse_scenario(yaml.safe_load(PAPER_SCENARIO.read_text(encoding="utf-8"))).with_duration(2.0)
    same = parse_scenario(_doc(plant_model={"M": {"scale": 1}})).with_duration(2.0)
    a, b = simulate(base), simulate(same)
    for name in ("eta", "tau", "thetahat"):
        assert np.array_equal(a[name].view(np.uint64), b[name].view(np.uint64)), name
    # the parameter files of a run without the fields are as they were: no thrusters.* entries
    assert not any(k.startswith("thrusters.") for k in plant_parameters(base, 1))


def test_model_error_changes_the_run_and_reaches_the_plant_parameters() -> None:
    sc = parse_scenario(_doc(plant_model={"M": {"scale": 1.5}}, thrusters={"saturation": 30, "lag": 0.2}))
    sc = sc.with_duration(2.0)
    base = parse_scenario(yaml.safe_load(PAPER_SCENARIO.read_text(encoding="utf-8"))).with_duration(2.0)
    run, ref = simulate(sc), simulate(base)
    assert not np.array_equal(run["eta"][:, 1], ref["eta"][:, 1])
    assert np.array_equal(run["eta"][:, 0], ref["eta"][:, 0])  # vessel_1 leads vessel_2: it is unchanged
    p = plant_parameters(sc, 1)
    assert p["M"][0] == pytest.approx(9.99 * 1.5) and p["thrusters.saturation"] == [30.0, 30.0, 30.0]
    cfg = plant_from_parameters(p)
    assert cfg.thrusters == Thrusters((30.0, 30.0, 30.0), 0.2) and cfg.plant.model == sc.followers[1].plant_model


def test_the_model_error_study_file_and_its_tables(tmp_path: Path) -> None:
    from fleet_analysis.study import StudyRun
    from fleet_analysis.study_file import StudyError, check_points, load_study, point_document, points
    from fleet_analysis.tables import replace_between, study_table, table_markers

    _, studies = load_study(REPO_ROOT / "studies" / "model_error.yaml")
    by_name = {s.name: s for s in studies}
    for s in studies:
        check_points(s)  # every point is a valid scenario
    mm = by_name["model_mismatch"]
    assert mm.table[:2] == ("mass", "damping")
    pts = points(mm)
    doc = point_document(mm.base_document, pts[-1].edits)  # mass +50 %, damping +50 %
    sc = parse_scenario(doc)
    assert sc.followers[2].plant_model is not None
    assert sc.followers[2].plant_model.M[2][2] == pytest.approx(5.94 * 1.5)
    assert sc.followers[2].plant_model.d11 == pytest.approx((1.5, -7.5))
    run = StudyRun(mm, tmp_path / "t.csv", [{"mass": "+50%", "damping": "0%", "rms_error_mean": "0.0231234",
                                             "rms_error_max": "", "max_error": "1", "peak_tau": "948.7",
                                             "diverged": "False"}], 1, 0)
    md = study_table(run, mm.table)
    assert md.splitlines()[2] == "| +50% | 0% | 0.0231 |  | 1 | 949 | False |"
    readme = tmp_path / "r.md"
    begin, end = table_markers("model_mismatch")
    readme.write_text(f"a\n{begin}\nold\n{end}\nb\n")
    assert replace_between(readme, begin, end, md)
    assert readme.read_text() == f"a\n{begin}\n{md}{end}\nb\n"
    assert not replace_between(readme, "<!-- x -->", "<!-- y -->", md, required=False)  # no such markers
    bad = tmp_path / "bad.yaml"
    bad.write_text(f"base: {PAPER_SCENARIO}\ngrid: {{quantizer.delta: [0.1]}}\ntable: [quantizer.delta, rms]\n")
    with pytest.raises(StudyError, match="table: 'rms' is neither a parameter"):
        load_study(bad)
