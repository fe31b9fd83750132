"""How much of a run a recording covers: its planned end, where the recording stops, the first non-finite value.

The verdict of a check (:mod:`.verdict`) may claim only what was checked.
These are the spans of a run that a check of either mode cannot have
checked because the recording does not hold them: a run that stopped before
its planned duration (it diverged, was stopped, or a node died), and the
reason, naming the first value that is not finite when there is one (a
diverged state, an exploding control).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from fleet_core.layouts import FOLLOWER_QUANTITIES, LEADER_QUANTITIES



@dataclass(frozen=True)
class NonFinite:
    """The first value of a recording that is not a finite number."""

    topic: str
    #: run time of the message [s]
    t: float
    #: which of the message's values (its name in fleet_core.layouts: x, y, psi, thetahat, ...)
    component: str
    value: float

    def describe(self) -> str:
        return f"{self.topic} {self.component} = {self.value!r} at t = {self.t:.3f} s"


def value_names(topic: str) -> tuple[str, ...]:
    """The names of the three values a topic carries (fleet_core.layouts), by its leaf; x, y, z if unknown."""
    leaf = topic.rsplit("/", 1)[-1].removesuffix("_local")
    quantity = LEADER_QUANTITIES.get(leaf) if topic.startswith("/leader/") else FOLLOWER_QUANTITIES.get(leaf)
    return quantity.values if quantity is not None else ("x", "y", "z")


def first_non_finite(streams: Iterable[tuple[str, NDArray[np.float64], NDArray[np.float64]]]) -> NonFinite | None:
    """The earliest non-finite value of (topic, times [s], values (n, 3)) streams (ties: the first topic given)."""
    best: NonFinite | None = None
    for topic, t, values in streams:
        bad = ~np.isfinite(values)
        if not bad.any():
            continue
        j, c = (int(x) for x in np.argwhere(bad)[0])
        if best is None or float(t[j]) < best.t:
            best = NonFinite(topic, float(t[j]), value_names(topic)[c], float(values[j, c]))
    return best


def stopped_early(reached: float, planned: float, why: str, non_finite: NonFinite | None) -> str:
    """The span a run that ended at ``reached`` [s] of its ``planned`` duration leaves unchecked, in words."""
    text = f"t = {reached:.3f}..{planned:.3f} s: the run ended at {reached:.3f} s of its planned {planned:.3f} s ({why})"
    if non_finite is not None:
        text += f"; the first non-finite value: {non_finite.describe()}"
    return text
