"""The README mirrors the code, the ROS-free packages stay mypy --strict clean, every script starts."""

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


@pytest.mark.parametrize("script", sorted(p.name for p in (ROOT / "scripts").glob("*.py") if p.name != "_paths.py"))
def test_every_script_starts_and_prints_its_usage(script: str) -> None:
    """Each script imports what it needs and answers --help (a renamed helper breaks a benchmark at once)."""
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / script), "--help"], capture_output=True,
                         text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, f"{script} --help: exit {out.returncode}\n{out.stderr[-2000:]}"
    assert "usage" in out.stdout.lower(), f"{script} --help printed no usage:\n{out.stdout[:500]}"
