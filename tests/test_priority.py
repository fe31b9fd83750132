"""The control loop's priority in the free-running mode (free_running.nice, run --nice, fleet_ros.priority): every
thread of a loop process at the nice value, its own session's scheduling group too when it leads one, a clear
warning without the privilege, and the loop's processes (only they) started in sessions of their own. Pure: no
ROS node starts here (the niced processes are plain Python children)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

from fleet_core.scenario import parse_scenario
from fleet_core.timing import FreeRunning, validate_free_running

REPO = Path(__file__).resolve().parents[1]
CHILD_TIMEOUT_S = 60

#: A child that starts a thread, applies the nice value given, starts another, and prints every thread's nice and
#: its autogroup line (none: no autogrouping in this kernel). The threads wait on events: no sleep.
CHILD = textwrap.dedent("""
    import os, sys, threading
    from fleet_ros import priority
    before, after, done = threading.Event(), threading.Event(), threading.Event()
    t1 = threading.Thread(target=lambda: (before.set(), done.wait())); t1.start(); before.wait()
    why = priority.apply_nice(int(sys.argv[1]))
    t2 = threading.Thread(target=lambda: (after.set(), done.wait())); t2.start(); after.wait()
    nices = sorted({os.getpriority(os.PRIO_PROCESS, tid) for tid in priority.thread_ids()})
    try:
        group = open("/proc/self/autogroup").read().strip()
    except OSError:
        group = "none"
    print(why, nices, len(priority.thread_ids()), group, sep="|")
    done.set(); t1.join(); t2.join()
""")


def run_child(nice: int, *, session: bool) -> tuple[str, list[int], int, str]:
    proc = subprocess.run([sys.executable, "-c", CHILD, str(nice)], capture_output=True, text=True,
                          timeout=CHILD_TIMEOUT_S, start_new_session=session, check=True)
    why, nices, threads, group = proc.stdout.strip().split("|")
    return why, [int(x) for x in nices.strip("[]").split(",")], int(threads), group


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="Linux only (per-thread nice values)")
def test_every_thread_runs_at_the_nice_value_and_so_do_threads_started_after() -> None:
    # a higher nice value (a lower priority) needs no privilege, so the test holds as any user
    own = os.getpriority(os.PRIO_PROCESS, 0)
    target = min(own + 3, 19)
    why, nices, threads, _ = run_child(target, session=False)
    assert why == "None"
    assert threads >= 3  # the main thread, one started before, one after
    assert nices == [target]


@pytest.mark.skipif(not Path("/proc/self/autogroup").exists(), reason="no autogrouping in this kernel")
def test_a_session_leader_sets_its_autogroup_and_a_process_in_someone_elses_session_does_not() -> None:
    target = min(os.getpriority(os.PRIO_PROCESS, 0) + 2, 19)
    _, _, _, group = run_child(target, session=True)
    assert group.endswith(f"nice {target}"), group
    mine = Path("/proc/self/autogroup").read_text(encoding="ascii").strip()
    _, _, _, shared = run_child(target, session=False)
    assert shared == mine  # the caller's session keeps its scheduling group as it was


def test_zero_leaves_the_priority_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    from fleet_ros import priority

    def refuse(*_args: Any) -> None:
        raise AssertionError("setpriority called for nice 0")

    monkeypatch.setattr(os, "setpriority", refuse)
    assert priority.apply_nice(0) is None


def test_without_the_privilege_the_process_says_why_and_keeps_its_priority(monkeypatch: pytest.MonkeyPatch) -> None:
    from fleet_ros import priority

    def refuse(*_args: Any) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "setpriority", refuse)
    monkeypatch.setattr(priority, "_applied", None)
    why = priority.apply_nice(-10)
    assert why is not None and "nice -10" in why and "CAP_SYS_NICE" in why
    assert priority._applied is None  # asked again (another node of the process), it tries again


@pytest.mark.parametrize("value, ok", [(-10, True), (0, True), (19, True), (-20, True), (-21, False), (20, False),
                                       (2.5, False), (True, False), ("high", False)])
def test_free_running_nice_is_a_whole_number_in_the_kernels_range(value: object, ok: bool) -> None:
    problems = validate_free_running(FreeRunning(nice=value))  # type: ignore[arg-type]
    assert (problems == []) == ok, problems
    if not ok:
        assert problems[0][0] == "free_running.nice"


def test_the_loop_processes_run_in_sessions_of_their_own_only_when_free_running_and_niced(
        paper_scenario: Any, tmp_path: Path) -> None:
    """processes.plan_children: leader, plants, quantizers, controllers get Child.nice and own_session (their scheduling group
    is then theirs to raise); the recorder and the monitor stay in the run's session; lockstep runs, and nice 0,
    change nothing."""
    import yaml

    from fleet_bringup.processes import loop_nice, plan_children
    from fleet_bringup.rundir import prepare_run
    from fleet_ros.registry import LOOP_KINDS

    def plan(mode: str, nice: int | None, grouping: str) -> list[Any]:
        doc = dict(paper_scenario.document)
        if nice is not None:
            doc["free_running"] = {"nice": nice}
        sc = parse_scenario(doc)
        run_dir = tmp_path / f"{mode}_{nice}_{grouping}"
        run = prepare_run(sc, run_dir, steps=10, mode=mode)
        # what a per-host run reads back (fleet_bringup.host_run): the run's nice value in nodes.yaml
        written = yaml.safe_load((run_dir / "nodes.yaml").read_text(encoding="utf-8"))["run"]
        assert written.get("nice", 0) == (0 if mode != "free" else -10 if nice is None else nice)
        return plan_children(run, grouping, nice=loop_nice(run))

    children = plan("free", None, "node")  # the default: -10
    assert {c.name for c in children if c.own_session} == {
        c.name for c in children if c.nodes[0].executable in LOOP_KINDS}
    assert any(not c.own_session for c in children)  # the recorder, the monitor
    assert all(c.own_session for c in plan("free", None, "vessel") if c.nodes[0].executable != "recorder"
               and any(n.executable in LOOP_KINDS for n in c.nodes))
    assert not any(c.own_session for c in plan("free", 0, "node"))
    assert not any(c.own_session for c in plan("lockstep", None, "node"))


def test_the_nodes_get_the_nice_value_in_their_parameters(paper_scenario: Any, tmp_path: Path) -> None:
    import yaml

    from fleet_bringup.rundir import prepare_run

    doc = dict(paper_scenario.document)
    doc["free_running"] = {"nice": -5}
    run = prepare_run(parse_scenario(doc), tmp_path / "run", steps=10, mode="free")
    params = yaml.safe_load((tmp_path / "run" / "params" / "vessel_1.controller.yaml").read_text(encoding="utf-8"))
    assert params["/vessel_1/controller"]["ros__parameters"]["timing"]["nice"] == -5
    assert run.scenario.free_running.nice == -5


def test_nice_on_the_command_line_is_for_free_running_only(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "run.py"), str(REPO / "scenarios" /
                           "paper_example.yaml"), "--nice", "-5", "--run-dir", str(run_dir), "--prepare-only"],
                          capture_output=True, text=True, timeout=CHILD_TIMEOUT_S, cwd=REPO)
    assert proc.returncode == 2, proc.stderr
    assert "--nice: only with --mode free" in proc.stderr
    assert not run_dir.exists()
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "run.py"), str(REPO / "scenarios" /
                           "paper_example.yaml"), "--mode", "free", "--nice", "-30", "--run-dir", str(run_dir),
                           "--prepare-only"], capture_output=True, text=True, timeout=CHILD_TIMEOUT_S, cwd=REPO)
    assert proc.returncode == 2, proc.stderr
    assert "free_running.nice" in proc.stderr and "[-20, 19]" in proc.stderr
    assert not run_dir.exists()


def test_a_per_host_share_starts_its_loop_processes_in_sessions_of_their_own(tmp_path: Path) -> None:
    """run --host (fleet_bringup.host_run) reads the run's nice value back from nodes.yaml: a boat's plant,
    quantizer and controller each in a session of its own, the shore's monitor not."""
    from fleet_bringup.host_run import load_share

    hosts = tmp_path / "hosts.yaml"
    hosts.write_text('hosts: {shore: ["/fleet_clock", "/monitor"], coast: [leader], boat_1: [vessel_1], '
                     'boat_2: [vessel_2], boat_3: [vessel_3]}\n', encoding="utf-8")
    run_dir = tmp_path / "run"
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "run.py"), str(REPO / "scenarios" /
                           "paper_example.yaml"), "--mode", "free", "--prepare-only", "--hosts", str(hosts),
                           "--run-dir", str(run_dir)], capture_output=True, text=True, timeout=CHILD_TIMEOUT_S,
                          cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    boat = load_share(run_dir, "boat_1").children
    assert sorted(c.name for c in boat if c.own_session) == ["vessel_1.controller", "vessel_1.quantizer",
                                                              "vessel_1.vessel_sim"]
    assert [c.own_session for c in load_share(run_dir, "shore").children] == [False]


