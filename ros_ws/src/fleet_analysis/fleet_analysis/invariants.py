"""The invariants of a recorded run, each a pass/fail with a reason: their names, titles and result type.

Pure NumPy, no rclpy. Each lockstep invariant is evaluated in the module of
its concept, over the arrays of a :class:`~.lockstep_load.RecordedRun` (step k
at index k): (a) ``output_set`` and (b) ``quantizer_replay`` in
:mod:`.quantizer_checks`, (c) ``step_sequence`` in :mod:`.step_sequence`, (d)
``control_law`` in :mod:`.control_law`; the free-running ones (b), (d), (p)
in :mod:`.free_invariants`. Comparisons are bit-exact (the float64 bit
patterns): the system is deterministic and the nodes and the check call the
very same kernels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: Names of the invariants, in report order.
INVARIANTS = ("output_set", "quantizer_replay", "step_sequence", "control_law")
TITLES = {
    "output_set": "(a) every q message lies in its quantizer's output set",
    "quantizer_replay": "(b) recorded q = quantizer (fresh memory) applied to recorded eta, vbar",
    "step_sequence": "(c) no step missing or duplicated on any per-step topic",
    "control_law": "(d) controller outputs = law (20)-(26) recomputed from the inputs it may see",
    "clocks": "(clocks) every host stamps in the shore's fleet time, within the bound",
}


@dataclass
class InvariantResult:
    """Outcome of one invariant."""

    name: str
    passed: bool
    reason: str
    #: at most a handful of concrete violations (step, follower, what, values)
    violations: list[str] = field(default_factory=list)
    #: figures of the check (counts compared, ...)
    details: dict[str, Any] = field(default_factory=dict)
    checked: bool = True

    @property
    def title(self) -> str:
        return TITLES.get(self.name, self.name)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "title": self.title, "passed": self.passed, "checked": self.checked,
                "reason": self.reason, "violations": list(self.violations), "details": dict(self.details)}


MAX_VIOLATIONS = 5


def bits_differ(recorded: NDArray[np.float64], expected: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Element-wise "not the same float64 bit pattern" (so -0.0 != 0.0 and NaN == NaN of the same bits)."""
    a = np.ascontiguousarray(recorded, dtype=np.float64)
    b = np.ascontiguousarray(expected, dtype=np.float64)
    return np.asarray(a.view(np.uint64) != b.view(np.uint64))


def fmt(x: float) -> str:
    """A value as its shortest exact repr (violations name values to the bit)."""
    return repr(float(x))


def not_checked(name: str, reason: str) -> InvariantResult:
    """An invariant that could not be evaluated (counts as a failure)."""
    return InvariantResult(name, False, reason, [], {}, checked=False)
