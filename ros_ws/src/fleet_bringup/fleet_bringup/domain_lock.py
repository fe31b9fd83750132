"""A machine-wide lock on a ROS_DOMAIN_ID, so concurrent runs on one machine never share a domain."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO

DOMAIN_LOCK_DIR = Path(os.environ.get("FLEET_DOMAIN_LOCK_DIR", "/tmp/fleet_domains"))


class DomainBusyError(RuntimeError):
    """Every ROS_DOMAIN_ID a run may pick on this machine is held by another run."""


class DomainLock:
    """Holds an flock on a ROS_DOMAIN_ID (``domain``: that one, even if busy; None: a free one in 120..199)."""

    def __init__(self, domain: int | None) -> None:
        DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] | None
        candidates = [domain] if domain is not None else list(range(120, 200))
        for d in candidates:
            f = open(DOMAIN_LOCK_DIR / f"{d}.lock", "w")  # noqa: SIM115 - held for the run
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                if domain is not None:
                    # an explicitly chosen domain is the user's call, even if busy here
                    self.domain, self._file = domain, None
                    return
                continue
            self.domain, self._file = d, f
            return
        raise DomainBusyError("no free ROS_DOMAIN_ID in 120..199 on this machine")

    def release(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
