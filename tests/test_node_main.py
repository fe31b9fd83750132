"""The parent-death signal a node process asks for itself (no preexec_fn in the supervisor).

A parent starts a child with ``process_group=0`` and FLEET_PARENT_DEATH_SIGNAL /
FLEET_PARENT_PID in its environment, as the supervisor does; the child calls
``die_with_parent`` at start. SIGKILL of the parent must bring the child SIGINT
(which a recorder turns into a clean close); a child whose parent is gone
before it asked learns it at once. Every wait is bounded; nothing is left behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy", reason="needs the ROS 2 venv: scripts/bootstrap.sh && . scripts/env.sh")

CHILD = r"""
import os, signal, sys, time
from fleet_ros.node_main import die_with_parent
got = []
signal.signal(signal.SIGINT, lambda s, f: got.append(s))
stop = []
die_with_parent(stop)
print("ready", os.getpid(), flush=True)
deadline = time.monotonic() + 30
while not got and not stop and time.monotonic() < deadline:
    time.sleep(0.01)  # a stand-in for a node's spin loop, bounded
open(sys.argv[1], "w").write("SIGINT" if got else ("stop" if stop else "timeout"))
"""

PARENT = r"""
import os, subprocess, sys
env = dict(os.environ, FLEET_PARENT_DEATH_SIGNAL="SIGINT", FLEET_PARENT_PID=str(os.getpid()))
child = subprocess.Popen([sys.executable, "-c", sys.argv[1], sys.argv[2]], env=env, process_group=0,
                         stdout=subprocess.PIPE, text=True)
print(child.stdout.readline().strip(), flush=True)
import time
time.sleep(60)  # killed by the test long before
"""


def wait_for(path: Path, timeout: float = 20.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists() and path.read_text():
            return path.read_text()
        time.sleep(0.02)
    return ""


def test_child_gets_sigint_when_its_parent_is_killed(tmp_path: Path) -> None:
    out = tmp_path / "child.txt"
    parent = subprocess.Popen([sys.executable, "-c", PARENT, CHILD, str(out)], stdout=subprocess.PIPE,
                              text=True, start_new_session=True)
    child_pid = 0
    try:
        assert parent.stdout is not None
        line = parent.stdout.readline().split()
        assert line[:1] == ["ready"], line
        child_pid = int(line[1])
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)
        assert wait_for(out) == "SIGINT"
    finally:
        if parent.poll() is None:
            os.killpg(parent.pid, signal.SIGKILL)
            parent.wait(timeout=10)
        if child_pid:
            try:
                os.kill(child_pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def test_parent_gone_before_the_child_asked(tmp_path: Path) -> None:
    out = tmp_path / "child.txt"
    env = dict(os.environ, FLEET_PARENT_DEATH_SIGNAL="SIGINT", FLEET_PARENT_PID="1")  # not our parent
    proc = subprocess.run([sys.executable, "-c", CHILD, str(out)], env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert out.read_text() == "stop"


STUCK = r"""
import sys, time
from rclpy.node import Node
from fleet_ros.node_main import run_nodes

class Stuck(Node):
    def __init__(self):
        super().__init__("stuck")
        print("up", flush=True)

    def destroy_node(self):
        time.sleep(60)  # a teardown that does not end (Fast DDS waiting on a link), killed by the test long before

sys.exit(run_nodes([Stuck], []))
"""


@pytest.mark.ros_graph
def test_a_process_whose_teardown_hangs_closes_its_part_first_and_exits_bounded(tmp_path: Path,
                                                                               ros_domain: int) -> None:
    from fleet_ros.node_main import TEARDOWN_LIMIT_S
    from fleet_ros.recording import PART_ENV

    part = tmp_path / "part"
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               **{PART_ENV: str(part)})
    proc = subprocess.Popen([sys.executable, "-c", STUCK], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "up"
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=TEARDOWN_LIMIT_S + 20)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    assert proc.returncode == 1, err  # faulthandler's exit once the limit passed
    assert took < TEARDOWN_LIMIT_S + 5, took  # well inside the supervisor's 10 s grace period
    assert (part / "metadata.yaml").is_file(), sorted(p.name for p in part.iterdir())  # closed before the teardown
    assert "destroy_node" in err, err  # the stacks say where it hung
