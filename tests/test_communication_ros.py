"""Communication policies in the distributed modes (issue 14, parts 1 and 2).

* lockstep under ``--communication lean``: every series equals the in-process
  simulator under lean bit for bit (the controllers replay their senders'
  rules), but q (the bag holds what the quantizers computed, the simulator
  what the controllers held: the rule replayed over the bag's q gives it),
  and ``check`` verifies the policy (a flipped bit of a held input fails);
* free-running under lean: the fleet tracks, only events go out (far fewer
  messages than samples or ticks), ``check`` passes, and a bag with one
  event taken out (a q(vbar), an alpha) fails naming the missing message.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fleet_analysis.verdict import EXIT_PARTIAL
from fleet_core.communication import PRESETS, held_sequence
from fleet_core.scenario import load_scenario
from fleet_core.simulator import LEADER_SERIES, SCALAR_SERIES, VECTOR_SERIES, simulate
from ros_harness import EXIT_OK, PAPER_SCENARIO, assert_free_run_tracks, claim_domain, run_cli

pytest.importorskip("rclpy")
pytestmark = pytest.mark.timeout(600)

CHECK = Path(__file__).resolve().parents[1] / "scripts" / "check.py"


def same_bits(a: Any, b: Any) -> bool:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and bool((a.view(np.uint64) == b.view(np.uint64)).all())


def check_exit(run_or_bag: Path) -> tuple[int, dict[str, Any]]:
    proc = subprocess.run([sys.executable, str(CHECK), str(run_or_bag), "--json"], capture_output=True, text=True,
                          timeout=300)
    return proc.returncode, json.loads(proc.stdout) if proc.stdout.strip().startswith("{") else {}


def test_lockstep_lean_is_the_in_process_run_bit_for_bit_and_checks(tmp_path: Path, request: Any) -> None:
    from fleet_analysis.series import load_run

    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "run"
    result = run_cli(PAPER_SCENARIO, ["--communication", "lean", "--duration", "6", "--group", "vessel",
                                      "--domain", str(domain), "--run-dir", str(run_dir), "--no-report", "--quiet"],
                     domain=domain, timeout=300)
    assert result.returncode == EXIT_OK, result.describe()
    run = load_run(run_dir)
    scenario = load_scenario(PAPER_SCENARIO).with_communication("lean").with_duration(6)
    assert run.scenario.communication == PRESETS["lean"]
    reference = simulate(scenario, steps=run.steps)
    for name in VECTOR_SERIES + SCALAR_SERIES + LEADER_SERIES:
        if name in ("q_eta", "q_vbar"):
            continue
        assert same_bits(run.series[name], reference.series[name]), name
    # the bag's q is the quantizers' output; the simulator's what the controllers held: the rule replayed
    for kind in ("q_eta", "q_vbar"):
        rule = PRESETS["lean"].rule(kind)
        for i in range(scenario.N):
            held = held_sequence(rule, scenario.control_period, run.series[kind][:, i].tolist())
            assert same_bits(held, reference.series[kind][:, i]), (kind, i)
        assert not same_bits(run.series[kind], reference.series[kind])  # lean did hold values back
    # and lean is not paper: the states differ from the paper run's
    assert not same_bits(reference.series["eta"], simulate(scenario.with_communication("paper")).series["eta"])
    code, doc = check_exit(run_dir)
    assert code == 0, doc
    # the report: what lean sends of each kind and on each link (its rules replayed), far below every step
    kinds = {k["name"]: k for k in doc["traffic"]["kinds"]}
    assert set(kinds) == {"q_eta", "q_vbar", "alpha", "alpha_dot", "p0", "p0_dot"}
    assert all(k["messages_per_s"] < 0.2 * k["every_step_messages_per_s"] and k["saving"] > 5 for k in kinds.values())
    assert [link["name"] for link in doc["traffic"]["links"]] == ["leader -> vessel_1", "vessel_1 -> vessel_2",
                                                                  "leader -> vessel_3"]


def test_free_running_lean_sends_events_only_tracks_checks_and_a_missing_event_fails(
        tmp_path: Path, request: Any) -> None:
    from fleet_analysis.check import analyse_free_run

    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "free"
    duration = 8.0
    result = run_cli(PAPER_SCENARIO, ["--mode", "free", "--communication", "lean", "--duration", str(duration),
                                      "--group", "vessel", "--run-dir", str(run_dir), "--domain", str(domain),
                                      "--no-report", "--quiet"], domain=domain, timeout=300)
    assert result.returncode == EXIT_OK, result.describe()
    rep = analyse_free_run(run_dir)
    assert rep is not None
    assert [r.passed for r in rep.invariants[:3]] == [True, True, True], [r.reason for r in rep.invariants]
    assert rep.verdict.complete and rep.exit_code == EXIT_OK
    # at least half of the last 2 s's 200 plant samples: a plant starved of CPU misses ticks (126 of 200 in a
    # fresh-clone CI run at load average 20), one that stalls delivers none
    assert_free_run_tracks(rep, settle_s=4.0, min_samples=100, margin=1.5)
    # the own controllers read their q on board; the report counts what crossed to the neighbours
    assert all(f"/{ns}/q_vbar_local" in rep.run.streams for ns in rep.run.names)
    from fleet_analysis.free_report import to_dict_free

    links = {link["name"]: link for link in to_dict_free(rep)["traffic"]["links"]}
    assert links["vessel_1 -> vessel_2"]["saving"] > 10, links
    # events only: every kind far below one message per tick (ticks: 100 per second)
    run = rep.run
    for ns in run.names:
        ticks = len(run.controllers[ns].ticks)
        for leaf in ("q_eta", "q_vbar", "alpha", "alpha_dot"):
            sent = len(np.unique(run.streams[f"/{ns}/{leaf}"].stamps))
            assert 0 < sent < 0.25 * ticks, (ns, leaf, sent, ticks)
    for leaf in ("p0", "p0_dot"):
        sent = len(np.unique(run.streams[f"/leader/{leaf}"].stamps))
        assert 0 < sent < 0.1 * 100 * duration, (leaf, sent)

    # a tampered copy of the bag without one q(vbar) event, then without one alpha event: exit 1, named.
    # When the recorder reported samples lost (it does on a loaded machine), a missing message may be one of
    # them: check then stops at it and says so (PARTIAL, exit 3), it neither fails nor passes the run. That
    # second path is also taken on purpose, with a loss report written into a copy's metadata.
    from fleet_bag import BagWriter, QosSpec, open_bag

    bag = open_bag(run_dir / "bag")
    report = json.loads(bag.metadata.get("recording_report", "{}"))
    with_loss = {**bag.metadata, "recording_report": json.dumps(
        {**report, "lost": {**report.get("lost", {}), "/vessel_2/tau": 3}})}
    for topic, invariant in (("/vessel_1/q_vbar", "(b)"), ("/vessel_1/alpha", "(d)")):
        stamps = run.streams[topic].stamps
        counts = Counter(stamps.tolist())
        # a message in the middle of the run that is the only one with its stamp (not a start-up re-send)
        drop = next(int(s) for s in stamps[len(stamps) // 2:].tolist() if counts[s] == 1)
        read_lost = any(t in rep.run.read_topics for t in rep.run.lost)  # losses elsewhere explain nothing
        for lost, metadata in ((read_lost, bag.metadata), (True, with_loss)):
            out = tmp_path / f"tampered-{topic.rsplit('/', 1)[-1]}{'-lost' if metadata is with_loss else ''}"
            dropped = 0
            with BagWriter(out, metadata=metadata, attachments=bag.attachments) as w:
                for name, info in bag.topics.items():
                    w.add_topic(name, info.msgtype, info.offered_qos or QosSpec(), msgdef=info.msgdef,
                                type_hash=info.type_hash)
                for name, t, raw in bag.raw_messages():
                    if name == topic and not dropped and _stamp_ns(raw) == drop:
                        dropped += 1
                        continue
                    w.write(name, t, raw)
            assert dropped == 1
            code, doc = check_exit(out)
            if lost:
                assert code == EXIT_PARTIAL and not doc["complete"], doc
                assert doc["checked"] == f"t = 0..{drop / 1e9:.3f} s", (doc["checked"], drop)
                assert "incomplete recording: samples lost" in doc["unchecked"], doc["unchecked"]
                continue
            assert code == 1, doc
            failed = [r for r in doc["invariants"] if not r["passed"]] if isinstance(doc.get("invariants"), list) \
                else [r for r in doc["invariants"].values() if not r["passed"]]
            assert failed and any(invariant in r["name"] and topic in r["reason"] and "is not in the bag" in r["reason"]
                                  for r in failed), failed


def _stamp_ns(cdr: bytes) -> int:
    """header.stamp of a stamped message's CDR (4-byte encapsulation, then sec, nanosec)."""
    sec = int.from_bytes(cdr[4:8], "little", signed=True)
    nsec = int.from_bytes(cdr[8:12], "little")
    return sec * 1_000_000_000 + nsec
