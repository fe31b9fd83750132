"""The one time source of a fleet process: every reading of the system clock or of fleet time goes through it.

:class:`HostClock` is the clock of the host this process runs on:

* :meth:`HostClock.system_ns` -- the host's system time as this process reads
  it: ``time.time_ns()``, shifted when the run emulates a clock fault on the
  host (the ``clock`` fault: ``FLEET_CLOCK_OFFSET_MS`` and
  ``FLEET_CLOCK_DRIFT_PPM`` in the environment, drifting from the run's
  ``FLEET_CLOCK_T_REF``: fleet_core.clock_sync.ClockShift), so a process
  cannot tell an emulated offset or drift from a real one;
* :meth:`HostClock.shore_ns` -- the same reading corrected to the shore's
  clock by the host's current offset estimate (fleet_ros.time_sync measures
  it in-band against the shore's responder and sets :attr:`HostClock.estimate`).
  Fleet time is ``shore_ns() - epoch`` (fleet_ros.free_ticker.FleetTime), so
  every stamp of every host counts from the same instant of the shore's clock.
  ``FLEET_CLOCK_CORRECTION=off`` measures and records the offset but does not
  apply it (to see what an unset clock does to a run).

Without hosts (one machine, one clock), without a fault and without an
estimate, both are ``time.time_ns()``. The environment is read once per
process (the run sets it per host: fleet_bringup.clock_setup).
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping

from fleet_core.clock_sync import CLOCK_DRIFT_ENV, CLOCK_OFFSET_ENV, ClockEstimate, ClockShift

#: The name of the host this process runs on ('' : no hosts).
HOST_ENV = "FLEET_HOST"
#: This process's part in the time-sync exchange: ``reference`` (the shore: its clock is the fleet's),
#: ``client`` (exchanges with the shore for its host), ``follow`` (takes its host's client's estimate), '' (none).
SYNC_ROLE_ENV = "FLEET_TIME_SYNC"
#: An emulated clock fault of this host: its offset [ms] and drift [ppm] (the fault's fields) ...
OFFSET_ENV = CLOCK_OFFSET_ENV
DRIFT_ENV = CLOCK_DRIFT_ENV
#: ... from this instant [ns of the system clock] on (one per run, the same for every host's processes).
T_REF_ENV = "FLEET_CLOCK_T_REF"
#: ``off``: measure the offset, do not correct for it.
CORRECTION_ENV = "FLEET_CLOCK_CORRECTION"
SYNC_ROLES = ("", "reference", "client", "follow")


class HostClock:
    """This process's clock (see the module docstring)."""

    def __init__(self, host: str = "", role: str = "", shift: ClockShift | None = None,
                 correct: bool = True) -> None:
        if role not in SYNC_ROLES:
            raise ValueError(f"{SYNC_ROLE_ENV}: expected one of {', '.join(r or repr(r) for r in SYNC_ROLES)}, "
                             f"got {role!r}")
        self.host = host
        self.role = role
        self.shift = shift
        self.correct = correct
        #: the host's current offset estimate (None: none yet, or the shore itself)
        self.estimate: ClockEstimate | None = None
        #: the shore's time of fleet time 0, once /fleet/start is in (fleet_ros.free_ticker.FleetTime sets it)
        self.epoch_ns: int | None = None

    @classmethod
    def from_env(cls, env: Mapping[str, str]) -> HostClock:
        correction = env.get(CORRECTION_ENV, "on")
        if correction not in ("on", "off"):
            raise ValueError(f"{CORRECTION_ENV}: expected on or off, got {correction!r}")
        shift = None
        if env.get(OFFSET_ENV) or env.get(DRIFT_ENV):
            try:
                shift = ClockShift(round(float(env.get(OFFSET_ENV) or 0.0) * 1e6), float(env.get(DRIFT_ENV) or 0.0),
                                   int(env.get(T_REF_ENV) or 0))
            except ValueError:
                raise ValueError(f"{OFFSET_ENV}, {DRIFT_ENV}, {T_REF_ENV}: expected numbers, got "
                                 f"{env.get(OFFSET_ENV)!r}, {env.get(DRIFT_ENV)!r}, {env.get(T_REF_ENV)!r}") from None
        return cls(env.get(HOST_ENV, ""), env.get(SYNC_ROLE_ENV, ""), shift, correction == "on")

    def system_ns(self) -> int:
        """The host's system time [ns since the epoch], as this process reads it (emulated fault included)."""
        now = time.time_ns()
        return now if self.shift is None else self.shift.apply(now)

    def shore_ns(self) -> int:
        """The shore's time [ns since the epoch] now: the system time corrected by the estimate (when on)."""
        return self.to_shore(self.system_ns())

    def to_shore(self, system_ns: int) -> int:
        """A reading of this host's clock as the shore's time (unchanged without an estimate or correction)."""
        if self.estimate is None or not self.correct:
            return system_ns
        return self.estimate.to_shore(system_ns)


_CLOCK: HostClock | None = None


def host_clock() -> HostClock:
    """The process's HostClock (made from the environment on first use)."""
    global _CLOCK
    if _CLOCK is None:
        _CLOCK = HostClock.from_env(os.environ)
    return _CLOCK
