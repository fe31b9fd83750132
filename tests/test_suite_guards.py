"""The suite's own guards: under CI a skip is an error (tests/conftest.py)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _pytest(folder: Path, ci: str | None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("CI", "FLEET_ALLOW_SKIPS")}
    if ci is not None:
        env["CI"] = ci
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(folder)],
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
