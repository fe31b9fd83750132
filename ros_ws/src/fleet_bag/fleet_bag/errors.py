"""Exception hierarchy of fleet_bag.

Every error names the file (or directory) it is about and what is wrong.
Low-level exceptions from rosbags / mcap / the OS are chained (``raise ... from exc``).
"""

from __future__ import annotations

from pathlib import Path


class BagError(Exception):
    """Base class of all fleet_bag errors."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f'{self.path}: {problem}')


class BagNotFoundError(BagError, FileNotFoundError):
    """The bag path does not exist or holds no MCAP file."""


class BagCorruptError(BagError):
    """The file is not a readable MCAP / rosbag2 bag (bad magic, broken records, ...)."""


class BagContentError(BagError, KeyError):
    """The bag is readable but lacks what was asked for (unknown topic or field, ...)."""

    def __str__(self) -> str:  # KeyError would repr() the message otherwise
        return f'{self.path}: {self.problem}'


class BagWriteError(BagError):
    """Writing failed (path exists, unknown topic, writer closed, ...)."""
