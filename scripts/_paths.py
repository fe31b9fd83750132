"""Make the workspace packages importable when a script runs from a source checkout.

The one place that edits ``sys.path`` (every entry point of scripts/ imports it).

In the project venv the packages are installed; this only adds the source
directories (first) so a checkout that was edited but not re-bootstrapped
still runs its own code. On a colcon install, the sourced overlay wins.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
for pkg in sorted((ROOT / "ros_ws" / "src").glob("*/setup.py")):
    path = str(pkg.parent)
    if path not in sys.path:
        sys.path.insert(0, path)
