"""The README mirrors the code, and the ROS-free packages stay mypy --strict clean."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_readme_generated_sections_are_up_to_date() -> None:
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_docs.py"), "--check"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_readme_topic_table_lists_every_topic() -> None:
    from fleet_ros.topics import TOPIC_TABLE

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    for t in TOPIC_TABLE:
        assert f"| `{t.name}` | `{t.type}` |" in text


@pytest.mark.parametrize("package", ["fleet_core", "fleet_bag", "fleet_analysis"])
def test_package_is_mypy_strict_clean(package: str) -> None:
    pytest.importorskip("mypy")
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "mypy.ini"),
         str(ROOT / "ros_ws" / "src" / package / package)],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
