"""Shared, ROS-free test setup.

Every ``ros_ws/src/<package>`` directory and ``tests/`` itself go on ``sys.path`` (here, the one place) so
that ``import fleet_core`` (and the other packages) and ``import ros_harness`` work from a plain checkout,
without ``colcon build`` or ``pip install``. ROS helpers live in ros_harness.py; the ``ros_domain`` fixture
hands a test its own ROS_DOMAIN_ID (ros_harness.claim_domain).

The two tiers. Every test that starts a ROS graph (rclpy contexts, nodes, ``run.py`` runs) is marked
``ros_graph``, every test that creates network namespaces ``netns``: by :func:`tier_marks`, from what the
test uses (its code, the functions and classes of its module it calls, its fixtures; a fixture named
``*domain`` hands out a ROS domain), so a new test needs no hand-written mark. ``pytest --quick``
(``scripts/test.sh --quick``) deselects both and guards the rest: a test that starts an rclpy context or an
``ip netns`` anyway fails, naming the mark it lacks.
"""

from __future__ import annotations

import os
import sys
import subprocess
import types
from collections.abc import Callable, Generator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from fleet_core.scenario import Scenario

REPO_ROOT = Path(__file__).resolve().parents[1]
PAPER_SCENARIO = REPO_ROOT / "scenarios" / "paper_example.yaml"

for _dir in [*sorted((REPO_ROOT / "ros_ws" / "src").glob("*")), REPO_ROOT / "tests"]:
    if _dir.is_dir() and str(_dir) not in sys.path:
        sys.path.insert(0, str(_dir))

# --- the two tiers ---------------------------------------------------------------------------------------

ROS_GRAPH, NETNS = "ros_graph", "netns"
#: ros_harness's helpers that start a ROS graph: a run of scripts/run.py, a run kept alive, a probe node,
#: the per-test ROS_DOMAIN_ID every graph-starting test claims.
HARNESS_GRAPH = frozenset({"run_cli", "LiveRun", "RosProbe", "record_paper_run", "claim_domain"})
#: rclpy modules that need no ROS graph (CDR serialization, plain value types).
RCLPY_GRAPH_FREE = frozenset({"rclpy.serialization", "rclpy.duration", "rclpy.time", "rclpy.qos"})


def _mark_of_module(name: str) -> str | None:
    if name in RCLPY_GRAPH_FREE:
        return None
    if name == "rclpy" or name.startswith("rclpy."):
        return ROS_GRAPH
    if name == "fleet_bringup.netns":
        return NETNS
    return None


def _mark_of_object(obj: Any) -> str | None:
    if isinstance(obj, types.ModuleType):
        return _mark_of_module(obj.__name__)
    module = getattr(obj, "__module__", None)
    if not isinstance(module, str):
        return None
    if module == "ros_harness" and getattr(obj, "__name__", None) in HARNESS_GRAPH:
        return ROS_GRAPH
    return _mark_of_module(module)


def _codes(obj: Any) -> list[types.CodeType]:
    """The code objects of a function (its nested functions and lambdas too) or of a class's methods."""
    if isinstance(obj, (staticmethod, classmethod)):
        obj = obj.__func__
    if isinstance(obj, property):
        return [c for f in (obj.fget, obj.fset, obj.fdel) if f is not None for c in _codes(f)]
    if isinstance(obj, type):
        return [c for v in vars(obj).values() for c in _codes(v)]
    code = getattr(getattr(obj, "__wrapped__", obj), "__code__", None)
    if not isinstance(code, types.CodeType):
        return []
    out, todo = [], [code]
    while todo:
        c = todo.pop()
        out.append(c)
        todo.extend(k for k in c.co_consts if isinstance(k, types.CodeType))
    return out


def tier_marks(obj: Any, module: types.ModuleType, seen: set[int] | None = None) -> set[str]:
    """The tier marks ``obj`` (a test, fixture, helper function or class of ``module``) needs: what the names
    it uses resolve to in its module, followed through the module's own functions and classes; an
    ``import rclpy`` (or of ``fleet_bringup.netns``, or of a ros_harness helper) inside a function too."""
    seen = set() if seen is None else seen
    if id(obj) in seen:
        return set()
    seen.add(id(obj))
    marks: set[str] = set()
    namespace = vars(module)
    for code in _codes(obj):
        imports_harness = "ros_harness" in code.co_names
        for name in code.co_names:
            if name in namespace:
                target = namespace[name]
                mark = _mark_of_object(target)
                if mark:
                    marks.add(mark)
                elif getattr(target, "__module__", None) == module.__name__:
                    marks |= tier_marks(target, module, seen)
            else:
                mark = _mark_of_module(name)
                if mark is None and imports_harness and name in HARNESS_GRAPH:
                    mark = ROS_GRAPH
                if mark:
                    marks.add(mark)
    return marks


