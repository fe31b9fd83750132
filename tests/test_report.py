"""scripts/report.py / fleet_analysis.report: report.md and the PNGs of Figs. 5-13 (issue 4, items 2, 6).

One bag is recorded per module by ``scripts/run.py``, on its own ROS_DOMAIN_ID
(ros_harness.claim_domain), as is the integration test of ``run.py`` writing the report itself.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from fleet_bag import BagWriter, QosSpec, open_bag
from ros_harness import PAPER_SCENARIO as SCENARIO
from ros_harness import REPO_ROOT as REPO
from ros_harness import claim_domain, record_paper_run

SCRIPTS = REPO / "scripts"
STEPS = 300
RUN_TIMEOUT_S = 300
CLI_TIMEOUT_S = 180
NAMES = ("vessel_1", "vessel_2", "vessel_3")
FIGURES = ["fig05_tracking_error.png", "fig06_tau.png",
           *(f"fig{7 + i:02d}_eta_{n}.png" for i, n in enumerate(NAMES)),
           *(f"fig{10 + i:02d}_vbar_{n}.png" for i, n in enumerate(NAMES)),
           "fig13_trajectories.png"]


def record_run(run_dir: Path, domain: int, steps: int, *extra: str) -> subprocess.CompletedProcess[str]:
    return record_paper_run(run_dir, domain, steps, *extra, timeout=RUN_TIMEOUT_S)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    d = tmp_path_factory.mktemp("report") / "run"
    record_run(d, claim_domain(f"{request.node.nodeid}::run_dir"), STEPS, "--no-report")
    return d


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    w, h = struct.unpack(">II", data[16:24])
    return w, h


def run_cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPTS / "report.py"), *map(str, args)], capture_output=True,
                          text=True, timeout=CLI_TIMEOUT_S, cwd=REPO)


def test_write_report_writes_figures_and_markdown(run_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from fleet_analysis.report import write_report  # what run calls after a run
    md = write_report(run_dir)
    assert md == run_dir / "report" / "report.md"
    assert str(md) in capsys.readouterr().out  # it says where the report is
    out = md.parent
    assert sorted(p.name for p in out.glob("*.png")) == sorted(FIGURES)
    for name in FIGURES:
        w, h = png_size(out / name)
        assert w >= 700 and h >= 600, (name, w, h)
        assert (out / name).stat().st_size > 20_000, name  # real plots, not empty canvases

    text = md.read_text(encoding="utf-8")
    doc = json.loads((out / "check.json").read_text(encoding="utf-8"))
    assert doc["passed"] and doc["steps"] == STEPS
    # invariant results
    for title in ("(a) every q message", "(b) recorded q", "(c) no step missing", "(d) controller outputs"):
        row = next(line for line in text.splitlines() if line.startswith(f"| {title}"))
        assert "| pass |" in row
    assert "**every invariant holds on the whole run" in text
    # metrics table: one row per follower with the check's numbers
    for tr, m in zip(doc["tracking"], doc["metrics"]):
        row = next(line for line in text.splitlines() if line.startswith(f"| {tr['name']} | {tr['rms_window']:.4g} |"))
        assert f"| {tr['theta']:g} |" in row
        assert f"{m['peak_abs_tau'][1]:.4g}" in row
    # quantization cost table: rows per follower and signal with the on-change rates
    for c in doc["quantization_cost"]:
        assert f"| {c['name']} | {c['signal']} | 100 | " in text
        assert f"| {c['on_change_per_s']:.4g} |" in text
    # every figure linked, by its file name, in figure order
    links = re.findall(r"\[Fig\. (\d+): [^\]]+\]\(([^)]+)\)", text)
    assert [int(n) for n, _ in links] == list(range(5, 14))
    assert [f for _, f in links] == FIGURES
    assert "checked steps 0..299" in text.lower()


def test_report_cli(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    proc = run_cli(run_dir / "bag", "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert str(out / "report.md") in proc.stdout and "9 figures" in proc.stdout
    assert (out / "report.md").is_file() and len(list(out.glob("fig*.png"))) == 9


def test_report_of_a_tampered_bag_says_fail(run_dir: Path, tmp_path: Path) -> None:
    bag = open_bag(run_dir / "bag")
    store = bag.typestore
    dst = tmp_path / "bag"
    seen: Counter[str] = Counter()
    with BagWriter(dst, metadata=dict(bag.metadata), attachments=dict(bag.attachments)) as w:
        for name, info in bag.topics.items():
            w.add_topic(name, info.msgtype, info.offered_qos or QosSpec(), msgdef=info.msgdef,
                        type_hash=info.type_hash)
        for topic, t, raw in bag.raw_messages():
            n = seen[topic]
            seen[topic] += 1
            if topic == "/vessel_1/tau" and n == 10:
                msg = store.deserialize_cdr(raw, "geometry_msgs/msg/WrenchStamped")
                msg.wrench.torque.z += 1.0
                raw = bytes(store.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped"))
            w.write(topic, t, raw)
    proc = run_cli(dst)
    assert proc.returncode == 1, proc.stderr
    assert "FAILED: control_law" in proc.stdout
    text = (tmp_path / "report" / "report.md").read_text(encoding="utf-8")
    assert "**FAILED: control_law" in text
    row = next(line for line in text.splitlines() if line.startswith("| (d) controller outputs"))
    assert "| FAIL |" in row and "step 10: vessel_1 tau" in row


def test_report_of_a_run_that_ended_early_says_partial(run_dir: Path, tmp_path: Path) -> None:
    """A closed bag holding 120 of the 300 steps planned (a run that stopped there): report exits 3 and its page
    says PARTIAL with the steps not checked, never that every invariant holds on the whole run."""
    bag = open_bag(run_dir / "bag")
    dst = tmp_path / "bag"
    report = {**json.loads(bag.metadata["recording_report"]), "complete_steps": 120}
    with BagWriter(dst, metadata={**bag.metadata, "recording_report": json.dumps(report)},
                   attachments=dict(bag.attachments)) as w:
        for name, info in bag.topics.items():
            w.add_topic(name, info.msgtype, info.offered_qos or QosSpec(), msgdef=info.msgdef,
                        type_hash=info.type_hash)
        for topic, t, raw in bag.raw_messages():
            sec, nsec = struct.unpack_from("<iI", raw, 4)  # the header stamp (a Clock's time)
            if sec * 1_000_000_000 + nsec <= 120 * 10_000_000:
                w.write(topic, t, raw)
    proc = run_cli(dst)
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "PARTIAL" in proc.stdout and "whole run" not in proc.stdout, proc.stdout
    text = (tmp_path / "report" / "report.md").read_text(encoding="utf-8")
    assert "**PARTIAL: every invariant holds on steps 0..119" in text and "NOT checked: steps 120..299" in text
    assert "every invariant holds on the whole run" not in text


def test_report_bad_input(tmp_path: Path) -> None:
    missing = tmp_path / "nothing_here"
    proc = run_cli(missing)
    assert proc.returncode == 2 and str(missing) in proc.stderr and "Traceback" not in proc.stderr
    junk = tmp_path / "junk" / "bag"
    junk.mkdir(parents=True)
    (junk / "bag_0.mcap").write_bytes(b"garbage" * 100)
    proc = run_cli(junk.parent)
    assert proc.returncode == 2 and "bag_0.mcap" in proc.stderr and "not an MCAP file" in proc.stderr
    # write_report (what run.py calls) does not raise: the report says why
    from fleet_analysis.report import write_report
    md = write_report(junk.parent)
    assert md == junk.parent / "report" / "report.md"
    assert "could not be checked" in md.read_text(encoding="utf-8")
    assert "not an MCAP file" in md.read_text(encoding="utf-8")


def test_run_py_writes_the_report_after_a_run(tmp_path: Path, ros_domain: int) -> None:
    d = tmp_path / "run"
    proc = record_run(d, ros_domain, 120)
    md = d / "report" / "report.md"
    assert f"report: {md}" in proc.stdout + proc.stderr
    assert md.is_file() and len(list(md.parent.glob("fig*.png"))) == 9
    assert "**every invariant holds on the whole run" in md.read_text(encoding="utf-8")