def test_an_outside_plant_is_part_of_the_loop_and_a_child_runs_at_its_nice_value_from_its_start(
        tmp_path: Path) -> None:
    """An outside plant's process (the user's program: it sets no priority itself) is planned at the loop's nice
    value too, and the supervisor sets a child's nice value and its session's group as it starts it
    (processes.start_child -> fleet_ros.priority.set_process_nice): a plain child reports both."""
    from types import SimpleNamespace

    from fleet_bringup.processes import Child, plan_children, start_child
    from fleet_bringup.rundir import NodeEntry

    outside = NodeEntry("my_sim", "my_sim", "/vessel_1", "plant", params_file="", group="vessel_1",
                        command=["my_sim"])
    monitor = NodeEntry("fleet_runtime", "monitor", "/", "monitor", params_file="params/root.monitor.yaml",
                        group="monitor")
    plan = SimpleNamespace(run_dir=tmp_path, nodes=(outside, monitor), recorder_runs=False)
    children = plan_children(plan, "node", nice=-10)  # type: ignore[arg-type]
    assert sorted((c.nodes[0].name, c.nice) for c in children) == [("monitor", 0), ("plant", -10)]
    target = min(os.getpriority(os.PRIO_PROCESS, 0) + 3, 19)  # a lower priority: no privilege needed
    report = ("import os\ntry:\n    g = open('/proc/self/autogroup').read().strip()\nexcept OSError:\n    g = 'none'\n"
              "print(os.getpriority(os.PRIO_PROCESS, 0), os.getsid(0) == os.getpid(), g)")
    child = Child("probe", (outside,), [sys.executable, "-c", report], tmp_path / "probe.log", nice=target)
    start_child(child, env=dict(os.environ), cwd=tmp_path)
    assert child.proc is not None and child.proc.wait(timeout=CHILD_TIMEOUT_S) == 0
    assert child.log is not None
    child.log.close()
    nice, leader, group = (tmp_path / "probe.log").read_text(encoding="utf-8").split(maxsplit=2)
    assert int(nice) == target and leader == "True"
    assert group.strip() == "none" or group.strip().endswith(f"nice {target}"), group
