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


def test_the_first_non_finite_value_is_the_earliest_over_every_stream_named_by_its_component() -> None:
    import math

    import numpy as np

    from fleet_analysis.coverage import first_non_finite, stopped_early

    t = np.array([0.0, 0.5, 1.0])
    fine = np.zeros((3, 3))
    tau = fine.copy()
    tau[2, 1] = -math.inf
    eta = fine.copy()
    eta[1, 2] = math.nan
    assert first_non_finite([("/vessel_1/eta", t, fine)]) is None
    bad = first_non_finite([("/vessel_1/tau", t, tau), ("/vessel_2/eta", t, eta)])
    assert bad is not None and bad.describe() == "/vessel_2/eta psi = nan at t = 0.500 s"
    bad = first_non_finite([("/vessel_1/tau", t, tau), ("/leader/p0", t, fine)])
    assert bad is not None and bad.describe() == "/vessel_1/tau sway force = -inf at t = 1.000 s"
    text = stopped_early(2.141, 10.0, "/fleet/stop at 2.141 s", bad)
    assert text == ("t = 2.141..10.000 s: the run ended at 2.141 s of its planned 10.000 s (/fleet/stop at 2.141 s); "
                    "the first non-finite value: /vessel_1/tau sway force = -inf at t = 1.000 s")
    v = Verdict.of([_Result("(b)", True)], "t = 0..2.141 s", [text, "t = 1.000..2.141 s of /vessel_1/controller"])
    assert v.exit_code == EXIT_PARTIAL and v.unchecked is not None and v.unchecked.count("; ") == 2
    assert "whole run" not in v.headline


def test_a_stream_holds_its_newest_message() -> None:
    import numpy as np

    from fleet_analysis.free_load import Stream

    s = Stream(np.array([10, 20, 30], dtype=np.int64), np.array([[1.0] * 3, [2.0] * 3, [3.0] * 3]))
    held = s.held_at(np.array([5, 10, 15, 30, 40], dtype=np.int64))
    assert held[:, 0].tolist() == [1.0, 1.0, 1.0, 3.0, 3.0]  # before the first message: the first
    empty = Stream(np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    assert np.isnan(empty.held_at(np.array([1, 2], dtype=np.int64))).all()
