"""The paper's claims, checked against the project's own study tables.

A ``claims:`` list in a study file (``studies/paper_claims.yaml``) states each
claim, the study whose table answers it, and a test over that table:

* ``increasing`` / ``decreasing``: figure ``y`` strictly rises / falls with
  parameter ``x`` (within each value of ``by``, if given);
* ``at_most``: every ``y`` is <= ``value``;
* ``smallest``: the rows with ``among == winner`` have the smallest ``y`` for
  every value of ``by``;
* ``no_divergence``: no row diverges.

``where: {parameter: value}`` keeps only matching rows. Each claim becomes a
row of the claims table: the claim, the measured numbers, holds or not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .study import StudyRun, cell_text
from .study_file import FIGURES, StudyError
from .tables import cell_number, format_cell, replace_between

TESTS = ("increasing", "decreasing", "at_most", "smallest", "no_divergence")
BEGIN = "<!-- BEGIN GENERATED: claims -->"
END = "<!-- END GENERATED: claims -->"


@dataclass(frozen=True)
class ClaimResult:
    claim: str
    study: str
    measured: str
    holds: bool


def _groups(rows: Sequence[Mapping[str, str]], by: str | None) -> dict[str, list[Mapping[str, str]]]:
    out: dict[str, list[Mapping[str, str]]] = {}
    for r in rows:
        out.setdefault(r[by] if by else "", []).append(r)
    return out


def _series(rows: Sequence[Mapping[str, str]], x: str, y: str) -> list[tuple[float, str, Mapping[str, str]]]:
    return sorted(((cell_number(r[x]), r[x], r) for r in rows), key=lambda t: (t[0], t[1]))


def _point_text(r: Mapping[str, str], y: str) -> str:
    if r["diverged"] == "True":
        return f"diverged at t = {format_cell(r['diverged_at_s'])} s"
    if r["error"]:
        return "failed"
    return format_cell(r[y])


def evaluate_claim(spec: Mapping[str, Any], runs: Mapping[str, StudyRun]) -> ClaimResult:
    claim, study, test = spec.get("claim"), spec.get("study"), spec.get("test")
    if not isinstance(claim, str) or study not in runs or test not in TESTS:
        raise StudyError(f"claims: each needs claim (text), study (one of {sorted(runs)}) and test "
                         f"(one of {', '.join(TESTS)}), got {dict(spec)}")
    run = runs[str(study)]
    y = str(spec.get("y", "rms_error_mean"))
    x, by = spec.get("x"), spec.get("by")
    if y not in FIGURES:
        raise StudyError(f"claims: y {y!r} is not a figure")
    for name in (x, by, *(spec.get("where") or {})):
        if name is not None and name not in run.study.parameters:
            raise StudyError(f"claims: {name!r} is not a parameter of study {study}")
    where = {k: cell_text(v) for k, v in (spec.get("where") or {}).items()}
    rows = [r for r in run.rows if all(r[k] == v for k, v in where.items())]
    if not rows:
        raise StudyError(f"claims: no row of study {study} matches {where}")
    parts: list[str] = []
    holds = True
    if test in ("increasing", "decreasing"):
        if x is None:
            raise StudyError(f"claims: test {test} needs x")
        for label, grp in _groups(rows, by).items():
            ser = _series(grp, str(x), y)
            ys = [cell_number(r[y]) if not r["error"] else math.nan for _, _, r in ser]
            ok = all(not math.isnan(v) for v in ys) and all(
                (b > a if test == "increasing" else b < a) for a, b in zip(ys, ys[1:]))
            holds = holds and ok
            parts.append((f"{by} {label}: " if by else "")
                         + ", ".join(f"{format_cell(xt)} -> {_point_text(r, y)}" for _, xt, r in ser))
    elif test == "at_most":
        limit = float(spec["value"])
        vals = [(r, cell_number(r[y])) for r in rows]
        holds = all(not r["error"] and v <= limit for r, v in vals)
        parts.append(f"{y} {min(v for _, v in vals):.3g} .. {max(v for _, v in vals):.3g} (limit {limit:g})")
    elif test == "smallest":
        among, winner = str(spec["among"]), cell_text(spec["winner"])
        for label, grp in _groups(rows, by).items():
            best = min(grp, key=lambda r: cell_number(r[y]))
            holds = holds and best[among] == winner
            parts.append((f"{by} {label}: " if by else "")
                         + ", ".join(f"{r[among]} {_point_text(r, y)}" for r in sorted(grp, key=lambda r: r[among])))
    else:  # no_divergence
        bad = [r for r in rows if r["diverged"] == "True"]
        holds = not bad
        x_name = str(x) if x else None
        if bad and x_name:
            firsts = sorted(bad, key=lambda r: cell_number(r[x_name]))
            parts.append(f"{len(bad)} of {len(rows)} diverge: " + ", ".join(
                f"{x_name} {format_cell(r[x_name])} (t = {format_cell(r['diverged_at_s'])} s)" for r in firsts))
        else:
            parts.append(f"{len(bad)} of {len(rows)} diverge")
        if x_name:
            fine = sorted((r for r in rows if r["diverged"] != "True"), key=lambda r: cell_number(r[x_name]))
            if fine:
                parts.append(f"{y} where it does not: "
                             + ", ".join(f"{format_cell(r[x_name])} -> {format_cell(r[y])}" for r in fine))
    return ClaimResult(claim, str(study), "; ".join(parts), holds)


def evaluate_claims(specs: Any, runs: Mapping[str, StudyRun]) -> list[ClaimResult]:
    if not isinstance(specs, list):
        raise StudyError("claims: expected a list")
    return [evaluate_claim(s, runs) for s in specs]


def claims_markdown(results: Sequence[ClaimResult], doc: Mapping[str, Any]) -> str:
    lines = [str(doc.get("claims_note", "")).strip(), "",
             "| claim | study | measured | holds |", "|---|---|---|---|"]
    for c in results:
        lines.append(f"| {c.claim} | `{c.study}` | {c.measured.replace('|', '/')} | {'yes' if c.holds else '**no**'} |")
    return "\n".join(lines).lstrip() + "\n"


def write_claims_table(path: Path, table: str) -> None:
    """Write the claims table into a Markdown file (a page of docs/), between its claims markers (both must be
    there)."""
    replace_between(path, BEGIN, END, table)
