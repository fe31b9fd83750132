"""The offline check of a recorded run: one pipeline for both run modes, one verdict.

:func:`check_run` opens the recording once (:mod:`.recording`: the bag, its
recorded scenario, its :class:`~fleet_core.timing.RunMode`), hands it to the
piece of its mode in :data:`MODES` and returns that piece's report. A piece
(:class:`ModeCheck`) carries what a mode does: its analysis (lockstep:
:mod:`.lockstep_check`, invariants (a)-(d) over the steps; free-running:
:mod:`.free_report`, (b), (d), (p) over the ticks and the timing measures),
its text, its JSON mapping and its report page. Every report's verdict is
one rule (:mod:`.verdict`, with the spans of :mod:`.coverage`): it never
claims more than it checked. The command line is :mod:`.cli`
(``scripts/check.py``), the report page :mod:`.report`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, Protocol, TypeVar

from fleet_core.metrics import DEFAULT_WINDOW_START
from fleet_core.timing import RunMode

from .formatting import format_text, lockstep_page, to_dict
from .free_report import FreeReport, analyse_free, format_free, free_page, to_dict_free
from .invariants import InvariantResult
from .lockstep_check import CheckReport, analyse_lockstep
from .lockstep_load import RecordedRun, load_recorded
from .recording import CheckInputError, Recording, open_recording
from .verdict import EXIT_BAD_INPUT, EXIT_INVARIANT, EXIT_OK, EXIT_PARTIAL, Verdict

__all__ = ["EXIT_BAD_INPUT", "EXIT_INVARIANT", "EXIT_OK", "EXIT_PARTIAL", "MODES", "CheckInputError", "CheckReport",
           "FreeReport", "ModeCheck", "RecordedRun", "RunReport", "Verdict", "analyse", "analyse_free_run",
           "check_recording", "check_run", "load_recorded"]


class RunReport(Protocol):
    """What the check of a run of either mode gives: the run, its invariants and their verdict."""

    @property
    def run(self) -> Recording: ...

    @property
    def invariants(self) -> list[InvariantResult]: ...

    @property
    def verdict(self) -> Verdict: ...

    @property
    def exit_code(self) -> int: ...


R = TypeVar("R", bound=RunReport)


@dataclass(frozen=True)
class ModeCheck(Generic[R]):
    """The piece of the pipeline for one run mode."""

    mode: RunMode
    #: the check of an open recording of this mode, with the start of the steady-state window [s]
    analyse: Callable[[Recording, float], R]
    #: the report as text, for a terminal
    text: Callable[[R], str]
    #: the report as a JSON-ready mapping (``check --json``, ``report/check.json``)
    as_dict: Callable[[R], dict[str, Any]]
    #: the report page: its figures drawn into the output directory, its Markdown returned (report, out, run dir)
    page: Callable[[R, Path, Path], str]


#: Every run mode's piece, by mode (a test holds it complete).
MODES: dict[RunMode, ModeCheck[Any]] = {m.mode: m for m in (
    ModeCheck(RunMode.LOCKSTEP, analyse_lockstep, format_text, to_dict, lockstep_page),
    ModeCheck(RunMode.FREE, analyse_free, format_free, to_dict_free, free_page),
)}


def window_checked(window_start: float) -> float:
    """``window_start``, or CheckInputError when it is no time >= 0 s."""
    if not (math.isfinite(window_start) and window_start >= 0):
        raise CheckInputError(f"--window-start must be a finite time >= 0 s, got {window_start}")
    return window_start


def check_recording(rec: Recording, window_start: float = DEFAULT_WINDOW_START) -> RunReport:
    """The check of an open recording, by the piece of its mode."""
    report: RunReport = MODES[rec.mode].analyse(rec, window_checked(window_start))
    return report


def check_run(path: Path | str, *, scenario_file: Path | None = None,
              window_start: float = DEFAULT_WINDOW_START) -> RunReport:
    """Open a run directory or bag once and check it in its mode; raises :class:`CheckInputError` on bad input."""
    return check_recording(_open(path, scenario_file, window_start), window_start)


def analyse(path: Path | str, *, scenario_file: Path | None = None,
            window_start: float = DEFAULT_WINDOW_START) -> CheckReport:
    """The check of a lockstep run (CheckInputError for a free-running one: :func:`check_run` takes both)."""
    rec = _open(path, scenario_file, window_start)
    if rec.mode is not RunMode.LOCKSTEP:
        raise CheckInputError(f"{rec.bag_path}: recorded in the {rec.mode} mode, not lockstep "
                              "(fleet_analysis.check.check_run checks either)")
    return analyse_lockstep(rec, window_start)


def analyse_free_run(path: Path | str, *, scenario_file: Path | None = None,
                     window_start: float = DEFAULT_WINDOW_START) -> FreeReport | None:
    """The check of a free-running run, or None when the run was not recorded free-running."""
    rec = _open(path, scenario_file, window_start)
    return analyse_free(rec, window_start) if rec.mode is RunMode.FREE else None


def _open(path: Path | str, scenario_file: Path | None, window_start: float) -> Recording:
    """The recording, once the window start is known to be valid (bad input before anything is read)."""
    window_checked(window_start)
    return open_recording(path, scenario_file=scenario_file)
