"""Requirements checked on a free-running bag: a tampered tau turns a requirement's margin negative, and check
exits 1 naming it; the untampered bag passes with a positive margin.

One short free-running run of the paper example (made from Python with fleet_api.run), its own ROS_DOMAIN_ID.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from fleet_analysis.verdict import EXIT_PARTIAL
from fleet_bag import open_bag
from ros_harness import PAPER_SCENARIO, claim_domain

pytest.importorskip("rclpy")

ROOT = Path(__file__).resolve().parents[1]
#: |tau| of the paper example stays below this (its peak, at t = 0, is about 1,000 N); the tampered message
#: carries 20,000 N
CAP = 5000.0


def _check(path: Path) -> tuple[int, dict[str, Any]]:
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "check.py"), str(path), "--json"],
                          capture_output=True, text=True, timeout=300)
    return proc.returncode, json.loads(proc.stdout)


def _requirement(doc: dict[str, Any], name: str) -> dict[str, Any]:
    invariants = doc["invariants"]
    rows = invariants if isinstance(invariants, list) else [{"name": k, **v} for k, v in invariants.items()]
    return next(r for r in rows if r["name"] == f"requirement {name}")


def test_a_tampered_tau_violates_the_requirement_and_check_names_it(tmp_path: Path, request: Any) -> None:
    import fleet_api as fleet
    import fleet_api.api
    from fleet_analysis.check import analyse_free_run
    from test_check import rewrite_bag, set_field

    doc = yaml.safe_load(PAPER_SCENARIO.read_text())
    doc["requirements"] = {"tau_cap": f"always(tau < {CAP:g})", "tracks": "always[2:4](err < 0.5)"}
    sc = fleet.scenario_from_dict(doc)
    domain = claim_domain(request.node.nodeid)
    old = fleet_api.api.DEFAULT_RUN_OPTIONS
    fleet_api.api.DEFAULT_RUN_OPTIONS = ["--domain", str(domain), "--quiet"]
    try:
        out = fleet.run(sc, mode="free", group="all", duration=4, run_dir=tmp_path / "free")
    finally:
        fleet_api.api.DEFAULT_RUN_OPTIONS = old
    assert out.exit_code == 0, out.log[-3000:]
    assert out.result is not None and not out.result.violated
    margin = out.result.requirement("tau_cap").robustness
    assert 0 < margin < CAP

    code, report = _check(out.run_dir)
    assert code == 0, report.get("verdict")
    assert _requirement(report, "tau_cap")["passed"]

    bag = out.run_dir / "bag"
    # When the recorder reported samples lost on a topic the invariants read (it may, on a loaded machine), the
    # tampered message may be one of them: check stops there, PARTIAL (exit 3). A loss on a topic they do not
    # read (a node's /fleet/connections report: CI, stop 29) explains nothing: the violation fails (exit 1).
    # Both paths are taken on purpose too, with a loss report written into a copy's metadata.
    metadata = open_bag(bag).metadata
    recorded_report = json.loads(metadata.get("recording_report", "{}"))
    run_lost = any(t in analyse_free_run(out.run_dir).run.read_topics
                   for t in recorded_report.get("lost", {}))

    def with_loss(topic: str) -> dict[str, str]:
        lost = {**recorded_report.get("lost", {}), topic: 2}
        return {"recording_report": json.dumps({**recorded_report, "lost": lost})}

    reports = {}
    for name, extra, partial in (("loss-unread", with_loss("/fleet/connections"), run_lost),
                                 ("loss-read", with_loss("/vessel_1/q_vbar"), True)):
        copy = rewrite_bag(bag, tmp_path / name, set_field(bag, "/vessel_2/tau", 150, "wrench.force.y", 2e4),
                           metadata=extra)
        code, report = reports[name] = _check(copy)
        if partial:
            assert code == EXIT_PARTIAL and not report["complete"], report.get("verdict")
            assert "incomplete recording: samples lost" in report["unchecked"], report["unchecked"]
        else:
            assert code == 1, report.get("verdict")
    if run_lost:
        return  # the tampered message is in the unchecked part of every copy: nothing more to see
    tampered = tmp_path / "loss-unread"
    report = reports["loss-unread"][1]
    res = _requirement(report, "tau_cap")
    assert not res["passed"] and "VIOLATED" in res["reason"] and "vessel_2" in res["reason"], res
    assert "requirement tau_cap" in json.dumps(report.get("verdict")), report.get("verdict")
    assert _requirement(report, "tracks")["passed"]
    recorded = fleet.load_run(tampered)
    assert recorded.requirement("tau_cap").robustness < 0 < margin
    assert [v.follower for v in recorded.requirement("tau_cap").violations] == ["vessel_2"]
