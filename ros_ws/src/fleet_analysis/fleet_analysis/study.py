"""Running a study: each point in-process, locally or on Dask, into a resumable tidy CSV, and its plots.

The study file and its points are :mod:`.study_file`. Each point is one
in-process run (:func:`fleet_core.simulator.simulate`) whose figures
(:func:`fleet_core.metrics.run_metrics`, aggregated over the followers)
become one row of a tidy CSV table. Points run in local processes
(:class:`concurrent.futures.ProcessPoolExecutor`) or on a Dask cluster
(``dask.distributed``), a batch of points per task, side by side where their
scenarios allow (:func:`run_points`); finished points are kept in the CSV and
skipped when the study is run again; a point that fails or diverges is a row
saying so.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .study_file import FIGURES, Point, Study, StudyError, point_document, points

if TYPE_CHECKING:
    from fleet_core.scenario import Scenario
    from fleet_core.simulator import SimulationResult

#: At most this many points per worker task (``run_study(batch=)``, ``study --batch``): they run side by
#: side as NumPy lanes (:func:`run_points`), faster the more there are, each keeping its metrics series
#: (about 11 MB a point for the full paper example) until the batch ends.
BATCH_POINTS = 25


# --- one point -------------------------------------------------------------------------


_DIVERGED_AT = re.compile(r"t = ([-+0-9.eE]+) s")


def run_point(base_document: Mapping[str, Any], edits: Sequence[tuple[str, Any, bool]],
              window_start: float) -> dict[str, Any]:
    """Run one point in-process and return its figures (never raises).

    The figures aggregate :func:`fleet_core.metrics.run_metrics` over the
    followers: mean and max of the per-follower RMS |p_i - p0| over t >=
    window_start, the max of max |p_i - p0|, mean and max of |final thetahat
    - theta|, the largest |tau| component, and the mean quantizer output
    changes per second per component of q(eta) and q(vbar), and the messages
    per second a follower sent under the point's communication policy.
    """
    from fleet_core.errors import DivergenceError
    from fleet_core.scenario import parse_scenario
    from fleet_core.simulator import simulate

    row: dict[str, Any] = {k: "" for k in FIGURES}
    t0 = time.perf_counter()
    try:
        scenario = parse_scenario(point_document(base_document, edits), source="study point")
        row["steps"] = scenario.steps
        result = simulate(scenario, record="metrics")
    except DivergenceError as exc:
        row.update(diverged=True, error=str(exc).splitlines()[0])
        m = _DIVERGED_AT.search(str(exc))
        row["diverged_at_s"] = float(m.group(1)) if m else ""
        row["wall_s"] = time.perf_counter() - t0
        return row
    except Exception as exc:  # noqa: BLE001 - a failed point is a row, not a crashed study
        row["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")
        row["wall_s"] = time.perf_counter() - t0
        if os.environ.get("FLEET_STUDY_TRACEBACK"):
            traceback.print_exc()
        return row
    row.update(_figures(scenario, result, window_start), wall_s=time.perf_counter() - t0)
    return row


def run_points(base_document: Mapping[str, Any], edits: Sequence[Sequence[tuple[str, Any, bool]]],
               window_start: float) -> list[dict[str, Any]]:
    """The rows of several points, each what :func:`run_point` gives for it (never raises).

    Points whose scenarios fit side by side
    (:func:`fleet_core.simulator.lanes_compatible`) and together have at
    least ``LANES_MIN_FOLLOWERS`` followers run as one
    :func:`fleet_core.simulator.simulate_many`: each result is bit for bit the
    point's own run, so is its row, but for ``wall_s``, the group's wall time
    shared out evenly. A group that raises (one diverging point stops them
    all) and every other point run one at a time, :func:`run_point`, so each
    gets its own row or error.
    """
    from fleet_core.scenario import parse_scenario
    from fleet_core.simulator import LANES_MIN_FOLLOWERS, lanes_compatible, simulate_many

    rows: list[dict[str, Any] | None] = [None] * len(edits)
    groups: list[list[tuple[int, Scenario]]] = []
    for j, point_edits in enumerate(edits):
        try:
            scenario = parse_scenario(point_document(base_document, point_edits), source="study point")
        except Exception:  # noqa: BLE001 - run_point below writes its error row
            continue
        # lanes_compatible compares with the first scenario only: one of a group fits them all
        group = next((g for g in groups if lanes_compatible([g[0][1], scenario])), None)
        if group is None:
            groups.append([(j, scenario)])
        else:
            group.append((j, scenario))
    for group in groups:
        if len(group) < 2 or sum(sc.N for _, sc in group) < LANES_MIN_FOLLOWERS:
            continue
        t0 = time.perf_counter()
        try:
            results = simulate_many([sc for _, sc in group], record="metrics")
        except Exception:  # noqa: BLE001 - its points run one at a time, each its own row or error
            continue
        figures = [_figures(sc, result, window_start) for (_, sc), result in zip(group, results)]
        del results
        share = (time.perf_counter() - t0) / len(group)
        for (j, _), fig in zip(group, figures):
            rows[j] = {**{k: "" for k in FIGURES}, **fig, "wall_s": share}
    return [row if row is not None else run_point(base_document, point_edits, window_start)
            for row, point_edits in zip(rows, edits)]


def _figures(scenario: Scenario, result: SimulationResult, window_start: float) -> dict[str, Any]:
    """The figures of a finished run (all of a row but ``wall_s`` and ``error``)."""
    from fleet_core.metrics import run_metrics

    ms = run_metrics(
        [f.name for f in scenario.followers], result.t, result["eta"], result["p0"], result["thetahat"],
        result["tau"], result["q_eta"], result["q_vbar"], scenario.control_period,
        theta=[f.theta for f in scenario.followers], window_start=window_start,
    )
    rms = [m.rms_tracking_error for m in ms]
    th_err = [abs(m.final_thetahat - (m.theta or 0.0)) for m in ms]
    return dict(
        steps=scenario.steps, rms_error_mean=float(np.mean(rms)), rms_error_max=max(rms),
        max_error=max(m.max_tracking_error for m in ms),
        thetahat_error_mean=float(np.mean(th_err)), thetahat_error_max=max(th_err),
        peak_tau=max(max(m.peak_abs_tau) for m in ms),
        q_eta_changes_per_s=float(np.mean([m.q_eta_changes_per_s for m in ms])),
        q_vbar_changes_per_s=float(np.mean([m.q_vbar_changes_per_s for m in ms])),
        **_message_figures(result.messages, len(result.t) * scenario.control_period),
        **_requirement_figures(scenario, result),
        diverged=False,
    )


def _requirement_figures(scenario: Scenario, result: SimulationResult) -> dict[str, float]:
    """Each requirement's robustness (the smallest over the followers it concerns), by its column."""
    from fleet_core.requirements import evaluate_series

    from .study_file import REQUIREMENT_COLUMN

    names = [f.name for f in scenario.followers]
    return {REQUIREMENT_COLUMN.format(r.name): r.robustness for r in evaluate_series(
        scenario.requirements, names, scenario.control_period, result.series, result.messages)}


