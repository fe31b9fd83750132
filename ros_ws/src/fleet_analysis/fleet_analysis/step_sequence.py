"""Invariant (c) of a lockstep recording: no step missing or duplicated on any per-step topic.

``step_sequence``: stamps t_0..t_(K-1) once each on every per-step topic
(sample topics, states and q: t_0..t_K). :class:`TopicSteps` is the
completeness rule of a bag, in one place: the recording's own check and the
run's verification of its bag (fleet_bringup.verify) both use it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .invariants import MAX_VIOLATIONS, InvariantResult


@dataclass(frozen=True)
class TopicSteps:
    """Step indices of one per-step topic as recorded, and what it should hold."""

    topic: str
    steps: NDArray[np.int64]     #: stamp // T of every message, in bag order
    off_grid: int                #: messages whose stamp is not a multiple of T
    per_step: int = 1            #: messages per step (S - 1 on sweep topics)
    plant: bool = False          #: plant state topic: holds t_0..t_K (K + 1 messages)

    def expected(self, steps: int) -> NDArray[np.int64]:
        n = steps + 1 if self.plant else steps
        return np.repeat(np.arange(n, dtype=np.int64), self.per_step)

    def valid_prefix(self) -> int:
        """Number of leading messages that follow the expected pattern 0, 1, 2, ..."""
        n = len(self.steps)
        ref = np.repeat(np.arange(n // self.per_step + 1, dtype=np.int64), self.per_step)[:n]
        bad = np.flatnonzero(self.steps != ref)
        return int(bad[0]) if len(bad) else n

    def complete_steps(self) -> int:
        """Steps this topic closes completely, up to its first defect (a plant's state t_(k+1) closes step k)."""
        full = self.valid_prefix() // self.per_step
        return max(0, full - 1) if self.plant else full

    def shortfall(self, steps: int, *, exact: bool) -> str:
        """The completeness rule of a bag, in one place: what keeps this topic from holding steps
        0..steps-1 (a plant's states t_0..t_steps) in order, once each; "" when it holds them.

        ``exact``: nothing beyond them either (a finished run); otherwise the
        beginnings of a later step (an interrupted run) may follow. The
        recording's own check, (c), and the run's verification of its bag
        (fleet_bringup.verify) both use it.
        """
        if self.off_grid:
            return f"{self.topic}: {self.off_grid} message(s) stamped off the step grid"
        want = len(self.expected(steps))
        n = len(self.steps)
        if self.valid_prefix() >= want and (not exact or n == want):
            return ""
        problem = describe_sequence_problem(self)
        return (f"{self.topic}: {n} messages, expected {want} for steps 0..{steps - 1}"
                + (f" ({problem.split(': ', 1)[1]})" if problem else ""))

    def reached_steps(self) -> int:
        """Steps this topic reaches: its highest step + 1 (a plant's state t_(k+1) closes step k)."""
        if not len(self.steps):
            return 0
        top = int(self.steps.max()) + 1
        return max(0, top - 1) if self.plant else top


def reached_steps(topics: Sequence[TopicSteps]) -> int:
    """Steps the recording reaches on its most advanced per-step topic."""
    return max((ts.reached_steps() for ts in topics), default=0)


def describe_sequence_problem(ts: TopicSteps) -> str:
    """What is wrong with a topic's stamp sequence, at its first defect."""
    n = ts.valid_prefix()
    steps = ts.steps
    if n >= len(steps):
        return ""
    got = int(steps[n])
    want = n // ts.per_step
    seen_before = bool(n and got <= int(steps[n - 1]))
    if seen_before:
        uniq, counts = np.unique(steps, return_counts=True)
        dup = uniq[counts > ts.per_step]
        what = f"duplicated step(s) {', '.join(str(int(d)) for d in dup[:5])}" if len(dup) else \
            f"step {got} out of order"
        return f"{ts.topic}: message {n} is step {got} after step {int(steps[n - 1])} ({what})"
    missing = list(range(want, min(got, want + 5)))
    return (f"{ts.topic}: message {n} is step {got}, expected step {want} "
            f"(missing step(s) {', '.join(map(str, missing))}{'...' if got > want + 5 else ''})")


def check_step_sequence(topics: Sequence[TopicSteps], *, partial_last_step_ok: bool,
                        recorder_complete: int | None = None) -> InvariantResult:
    """(c) Stamps 0..K-1 once each on every per-step topic (sample topics: states and q, 0..K).

    K is the number of steps the recording reaches (its most advanced
    topic). Every topic must hold exactly those steps, in order, once each
    (S - 1 iterates per step on the alpha sweep topics); when
    ``partial_last_step_ok`` (a truncated bag, or a run that ended before
    its planned steps) a topic may lack the last step, which the cut or the
    stop left partial.
    """
    reached = reached_steps(topics)
    viol: list[str] = []
    n_bad = 0
    for ts in topics:
        problem = ""
        if ts.off_grid:
            problem = f"{ts.topic}: {ts.off_grid} message(s) stamped off the step grid"
        elif (p := describe_sequence_problem(ts)):
            problem = p
        else:
            held = ts.complete_steps()
            short = reached - held
            if short > 0 and not (partial_last_step_ok and short == 1):
                last = held - 1 + (1 if ts.plant else 0)
                problem = (f"{ts.topic}: ends at step {last}, other per-step topics reach step "
                           f"{reached - 1 + (1 if ts.plant else 0)}: step(s) {last + 1}.."
                           f"{reached - 1 + (1 if ts.plant else 0)} missing")
        if problem:
            n_bad += 1
            if len(viol) < MAX_VIOLATIONS:
                viol.append(problem)
    steps = min((ts.complete_steps() for ts in topics), default=0)
    details: dict[str, Any] = {"topics": len(topics), "steps": steps, "reached_steps": reached, "bad_topics": n_bad}
    if recorder_complete is not None:
        details["recorder_complete_steps"] = recorder_complete
        if recorder_complete > steps:
            n_bad += 1
            viol.append(f"the recorder reported {recorder_complete} complete steps, the bag holds {steps} "
                        "complete steps")
    if n_bad:
        return InvariantResult("step_sequence", False,
                               f"{n_bad} problem(s): per-step topics with missing, duplicated or out-of-order steps",
                               viol, details)
    samples = list(dict.fromkeys(ts.topic.rsplit("/", 1)[-1] for ts in topics if ts.plant))
    sweep = [ts for ts in topics if ts.per_step > 1]
    sweep_note = (f"; {len(sweep)} alpha sweep topics {sweep[0].per_step} iterates per step" if sweep else "")
    partial = f"; the partial step {steps} is left out" if reached > steps else ""
    return InvariantResult("step_sequence", True,
                           f"all {len(topics)} per-step topics hold steps 0..{steps - 1} once each "
                           f"(the samples {', '.join(samples)} 0..{steps}{sweep_note}){partial}", [], details)
