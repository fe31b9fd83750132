"""A study's result table as Markdown (a study's ``table:`` columns), and generated sections of a doc.

``table: [parameter or figure, ...]`` in a study lists the columns; one row
per point in the study's table order, numbers to 3 significant digits (as
the claims table). ``study --doc FILE`` writes it into FILE between
``<!-- BEGIN GENERATED: table <study> -->`` and its END marker, when FILE has
them (the claims table has markers of its own, fleet_analysis.claims).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from fleet_core.scenario_fields import read_number

from .study import StudyRun
from .study_file import StudyError


def cell_number(text: str) -> float:
    """A cell as a number (pi expressions such as ``2*pi/3`` included); NaN if it is none."""
    try:
        return read_number(text)
    except ValueError:
        return math.nan


def format_cell(text: str) -> str:
    """Numbers to 3 significant digits; pi expressions and words as written (this table and the claims')."""
    x = cell_number(text)
    return text if math.isnan(x) or "pi" in text else f"{x:.3g}"


def _cell(text: str) -> str:
    return format_cell(text).replace("|", "/")


def study_table(run: StudyRun, columns: Sequence[str], rows: Sequence[Mapping[str, str]] | None = None) -> str:
    """The Markdown table of ``columns`` over every row of the study (or over ``rows``)."""
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in run.rows if rows is None else rows:
        lines.append("| " + " | ".join(_cell(row.get(c, "")) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def table_markers(study: str) -> tuple[str, str]:
    return f"<!-- BEGIN GENERATED: table {study} -->", f"<!-- END GENERATED: table {study} -->"


def replace_between(path: Path, begin: str, end: str, text: str, *, required: bool = True) -> bool:
    """Replace what lies between ``begin`` and ``end`` in the file; False (or StudyError if ``required``)
    when the file lacks the markers."""
    content = path.read_text(encoding="utf-8")
    if begin not in content or end not in content:
        if required:
            raise StudyError(f"{path}: has no {begin} ... {end} markers to write the table between")
        return False
    head, rest = content.split(begin, 1)
    _, tail = rest.split(end, 1)
    path.write_text(f"{head}{begin}\n{text}{end}{tail}", encoding="utf-8")
    return True
