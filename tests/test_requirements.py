"""fleet_core.requirements: STL formulas parsed by RTAMT, evaluated with NumPy / SciPy.

The evaluation is held equal to RTAMT's own discrete-time offline interpreter
on short traces, for every operator supported, to rounding.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fleet_core.errors import RequirementError
from fleet_core.requirements import (SIGNALS, FollowerTrace, Requirement, evaluate_requirements, parse_formula,
                                     parse_requirements, step_counter)

rtamt = pytest.importorskip("rtamt")

PERIOD = 0.5

#: every operator supported, alone and nested (bounds in seconds, whole numbers of PERIOD)
FORMULAS = [
    "err < 0.4", "err <= 0.4", "tau > 0.1", "tau >= 0.1", "err == 0.3", "err !== 0.3",
    "abs(err - tau) < 0.2", "sqrt(err) < 0.6", "exp(err) < 1.5", "pow(err, 2) < 0.1",
    "err + tau < 1", "err * tau < 0.1", "err / (tau + 1) < 0.3",
    "not(err < 0.4)", "err < 0.4 and tau > 0.1", "err < 0.4 or tau > 0.1",
    "(err < 0.4) implies (tau > 0.1)", "(err < 0.4) iff (tau > 0.1)", "(err < 0.4) xor (tau > 0.1)",
    "always(err < 0.7)", "eventually(err < 0.1)", "historically(err < 0.7)", "once(err < 0.1)",
    "always[1:2](err < 0.4)", "always[0:1.5](err < 0.4)", "eventually[0:1](tau > 0.5)",
    "eventually[2:3](err < 0.2)", "historically[0:1](err < 0.5)", "once[0.5:2](tau > 0.6)",
    "always[0:10](err < 0.9)", "eventually[0:10](err > 0.95)",
    "(err < 0.5) until (tau > 0.8)", "(err < 0.5) since (tau > 0.8)",
    "prev(err < 0.5)", "next(err < 0.5)", "rise(err > 0.5)", "fall(err > 0.5)",
    "always[1:2](err < 0.4) implies eventually[0:1](tau > 0.3)",
    "always((err > 0.6) implies eventually[0:1.5](err < 0.3))",
    "always[0:3](eventually[0:1](tau > 0.2) and historically[0:0.5](err < 0.9))",
]


def _rtamt_robustness(text: str, err: np.ndarray, tau: np.ndarray) -> np.ndarray:
    spec = rtamt.StlDiscreteTimeSpecification()
    spec.declare_var("err", "float")
    spec.declare_var("tau", "float")
    spec.set_sampling_period(PERIOD, "s", 0.1)
    spec.spec = text
    spec.parse()
    t = [i * PERIOD for i in range(len(err))]
    out = spec.evaluate({"time": t, "err": [float(x) for x in err], "tau": [float(x) for x in tau]})
    return np.array([r for _, r in out], dtype=np.float64)


def _ours(text: str, err: np.ndarray, tau: np.ndarray) -> np.ndarray:
    env = {"err": err, "tau": tau}
    return parse_formula(text).rob(env, step_counter(PERIOD), len(err))


@pytest.mark.parametrize("text", FORMULAS)
@pytest.mark.parametrize("length", [2, 3, 12, 25])  # RTAMT 0.4.10 fails on one sample
def test_equal_to_rtamt_on_short_traces(text: str, length: int) -> None:
    rng = np.random.default_rng(length)
    err = rng.uniform(0.0, 1.0, length).round(2)  # rounded: ties and == predicates occur
    tau = rng.uniform(0.0, 1.0, length).round(1)
    ours = _ours(text, err, tau)
    theirs = _rtamt_robustness(text, err, tau)
    assert ours.shape == theirs.shape
    both_inf = np.isinf(ours) & np.isinf(theirs) & (np.sign(ours) == np.sign(theirs))
    np.testing.assert_allclose(np.where(both_inf, 0.0, ours), np.where(both_inf, 0.0, theirs), rtol=1e-12,
                               atol=1e-12, err_msg=text)


def test_parse_errors_are_named() -> None:
    with pytest.raises(RequirementError, match="does not parse"):
        parse_formula("always[20:300](err < 0.05")
    with pytest.raises(RequirementError, match="unknown signal 'speed'"):
        parse_formula("always(speed < 2)")
    with pytest.raises(RequirementError, match="not supported"):
        parse_formula("(err < 1) until[0:2] (tau > 1)")


def test_section_problems_have_field_paths() -> None:
    names = ["vessel_1", "vessel_2"]
    doc = {"ok": "always[20:300](err < 0.05)", "bad": "always(err <", "who": {"formula": "err < 1",
           "followers": ["vessel_9"]}, "odd": "always[3:1](err < 1)", "unknown": "always(foo < 1)"}
    reqs, problems = parse_requirements(doc, names)
    assert [r.name for r in reqs] == ["ok"]
    paths = dict(problems)
    assert "does not parse" in paths["requirements.bad"]
    assert "no follower 'vessel_9'" in paths["requirements.who.followers[0]"]
    assert "begin after end" in paths["requirements.odd"]
    assert "unknown signal 'foo'" in paths["requirements.unknown"]


def _trace(err_x: np.ndarray, tau: float = 1.0) -> FollowerTrace:
    K = len(err_x)
    eta = np.zeros((K, 3))
    eta[:, 0] = err_x
    return FollowerTrace(eta=eta, p0=np.zeros((K, 3)), tau=np.full((K, 3), tau), thetahat=np.ones(K),
                         rates={"q_eta": 100.0})


def test_verdict_names_follower_and_first_time() -> None:
    K = 1000
    good = np.full(K, 0.01)
    bad = good.copy()
    bad[700:720] = 0.2  # violated from t = 7 s
    reqs, problems = parse_requirements({"bounded": "always[2:9](err < 0.05)", "rate": "rate_q_eta <= 100"},
                                        ["a", "b"])
    assert not problems
    res = evaluate_requirements(reqs, {"a": _trace(good), "b": _trace(bad)}, 0.01)
    bounded, rate = res
    assert not bounded.holds and rate.holds
    assert [v.follower for v in bounded.violations] == ["b"]
    assert bounded.violations[0].first_violation_s == pytest.approx(7.0)
    assert bounded.robustness == pytest.approx(0.05 - 0.2)
    assert dict((v.follower, v.robustness) for v in bounded.followers)["a"] == pytest.approx(0.04)


def test_every_signal_is_computed() -> None:
    tr = _trace(np.linspace(0, 1, 10))
    for name, sig in SIGNALS.items():
        values = sig.compute(tr)
        assert values.shape == (10,), name
        assert sig.unit and sig.description
    assert Requirement("x", "err < 1", parse_formula("err < 1")).signals == {"err"}
    assert math.isnan(SIGNALS["rate_alpha"].compute(tr)[0])  # not given: nan (compares false)


# --------------------------------------------------------------------------- the scenario section, simulate

ROOT = Path(__file__).resolve().parents[1]


def _paper_doc(requirements: object, duration: float = 2.0) -> dict[str, object]:
    import yaml

    doc = yaml.safe_load((ROOT / "scenarios" / "paper_example.yaml").read_text())
    doc["duration"] = duration
    doc["requirements"] = requirements
    return doc


def test_scenario_section_is_validated_with_field_paths() -> None:
    from fleet_core.errors import ScenarioError
    from fleet_core.scenario import parse_scenario

    sc = parse_scenario(_paper_doc({"bounded": "always[1:2](err < 0.5)",
                                    "two": {"formula": "always(tau < 1e4)", "followers": ["vessel_2"]}}))
    assert [r.name for r in sc.requirements] == ["bounded", "two"]
    assert sc.requirements[1].followers == ("vessel_2",)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(_paper_doc({"a": "always(err <", "b": "always(speed < 1)",
                                   "c": {"formula": "err < 1", "followers": ["vessel_7"]}}))
    paths = dict(exc.value.problems)
    assert set(paths) == {"requirements.a", "requirements.b", "requirements.c.followers[0]"}


def test_simulate_exits_1_naming_the_violated_requirement(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import yaml

    from fleet_bringup.simulate_cli import main

    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(_paper_doc({"loose": "always[1:2](err < 1)", "tight": "always[1:2](err < 0.001)"})))
    assert main([str(path)]) == 1
    out, err = capsys.readouterr()
    assert "requirement(s) violated: tight" in err and "loose" not in err
    assert "| tight |" in out and "VIOLATED: vessel_1 from t = 1.00 s" in out
    path.write_text(yaml.safe_dump(_paper_doc({"loose": "always[1:2](err < 1)"})))
    assert main([str(path), "--json"]) == 0
    assert '"violated": []' in capsys.readouterr().out
    path.write_text(yaml.safe_dump(_paper_doc({"bad": "always[1:2](err < "})))
    assert main([str(path)]) == 2
    assert "requirements.bad: does not parse" in capsys.readouterr().err


def test_study_has_one_robustness_column_per_requirement(tmp_path: Path) -> None:
    import yaml

    from fleet_analysis.study import run_study
    from fleet_analysis.study_file import StudyError, load_study

    study_file = tmp_path / "s.yaml"
    doc = {"base": str(ROOT / "scenarios" / "paper_example.yaml"), "window_start": 1,
           "set": {"duration": 3, "requirements": {"close": "always[2:3](err < 0.3)"}},
           "grid": {"quantizer.delta": [0.05, 0.3]},
           "plots": [{"x": "quantizer.delta", "y": "req_close"}], "table": ["quantizer.delta", "req_close"]}
    study_file.write_text(yaml.safe_dump(doc))
    _, (study,) = load_study(study_file)
    assert study.requirements == ("req_close",)
    run = run_study(study, tmp_path / "out", workers=1)
    assert [r["error"] for r in run.rows] == ["", ""]
    values = [float(r["req_close"]) for r in run.rows]
    assert len(values) == 2 and all(math.isfinite(v) for v in values)
    assert values[0] != values[1]
    doc["plots"] = [{"x": "quantizer.delta", "y": "req_missing"}]
    study_file.write_text(yaml.safe_dump(doc))
    with pytest.raises(StudyError, match="req_missing"):
        load_study(study_file)
