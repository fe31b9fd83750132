"""The verdict never claims more than it checked (fleet_analysis.verdict): hand-made cases."""

from __future__ import annotations

from dataclasses import dataclass

from fleet_analysis.verdict import EXIT_INVARIANT, EXIT_OK, EXIT_PARTIAL, Verdict


@dataclass
class _Result:
    name: str
    passed: bool


def test_whole_run_checked_and_holding_is_exit_0() -> None:
    v = Verdict.of([_Result("(a)", True), _Result("(b)", True)], "steps 0..299", None)
    assert v.complete and v.exit_code == EXIT_OK
    assert v.headline == "every invariant holds on the whole run (steps 0..299)"


def test_a_span_not_checked_is_partial_exit_3_naming_both_spans() -> None:
    v = Verdict.of([_Result("(b)", True)], "t = 0..6.867 s", "t = 6.867..20.000 s (incomplete recording)")
    assert not v.complete and v.exit_code == EXIT_PARTIAL == 3
    assert v.headline.startswith("PARTIAL: every invariant holds on t = 0..6.867 s; NOT checked: t = 6.867..20.000 s")


def test_a_failure_is_exit_1_whatever_the_coverage() -> None:
    for unchecked in (None, "steps 10..20"):
        v = Verdict.of([_Result("(a)", True), _Result("(d)", False)], "steps 0..9", unchecked)
        assert v.exit_code == EXIT_INVARIANT and v.headline.startswith("FAILED: (d)")
