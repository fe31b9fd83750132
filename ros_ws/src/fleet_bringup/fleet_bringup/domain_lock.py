"""A machine-wide lock on a ROS_DOMAIN_ID, so concurrent runs on one machine never share a domain."""

from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO

DOMAIN_LOCK_DIR = Path(os.environ.get("FLEET_DOMAIN_LOCK_DIR", "/tmp/fleet_domains"))
#: Fast DDS's largest ROS_DOMAIN_ID (its default ports, 7400 + 250 * domain + ..., stay below 65536).
MAX_DOMAIN = 232
#: Where a run without --domain picks a free ROS_DOMAIN_ID.
RUN_DOMAINS = range(120, 200)


class DomainBusyError(RuntimeError):
    """Every ROS_DOMAIN_ID a run may pick on this machine is held by another run."""


def try_lock(domain: int, lock_dir: Path = DOMAIN_LOCK_DIR) -> IO[str] | None:
    """The machine-wide lock of ``domain`` (held while the file stays open), or None when another process holds it."""
    lock_dir.mkdir(parents=True, exist_ok=True)
    f = open(lock_dir / f"{domain}.lock", "w")  # noqa: SIM115 - the caller holds it
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return None
    return f


class DomainLock:
    """Holds an flock on a ROS_DOMAIN_ID (``domain``: that one, even if busy; None: a free one in RUN_DOMAINS)."""

    def __init__(self, domain: int | None) -> None:
        self._file: IO[str] | None
        if domain is not None:
            # an explicitly chosen domain is the user's call, even if busy here
            self.domain, self._file = domain, try_lock(domain)
            return
        for d in RUN_DOMAINS:
            f = try_lock(d)
            if f is not None:
                self.domain, self._file = d, f
                return
        raise DomainBusyError(f"no free ROS_DOMAIN_ID in {RUN_DOMAINS.start}..{RUN_DOMAINS.stop - 1} on this machine")

    def release(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
