"""Study files: a base scenario, the fields to vary over a grid and/or seeded random draws, and their points.

A study file (YAML) names a base scenario and the fields to vary by their
path in the scenario document (``quantizer.delta``, ``followers[*].gains.C1``,
``followers[0].initial.eta[2]``, ``fleet.count``, ``fleet.graph`` ...; ``[*]``
is every element of a list; ``followers[...]`` and ``graph...`` paths of a
scenario with a ``fleet:`` section apply to the expanded fleet). Each point
is one in-process run (:func:`fleet_core.simulator.simulate`) whose figures
(:func:`fleet_core.metrics.run_metrics`, aggregated over the followers)
become one row of a tidy CSV table. Points run in local processes
(:class:`concurrent.futures.ProcessPoolExecutor`) or on a Dask cluster
(``dask.distributed``); finished points are kept in the CSV and skipped when
the study is run again; a point that fails or diverges is a row saying so.

File format::

    name: delta_sweep
    base: ../scenarios/paper_example.yaml     # relative to the study file
    set: {duration: 60}                       # optional fixed edits, path: value
    window_start: 30                          # steady-state window of the figures [s]
    grid:                                     # full factorial
      quantizer.delta: [0.02, 0.05, 0.1]
      gain_scale: {scale: ["followers[*].gains.C1", "followers[*].gains.C2"], values: [0.5, 1, 2]}
    random:                                   # seeded draws, combined with every grid point
      seed: 1
      count: 10
      params:
        followers[*].initial.eta[2]: {uniform: [0, pi]}
        quantizer.kind: {choice: [logarithmic, hysteresis]}
    plots: [{x: quantizer.delta, y: rms_error_mean, by: gain_scale}]

A plot draws a figure (``y``) against a parameter (``x``), a line per ``by``
value; with ``front: true``, a figure against a figure (say
``messages_per_s`` and ``rms_error_mean``): every point, coloured by
``by``, and the Pareto front, the points no other point beats on both.
``table: [columns]`` writes a Markdown table of every row, or with
``table_rows: front`` of the rows on that front.

An axis is ``path: [values]`` (the values replace the field) or ``name:
{set|scale: [paths], values: [...], labels: [...]}`` (one value for several
fields; ``scale`` multiplies the base values, element by element for lists;
``labels``, optional, is what the table shows for each value). Random
parameters take ``{uniform: [lo, hi]}``, ``{normal: [mean, sd]}`` or
``{choice: [...]}``, and may also name several paths with ``set``/``scale``.
A file may instead hold ``studies: {name: <study>, ...}``, run one after the
other (``base`` and ``window_start`` may be given once at the top).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fleet_core.yaml_file import YamlFileError, read_yaml

#: The figures of a point, in the order of the CSV columns.
FIGURES = (
    "rms_error_mean", "rms_error_max", "max_error", "thetahat_error_mean", "thetahat_error_max",
    "peak_tau", "q_eta_changes_per_s", "q_vbar_changes_per_s", "messages_per_s", "q_messages_per_s",
    "alpha_messages_per_s", "diverged", "diverged_at_s",
    "steps", "wall_s", "error",
)
DISTRIBUTIONS = ("uniform", "normal", "choice")
#: A requirement's column: its robustness (the smallest over the followers; fleet_core.requirements).
REQUIREMENT_COLUMN = "req_{}"


def requirement_columns(document: Mapping[str, Any]) -> tuple[str, ...]:
    """The robustness column of each requirement of a scenario document (its ``requirements:``), in order."""
    reqs = document.get("requirements") or {}
    return tuple(REQUIREMENT_COLUMN.format(name) for name in reqs) if isinstance(reqs, Mapping) else ()


class StudyError(ValueError):
    """A study file is invalid; the message names the field."""


# --- paths into a scenario document ------------------------------------------------

_SEGMENT = r"[A-Za-z_][A-Za-z0-9_]*(?:\[(?:\*|\d+)\])*"
_PATH = re.compile(rf"^{_SEGMENT}(?:\.{_SEGMENT})*$")
_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\*|\d+)\]")


def parse_path(path: str) -> list[str | int | None]:
    """``followers[*].gains.C1`` -> ['followers', None, 'gains', 'C1'] (None: every element)."""
    if not isinstance(path, str) or not _PATH.match(path):
        raise StudyError(f"{path}: cannot read this field path (e.g. followers[*].gains.C1, quantizer.delta)")
    return [m.group(1) if m.group(1) is not None else (None if m.group(2) == "*" else int(m.group(2)))
            for m in _TOKEN.finditer(path)]


def _apply(node: Any, tokens: Sequence[str | int | None], op: Callable[[Any], Any], path: str) -> Any:
    """The node with op applied at the path (copies along the way)."""
    if not tokens:
        return op(node)
    head, rest = tokens[0], tokens[1:]
    if isinstance(head, str):
        if not isinstance(node, Mapping):
            raise StudyError(f"{path}: {head!r} is not inside a mapping")
        if head not in node and rest:
            raise StudyError(f"{path}: no field {head!r}")
        out = dict(node)
        out[head] = _apply(node.get(head), rest, op, path)
        return out
    if not isinstance(node, list):
        raise StudyError(f"{path}: [{'*' if head is None else head}] is not inside a list")
    items = list(node)
    indices = range(len(items)) if head is None else [head]
    for i in indices:
        if not 0 <= i < len(items):
            raise StudyError(f"{path}: index {i} out of range (the list has {len(items)} entries)")
        items[i] = _apply(items[i], rest, op, path)
    return items


def _number(value: Any, path: str) -> float:
    from fleet_core.scenario_fields import read_number

    try:
        return read_number(value)
    except ValueError as exc:
        raise StudyError(f"{path}: {exc}") from None


def _scaled(value: Any, factor: float, path: str) -> Any:
    if isinstance(value, list):
        return [_scaled(v, factor, path) for v in value]
    return _number(value, path) * factor


def edit_document(document: Mapping[str, Any], path: str, value: Any, *, scale: bool = False) -> dict[str, Any]:
    """The scenario document with the field at ``path`` set to (or scaled by) ``value``.

    Paths into ``followers`` or ``graph`` of a document with a ``fleet:``
    section expand the fleet first (the edit then applies to what runs).
    """
    from fleet_core.scenario import expand_document

    tokens = parse_path(path)
    doc = dict(document)
    if tokens[0] in ("followers", "graph") and "fleet" in doc:
        doc = dict(expand_document(doc, "study base"))
    if scale:
        factor = _number(value, path)
        result = _apply(doc, tokens, lambda old: _scaled(old, factor, path), path)
    else:
        result = _apply(doc, tokens, lambda old: copy.deepcopy(value), path)
    assert isinstance(result, dict)
    return result


# --- the study file --------------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """One parameter of a study: its column name, the fields it sets, and how."""

    name: str
    paths: tuple[str, ...]
    scale: bool
    values: tuple[Any, ...] = ()
    distribution: str | None = None
    arguments: tuple[Any, ...] = ()
    labels: tuple[str, ...] = ()  # what the table shows for each value (default: the value)


@dataclass(frozen=True)
class Study:
    name: str
    base: Path
    base_document: Mapping[str, Any] = field(repr=False)
    fixed: tuple[tuple[str, Any], ...]
    grid: tuple[Axis, ...]
    random: tuple[Axis, ...]
    seed: int
    count: int
    window_start: float
    plots: tuple[Mapping[str, str], ...]
    #: the columns (parameters, figures) of its Markdown result table (fleet_analysis.tables); () for none
    table: tuple[str, ...] = ()
    #: which rows that table shows: ``all``, or ``front``: the Pareto front of its first front plot
    table_rows: str = "all"
    #: one robustness column per requirement of the base scenario (with ``set:``), :func:`requirement_columns`
    requirements: tuple[str, ...] = ()

    @property
    def parameters(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.grid + self.random)

    @property
    def figures(self) -> tuple[str, ...]:
        """Every figure of a row: :data:`FIGURES` and the requirements' robustness columns."""
        return FIGURES + self.requirements


