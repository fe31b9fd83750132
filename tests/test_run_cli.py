"""scripts/run.py as a command: --prepare-only output and refused input.

* ``--prepare-only`` writes the run directory and starts nothing: one params
  file per node, each a ROS 2 parameter file (top key the node's fully
  qualified name, then ``ros__parameters``) that rcl itself loads, and
  ``nodes.yaml`` naming every node and its file.
* Bad input (``--domain`` outside 0..232, ``--steps 0``, ...) exits with
  status 2 before anything is created or started.

Each test has its own ROS_DOMAIN_ID (ros_harness.claim_domain).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import yaml

from fleet_core.scenario import load_scenario

from ros_harness import (
    EXIT_BAD_INPUT, EXIT_OK, PAPER_SCENARIO, RosProbe, claim_domain, expected_node_fqns, flatten, processes_mentioning, run_cli,
)

pytestmark = pytest.mark.timeout(300)

CLI_TIMEOUT_S = 60.0
#: Parameters rclpy declares on every node by itself.
RCLPY_BUILTIN = {"use_sim_time", "start_type_description_service"}


def _python_value(value: Any) -> Any:
    """A parameter value as rclpy returns it, comparable with the YAML value."""
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return list(value)
    return value


def test_prepare_only_writes_loadable_parameter_files(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    scenario = load_scenario(PAPER_SCENARIO)
    run_dir = tmp_path / "prepared"
    result = run_cli(PAPER_SCENARIO, ["--prepare-only", "--duration", "10", "--run-dir", str(run_dir),
                                      "--domain", str(domain)],
                     domain=domain, timeout=CLI_TIMEOUT_S, cwd=tmp_path)
    assert result.returncode == EXIT_OK, result.describe()
    # nothing ran: no process, no log, no bag
    assert not processes_mentioning(str(run_dir))
    assert not (run_dir / "logs").exists() or not list((run_dir / "logs").iterdir())
    assert not (run_dir / "bag").exists()

    nodes_doc = yaml.safe_load((run_dir / "nodes.yaml").read_text())
    entries = [*nodes_doc["nodes"], nodes_doc["lockstep"]]
    fqns = {f"{e['namespace'].rstrip('/')}/{e['name']}" for e in entries}
    assert fqns == expected_node_fqns(scenario) | {"/lockstep"}
    assert nodes_doc["run"]["steps"] == 1000
    for e in entries:
        assert {"package", "executable", "namespace", "name", "params_file"} <= set(e), e

    params_files = sorted((run_dir / "params").glob("*.yaml"))
    assert {str(p.relative_to(run_dir)) for p in params_files} == {e["params_file"] for e in entries}
    expected: dict[str, dict[str, Any]] = {}
    for e in entries:
        fqn = f"{e['namespace'].rstrip('/')}/{e['name']}"
        doc = yaml.safe_load((run_dir / e["params_file"]).read_text())
        assert isinstance(doc, dict) and list(doc) == [fqn], f"{e['params_file']}: top keys {list(doc)}"
        assert list(doc[fqn]) == ["ros__parameters"], f"{e['params_file']}: {list(doc[fqn])}"
        assert isinstance(doc[fqn]["ros__parameters"], dict)
        expected[fqn] = flatten(doc[fqn]["ros__parameters"])
    assert expected["/lockstep"]["steps"] == 1000
    assert expected["/vessel_1/controller"]["leader_weight"] == 1.0

    # loadable by ROS: rcl parses every file (--params-file) and each node gets exactly
    # its file's values as overrides (keyed by its fully qualified name)
    pytest.importorskip("rclpy", reason="needs the ROS 2 venv: scripts/bootstrap.sh && . scripts/env.sh")
    args = ["--ros-args"]
    for p in params_files:
        args += ["--params-file", str(p)]
    with RosProbe(domain, args=args) as probe:
        for fqn, values in expected.items():
            ns, _, name = fqn.rpartition("/")
            node = probe.create_node(name, namespace=ns or "/", enable_rosout=False, start_parameter_services=False,
                                     automatically_declare_parameters_from_overrides=True)
            names = node.list_parameters([], 0).names  # 0: any depth
            got = {n: _python_value(node.get_parameter(n).value) for n in names}
            # rclpy declares these on every node; all others come from the file
            assert set(got) - RCLPY_BUILTIN == set(values) - RCLPY_BUILTIN, f"{fqn}: {sorted(set(got) ^ set(values))}"
            assert set(values) <= set(got)
            for key, want in values.items():
                assert got[key] == want, f"{fqn} {key}: ROS loaded {got[key]!r}, file says {want!r}"


@pytest.mark.parametrize(("args", "mentions"), [
    (["--domain", "233"], "--domain"),
    (["--domain=-1"], "--domain"),
    (["--steps", "0"], "--steps"),
    (["--duration", "0"], "duration"),
    (["--rate", "-1"], "--rate"),
    (["--communication", "leaner"], "communication.preset: unknown 'leaner'"),
    (["--communication", "lean", "--respawn", "--mode", "free"], "--respawn: the lean communication policy"),
], ids=["domain-233", "domain-minus-1", "steps-0", "duration-0", "rate-negative", "communication-unknown",
        "respawn-under-lean"])
def test_bad_input_exits_2_before_anything_starts(args: list[str], mentions: str, tmp_path: Path,
                                                  request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "run"
    result = run_cli(PAPER_SCENARIO, [*args, "--run-dir", str(run_dir), "--no-report"], domain=domain,
                     timeout=CLI_TIMEOUT_S, cwd=tmp_path)
    assert result.returncode == EXIT_BAD_INPUT, result.describe()
    assert mentions in result.stderr, result.describe()
    assert not run_dir.exists()
    assert list(tmp_path.iterdir()) == []


def test_existing_run_directory_is_refused(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "keep.txt").write_text("mine")
    result = run_cli(PAPER_SCENARIO, ["--run-dir", str(run_dir), "--domain", str(domain), "--no-report"],
                     domain=domain, timeout=CLI_TIMEOUT_S, cwd=tmp_path)
    assert result.returncode == EXIT_BAD_INPUT, result.describe()
    assert [p.name for p in run_dir.iterdir()] == ["keep.txt"]


def test_default_run_directory_is_relative_to_the_working_directory(tmp_path: Path,
                                                                    request: pytest.FixtureRequest) -> None:
    """Without --run-dir the run goes to ./runs/<scenario>-<time>; nodes still find their files."""
    domain = claim_domain(request.node.nodeid)
    result = run_cli(PAPER_SCENARIO, ["--steps", "20", "--group", "all", "--no-report", "--quiet"],
                     domain=domain, timeout=180, cwd=tmp_path)
    assert result.returncode == EXIT_OK, result.describe()
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 1 and runs[0].name.startswith("paper_example-")
    assert "every message of every completed step is present" in result.stderr
    assert (runs[0] / "bag" / "metadata.yaml").is_file()


@pytest.mark.parametrize("args, mentions", [
    (["--step-timeout", "0.01"], "--step-timeout"),
    (["--rate", "2e6"], "--rate"),
    (["--visualize", "-1"], "--visualize"),
])
def test_option_values_out_of_range_exit_2(args: list[str], mentions: str, tmp_path: Path,
                                           request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "run"
    result = run_cli(PAPER_SCENARIO, [*args, "--run-dir", str(run_dir)], domain=domain, timeout=60, cwd=tmp_path)
    assert result.returncode == EXIT_BAD_INPUT, result.describe()
    assert f"error: {mentions}:" in result.stderr
    assert not run_dir.exists()


def test_node_with_a_bad_parameter_file_exits_2_naming_the_parameter(tmp_path: Path,
                                                                   request: pytest.FixtureRequest) -> None:
    """A hand-edited parameter file with a wrong type or an out-of-range value: exit 2, no traceback."""
    import subprocess
    import sys

    from ros_harness import cli_env

    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "run"
    prep = run_cli(PAPER_SCENARIO, ["--prepare-only", "--run-dir", str(run_dir), "--steps", "10"],
                   domain=domain, timeout=60, cwd=tmp_path)
    assert prep.returncode == EXIT_OK, prep.describe()
    params = run_dir / "params" / "vessel_1.vessel_sim.yaml"
    for key, value, mentions in (("theta", -2, "theta"), ("integrator", {"substeps": 0}, "integrator.substeps")):
        doc = yaml.safe_load(params.read_text())
        doc["/vessel_1/vessel_sim"]["ros__parameters"][key] = value
        bad = tmp_path / f"bad_{key}.yaml"
        bad.write_text(yaml.safe_dump(doc), encoding="utf-8")
        proc = subprocess.run(
            [sys.executable, "-m", "vessel_sim.node", "--ros-args", "-r", "__ns:=/vessel_1",
             "-r", "__node:=vessel_sim", "--params-file", str(bad)],
            capture_output=True, text=True, timeout=60, env=cli_env(domain), start_new_session=True)
        assert proc.returncode == EXIT_BAD_INPUT, proc.stderr
        assert "error: /vessel_1/vessel_sim: invalid parameter" in proc.stderr, proc.stderr
        assert mentions in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
