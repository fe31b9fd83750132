#!/usr/bin/env python3
"""study: sweeps and the paper's claims (thin wrapper of fleet_analysis.study_cli; ``study --help`` lists every option)."""

from __future__ import annotations

import sys

import _paths  # noqa: F401  (source checkout on sys.path)

from fleet_analysis.study_cli import main

if __name__ == "__main__":
    sys.exit(main())