def _item_marks(item: pytest.Item) -> set[str]:
    marks: set[str] = set()
    if not isinstance(item, pytest.Function) or item.module is None:
        return marks
    marks |= tier_marks(item.obj, item.module)
    fixtureinfo = getattr(item, "_fixtureinfo", None)
    for defs in (fixtureinfo.name2fixturedefs.values() if fixtureinfo is not None else ()):
        for fixturedef in defs:
            if fixturedef.argname == "_quick_tier_guard":
                continue  # it names rclpy to guard against it
            if fixturedef.argname.endswith("domain"):
                marks.add(ROS_GRAPH)  # a test that asks for a ROS domain joins a ROS graph
                continue
            home = sys.modules.get(getattr(fixturedef.func, "__module__", ""))
            if home is not None:
                marks |= tier_marks(fixturedef.func, home)
    return marks


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--quick", action="store_true",
                     help="the quick tier: deselect the tests that start a ROS graph or network namespaces "
                          "(marks ros_graph, netns, set by tests/conftest.py from what a test uses)")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{ROS_GRAPH}: starts a ROS graph (rclpy context, nodes, a run.py run); "
                            "set by tests/conftest.py from what the test uses, or by hand")
    config.addinivalue_line("markers", f"{NETNS}: creates network namespaces (root, iproute2); set by "
                            "tests/conftest.py from what the test uses, or by hand")


@pytest.hookimpl(tryfirst=True)  # before -m selects by the marks set here
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        have = {m.name for m in item.iter_markers()}
        for mark in sorted(_item_marks(item) - have):
            item.add_marker(mark)
    if config.getoption("quick"):
        keep = [i for i in items if not any(i.get_closest_marker(m) for m in (ROS_GRAPH, NETNS))]
        gone = [i for i in items if i not in keep]
        if gone:
            config.hook.pytest_deselected(items=gone)
            items[:] = keep


def _refuse(what: str, mark: str) -> Callable[..., Any]:
    def refuse(*args: Any, **kwargs: Any) -> Any:
        pytest.fail(f"the quick tier (--quick) runs no {what}, but this test does: mark it "
                    f"@pytest.mark.{mark} (tests/conftest.py did not see it in what the test uses)", pytrace=False)
    return refuse


@pytest.fixture(autouse=True)
def _quick_tier_guard(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """Under --quick: an rclpy context or an ``ip netns`` command fails the test that starts it."""
    if not request.config.getoption("quick"):
        return
    try:
        from rclpy.context import Context
    except ImportError:
        pass
    else:
        monkeypatch.setattr(Context, "init", _refuse("ROS graph", ROS_GRAPH))
    popen_init = subprocess.Popen.__init__

    def guarded(self: Any, args: Any, *rest: Any, **kwargs: Any) -> None:
        argv = [str(a) for a in args] if isinstance(args, (list, tuple)) else str(args).split()
        if argv[:1] and Path(argv[0]).name == "ip" and "netns" in argv[1:3]:
            _refuse("network namespace", NETNS)()
        popen_init(self, args, *rest, **kwargs)

    monkeypatch.setattr(subprocess.Popen, "__init__", guarded)


def skips_are_errors() -> bool:
    """Under CI (CI=true) a skipped test is an error: a broken venv, a missing tool or a non-root runner
    would otherwise skip half the suite and still exit 0. FLEET_ALLOW_SKIPS=1 lifts it (a partial
    machine, on purpose)."""
    return os.environ.get("CI", "").lower() == "true" and os.environ.get("FLEET_ALLOW_SKIPS") != "1"


def _as_error(report: Any, what: str) -> None:
    reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    report.outcome = "failed"
    report.longrepr = f"{what} skipped under CI=true, where every test must run: {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: Any) -> Generator[None, Any, None]:
    outcome = yield
    report = outcome.get_result()
    if report.skipped and skips_are_errors() and not hasattr(report, "wasxfail"):
        _as_error(report, item.nodeid)


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector) -> Generator[None, Any, None]:
    outcome = yield
    report = outcome.get_result()
    if report.skipped and skips_are_errors():  # a module-level importorskip: the whole file would go
        _as_error(report, collector.nodeid)


@pytest.fixture
def ros_domain(request: pytest.FixtureRequest) -> int:
    """This test's own ROS_DOMAIN_ID for the session (ros_harness.claim_domain, owner: the test's node id)."""
    from ros_harness import claim_domain

    return claim_domain(request.node.nodeid)


@pytest.fixture
def paper_scenario() -> Scenario:
    """The Section V scenario, parsed and validated (a fresh object per test)."""
    from fleet_core.scenario import load_scenario

    return load_scenario(PAPER_SCENARIO)