@dataclass(frozen=True)
class Point:
    """One run of a study: its index, its parameter values and the edits they make."""

    index: int
    values: tuple[tuple[str, Any], ...]
    edits: tuple[tuple[str, Any, bool], ...]
    key: str  # identity for resuming: a hash of the base document and the edits


def _key(base: Mapping[str, Any], edits: Sequence[tuple[str, Any, bool]]) -> str:
    blob = json.dumps([base, [list(e) for e in edits]], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _axis(name: str, spec: Any, where: str, *, random: bool) -> Axis:
    if isinstance(spec, Mapping) and ("set" in spec or "scale" in spec):
        mode = "scale" if "scale" in spec else "set"
        paths = spec[mode]
        paths = [paths] if isinstance(paths, str) else paths
        if not isinstance(paths, list) or not paths or not all(isinstance(p, str) for p in paths):
            raise StudyError(f"{where}.{mode}: expected a field path or a list of them")
        for p in paths:
            parse_path(p)
        rest = {k: v for k, v in spec.items() if k != mode}
        return _values(name, tuple(paths), mode == "scale", rest, where, random=random)
    parse_path(name)
    if random:
        if not isinstance(spec, Mapping):
            raise StudyError(f"{where}: expected {{uniform|normal|choice: ...}}")
        return _values(name, (name,), False, spec, where, random=True)
    return _values(name, (name,), False, {"values": spec}, where, random=False)


def _values(name: str, paths: tuple[str, ...], scale: bool, spec: Mapping[str, Any], where: str,
            *, random: bool) -> Axis:
    if not random:
        values = spec.get("values")
        labels = spec.get("labels", [])
        if not set(spec) <= {"values", "labels"} or not isinstance(values, list) or not values:
            raise StudyError(f"{where}: expected a non-empty list of values")
        if labels and (not isinstance(labels, list) or len(labels) != len(values)):
            raise StudyError(f"{where}.labels: expected one label per value ({len(values)})")
        return Axis(name, paths, scale, tuple(values), labels=tuple(str(x) for x in labels))
    kinds = [k for k in spec if k in DISTRIBUTIONS]
    if len(kinds) != 1 or len(spec) != 1:
        raise StudyError(f"{where}: expected exactly one of {', '.join(DISTRIBUTIONS)}")
    args = spec[kinds[0]]
    if not isinstance(args, list) or (kinds[0] != "choice" and len(args) != 2) or not args:
        raise StudyError(f"{where}.{kinds[0]}: expected "
                         + ("a non-empty list" if kinds[0] == "choice" else "two numbers"))
    if kinds[0] != "choice":
        args = [_number(a, f"{where}.{kinds[0]}") for a in args]
    return Axis(name, paths, scale, (), kinds[0], tuple(args))


def _study(name: str, doc: Mapping[str, Any], root: Path, defaults: Mapping[str, Any]) -> Study:
    from fleet_core.scenario import load_scenario

    allowed = {"name", "base", "set", "grid", "random", "window_start", "plots", "description", "table",
               "table_rows"}
    unknown = set(doc) - allowed
    if unknown:
        raise StudyError(f"{name}: unknown keys {sorted(unknown)} (allowed: {', '.join(sorted(allowed))})")
    base_raw = doc.get("base", defaults.get("base"))
    if not isinstance(base_raw, str):
        raise StudyError(f"{name}.base: missing (the scenario file the study starts from)")
    base = (root / base_raw).resolve()
    load_scenario(base)  # a bad base is reported now, with its field paths (ScenarioError)
    base_document = read_yaml(base, "scenario")  # read as load_scenario just did
    fixed = doc.get("set", {})
    if not isinstance(fixed, Mapping):
        raise StudyError(f"{name}.set: expected a mapping path: value")
    for p in fixed:
        parse_path(str(p))
    reqs = requirement_columns(point_document(base_document, [(str(k), v, False) for k, v in fixed.items()]))
    figures = FIGURES + reqs
    grid_doc = doc.get("grid", {}) or {}
    if not isinstance(grid_doc, Mapping):
        raise StudyError(f"{name}.grid: expected a mapping path: [values]")
    grid = tuple(_axis(str(k), v, f"{name}.grid.{k}", random=False) for k, v in grid_doc.items())
    rnd = doc.get("random", {}) or {}
    if not isinstance(rnd, Mapping) or (rnd and set(rnd) != {"seed", "count", "params"}):
        raise StudyError(f"{name}.random: expected {{seed, count, params}}")
    seed = int(rnd.get("seed", 0))
    count = int(rnd.get("count", 0))
    params = rnd.get("params", {}) or {}
    if rnd and (count < 1 or not isinstance(params, Mapping) or not params):
        raise StudyError(f"{name}.random: count must be >= 1 and params a non-empty mapping")
    random = tuple(_axis(str(k), v, f"{name}.random.params.{k}", random=True) for k, v in params.items())
    window = float(doc.get("window_start", defaults.get("window_start", 50.0)))
    plots = doc.get("plots", []) or []
    if not isinstance(plots, list) or not all(isinstance(p, Mapping) and "x" in p and "y" in p for p in plots):
        raise StudyError(f"{name}.plots: expected a list of {{x: parameter, y: figure, by: parameter}}")
    names = [a.name for a in grid + random]
    for p in plots:
        extra = sorted(str(k) for k in p if k not in ("x", "y", "by", "log", "front"))
        if extra:
            raise StudyError(f"{name}.plots: unknown key {extra[0]!r} (allowed: x, y, by, log, front)")
        front = p.get("front", False)
        if not isinstance(front, bool):
            raise StudyError(f"{name}.plots: front: expected true or false, got {front!r}")
        if front and p["x"] not in figures:
            raise StudyError(f"{name}.plots: x {p['x']!r}: a front plot takes a figure on both axes "
                             f"({', '.join(figures)})")
        for key in ("by",) if front else ("x", "by"):
            if key in p and p[key] not in names:
                raise StudyError(f"{name}.plots: {key} {p[key]!r} is not a parameter ({', '.join(names)})")
        if p["y"] not in figures:
            raise StudyError(f"{name}.plots: y {p['y']!r} is not a figure ({', '.join(figures)})")
    table = doc.get("table", []) or []
    if not isinstance(table, list) or not all(isinstance(c, str) for c in table):
        raise StudyError(f"{name}.table: expected a list of columns (parameters and figures)")
    for c in table:
        if c not in names and c not in figures:
            raise StudyError(f"{name}.table: {c!r} is neither a parameter ({', '.join(names)}) nor a figure "
                             f"({', '.join(figures)})")
    table_rows = doc.get("table_rows", "all")
    if table_rows not in ("all", "front"):
        raise StudyError(f"{name}.table_rows: expected all or front, got {table_rows!r}")
    if table_rows == "front" and not any(p.get("front") for p in plots):
        raise StudyError(f"{name}.table_rows: front needs a plot with front: true (its x and y make the front)")
    return Study(str(doc.get("name", name)), base, base_document, tuple((str(k), v) for k, v in fixed.items()),
                 grid, random, seed, count, window, tuple(plots), tuple(table), table_rows, reqs)


def load_study(path: str | Path) -> tuple[dict[str, Any], list[Study]]:
    """The study file's document and its studies (one, or those under ``studies:``).

    Raises:
        StudyError: the file or a field is invalid (named).
        ScenarioError: the base scenario is invalid.
    """
    p = Path(path)
    try:
        doc = read_yaml(p, "study file")
    except YamlFileError as exc:
        raise StudyError(f"{p}: {exc}") from None
    if not isinstance(doc, Mapping):
        raise StudyError(f"{p}: expected a mapping")
    root = p.resolve().parent
    if "studies" in doc:
        subs = doc["studies"]
        if not isinstance(subs, Mapping) or not subs:
            raise StudyError(f"{p}: studies: expected a mapping name: study")
        defaults = {k: v for k, v in doc.items() if k in ("base", "window_start")}
        return dict(doc), [_study(str(n), s, root, defaults) for n, s in subs.items()]
    name = str(doc.get("name", p.stem))
    return dict(doc), [_study(name, doc, root, {})]


def points(study: Study) -> list[Point]:
    """Every point of the study: the grid product, each with every random draw.

    Random draws come from ``numpy.random.default_rng(seed)``, draw by draw and
    parameter by parameter in file order, so a seed fixes them all.
    """
    rng = np.random.default_rng(study.seed)
    draws: list[list[tuple[Axis, Any, Any]]] = []
    for _ in range(study.count if study.random else 0):
        row: list[tuple[Axis, Any, Any]] = []
        for ax in study.random:
            if ax.distribution == "uniform":
                value: Any = float(rng.uniform(ax.arguments[0], ax.arguments[1]))
            elif ax.distribution == "normal":
                value = float(rng.normal(ax.arguments[0], ax.arguments[1]))
            else:
                value = ax.arguments[int(rng.integers(len(ax.arguments)))]
            row.append((ax, value, value))
        draws.append(row)
    grid_rows = list(itertools.product(*[list(zip([ax] * len(ax.values), ax.values, ax.labels or ax.values))
                                         for ax in study.grid]))
    out: list[Point] = []
    for g in grid_rows:
        for d in (draws or [[]]):
            chosen = list(g) + list(d)
            edits = [(p, v, False) for p, v in study.fixed]
            edits += [(p, v, ax.scale) for ax, v, _ in chosen for p in ax.paths]
            out.append(Point(len(out), tuple((ax.name, label) for ax, _, label in chosen), tuple(edits),
                             _key(study.base_document, edits)))
    return out


def point_document(base_document: Mapping[str, Any], edits: Sequence[tuple[str, Any, bool]]) -> dict[str, Any]:
    """The scenario document of one point: the base with the point's edits applied in order."""
    doc: dict[str, Any] = dict(base_document)
    for path, value, scale in edits:
        doc = edit_document(doc, path, value, scale=scale)
    return doc


def check_points(study: Study, *, shown: int = 8) -> None:
    """Refuse a study any of whose points does not fit its base scenario, before one runs.

    Every point's document is built and validated as its run would (a field
    path the base lacks, a value out of range: named, with the point's
    parameters); a point that only fails when simulated (it diverges) is
    a result, not bad input, and is not looked for here.

    Raises:
        StudyError: naming up to ``shown`` bad points and how many there are.
    """
    from fleet_core.errors import ScenarioError
    from fleet_core.scenario import parse_scenario

    bad: list[str] = []
    for point in points(study):
        try:
            parse_scenario(point_document(study.base_document, point.edits), source="point")
        except (StudyError, ScenarioError) as exc:
            where = ", ".join(f"{name}={label}" for name, label in point.values) or "the fixed settings"
            bad.append(f"point {point.index} ({where}): {' '.join(str(exc).split())}")
    if bad:
        more = f"\n  ... and {len(bad) - shown} more" if len(bad) > shown else ""
        raise StudyError(f"{study.name}: {len(bad)} of its points do not fit the base scenario "
                         f"{study.base}:\n  " + "\n  ".join(bad[:shown]) + more)
