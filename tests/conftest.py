"""Shared, ROS-free test setup.

Every ``ros_ws/src/<package>`` directory goes on ``sys.path`` so that
``import fleet_core`` (and the other pure-Python packages) works from a
plain checkout, without ``colcon build`` or ``pip install``. ROS fixtures
live in separate files.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from fleet_core.scenario import Scenario

REPO_ROOT = Path(__file__).resolve().parents[1]
PAPER_SCENARIO = REPO_ROOT / "scenarios" / "paper_example.yaml"

for _pkg in sorted((REPO_ROOT / "ros_ws" / "src").glob("*")):
    if _pkg.is_dir() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))


@pytest.fixture
def paper_scenario() -> Scenario:
    """The Section V scenario, parsed and validated (a fresh object per test)."""
    from fleet_core.scenario import load_scenario

    return load_scenario(PAPER_SCENARIO)
