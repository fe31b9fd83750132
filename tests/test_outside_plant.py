"""A follower's plant replaced by an outside program (``followers[i].plant``, docs/plant_contract.md).

* bad ``plant:`` values and a lockstep run with an outside plant are refused
  with the field path, exit status 2, before anything is written or started;
* ``{package, executable}`` resolves through the ament index (a prefix made
  here), a command line keeps its arguments; the outside plant is a process of
  its own in every grouping, in the follower's namespace; the fleet clock's
  edges name it as "any node of the follower's namespace that is not the fleet's";
* an outside plant that comes up 3 s late is waited for; one that never
  subscribes tau is refused after the connect timeout, the edge named, exit 1;
* a free-running run of the paper example whose vessel_2 is
  ``tests/outside_plant.py`` (a plant written against the contract only, its
  own rclpy node and RK4 of the model, no fleet_core) tracks as well as the
  built-in plant, and its bag passes the free-running check over the whole run.

Run under ``flock /tmp/fleet_ros_tests.lock`` (the last test starts ROS nodes); each run on its own ROS_DOMAIN_ID.
"""

from __future__ import annotations

import os
import re
import shutil
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from ros_harness import (EXIT_BAD_INPUT, EXIT_OK, PAPER_SCENARIO, REPO_ROOT, assert_free_run_tracks, claim_domain,
                         processes_mentioning, run_cli)

PLANT_SCRIPT = "tests/outside_plant.py"  # relative: the outside plant runs where run.py was started
#: free_running.connect_timeout of the run whose tau edge never connects (see its test)
CONNECT_TIMEOUT_S = 10.0


def _scenario_with_plant(tmp_path: Path, plant: Any, follower: int = 1) -> Path:
    doc = yaml.safe_load(PAPER_SCENARIO.read_text(encoding="utf-8"))
    doc["followers"][follower]["plant"] = plant
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


