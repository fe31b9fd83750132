"""The verdict of a check, one rule for every kind of run: it never claims more than it checked.

A check that found no violation passes only if it covered the whole run. When
part of the run was not checked (a bag cut short, a recording that misses
samples so the invariants are evaluated up to the first gap, a run that
ended before its planned steps) the verdict is PARTIAL, with an exit status of
its own, and says which span was checked and which was not.

Exit status of ``check`` and ``report``:

* 0 -- every invariant holds on the whole run;
* 1 -- an invariant fails;
* 2 -- bad input (nothing checked);
* 3 -- every invariant holds on the part of the run that was checked, but a
  span of the run was not checked.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

EXIT_OK = 0
EXIT_INVARIANT = 1
EXIT_BAD_INPUT = 2
EXIT_PARTIAL = 3


class Result(Protocol):
    """An invariant's outcome as the verdict reads it."""

    name: str
    passed: bool


@dataclass(frozen=True)
class Verdict:
    """What the check found and how much of the run it covered."""

    failed: tuple[str, ...]
    #: the span of the run that was checked, in words ("steps 0..299 (t = 0..2.99 s)")
    checked: str
    #: the span of the run that was not checked, in words; None when the whole run was checked
    unchecked: str | None = None

    @classmethod
    def of(cls, invariants: Sequence[Result], checked: str, unchecked: str | Sequence[str] | None) -> Verdict:
        """The verdict of ``invariants`` over the span ``checked``; ``unchecked``: every span not checked, in
        words (one, several, or none)."""
        failed = tuple(str(r.name) for r in invariants if not r.passed)
        spans = [unchecked] if isinstance(unchecked, str) else list(unchecked or ())
        return cls(failed, checked, "; ".join(spans) if spans else None)

    @property
    def complete(self) -> bool:
        return self.unchecked is None

    @property
    def passed(self) -> bool:
        """True only for a PASS: no invariant failed *and* the whole run was checked (not for PARTIAL)."""
        return self.exit_code == EXIT_OK

    @property
    def exit_code(self) -> int:
        if self.failed:
            return EXIT_INVARIANT
        return EXIT_OK if self.complete else EXIT_PARTIAL

    @property
    def headline(self) -> str:
        """One line: PASS, PARTIAL or FAILED, and the spans."""
        if self.failed:
            rest = f"; NOT checked: {self.unchecked}" if self.unchecked else ""
            return f"FAILED: {', '.join(self.failed)} (checked {self.checked}{rest})"
        if not self.complete:
            return (f"PARTIAL: every invariant holds on {self.checked}; NOT checked: {self.unchecked} "
                    f"(exit status {EXIT_PARTIAL})")
        return f"every invariant holds on the whole run ({self.checked})"
