"""Shared, ROS-free test setup.

Every ``ros_ws/src/<package>`` directory goes on ``sys.path`` so that
``import fleet_core`` (and the other pure-Python packages) works from a
plain checkout, without ``colcon build`` or ``pip install``. ROS fixtures
live in separate files.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Generator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from fleet_core.scenario import Scenario

REPO_ROOT = Path(__file__).resolve().parents[1]
PAPER_SCENARIO = REPO_ROOT / "scenarios" / "paper_example.yaml"

for _pkg in sorted((REPO_ROOT / "ros_ws" / "src").glob("*")):
    if _pkg.is_dir() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))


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
def paper_scenario() -> Scenario:
    """The Section V scenario, parsed and validated (a fresh object per test)."""
    from fleet_core.scenario import load_scenario

    return load_scenario(PAPER_SCENARIO)
