"""A run's result, one shape for every mode: in-process, lockstep and free-running.

:class:`RunResult` holds the time grid t_k = k T, one :class:`Series` per
quantity (named, with units, as NumPy arrays on that grid), the messages each
follower sent per kind, the figures of merit and the requirements'
verdicts. A free-running run's series are also kept on their own stamps
(:meth:`Series.at`), with each controller's ticks (:attr:`RunResult.ticks`);
on the grid they are sampled as the requirements see them (the newest message
at or before t_k).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from fleet_core.layouts import FOLLOWER_QUANTITIES, LEADER_QUANTITIES
from fleet_core.metrics import FollowerMetrics
from fleet_core.requirements import RequirementResult
from fleet_core.scenario import Scenario

Array = NDArray[np.float64]

#: The series of a result, in this order: per follower (K, N, 3), thetahat (K, N), the leader's p0 (K, 3).
SERIES = ("eta", "v", "q_eta", "q_vbar", "tau", "thetahat", "e1", "e2", "p0")
#: The run modes a result comes from.
MODES = ("in-process", "lockstep", "free")


@dataclass(frozen=True)
class Series:
    """One quantity over the run: ``values`` on the grid ``t``; its name, component names and units.

    ``values`` has shape (K, N, 3) for a follower's vector, (K, N) for thetahat and (K, 3) for the leader's
    p0. ``stamps`` / ``raw``: a free-running run's messages per follower (``"leader"`` for p0) on their own
    stamps [s]; None for a run on the grid.
    """

    name: str
    components: tuple[str, ...]
    units: tuple[str, ...]
    meaning: str
    t: Array = field(repr=False)
    values: Array = field(repr=False)
    followers: tuple[str, ...] = ()
    stamps: Mapping[str, Array] | None = field(default=None, repr=False)
    raw: Mapping[str, Array] | None = field(default=None, repr=False)

    @property
    def per_follower(self) -> bool:
        return self.name != "p0"

    def of(self, follower: str) -> Array:
        """The follower's values on the grid: (K, 3), or (K,) for thetahat."""
        if not self.per_follower:
            return self.values
        return self.values[:, self.followers.index(follower)]

    def at(self, follower: str) -> tuple[Array, Array]:
        """(times [s], values) as recorded: the own stamps of a free-running run, else the grid."""
        key = follower if self.per_follower else "leader"
        if self.stamps is not None and self.raw is not None and key in self.stamps:
            return self.stamps[key], self.raw[key]
        return self.t, self.of(follower)


def _quantity_info(name: str) -> tuple[tuple[str, ...], tuple[str, ...], str]:
    q = LEADER_QUANTITIES[name] if name in LEADER_QUANTITIES else FOLLOWER_QUANTITIES[name]
    if name == "thetahat":  # the estimate alone (thetahat_dot and kappa are other values of the message)
        return q.values[:1], q.units[:1], q.meaning
    return tuple(q.values), tuple(q.units), q.meaning


def make_series(name: str, t: Array, values: Array, followers: Sequence[str],
                stamps: Mapping[str, Array] | None = None, raw: Mapping[str, Array] | None = None) -> Series:
    components, units, meaning = _quantity_info(name)
    return Series(name, components, units, meaning, t, np.asarray(values, dtype=np.float64), tuple(followers),
                  stamps, raw)


@dataclass
class RunResult:
    """What a run gives, whatever ran it (:data:`MODES`)."""

    scenario: Scenario
    mode: str
    #: the tick grid t_k = k T [s], shape (K,)
    t: Array = field(repr=False)
    series: dict[str, Series] = field(repr=False)
    #: messages each follower sent, per kind (fleet_core.communication.TOPIC_KINDS): {kind: {follower: count}}
    messages: dict[str, dict[str, int]]
    metrics: list[FollowerMetrics]
    requirements: list[RequirementResult]
    #: the run directory or bag it was read from (None in-process)
    source: Path | None = None
    #: free-running: each controller's ticks [s] of fleet time (None on the grid)
    ticks: dict[str, Array] | None = field(default=None, repr=False)

    @property
    def followers(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.scenario.followers)

    @property
    def period(self) -> float:
        return self.scenario.control_period

    def __getitem__(self, name: str) -> Array:
        """The values of a series on the grid (``result["tau"]``: shape (K, N, 3))."""
        return self.series[name].values

    def follower(self, name: str) -> dict[str, Array]:
        """Every series of one follower on the grid, by name (p0 included)."""
        return {s: self.series[s].of(name) for s in self.series}

    @property
    def violated(self) -> list[str]:
        """The names of the requirements that do not hold."""
        return [r.name for r in self.requirements if not r.holds]

    def requirement(self, name: str) -> RequirementResult:
        for r in self.requirements:
            if r.name == name:
                return r
        raise KeyError(f"no requirement {name!r} (requirements: {', '.join(r.name for r in self.requirements)})")

    def tracking_error(self) -> Array:
        """|p_i - p0| on the grid, shape (K, N)."""
        from fleet_core.metrics import tracking_error

        return tracking_error(self["eta"], self["p0"])
