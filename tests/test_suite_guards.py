"""The suite's own guards (tests/conftest.py): under CI a skip is an error; the quick tier leaves out every test
that starts a ROS graph or network namespaces, found from what the test uses, and fails one it did not find."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def _pytest(folder: Path, ci: str | None, *options: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "FLEET_ALLOW_SKIPS")}
    if ci is not None:
        env["CI"] = ci
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *options, str(folder)],
                          capture_output=True, text=True, timeout=120, cwd=folder, env=env)


def _suite(tmp_path: Path, name: str, text: str) -> None:
    """A one-file suite under the project's conftest.py."""
    shutil.copy(HERE / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "pytest.ini").write_text("[pytest]\n")
    (tmp_path / name).write_text(text)


def test_a_skip_is_an_error_under_ci(tmp_path: Path) -> None:
    _suite(tmp_path, "test_root_only.py",
        "import pytest\n\ndef test_needs_root():\n    pytest.skip('not root')\n\ndef test_runs():\n    pass\n")
    local = _pytest(tmp_path, None)
    assert local.returncode == 0 and "1 passed, 1 skipped" in local.stdout, local.stdout
    ci = _pytest(tmp_path, "true")
    assert ci.returncode == 1, ci.stdout
    assert "skipped under CI=true, where every test must run: Skipped: not root" in ci.stdout, ci.stdout
    assert "1 failed, 1 passed" in ci.stdout, ci.stdout


def test_a_module_skipped_whole_is_an_error_under_ci(tmp_path: Path) -> None:
    _suite(tmp_path, "test_needs_ros.py",
        "import pytest\npytest.importorskip('no_such_module_of_the_fleet')\n\ndef test_a():\n    pass\n")
    local = _pytest(tmp_path, None)
    assert "1 skipped" in local.stdout and "error" not in local.stdout, local.stdout
    ci = _pytest(tmp_path, "true")
    assert ci.returncode not in (0, 5), ci.stdout  # 5: "no tests collected", which test.sh also fails
    assert "test_needs_ros.py skipped under CI=true" in ci.stdout, ci.stdout


#: A suite of the shapes the tier marks must see: rclpy in the test, in a helper of its module, in a class, in a
#: fixture, imported inside a function; a ros_harness helper; a ROS domain fixture; netns; and graph-free tests
#: (rclpy's serialization needs no graph).
TIERED = """
import importlib

import pytest
import ros_harness
from ros_harness import claim_domain, run_cli, wait_until

import rclpy
from rclpy.serialization import serialize_message


def _spin_up():
    rclpy.init()


class Probe:
    def start(self):
        _spin_up()


@pytest.fixture
def node():
    import rclpy.node
    return rclpy.node


@pytest.fixture
def my_domain():
    return 42


def test_rclpy_in_the_test():
    rclpy.init()

def test_rclpy_in_a_helper():
    _spin_up()

def test_rclpy_in_a_class():
    Probe().start()

def test_rclpy_in_a_fixture(node):
    pass

def test_rclpy_imported_inside():
    from rclpy.executors import SingleThreadedExecutor

def test_a_run_of_the_cli():
    run_cli(None, [], domain=1, timeout=1)

def test_a_claimed_domain(request):
    claim_domain(request.node.nodeid)

def test_a_domain_fixture(my_domain):
    pass

def test_namespaces():
    from fleet_bringup.netns import FleetNetwork

def test_pure():
    assert serialize_message is not None and wait_until(lambda: 1, 1.0) == 1

def test_hidden_rclpy():
    importlib.import_module("rc" + "lpy").init()

def test_hidden_netns():
    import subprocess
    subprocess.run(["ip", "netns", "add", "never_made"])
"""


def _tiered_suite(tmp_path: Path) -> None:
    _suite(tmp_path, "test_tiers.py", TIERED)
    shutil.copy(HERE / "ros_harness.py", tmp_path / "ros_harness.py")
    (tmp_path / "fleet_bringup").mkdir()
    (tmp_path / "fleet_bringup" / "__init__.py").write_text("")
    (tmp_path / "fleet_bringup" / "netns.py").write_text("class FleetNetwork:\n    pass\n")
    shutil.copy(HERE.parent / "ros_ws" / "src" / "fleet_bringup" / "fleet_bringup" / "domain_lock.py",
                tmp_path / "fleet_bringup" / "domain_lock.py")  # ros_harness's domain allocator locks with it


def test_the_tier_marks_follow_what_a_test_uses(tmp_path: Path) -> None:
    pytest.importorskip("rclpy")
    _tiered_suite(tmp_path)
    with open(tmp_path / "conftest.py", "a", encoding="utf-8") as conftest:  # print each test's tier marks
        conftest.write("\n\ndef pytest_collection_finish(session):\n    for item in session.items:\n"
                       "        print('MARKS', item.name, *sorted(m.name for m in item.iter_markers()))\n")
    proc = _pytest(tmp_path, None, "--collect-only", "-s")
    marks = {line.split()[1]: line.split()[2:] for line in proc.stdout.splitlines() if line.startswith("MARKS ")}
    graph = ["test_rclpy_in_the_test", "test_rclpy_in_a_helper", "test_rclpy_in_a_class", "test_rclpy_in_a_fixture",
             "test_rclpy_imported_inside", "test_a_run_of_the_cli", "test_a_claimed_domain", "test_a_domain_fixture"]
    assert marks == {**{t: ["ros_graph"] for t in graph}, "test_namespaces": ["netns"],
                     **{t: [] for t in ("test_pure", "test_hidden_rclpy", "test_hidden_netns")}}, \
        proc.stdout + proc.stderr


def test_the_quick_tier_runs_the_rest_and_fails_a_graph_it_did_not_see(tmp_path: Path) -> None:
    pytest.importorskip("rclpy")
    _tiered_suite(tmp_path)
    proc = _pytest(tmp_path, None, "--quick")
    assert "2 failed, 1 passed, 9 deselected" in proc.stdout, proc.stdout
    for test, what, mark in [("test_hidden_rclpy", "ROS graph", "ros_graph"),
                             ("test_hidden_netns", "network namespace", "netns")]:
        assert re.search(rf"_ {test} _+\nthe quick tier \(--quick\) runs no {what}, but this test does: "
                         rf"mark it @pytest\.mark\.{mark} ", proc.stdout), proc.stdout