def _run_main(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    from fleet_bringup.run_cli import main

    status = main(argv)
    return status, capsys.readouterr().err


@pytest.mark.parametrize(("plant", "field", "reason"), [
    ([], "followers[1].plant", "expected a non-empty list of strings"),
    (["python3", 7], "followers[1].plant[1]", "expected a non-empty string"),
    ("python3 plant.py", "followers[1].plant", "expected a non-empty list of strings"),
    ({"package": "vessel_sim"}, "followers[1].plant.executable", "missing"),
    ({"package": "a", "executable": "b", "node": "c"}, "followers[1].plant.node", "unknown key"),
    (["no-such-program-4711"], "followers[1].plant[0]", "program 'no-such-program-4711' not found"),
    ({"package": "no_such_package_4711", "executable": "x"}, "followers[1].plant.package", "unknown package"),
    ({"command": ["no-such-program-4711"]}, "followers[1].plant.command[0]", "program 'no-such-program-4711' not"),
    ({"command": ["sh"], "args": ["x"]}, "followers[1].plant.args", "unknown key"),
    ({"command": ["sh"], "stamps": "gps"}, "followers[1].plant.stamps", "unknown 'gps', expected one of: system"),
    ({"command": ["sh"], "frame_id": ""}, "followers[1].plant.frame_id", "expected a non-empty string"),
])
def test_bad_plant_values_are_refused_before_anything_starts(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                             plant: Any, field: str, reason: str) -> None:
    scenario = _scenario_with_plant(tmp_path, plant)
    run_dir = tmp_path / "run"
    status, err = _run_main([str(scenario), "--mode", "free", "--run-dir", str(run_dir)], capsys)
    assert status == EXIT_BAD_INPUT, err
    assert f"{field}: {reason}" in err, err
    assert not run_dir.exists()


def test_lockstep_with_an_outside_plant_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = _scenario_with_plant(tmp_path, [sys.executable, PLANT_SCRIPT])
    run_dir = tmp_path / "run"
    status, err = _run_main([str(scenario), "--run-dir", str(run_dir)], capsys)
    assert status == EXIT_BAD_INPUT, err
    assert "followers[1].plant: an outside plant runs only in the free-running mode (--mode free)" in err, err
    assert not run_dir.exists()


def test_package_and_executable_resolve_through_the_ament_index(tmp_path: Path) -> None:
    from fleet_bringup.outside_plant import OutsidePlantError, plant_command
    from fleet_core.scenario_sections import OutsidePlant

    prefix = tmp_path / "install"
    (prefix / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (prefix / "share" / "ament_index" / "resource_index" / "packages" / "my_sim").write_text("")
    exe = prefix / "lib" / "my_sim" / "bridge"
    exe.parent.mkdir(parents=True)
    exe.write_text("#!/bin/sh\n")
    env = {"AMENT_PREFIX_PATH": f"{tmp_path / 'other'}:{prefix}", "PATH": "/usr/bin:/bin"}
    spec = OutsidePlant("followers[0].plant", package="my_sim", executable="bridge", args=("--hull", "wamv"))
    with pytest.raises(OutsidePlantError, match=r"followers\[0\]\.plant\.executable: .* no executable 'bridge'"):
        plant_command(spec, env)  # not executable yet
    exe.chmod(0o755)
    assert plant_command(spec, env) == [str(exe), "--hull", "wamv"]
    with pytest.raises(OutsidePlantError, match=r"followers\[0\]\.plant\.package: unknown package 'my_simx'"):
        plant_command(OutsidePlant("followers[0].plant", package="my_simx", executable="bridge"), env)
    # a command line: the program found on PATH (not resolved further: sh stays sh), the arguments kept
    program = shutil.which("sh", path=env["PATH"])
    assert program is not None
    assert plant_command(OutsidePlant("p", command=("sh", "-c", "x")), env) == [os.path.abspath(program), "-c", "x"]


@pytest.mark.parametrize("group", ["node", "vessel", "all"])
def test_the_outside_plant_is_a_process_of_its_own_in_the_followers_namespace(tmp_path: Path, group: str) -> None:
    from fleet_bringup.processes import plan_children
    from fleet_bringup.rundir import prepare_run
    from fleet_core.scenario import load_scenario

    scenario = load_scenario(_scenario_with_plant(tmp_path, [sys.executable, PLANT_SCRIPT, "cfg.yaml"]))
    plan = prepare_run(scenario, tmp_path / "run", mode="free", visualization_period=10)
    children = plan_children(plan, group)
    plants = [c for c in children if any(n.command is not None for n in c.nodes)]
    assert len(plants) == 1 and len(plants[0].nodes) == 1, [c.name for c in children]
    assert plants[0].argv == [sys.executable, PLANT_SCRIPT, "cfg.yaml", "--ros-args", "-r", "__ns:=/vessel_2"]
    assert plants[0].nodes[0].cwd == str(Path.cwd())
    fqns = {n.fqn for c in children for n in c.nodes}
    assert "/vessel_2/plant_adapter" in fqns and "/vessel_2/vessel_sim" not in fqns
    assert "/vessel_1/vessel_sim" in fqns and "/vessel_1/plant_adapter" not in fqns
    # with --hosts per-vessel it runs on the follower's host, like the vessel_sim it replaces
    from fleet_bringup.hosts import per_vessel

    host_of = per_vessel([(n.fqn, n.group) for n in plan.nodes])
    assert host_of["/vessel_2/plant"] == host_of["/vessel_2/plant_adapter"] == host_of["/vessel_2/controller"]
    assert host_of["/vessel_2/plant"] != host_of["/vessel_1/vessel_sim"]
    clock = yaml.safe_load((plan.run_dir / plan.clock_node.params_file).read_text())["/fleet_clock"]["ros__parameters"]
    edges = set(clock["edges"])
    # the fleet clock's start and stop reach the adapter, not the outside program (it need not listen);
    # tau reaches "any node of /vessel_2 that is not the fleet's", the plant's odometry the adapter
    assert {"/fleet/start /fleet_clock /vessel_2/plant_adapter", "/vessel_2/tau /vessel_2/controller /vessel_2/*",
            "/vessel_2/plant/odom /vessel_2/* /vessel_2/plant_adapter",
            "/vessel_2/eta /vessel_2/plant_adapter /vessel_2/quantizer"} <= edges, sorted(edges)
    assert not any(e.endswith(" /vessel_2/plant") for e in edges)
    topics = {t for t, _ in plan.topology.topics()}
    # vessel_sim's visualisation goes with it; the outside plant's odometry is not recorded
    assert "/vessel_1/pose" in topics and "/vessel_2/pose" not in topics and "/vessel_2/odom" not in topics
    assert "/vessel_2/plant/odom" not in topics and "/vessel_2/eta" in topics
    adapter = yaml.safe_load((plan.run_dir / "params" / "vessel_2.plant_adapter.yaml").read_text())
    params = adapter["/vessel_2/plant_adapter"]["ros__parameters"]
    assert params["odom_topic"] == "plant/odom" and params["stamps"] == "system" and params["timing"]["mode"] == "free"


def test_the_adapter_settings_reach_its_parameters(tmp_path: Path) -> None:
    from fleet_bringup.rundir import prepare_run
    from fleet_core.scenario import load_scenario

    plant = {"command": [sys.executable, PLANT_SCRIPT], "odom_topic": "/wamv/odom", "stamps": "receipt",
             "frame_id": "map", "child_frame_id": "wamv/base_link"}
    plan = prepare_run(load_scenario(_scenario_with_plant(tmp_path, plant)), tmp_path / "run", mode="free")
    params = yaml.safe_load((plan.run_dir / "params" / "vessel_2.plant_adapter.yaml").read_text())
    p = params["/vessel_2/plant_adapter"]["ros__parameters"]
    assert (p["odom_topic"], p["stamps"], p["frame_id"], p["child_frame_id"]) == (
        "/wamv/odom", "receipt", "map", "wamv/base_link")


def _plant_config(tmp_path: Path, follower: int, **extra: Any) -> Path:
    """vessel_2's true model, initial state and disturbance, as the outside plant's own config file
    (``extra``: the test plant's start_delay, tau)."""
    from fleet_core.scenario import load_scenario

    f = load_scenario(PAPER_SCENARIO).followers[follower]
    m = f.model
    cfg = {"M": [list(r) for r in m.M], "coriolis": list(m.coriolis), "d11": list(m.d11), "d": list(m.d),
           "theta": f.theta, "eta0": list(f.eta0), "v0": list(f.v0),
           "xi": [[[t.amplitude, t.frequency, t.phase, t.function] for t in comp]
                  for comp in f.disturbance.components], **extra}
    path = tmp_path / "outside_plant_config.yaml"
    path.write_text(yaml.safe_dump(cfg), encoding="utf-8")
    return path


def _fleet_start_ns(run_dir: Path) -> int:
    """The system time of fleet time 0, from the bag's /fleet/start."""
    from fleet_bag import open_bag

    starts = [m.clock.sec * 1_000_000_000 + m.clock.nanosec
              for _, _, m in open_bag(run_dir / "bag").messages(["/fleet/start"])]
    assert len(starts) == 1, starts
    return starts[0]


def test_free_run_with_an_outside_plant_that_comes_up_late_waits_for_it_tracks_and_checks(
        tmp_path: Path, request: Any) -> None:
    """The outside plant starts 3 s after the rest of the fleet: the start waits for it (and for its tau
    edge: the plant publishes its first sample only once its tau subscription matched), the fleet tracks."""
    pytest.importorskip("rclpy")
    from fleet_analysis.check import analyse_free_run

    domain = claim_domain(request.node.nodeid)
    cfg = _plant_config(tmp_path, 1, start_delay=3.0)
    scenario = _scenario_with_plant(tmp_path, [sys.executable, PLANT_SCRIPT, str(cfg)])
    run_dir = tmp_path / "free"
    result = run_cli(scenario, ["--mode", "free", "--no-report", "--quiet", "--duration", "6", "--group", "vessel",
                                "--run-dir", str(run_dir), "--domain", str(domain)],
                     domain=domain, timeout=240, cwd=REPO_ROOT)
    assert result.returncode == EXIT_OK, result.describe()
    assert "every topic of the run is recorded" in result.stderr, result.describe()
    assert not processes_mentioning(str(cfg)), "the outside plant outlived the run"
    plant_log = (run_dir / "logs" / "vessel_2.plant.log").read_text(encoding="utf-8")
    up = re.search(r"up after a start delay of 3 s at system time (\d+) ns", plant_log)
    assert up, plant_log
    assert _fleet_start_ns(run_dir) > int(up.group(1)), "the fleet started before its late plant was up"
    # on board (--group vessel) the adapter hands each sample to the quantizer and the controller by direct calls
    # (fleet_runtime.chain), as a built-in plant does; tau still reaches the outside plant over DDS
    assert "on board: plant adapter -> quantizer -> controller in the adapter's sample" in \
        (run_dir / "logs" / "vessel_2.log").read_text(encoding="utf-8")

    rep = analyse_free_run(run_dir)
    assert rep is not None, "the bag was not recognised as free-running"
    # every published q is the quantizer's value at its plant sample, every tau recomputed from its inputs
    assert [r.passed for r in rep.invariants[:3]] == [True, True, True], [r.reason for r in rep.invariants]
    assert rep.verdict.complete and rep.exit_code == EXIT_OK, rep.verdict.headline  # every tick was checked
    # 200 plant samples are due in [4, 6] s (the outside plant publishes at 100 Hz too); a loaded host
    # skips some (at load 8 on two cores: 131 of 200, and the run tracked)
    # the outside plant integrates the same model, so the built-in plant's bound holds: 50 % over the
    # in-process (lockstep) error after 4 s, as tests/test_free_running.py
    assert_free_run_tracks(rep, settle_s=4.0, min_samples=100, margin=1.5)


def test_a_plant_that_never_hears_tau_is_refused_after_the_connect_timeout_naming_the_edge(
        tmp_path: Path, request: Any) -> None:
    """An outside plant without a tau subscription: every other edge connects, the tau edge never does; the
    fleet clock refuses the start after free_running.connect_timeout (10 s here), naming the edge, exit 1,
    and nothing outlives the run.

    The timeout runs for each edge from the moment both its nodes reported: 10 s, not less, so that every edge
    that does connect has matched by then also beside a busy core (at 3 s, a second edge was named once too)."""
    pytest.importorskip("rclpy")
    domain = claim_domain(request.node.nodeid)
    cfg = _plant_config(tmp_path, 1, tau=False)
    scenario = _scenario_with_plant(tmp_path, [sys.executable, PLANT_SCRIPT, str(cfg)])
    doc = yaml.safe_load(scenario.read_text(encoding="utf-8"))
    doc.setdefault("free_running", {})["connect_timeout"] = CONNECT_TIMEOUT_S
    scenario.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    run_dir = tmp_path / "free"
    result = run_cli(scenario, ["--mode", "free", "--no-report", "--quiet", "--duration", "4", "--group", "vessel",
                                "--run-dir", str(run_dir), "--domain", str(domain)],
                     domain=domain, timeout=240, cwd=REPO_ROOT)
    assert result.returncode == 1, result.describe()
    named = ("/vessel_2/tau: /vessel_2/controller -> /vessel_2/* (the outside plant) not matched after "
             f"{CONNECT_TIMEOUT_S:g} s (the publisher has not matched the subscription)")
    assert named in result.stderr, result.describe()
    refusal = next(line for line in result.stderr.splitlines() if "the run did not start: " in line)
    assert refusal.count("not matched after") == 1, refusal  # only the edge that never connected
    assert not processes_mentioning(str(cfg)), "the outside plant outlived the run"


def test_simulate_notes_that_it_stands_the_model_in_for_the_outside_plant(tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    from fleet_bringup.simulate_cli import main

    scenario = _scenario_with_plant(tmp_path, [sys.executable, PLANT_SCRIPT])
    assert main([str(scenario), "--duration", "0.5"]) == 0
    assert "note: followers[1].plant: an outside plant runs only in a distributed free-running run" in \
        capsys.readouterr().err
