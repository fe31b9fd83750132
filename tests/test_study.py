"""Studies (fleet_analysis.study_file, study, claims, scripts/study.py): points, local pool vs Dask, resume, failures."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from fleet_analysis.claims import evaluate_claim, write_claims_table
from fleet_analysis.study import pareto_front, run_point, run_study
from fleet_analysis.study_file import FIGURES, StudyError, edit_document, load_study, parse_path, points, requirement_columns

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "scenarios" / "paper_example.yaml"

STUDY = {
    "name": "small",
    "base": str(PAPER),
    "set": {"duration": 0.3},
    "window_start": 0.0,
    "grid": {
        "quantizer.delta": [0.05, 0.1, 1.5],       # 1.5 is invalid: that point is an error row
        "gain_scale": {"scale": ["followers[*].gains.C1", "followers[*].gains.C2"], "values": [1, 2]},
    },
    "plots": [{"x": "quantizer.delta", "y": "rms_error_mean", "by": "gain_scale"}],
}


def write_study(tmp_path: Path, doc: dict, name: str = "small.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    return path


def table(path: Path, drop: tuple[str, ...] = ("wall_s",)) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(fh)]


def test_paths_and_edits():
    assert parse_path("followers[*].gains.C1") == ["followers", None, "gains", "C1"]
    assert parse_path("followers[0].initial.eta[2]") == ["followers", 0, "initial", "eta", 2]
    for bad in ("followers[x]", ".a", "a..b", "a[1"):
        with pytest.raises(StudyError, match="cannot read this field path"):
            parse_path(bad)
    doc = yaml.safe_load(PAPER.read_text())
    out = edit_document(doc, "followers[*].gains.C1", 2, scale=True)
    assert [f["gains"]["C1"] for f in out["followers"]] == [[20, 16, 18], [14, 14, 12], [14, 18, 22]]
    assert doc["followers"][0]["gains"]["C1"] == [10, 8, 9]  # the base is not touched
    out = edit_document(doc, "followers[1].initial.eta[2]", "pi/2")
    assert out["followers"][1]["initial"]["eta"] == [0.8, 1.5, "pi/2"]
    with pytest.raises(StudyError, match="index 5 out of range"):
        edit_document(doc, "followers[5].theta", 1.0)
    fleet = yaml.safe_load((REPO / "scenarios" / "fleet_10_tree.yaml").read_text())
    assert edit_document(fleet, "fleet.count", 4)["fleet"]["count"] == 4
    expanded = edit_document(fleet, "followers[*].theta", 0.5)  # applies to the expanded fleet
    assert "fleet" not in expanded and [f["theta"] for f in expanded["followers"]] == [0.5] * 10


def test_points_grid_and_seeded_draws(tmp_path):
    doc = dict(STUDY, random={"seed": 3, "count": 2, "params": {
        "followers[*].initial.eta[2]": {"uniform": [0, "pi"]},
        "controller.variant": {"choice": ["paper", "frame_consistent"]}}})
    _, (study,) = load_study(write_study(tmp_path, doc))
    pts = points(study)
    assert len(pts) == 3 * 2 * 2
    assert [p.key for p in pts] == [p.key for p in points(study)]
    assert len({p.key for p in pts}) == len(pts)
    assert dict(pts[0].values)["quantizer.delta"] == 0.05 and dict(pts[0].values)["gain_scale"] == 1
    draws = [dict(p.values)["followers[*].initial.eta[2]"] for p in pts[:2]]
    assert all(0 <= d <= 3.1416 for d in draws) and draws[0] != draws[1]
    doc["random"]["seed"] = 4
    _, (other,) = load_study(write_study(tmp_path, doc, "other.yaml"))
    assert [p.key for p in points(other)] != [p.key for p in pts]


def test_study_file_errors_named(tmp_path):
    with pytest.raises(StudyError, match="small.grid.quantizer.delta: expected a non-empty list"):
        load_study(write_study(tmp_path, dict(STUDY, grid={"quantizer.delta": []})))
    with pytest.raises(StudyError, match="unknown keys"):
        load_study(write_study(tmp_path, dict(STUDY, gird={})))
    with pytest.raises(StudyError, match="y 'rms' is not a figure"):
        load_study(write_study(tmp_path, dict(STUDY, plots=[{"x": "quantizer.delta", "y": "rms"}])))
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "study.py"),
                           str(write_study(tmp_path, dict(STUDY, base="nope.yaml")))],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "nope.yaml" in proc.stderr


def test_cli_refuses_points_that_do_not_fit_the_base_before_running_any(tmp_path):
    """A value out of range or a field path the base lacks: exit 2, every bad point named, nothing run."""
    cases = {
        "value": ({"quantizer.delta": [0.05, 1.5, 2.0]},
                  ["2 of its points do not fit the base scenario",
                   "point 1 (quantizer.delta=1.5): ", "quantizer.delta: must lie in (0, 1)", "point 2 (quantizer.delta=2.0)"]),
        "path": ({"quantizer.delat": [0.05]}, ["1 of its points do not fit", "point 0 (quantizer.delat=0.05)",
                                               "delat"]),
    }
    for name, (grid, needles) in cases.items():
        out = tmp_path / f"out_{name}"
        path = write_study(tmp_path, dict(STUDY, grid=grid, plots=[]), f"{name}.yaml")
        proc = subprocess.run([sys.executable, str(REPO / "scripts" / "study.py"), str(path), "--out", str(out),
                               "--workers", "1"], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert proc.stderr.startswith("error: small: ") and "Traceback" not in proc.stderr, proc.stderr
        for needle in needles:
            assert needle in proc.stderr, proc.stderr
        assert not out.exists(), "a refused study wrote its output"


def test_run_point_rows_and_divergence():
    doc = yaml.safe_load(PAPER.read_text())
    row = run_point(doc, [("duration", 0.2, False)], 0.0)
    # the figures, and a robustness column per requirement of the base (fleet_analysis.study_file)
    assert set(row) == set(FIGURES) | set(requirement_columns(doc)) and len(requirement_columns(doc)) == 4
    assert row["error"] == "" and row["diverged"] is False and row["steps"] == 20
    # turned by pi with the printed law, Section V's fleet leaves the floats within a second
    bad = run_point(doc, [("duration", 2.0, False), ("followers[*].initial.eta[2]", "pi", False)], 0.0)
    assert bad["diverged"] is True and 0 < bad["diverged_at_s"] < 2.0 and "vessel_" in bad["error"]
    broken = run_point(doc, [("quantizer.delta", 2.0, False)], 0.0)
    assert broken["diverged"] == "" and "quantizer.delta: must lie in (0, 1)" in broken["error"]


def test_local_pool_and_dask_give_the_same_table_and_resume(tmp_path):
    distributed = pytest.importorskip("distributed")
    _, (study,) = load_study(write_study(tmp_path, STUDY))
    # interrupted after two points, then resumed: the two are kept, not rerun
    part = run_study(study, tmp_path / "local", workers=2, limit=2)
    assert part.ran == 2 and len(table(part.table)) == 2
    first_two = table(part.table, drop=())
    with open(part.table, "a", encoding="utf-8") as fh:
        fh.write("9,deadbeef,0.1")  # a line cut off by a kill: ignored, its point is run again
    local = run_study(study, tmp_path / "local", workers=2)
    assert (local.ran, local.skipped) == (4, 2)
    rows = table(local.table, drop=())
    assert [r for r in rows if r["key"] in {x["key"] for x in first_two}] == first_two
    assert [r["point"] for r in rows] == [str(i) for i in range(6)]
    failed = [r for r in rows if r["error"]]
    assert len(failed) == 2 and all("quantizer.delta" in r["error"] for r in failed)
    assert all(r["quantizer.delta"] == "1.5" for r in failed)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  env={"PYTHONPATH": ":".join(sys.path)}) as cluster:
        dask = run_study(study, tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert dask.ran == 6
    assert table(dask.table) == table(local.table)


def test_cli_plots_and_rerun_skips(tmp_path):
    path = write_study(tmp_path, dict(STUDY, grid={"quantizer.delta": [0.05, 0.1]},
                                      plots=[{"x": "quantizer.delta", "y": "rms_error_mean"}]))
    cmd = [sys.executable, str(REPO / "scripts" / "study.py"), str(path), "--out", str(tmp_path / "out"),
           "--workers", "1"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    assert "[2/2]" in first.stderr and (tmp_path / "out" / "small_rms_error_mean_vs_quantizer_delta.png").exists()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "(0 run now, 2 kept)" in again.stdout


def test_claims_tests_and_the_claims_table_in_a_doc(tmp_path):
    from fleet_analysis.study import StudyRun

    _, (study,) = load_study(write_study(tmp_path, dict(STUDY, grid={"quantizer.delta": [0.05, 0.1]}, plots=[])))
    blank = {k: "" for k in FIGURES}
    rows = [dict(blank, point="0", key="a", **{"quantizer.delta": "0.05"}, rms_error_mean="0.02", diverged="False"),
            dict(blank, point="1", key="b", **{"quantizer.delta": "0.1"}, rms_error_mean="0.05", diverged="False")]
    run = StudyRun(study, tmp_path / "x.csv", rows, 0, 2)
    up = evaluate_claim({"claim": "c", "study": "small", "x": "quantizer.delta", "test": "increasing"}, {"small": run})
    down = evaluate_claim({"claim": "c", "study": "small", "x": "quantizer.delta", "test": "decreasing"}, {"small": run})
    assert up.holds and not down.holds and up.measured == "0.05 -> 0.02, 0.1 -> 0.05"
    cap = evaluate_claim({"claim": "c", "study": "small", "test": "at_most", "value": 0.03}, {"small": run})
    assert not cap.holds
    page = tmp_path / "results.md"
    page.write_text("a\n<!-- BEGIN GENERATED: claims -->\nold\n<!-- END GENERATED: claims -->\nb\n")
    write_claims_table(page, "| new |\n")
    assert page.read_text() == "a\n<!-- BEGIN GENERATED: claims -->\n| new |\n<!-- END GENERATED: claims -->\nb\n"


def test_points_side_by_side_give_the_rows_of_points_one_at_a_time(monkeypatch):
    """run_points: a group of lanes_compatible points as one simulate_many, row for row run_point's
    (wall_s aside); an invalid point is its own error row; a group with a diverging point falls back to
    one point at a time, so each point keeps its own row."""
    import fleet_core.simulator
    from fleet_analysis.study import run_points

    calls = []
    many = fleet_core.simulator.simulate_many
    monkeypatch.setattr(fleet_core.simulator, "simulate_many", lambda scs, **kw: calls.append(len(scs)) or many(scs, **kw))
    doc = yaml.safe_load(PAPER.read_text())
    good = [[("duration", 2.0, False), ("quantizer.delta", d, False), ("followers[*].gains.C1", g, True)]
            for d in (0.05, 0.1) for g in (0.5, 1, 1.5, 2, 2.5)]
    invalid = [("duration", 2.0, False), ("quantizer.delta", 1.5, False)]
    diverging = [("duration", 2.0, False), ("followers[*].initial.eta[2]", "pi", False)]

    def rows(points, run):
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in run(points)]

    alone = rows(good + [invalid, diverging], lambda pts: [run_point(doc, e, 0.0) for e in pts])
    assert alone[-2]["error"] and alone[-1]["diverged"] is True and not any(r["error"] for r in alone[:-2])
    assert rows(good + [invalid], lambda pts: run_points(doc, pts, 0.0)) == alone[:-1]
    assert calls == [10]
    assert rows(good + [invalid, diverging], lambda pts: run_points(doc, pts, 0.0)) == alone
    assert calls == [10, 11]  # the diverging group was tried, then run one point at a time
    assert all(row["wall_s"] > 0 for row in run_points(doc, good, 0.0))


def test_study_in_batches_writes_the_table_of_one_point_at_a_time_and_resumes(tmp_path):
    doc = dict(STUDY, set={"duration": 1.0}, plots=[],
               grid={"quantizer.delta": [0.05, 0.1, 1.5],
                     "followers[*].gains.C1": {"scale": ["followers[*].gains.C1"], "values": [1, 1.5, 2, 2.5, 3]},
                     "followers[0].initial.eta[2]": [0, 0.5]})
    _, (study,) = load_study(write_study(tmp_path, doc))
    one = run_study(study, tmp_path / "one", workers=2, batch=1)
    part = run_study(study, tmp_path / "batched", workers=2, limit=11)
    assert part.ran == 11
    rest = run_study(study, tmp_path / "batched", workers=2)
    assert (rest.ran, rest.skipped) == (19, 11)
    assert table(rest.table) == table(one.table)
    assert sum(1 for r in table(one.table) if r["error"]) == 10
    with pytest.raises(StudyError, match="batch: 0 points per task"):
        run_study(study, tmp_path / "zero", batch=0)


def test_pareto_front_by_hand():
    points = [(3.0, 1.0), (1.0, 5.0), (2.0, 2.0), (2.5, 3.0), (1.0, 4.0), (4.0, 1.0)]
    # (1, 4) beats (1, 5); (2.5, 3) is beaten by (2, 2); (4, 1) by (3, 1)
    assert pareto_front(points) == [(1.0, 4.0), (2.0, 2.0), (3.0, 1.0)]
    assert pareto_front([]) == []


def test_front_plot_and_table_errors_named(tmp_path):
    with pytest.raises(StudyError, match="a front plot takes a figure on both axes"):
        load_study(write_study(tmp_path, dict(STUDY, plots=[{"x": "quantizer.delta", "y": "rms_error_mean",
                                                              "front": True}])))
    with pytest.raises(StudyError, match="unknown key 'colour'"):
        load_study(write_study(tmp_path, dict(STUDY, plots=[{"x": "quantizer.delta", "y": "rms_error_mean",
                                                              "colour": "red"}])))
    with pytest.raises(StudyError, match="table_rows: front needs a plot with front: true"):
        load_study(write_study(tmp_path, dict(STUDY, table=["rms_error_mean"], table_rows="front")))
    with pytest.raises(StudyError, match="table_rows: expected all or front"):
        load_study(write_study(tmp_path, dict(STUDY, table=["rms_error_mean"], table_rows="some")))


def test_communication_sweep_plots_its_front_and_tables_the_front_rows(tmp_path):
    doc = dict(STUDY, set={"duration": 2.0, "communication": {"preset": "lean", "alpha": {}}},
               grid={"communication.alpha.min_interval": [0.02, 0.3, 1.0]},
               plots=[{"x": "messages_per_s", "y": "rms_error_mean", "front": True}],
               table=["communication.alpha.min_interval", "messages_per_s", "alpha_messages_per_s",
                      "rms_error_mean"], table_rows="front")
    page = tmp_path / "page.md"
    page.write_text("<!-- BEGIN GENERATED: table small -->\n<!-- END GENERATED: table small -->\n")
    done = subprocess.run([sys.executable, str(REPO / "scripts" / "study.py"), str(write_study(tmp_path, doc)),
                           "--out", str(tmp_path / "out"), "--workers", "1", "--doc", str(page)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "out" / "small_rms_error_mean_vs_messages_per_s.png").exists()
    rows = table(tmp_path / "out" / "small.csv")
    alpha = {r["communication.alpha.min_interval"]: float(r["alpha_messages_per_s"]) for r in rows}
    # the grid sets alpha's minimum gap only (alpha_dot keeps lean's 0.1 s): a longer gap, fewer alpha messages
    assert alpha["0.02"] >= alpha["0.3"] > alpha["1.0"]
    # over 2 s: alpha 1 s apart, at most 3 messages; alpha_dot 0.1 s apart, at most 21
    assert alpha["1.0"] * 2.0 <= 3 + 21
    assert all(float(r["messages_per_s"]) > float(r["alpha_messages_per_s"]) for r in rows)
    lines = [line for line in page.read_text().splitlines() if line.startswith("| ")]
    front = pareto_front([(float(r["messages_per_s"]), float(r["rms_error_mean"])) for r in rows])
    assert len(lines) == 1 + len(front) and 1 <= len(front) <= 3