def _message_figures(messages: Mapping[str, Any], span: float) -> dict[str, float]:
    """Messages per second per follower (mean over the followers) under the point's communication policy:
    of every kind, of q(eta) and q(vbar), of alpha and alpha_dot."""
    def rate(kinds: Sequence[str]) -> float:
        return float(np.mean(sum(messages[k] for k in kinds))) / span

    return dict(messages_per_s=rate(list(messages)), q_messages_per_s=rate(["q_eta", "q_vbar"]),
                alpha_messages_per_s=rate(["alpha", "alpha_dot"]))


# --- the table --------------------------------------------------------------------------


def columns(study: Study) -> list[str]:
    return ["point", "key", *study.parameters, *study.figures]


def cell_text(value: Any) -> str:
    """How a value is written into a table cell (and compared with one)."""
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return str(value)


def read_table(path: Path, study: Study) -> dict[str, dict[str, str]]:
    """Finished rows of a previous run, by point key (incomplete lines ignored)."""
    if not path.exists():
        return {}
    cols = columns(study)
    out: dict[str, dict[str, str]] = {}
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header != cols:
            raise StudyError(f"{path}: its columns are not this study's; move it away or pick another --out")
        for rec in reader:
            if len(rec) == len(cols):
                row = dict(zip(cols, rec))
                out[row["key"]] = row
    return out


