"""The Python API (package fleet_api): every example of docs/python_api.md runs, and results have one shape."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "python_api.md"


def _examples() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)


def _needs_ros(block: str) -> bool:
    return "fleet.run(" in block


def test_the_page_has_examples_of_every_entry_point() -> None:
    text = "\n".join(_examples())
    for call in ("fleet.load_scenario(", "fleet.with_fields(", "fleet.scenario_from_dict(", "fleet.simulate(",
                 "fleet.load_run(", "fleet.run(", "fleet.study("):
        assert call in text, call


def test_every_example_without_ros_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """The examples in page order, in one namespace, from the repository's root (as a user's session)."""
    monkeypatch.chdir(ROOT)
    ns: dict[str, Any] = {}
    ran = 0
    for block in _examples():
        if _needs_ros(block):
            continue
        exec(compile(block, str(DOC), "exec"), ns)  # noqa: S102 - the documentation's own examples
        ran += 1
    assert ran >= 5
    # what the examples claim, checked
    assert ns["res"].violated == ["tight"]
    assert ns["first"].first_violation_s == pytest.approx(1.0)
    assert ns["rec"].mode == "lockstep" and ns["rec"].t.shape == (300,)
    assert [r["quantizer.delta"] for r in ns["rows"]] == ["0.01", "0.05", "0.1", "0.2", "0.3"]
    assert all(float(r["req_tracking_bounded"]) for r in ns["rows"])


def test_every_example_with_ros_runs(monkeypatch: pytest.MonkeyPatch, ros_domain: int) -> None:
    """The run example: a free-running run from Python, read back with its ticks and own stamps."""
    import fleet_api.api

    monkeypatch.chdir(ROOT)
    monkeypatch.setattr(fleet_api.api, "DEFAULT_RUN_OPTIONS", ["--domain", str(ros_domain), "--quiet"])
    blocks = _examples()
    ns: dict[str, Any] = {}
    exec(compile(blocks[0], str(DOC), "exec"), ns)  # noqa: S102 - sc
    for block in blocks:
        if _needs_ros(block):
            exec(compile(block, str(DOC), "exec"), ns)  # noqa: S102
    out, free = ns["out"], ns["free"]
    assert out.exit_code == 0, out.log[-3000:]
    assert free.mode == "free" and free["tau"].shape[1:] == (3, 3)
    t, tau = ns["t"], ns["tau"]
    assert len(t) == len(tau) and np.all(np.diff(t) > 0)
    assert len(free.ticks["vessel_1"]) > 100
    assert {r.name for r in free.requirements} == {r.name for r in ns["sc"].requirements}


def test_one_shape_in_process_and_recorded() -> None:
    import fleet_api as fleet

    rec = fleet.load_run(ROOT / "tests" / "fixtures" / "paper_example_3s")
    sim = fleet.simulate(rec.scenario, steps=len(rec.t))
    assert rec.series.keys() == sim.series.keys()
    for name, s in sim.series.items():
        r = rec.series[name]
        assert (s.components, s.units, s.values.shape) == (r.components, r.units, r.values.shape), name
        assert (s.values.view(np.uint64) == r.values.view(np.uint64)).all(), name
    assert rec.messages == sim.messages
    assert [m.rms_tracking_error for m in rec.metrics] == [m.rms_tracking_error for m in sim.metrics]


def test_bad_paths_and_values_are_named_errors() -> None:
    import fleet_api as fleet

    sc = fleet.load_scenario(ROOT / "scenarios" / "paper_example.yaml")
    with pytest.raises(fleet.ScenarioError) as exc:
        fleet.with_fields(sc, {"followers[7].theta": 1})
    assert exc.value.problems[0][0] == "followers[7].theta"
    with pytest.raises(fleet.ScenarioError) as exc:
        fleet.with_fields(sc, {"requirements": {"r": {"formula": "err < 1", "followers": ["nobody"]}}})
    assert exc.value.problems == [("requirements.r.followers[0]", exc.value.problems[0][1])]
    with pytest.raises(fleet.RunError, match="exit status 2"):
        fleet.run(sc, mode="no_such_mode")
