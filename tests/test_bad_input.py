"""Malformed scenario files as a new user writes them, and runs too large for this machine.

Every file that cannot be read or decoded is a named error (ScenarioError; the
commands exit 2 without a traceback); a run whose steps, series memory or bag
size are absurd for this machine is refused before anything starts, with the
estimate printed, unless ``--allow-large`` is given. Nothing here starts a ROS
node (``run.py`` is stopped by the refusal, or runs with ``--prepare-only``).
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from fleet_bringup import machine
from fleet_core import budget
from fleet_core.errors import ScenarioError
from fleet_core.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "scenarios" / "paper_example.yaml"
BASE = yaml.safe_load(PAPER.read_text(encoding="utf-8"))
CLI_TIMEOUT_S = 120


def changed(edit: Callable[[dict[str, Any]], None]) -> str:
    doc = copy.deepcopy(BASE)
    edit(doc)
    return yaml.safe_dump(doc)


#: name -> (file content, (field path, fragment of the reason))
FILES: dict[str, tuple[str | bytes, tuple[str, str]]] = {
    "empty": ("", ("<document>", "expected a mapping, got NoneType")),
    "yaml_syntax": ("name: [unclosed\n", ("<file>", "not valid YAML")),
    "tab_indent": ("name:\n\t- x\n", ("<file>", "not valid YAML")),
    "two_documents": ("name: a\n---\nname: b\n", ("<file>", "not valid YAML")),
    "a_list": ("- 1\n- 2\n", ("<document>", "expected a mapping, got list")),
    "a_string": ("just some words\n", ("<document>", "expected a mapping, got str")),
    "deeply_nested": ("[" * 20000 + "]" * 20000, ("<file>", "nested too deeply")),
    "binary": (b"\x89PNG\r\n\x1a\n\x00\xff\xfe" * 64, ("<file>", "not a UTF-8 text file")),
    "period_text": (changed(lambda d: d.update(control_period="fast")), ("control_period", "cannot read 'fast'")),
    "period_below_1ns": (changed(lambda d: d.update(control_period=1e-300)), ("control_period", "nanoseconds")),
    "duration_list": (changed(lambda d: d.update(duration=[1, 2])), ("duration", "expected a number, got list")),
    "duration_date": (changed(lambda d: d.update(duration="2020-01-01")).replace("'2020-01-01'", "2020-01-01"),
                      ("duration", "got date")),
    "duration_overflow": (changed(lambda d: d.update(duration="10**10**10")), ("duration", "cannot read")),
    "duration_huge_int": (changed(lambda d: d.update(duration=int("9" * 400))), ("duration", "too large")),
    "followers_mapping": (changed(lambda d: d.update(followers={"a": 1})), ("followers", "non-empty list")),
    "follower_number": (changed(lambda d: d["followers"].__setitem__(2, 7)), ("followers[2]", "mapping, got int")),
    "M_ragged": (changed(lambda d: d["followers"][0].update(M=[[1, 2], [3]])), ("followers[0].M", "3 rows")),
    "M_bool": (changed(lambda d: d["followers"][0].update(M=[[True, 0, 0], [0, 1, 0], [0, 0, 1]])),
               ("followers[0].M[0][0]", "expected a number")),
    "gains_null": (changed(lambda d: d["followers"][0].update(gains=None)), ("followers[0].gains", "mapping")),
    "adjacency_text": (changed(lambda d: d["graph"].update(adjacency="1 0; 0 1")), ("graph.adjacency", "rows")),
    "integer_key": (changed(lambda d: d.update({1: 2})), ("1", "unknown key")),
    "substeps_absurd": (changed(lambda d: d.update(integrator={"method": "rk4", "substeps": 10**12})),
                        ("integrator.substeps", "integer in 1..")),
}


def write(tmp_path: Path, name: str, content: str | bytes) -> Path:
    p = tmp_path / f"{name}.yaml"
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, encoding="utf-8")
    return p


@pytest.mark.parametrize("name", sorted(FILES))
def test_malformed_file_is_a_named_error(name: str, tmp_path: Path) -> None:
    content, (path, fragment) = FILES[name]
    p = write(tmp_path, name, content)
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    err = info.value
    assert err.source == str(p)
    hits = [reason for where, reason in err.problems if where == path]
    assert any(fragment in r for r in hits), f"{name}: expected {path}: ...{fragment}..., got {err.problems}"


def test_not_a_file(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.yaml")
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario(tmp_path)
    with pytest.raises(ScenarioError, match="not a regular file"):
        load_scenario("/dev/zero")  # endless: never read
    big = tmp_path / "big.yaml"
    with big.open("wb") as fh:
        fh.truncate(budget.MAX_STEPS)  # a sparse 100 MB file
    with pytest.raises(ScenarioError, match="larger than any scenario"):
        load_scenario(big)


# ---------------------------------------------------------------- run size


def test_estimate_of_the_paper_example_by_hand() -> None:
    sc = load_scenario(PAPER)
    est = budget.estimate(sc)
    assert est.steps == 31416
    # 3 followers x (10 three-vectors + 2 scalars) + p0, p0_dot: 102 float64 per step
    assert est.series_bytes == 31416 * 102 * 8
    # 3 x 11 per-step topics + p0, p0_dot, tick; the recorded full bag has 1,138,784 (+ sparse /clock)
    assert est.messages == 31416 * 36
    assert est.bag_bytes == 31416 * 36 * 112
    # the paper example fits any machine
    assert budget.refusals(est, available_memory=machine.available_memory(), bag_dir=Path("/tmp"),
                           free_disk=machine.free_disk(Path("/tmp"))) == []


def test_refusals_name_what_does_not_fit(tmp_path: Path) -> None:
    sc = load_scenario(PAPER)
    # 10 MB of memory, 50 MB of free disk
    why = budget.refusals(budget.estimate(sc), available_memory=10_000_000, bag_dir=tmp_path / "run",
                          free_disk=50_000_000)
    assert len(why) == 2
    assert "memory" in why[0] and "10 MB" in why[0]
    assert "bag needs about 127 MB" in why[1] and "50 MB free" in why[1]
    assert budget.refusals(budget.estimate(sc), available_memory=None) == []
    too_many = budget.refusals(budget.estimate(sc, budget.MAX_STEPS + 1), available_memory=None)
    assert too_many == [f"{budget.MAX_STEPS + 1:,} steps is more than {budget.MAX_STEPS:,}"]


# ---------------------------------------------------------------- the commands


def cli(script: str, *args: str | Path) -> subprocess.CompletedProcess[str]:
    # refused before anything starts; were anything to, run.py would lock a free domain of its own
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.run([sys.executable, str(REPO / "scripts" / script), *map(str, args)], capture_output=True,
                          text=True, timeout=CLI_TIMEOUT_S, cwd=REPO, env=env)


def assert_refused(proc: subprocess.CompletedProcess[str], *fragments: str) -> None:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.startswith("error: "), proc.stderr
    for f in fragments:
        assert f in proc.stderr, proc.stderr


@pytest.mark.parametrize("name", ["binary", "deeply_nested", "a_list", "yaml_syntax", "period_below_1ns"])
def test_commands_exit_2_without_traceback(name: str, tmp_path: Path) -> None:
    content, (path, fragment) = FILES[name]
    p = write(tmp_path, name, content)
    assert_refused(cli("simulate.py", p), str(p), fragment)
    run_dir = tmp_path / "run"
    assert_refused(cli("run.py", p, "--run-dir", run_dir, "--prepare-only"), str(p), fragment)
    assert not run_dir.exists()


def test_respawn_without_the_derived_topics_is_refused(tmp_path: Path) -> None:
    """--respawn resumes a controller from its last published thetahat: refused with --no-publish-derived."""
    run_dir = tmp_path / "run"
    proc = cli("run.py", PAPER, "--respawn", "--no-publish-derived", "--run-dir", run_dir, "--prepare-only")
    assert_refused(proc, "--respawn", "thetahat", "--no-publish-derived")
    assert not run_dir.exists()


def test_absurd_runs_are_refused_with_the_estimate(tmp_path: Path) -> None:
    huge = write(tmp_path, "huge", changed(lambda d: d.update(duration=1e9)))
    proc = cli("simulate.py", huge)
    assert_refused(proc, "absurd for this machine", "100,000,000,000 steps", "TB of memory for the series",
                   "--allow-large")
    run_dir = tmp_path / "run"
    proc = cli("run.py", PAPER, "--steps", "200000000", "--run-dir", run_dir, "--prepare-only")
    assert_refused(proc, "200,000,000 steps", "a bag of about", "--allow-large")
    assert not run_dir.exists()
    # the flag lets a large (here: not absurd, merely refused) size through: prepare-only writes the plan
    proc = cli("run.py", PAPER, "--steps", "200000000", "--run-dir", run_dir, "--prepare-only", "--allow-large",
               "--no-record")
    assert proc.returncode == 0, proc.stderr
    assert (run_dir / "nodes.yaml").is_file()