def _write(path: Path, study: Study, rows: Iterable[Mapping[str, Any]]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(columns(study))
        for row in rows:
            w.writerow([cell_text(row.get(c, "")) for c in columns(study)])
    os.replace(tmp, path)


@dataclass
class StudyRun:
    """Outcome of :func:`run_study`: the table's path and rows (as strings, by column)."""

    study: Study
    table: Path
    rows: list[dict[str, str]]
    ran: int
    skipped: int


def run_study(study: Study, out_dir: Path, *, workers: int | None = None, scheduler: str | None = None,
              progress: Callable[[str], None] | None = None, retry_failed: bool = False,
              limit: int | None = None, batch: int | None = None) -> StudyRun:
    """Run the points not yet in ``out_dir/<name>.csv`` and write the whole table.

    ``scheduler`` is a Dask scheduler address (``tcp://host:8786``); without it
    the points run in ``workers`` local processes (default: the CPU count).
    The points to run are split into one batch per worker, of at most
    ``batch`` points (default :data:`BATCH_POINTS`; 1: one point per task), each batch a task
    (:func:`run_points`). Each finished point is appended to the table at
    once, so an interrupted study loses only the batches running; ``limit``
    stops after that many new points.
    """
    batch = BATCH_POINTS if batch is None else batch
    if batch < 1:
        raise StudyError(f"batch: {batch} points per task, expected at least 1")
    out_dir.mkdir(parents=True, exist_ok=True)
    table = out_dir / f"{study.name}.csv"
    done = read_table(table, study)
    if retry_failed:
        done = {k: r for k, r in done.items() if not r["error"] or r["diverged"] == "True"}
    pts = points(study)
    todo = [p for p in pts if p.key not in done]
    if limit is not None:
        todo = todo[:limit]
    say = progress or (lambda line: None)
    say(f"{study.name}: {len(pts)} points, {len(pts) - len(todo)} already done, {len(todo)} to run"
        + (f" on {scheduler}" if scheduler else f" in {workers or os.cpu_count()} local processes"))
    # the table as it stands, then one line appended per finished point
    _write(table, study, [done[p.key] for p in pts if p.key in done])
    t0 = time.perf_counter()
    finished = 0
    with open(table, "a", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        for point, figures in _execute(study, todo, workers, scheduler, batch):
            row: dict[str, Any] = {"point": point.index, "key": point.key, **dict(point.values), **figures}
            writer.writerow([cell_text(row.get(c, "")) for c in columns(study)])
            fh.flush()
            done[point.key] = {c: cell_text(row.get(c, "")) for c in columns(study)}
            finished += 1
            elapsed = time.perf_counter() - t0
            left = elapsed / finished * (len(todo) - finished)
            state = ("failed: " + str(figures["error"])[:60]) if figures["error"] and not figures["diverged"] \
                else ("diverged" if figures["diverged"] else f"rms {figures['rms_error_mean']:.4g}")
            say(f"  [{finished}/{len(todo)}] point {point.index} "
                + " ".join(f"{k}={cell_text(v)}" for k, v in point.values) + f": {state}   ~{left:.0f} s left")
    rows = [done[p.key] for p in pts if p.key in done]
    _write(table, study, rows)  # tidy: in point order
    return StudyRun(study, table, rows, finished, len(pts) - len(todo))


def _execute(study: Study, todo: Sequence[Point], workers: int | None, scheduler: str | None,
             batch: int) -> Iterable[tuple[Point, dict[str, Any]]]:
    if not todo:
        return

    def batches(tasks: int) -> list[Sequence[Point]]:
        size = max(1, min(batch, math.ceil(len(todo) / tasks)))
        return [todo[i:i + size] for i in range(0, len(todo), size)]

    if scheduler:
        from distributed import Client, as_completed

        with Client(scheduler) as client:  # type: ignore[no-untyped-call]
            base = client.scatter(dict(study.base_document), broadcast=True)
            tasks = sum(client.nthreads().values()) or 1
            futures = {client.submit(run_points, base, [p.edits for p in b], study.window_start, pure=False): b
                       for b in batches(tasks)}
            for fut in as_completed(futures):  # type: ignore[no-untyped-call]
                yield from zip(futures[fut], fut.result())
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed as local_completed

    tasks = workers or os.cpu_count() or 1
    with ProcessPoolExecutor(max_workers=tasks) as pool:
        futs = {pool.submit(run_points, dict(study.base_document), [p.edits for p in b], study.window_start): b
                for b in batches(tasks)}
        for fut in local_completed(futs):
            yield from zip(futs[fut], fut.result())


# --- plots ------------------------------------------------------------------------------------


def _as_float(text: str) -> float | None:
    try:
        from fleet_core.scenario_fields import read_number

        return read_number(json.loads(text) if text[:1] in "[{" else text)
    except (ValueError, TypeError):
        return None


def plot_study(run: StudyRun, out_dir: Path) -> list[Path]:
    """One PNG per ``plots:`` entry: a figure against a parameter, a line per ``by`` value."""
    if not run.study.plots:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    for spec in run.study.plots:
        x, y, by = spec["x"], spec["y"], spec.get("by")
        fig, ax = plt.subplots(figsize=(6, 4))
        if spec.get("front"):
            _front_plot(ax, run.rows, x, y, by)
        else:
            _line_plot(ax, run.rows, x, y, by)
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        if spec.get("log"):
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        if by or spec.get("front"):
            ax.legend(fontsize=8)
        ax.set_title(run.study.name)
        fig.tight_layout()
        name = f"{run.study.name}_{y}_vs_{re.sub(r'[^A-Za-z0-9_]+', '_', x)}.png"
        fig.savefig(out_dir / name, dpi=90)
        plt.close(fig)
        written.append(out_dir / name)
    return written


def pareto_front(points: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """The points no other point beats on both coordinates (smaller is better), by increasing x."""
    front: list[tuple[float, float]] = []
    for px, py in sorted(points):
        if not front or py < front[-1][1]:
            front.append((px, py))
    return front


def front_rows(run: StudyRun) -> list[dict[str, str]]:
    """The rows on the Pareto front of the study's first front plot (``front: true``), by increasing x."""
    spec = next(p for p in run.study.plots if p.get("front"))
    x, y = spec["x"], spec["y"]
    points: dict[tuple[float, float], dict[str, str]] = {}
    for row in run.rows:
        xv, yv = _as_float(row[x]), _as_float(row[y])
        if xv is not None and yv is not None and row.get("diverged") != "True":
            points.setdefault((xv, yv), row)
    return [points[p] for p in pareto_front(list(points))]


def _line_plot(ax: Any, rows: Sequence[Mapping[str, str]], x: str, y: str, by: str | None) -> None:
    groups: dict[str, list[tuple[float, float]]] = {}
    for row in rows:
        xv, yv = _as_float(row[x]), _as_float(row[y])
        if xv is not None and yv is not None:
            groups.setdefault(row[by] if by else "", []).append((xv, yv))
    for label, pts in groups.items():
        pts.sort()
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"{by} = {label}" if by else None)


def _front_plot(ax: Any, rows: Sequence[Mapping[str, str]], x: str, y: str, by: str | None) -> None:
    groups: dict[str, list[tuple[float, float]]] = {}
    for row in rows:
        xv, yv = _as_float(row[x]), _as_float(row[y])
        if xv is not None and yv is not None and row.get("diverged") != "True":
            groups.setdefault(row[by] if by else "points", []).append((xv, yv))
    for label, pts in groups.items():
        ax.plot([p[0] for p in pts], [p[1] for p in pts], "o", alpha=0.6, label=f"{by} = {label}" if by else label)
    front = pareto_front([p for pts in groups.values() for p in pts])
    ax.plot([p[0] for p in front], [p[1] for p in front], "k-", lw=1.5, label="Pareto front")


def printer(stream: Any = sys.stderr) -> Callable[[str], None]:
    def say(line: str) -> None:
        print(line, file=stream, flush=True)
    return say

