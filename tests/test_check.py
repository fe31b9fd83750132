"""scripts/check.py / fleet_analysis.check: figures and invariants of a recorded run (issue 4, items 1, 6).

One bag is recorded per module by ``scripts/run.py`` (on its own ROS_DOMAIN_ID,
LOCALHOST discovery, bounded by a timeout); tampered copies are built from it
with fleet_bag.BagWriter, message by message, so each invariant is shown to
catch what it is about. Bad input must exit 2 with a message naming the file.
"""

from __future__ import annotations

import json
import math
import re
import struct
import subprocess
import sys
from collections import Counter
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fleet_bag import BagWriter, QosSpec, open_bag
from fleet_analysis import check as chk
from fleet_analysis.verdict import EXIT_PARTIAL
from fleet_core.metrics import run_metrics, tracking_error
from fleet_core.quantizers import StateQuantizer
from fleet_core.scenario import load_scenario
from ros_harness import PAPER_SCENARIO as SCENARIO
from ros_harness import REPO_ROOT as REPO
from ros_harness import claim_domain, record_paper_run

SCRIPTS = REPO / "scripts"
STEPS = 300
RUN_TIMEOUT_S = 300
CLI_TIMEOUT_S = 120
NAMES = ("vessel_1", "vessel_2", "vessel_3")


def record_run(run_dir: Path, domain: int, steps: int = STEPS, *, extra: Iterable[str] = ("--no-report",)) -> Path:
    """Record the paper example with scripts/run.py into ``run_dir`` (bounded by RUN_TIMEOUT_S)."""
    record_paper_run(run_dir, domain, steps, *extra, timeout=RUN_TIMEOUT_S)
    assert (run_dir / "bag" / "metadata.yaml").is_file()
    return run_dir


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    return record_run(tmp_path_factory.mktemp("check") / "run", claim_domain(f"{request.node.nodeid}::run_dir"))


# ---------------------------------------------------------------- helpers

Edit = Callable[[str, int, bytes], list[bytes]]


def rewrite_bag(src: Path, dst: Path, edit: Edit | None = None, *, drop_topics: Iterable[str] = (),
                metadata: dict[str, str] | None = None, attachments: dict[str, bytes] | None = None) -> Path:
    """Copy the bag at ``src`` to a new bag ``dst`` message by message.

    ``edit(topic, index_on_topic, cdr)`` returns the messages to write instead
    (``[]`` drops it, two entries duplicate it); ``metadata`` and ``attachments`` entries replace the copy's.
    """
    bag = open_bag(src)
    drop = set(drop_topics)
    with BagWriter(dst, metadata={**bag.metadata, **(metadata or {})},
                   attachments={**bag.attachments, **(attachments or {})}) as w:
        for name, info in bag.topics.items():
            if name not in drop:
                w.add_topic(name, info.msgtype, info.offered_qos or QosSpec(), msgdef=info.msgdef,
                            type_hash=info.type_hash)
        seen: Counter[str] = Counter()
        for topic, t, raw in bag.raw_messages():
            if topic in drop:
                continue
            n = seen[topic]
            seen[topic] += 1
            for data in (edit(topic, n, raw) if edit else [raw]):
                w.write(topic, t, data)
    return dst


def set_field(bag_path: Path, topic: str, index: int, path: str, value: float | Callable[[float], float]) -> Edit:
    """An edit that sets ``path`` (e.g. ``wrench.force.y``) of message ``index`` on ``topic``."""
    bag = open_bag(bag_path)
    store = bag.typestore
    msgtype = bag.topics[topic].msgtype

    def edit(t: str, n: int, raw: bytes) -> list[bytes]:
        if t != topic or n != index:
            return [raw]
        msg = store.deserialize_cdr(raw, msgtype)
        *parents, leaf = path.split(".")
        obj: Any = msg
        for p in parents:
            obj = getattr(obj, p)
        leaf, _, element = leaf.partition("[")
        if element:  # an element of a sequence field, e.g. position[0]
            seq = np.array(getattr(obj, leaf))  # a writable copy (rosbags gives read-only views)
            i = int(element[:-1])
            seq[i] = value(seq[i]) if callable(value) else value
            setattr(obj, leaf, seq)
        else:
            old = getattr(obj, leaf)
            setattr(obj, leaf, value(old) if callable(value) else value)
        return [bytes(store.serialize_cdr(msg, msgtype))]

    return edit


def run_cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(SCRIPTS / "check.py"), *map(str, args)], capture_output=True,
                          text=True, timeout=CLI_TIMEOUT_S, cwd=REPO)


def check_json(path: Path, *args: str) -> tuple[int, dict[str, Any]]:
    proc = run_cli(path, "--json", *args)
    assert proc.returncode in (0, 1, 2, 3), proc.stderr
    return proc.returncode, json.loads(proc.stdout)


def verdicts(doc: dict[str, Any]) -> dict[str, bool]:
    """The invariants' verdicts (the scenario's requirements, named ``requirement <name>``, left out)."""
    return {name: res["passed"] for name, res in doc["invariants"].items() if not name.startswith("requirement ")}


# ---------------------------------------------------------------- a good bag

def test_good_bag_passes_with_real_figures(run_dir: Path) -> None:
    code, doc = check_json(run_dir)
    assert code == 0
    assert verdicts(doc) == {"output_set": True, "quantizer_replay": True, "step_sequence": True, "control_law": True}
    assert doc["steps"] == STEPS and doc["expected_steps"] == STEPS and not doc["truncated"]
    assert doc["followers"] == list(NAMES)
    assert doc["invariants"]["quantizer_replay"]["details"]["samples"] == STEPS * 3 * 6
    assert doc["invariants"]["quantizer_replay"]["details"]["mismatches"] == 0
    assert all(v == 0 for v in doc["invariants"]["control_law"]["details"]["mismatches"].values())

    # messages and bytes per topic: counts equal steps (plant state topics steps + 1), bytes = the CDR sizes
    bag = open_bag(run_dir / "bag")
    sizes: Counter[str] = Counter()
    for topic, _, raw in bag.raw_messages():
        sizes[topic] += len(raw)
    topics = doc["topics"]
    assert set(topics) == set(bag.topics)
    for ns in NAMES:
        for leaf in ("alpha", "alpha_dot", "tau", "e1", "e2", "thetahat"):
            assert topics[f"/{ns}/{leaf}"]["messages"] == STEPS
        for leaf in ("eta", "vbar", "v", "q_eta", "q_vbar"):  # the samples t_0 .. t_K
            assert topics[f"/{ns}/{leaf}"]["messages"] == STEPS + 1
    assert topics["/leader/p0"]["messages"] == STEPS and topics["/lockstep/tick"]["messages"] == STEPS
    for name, info in topics.items():
        assert info["bytes"] == sizes[name], name
    # a Vector3Stamped with frame "world": 4 (encapsulation) + 8 (stamp) + 4 + 6 ("world\0") + 2 pad + 24
    assert topics["/vessel_1/q_eta"]["bytes_per_message"] == 52
    assert topics["/vessel_1/q_eta"]["messages_per_s"] == pytest.approx((STEPS + 1) / (STEPS * 0.01))

    # the figures equal an independent computation from the in-process simulator's series
    from fleet_core.simulator import simulate

    sim = simulate(load_scenario(SCENARIO), steps=STEPS)
    s = sim.series
    ref = run_metrics(NAMES, sim.t, s["eta"], s["p0"], s["thetahat"], s["tau"], s["q_eta"], s["q_vbar"], 0.01,
                      theta=[-2.0, 0.5, -1.0], window_start=1.0)
    code, doc1 = check_json(run_dir, "--window-start", "1")
    assert code == 0
    err = tracking_error(s["eta"], s["p0"])
    for i, (m, tr) in enumerate(zip(doc1["metrics"], doc1["tracking"])):
        assert m["rms_tracking_error"] == ref[i].rms_tracking_error
        assert tr["rms_window"] == pytest.approx(float(np.sqrt(np.mean(err[100:, i] ** 2))), rel=1e-12)
        assert tr["initial"] == float(err[0, i]) and tr["final"] == float(err[-1, i])
        assert m["peak_abs_tau"] == [float(x) for x in np.abs(s["tau"][:, i, :]).max(axis=0)]
        assert m["q_eta_changes"] == [int(x) for x in np.count_nonzero(np.diff(s["q_eta"][:, i, :], axis=0), axis=0)]
        assert tr["theta"] == [-2.0, 0.5, -1.0][i]
        assert tr["thetahat_error_final"] == float(s["thetahat"][-1, i] - tr["theta"])
    # the paper's initial errors: |eta_i(0) - p0(0)|
    p00 = np.array([np.sin(0.25 * np.pi), np.cos(np.pi / 6), 0.5 * np.sin(0.125 * np.pi)])
    for tr, eta0 in zip(doc1["tracking"], ([0.8, 1, 0.4], [0.8, 1.5, 0], [0.9, 1.3, 0.1])):
        assert tr["initial"] == pytest.approx(float(np.linalg.norm(np.array(eta0) - p00)), rel=1e-12)

    # quantization cost: transmissions if q were published only on change, vs one raw message per step
    cost = {(c["name"], c["signal"]): c for c in doc["quantization_cost"]}
    for i, ns in enumerate(NAMES):
        for sig in ("eta", "vbar"):
            q = s[f"q_{sig}"][:, i, :]
            n_change = 1 + int(np.count_nonzero(np.any(q[1:] != q[:-1], axis=1)))
            c = cost[(ns, sig)]
            assert c["on_change_messages"] == n_change
            assert c["raw_messages"] == STEPS
            assert c["on_change_bytes"] == n_change * (52 if sig == "eta" else 76)
            assert c["raw_bytes"] == STEPS * (52 if sig == "eta" else 76)
            assert c["on_change_per_s"] == pytest.approx(n_change / (STEPS * 0.01))
            assert 0 < n_change < STEPS
    # the hysteresis quantizer changes q(eta) far less often than every step
    assert all(cost[(ns, "eta")]["fraction"] < 0.5 for ns in NAMES)


def same_bits(a: Any, b: Any) -> bool:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and bool(np.array_equal(a.view(np.uint64), b.view(np.uint64)))


def test_check_series_equal_the_simulator_rosbags_and_a_fresh_quantizer(run_dir: Path) -> None:
    from rosbags.rosbag2 import Reader

    from fleet_core.simulator import simulate

    run = chk.load_recorded(run_dir)
    # (a) independent sources: the in-process simulator, bit for bit ...
    ref = simulate(run.scenario, steps=STEPS)
    for name, arr in ref.series.items():
        assert same_bits(run.series[name], arr), name
    # ... and rosbags' own reader and deserializer for one topic of each message type
    store = open_bag(run_dir / "bag").typestore
    want = {"/vessel_2/tau": ("tau", ("force", "force", "torque"), "wrench"),
            "/vessel_2/alpha": ("alpha", ("linear", "linear", "angular"), "twist"),
            "/vessel_2/e1": ("e1", None, "vector"), "/vessel_2/alpha_dot": ("alpha_dot", ("linear", "linear", "angular"), "accel")}
    with Reader(run_dir / "bag") as reader:
        conns = [c for c in reader.connections if c.topic in want]
        rows: dict[str, list[list[float]]] = {t: [] for t in want}
        for conn, _, raw in reader.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            series, parts, top = want[conn.topic]
            obj = getattr(msg, top)
            if parts is None:
                rows[conn.topic].append([obj.x, obj.y, obj.z])
            else:
                rows[conn.topic].append([getattr(obj, parts[0]).x, getattr(obj, parts[1]).y, getattr(obj, parts[2]).z])
    for topic, (series, _, _) in want.items():
        assert same_bits(np.array(rows[topic][:STEPS]), run[series][:, 1, :]), topic
    # (b) from first principles on one follower: a fresh StateQuantizer over the recorded eta, vbar
    sc = run.scenario
    sq = StateQuantizer(sc.followers[1].quantizer)
    q = [sq(tuple(e), tuple(v)) for e, v in zip(run["eta"][:, 1, :].tolist(), run["vbar"][:, 1, :].tolist())]
    assert same_bits(np.array([a for a, _ in q]), run["q_eta"][:, 1, :])
    assert same_bits(np.array([b for _, b in q]), run["q_vbar"][:, 1, :])
    # thetahat_(k+1) = thetahat_k + T thetahat_dot_k, thetahat_0 from the scenario
    th, thd = run["thetahat"], run["thetahat_dot"]
    assert same_bits(th[1:], th[:-1] + 0.01 * thd[:-1])
    assert th[0].tolist() == [-1.9, 0.6, -0.8]


def test_text_output_and_no_rclpy(run_dir: Path) -> None:
    proc = run_cli(run_dir)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert out.count("PASS  (") == 4 and "FAIL" not in out  # the invariants (a)-(d); then the requirements
    assert "checked steps 0..299" in out and "300 of 300 planned steps" in out
    assert "result: every invariant holds" in out
    for ns in NAMES:
        assert f"/{ns}/tau" in out
    probe = subprocess.run(
        [sys.executable, "-c", "import sys; run, scripts = sys.argv[1:3]; sys.argv = ['check', run]; sys.path[:0] = scripts.split(\":\");"
         "from fleet_analysis.cli import main; rc = main();"
         "assert 'rclpy' not in sys.modules, 'rclpy imported'; raise SystemExit(rc)", str(run_dir), ":".join(str(d) for d in sorted((REPO / "ros_ws" / "src").glob("*")))],
        capture_output=True, text=True, timeout=CLI_TIMEOUT_S, cwd=REPO)
    assert probe.returncode == 0, probe.stderr


def test_bag_dir_and_mcap_file_inputs(run_dir: Path) -> None:
    for path in (run_dir / "bag", run_dir / "bag" / "bag_0.mcap"):
        code, doc = check_json(path)
        assert code == 0 and doc["steps"] == STEPS, path


def test_matching_scenario_file_passes(run_dir: Path) -> None:
    code, doc = check_json(run_dir, "--scenario", str(SCENARIO))
    assert code == 0 and doc["passed"]


# ---------------------------------------------------------------- tampered bags

def test_tampered_tau_fails_control_law_only(run_dir: Path, tmp_path: Path) -> None:
    bag = run_dir / "bag"
    out = rewrite_bag(bag, tmp_path / "bag", set_field(bag, "/vessel_2/tau", 123, "wrench.force.y",
                                                       lambda x: x + 1e-9))
    code, doc = check_json(out)
    assert code == 1
    assert verdicts(doc) == {"output_set": True, "quantizer_replay": True, "step_sequence": True,
                             "control_law": False}
    res = doc["invariants"]["control_law"]
    assert res["details"]["mismatches"]["tau"] == 1
    assert sum(res["details"]["mismatches"].values()) == 1
    assert "step 123" in res["reason"] and "vessel_2" in res["reason"]
    assert any("step 123: vessel_2 tau" in v for v in res["violations"])
    proc = run_cli(out)
    assert proc.returncode == 1 and "FAIL  (d)" in proc.stdout and "result: FAILED: control_law" in proc.stdout


def test_tampered_q_with_another_level_fails_replay_and_law(run_dir: Path, tmp_path: Path) -> None:
    bag = run_dir / "bag"
    run = chk.load_recorded(run_dir)
    q = run["q_eta"][:, 0, 0]
    k = int(np.flatnonzero(q != q[0])[0]) + 5  # a step whose value differs from the first one's
    other = float(q[0]) if q[k] != q[0] else float(q[np.flatnonzero(q != q[k])[0]])
    out = rewrite_bag(bag, tmp_path / "bag", set_field(bag, "/vessel_1/q_eta", k, "vector.x", other))
    code, doc = check_json(out)
    assert code == 1
    v = verdicts(doc)
    assert v["output_set"] and v["step_sequence"]          # still a quantizer output, no step lost
    assert not v["quantizer_replay"] and not v["control_law"]
    rep = doc["invariants"]["quantizer_replay"]
    assert f"step {k}" in rep["reason"] and "vessel_1 q_eta" in rep["reason"]
    # the controllers of vessel_1 and of its out-neighbour vessel_2 both saw the forged value
    law = doc["invariants"]["control_law"]
    assert law["details"]["mismatches"]["e1"] >= 2 and f"step {k}" in law["reason"]


def test_q_outside_the_output_set_fails_output_set(run_dir: Path, tmp_path: Path) -> None:
    bag = run_dir / "bag"
    out = rewrite_bag(bag, tmp_path / "bag", set_field(bag, "/vessel_3/q_vbar", 200, "twist.angular.z", 0.0123456))
    code, doc = check_json(out)
    assert code == 1
    res = doc["invariants"]["output_set"]
    assert not res["passed"] and res["details"]["violating_samples"] == 1
    assert "vessel_3 q_vbar vbar.r = 0.0123456 (first at step 200" in res["violations"][0]


def test_tampered_raw_eta_fails_quantizer_replay_only(run_dir: Path, tmp_path: Path) -> None:
    bag = run_dir / "bag"
    out = rewrite_bag(bag, tmp_path / "bag", set_field(bag, "/vessel_1/eta", 150, "vector.y", lambda y: y + 0.5))
    code, doc = check_json(out)
    assert code == 1
    assert verdicts(doc) == {"output_set": True, "quantizer_replay": False, "step_sequence": True,
                             "control_law": True}
    assert "first at step 150 (vessel_1 q_eta)" in doc["invariants"]["quantizer_replay"]["reason"]


def test_tampered_thetahat_fails_the_euler_update(run_dir: Path, tmp_path: Path) -> None:
    bag = run_dir / "bag"
    out = rewrite_bag(bag, tmp_path / "bag", set_field(bag, "/vessel_3/thetahat", 77, "position[0]", lambda x: x + 1e-6))
    code, doc = check_json(out)
    assert code == 1
    res = doc["invariants"]["control_law"]
    assert not res["passed"]
    mism = res["details"]["mismatches"]
    assert mism["thetahat_update"] == 2          # thetahat_77 != thetahat_76 + T .. and thetahat_78 != thetahat_77 + T ..
    assert mism["tau"] >= 1                       # tau_77 was computed with the true thetahat_77
    assert "first at step 77 (vessel_3" in res["reason"]


def test_dropped_message_fails_step_sequence(run_dir: Path, tmp_path: Path) -> None:
    out = rewrite_bag(run_dir / "bag", tmp_path / "bag",
                      lambda t, n, raw: [] if (t == "/vessel_2/e2" and n == 100) else [raw])
    code, doc = check_json(out)
    assert code == 1
    res = doc["invariants"]["step_sequence"]
    assert not res["passed"]
    assert any("/vessel_2/e2: message 100 is step 101, expected step 100 (missing step(s) 100)" in v
               for v in res["violations"])
    assert any("recorder reported 300 complete steps" in v for v in res["violations"])
    assert len(res["violations"]) == 2  # only the broken topic, and the recorder's count
    assert doc["steps"] == 100  # the rest is checked up to the gap
    assert "breaks off at step 100" in doc["ends"]
    assert all(doc["invariants"][n]["passed"] for n in ("output_set", "quantizer_replay", "control_law"))


def test_duplicated_message_fails_step_sequence(run_dir: Path, tmp_path: Path) -> None:
    out = rewrite_bag(run_dir / "bag", tmp_path / "bag",
                      lambda t, n, raw: [raw, raw] if (t == "/vessel_1/vbar" and n == 42) else [raw])
    code, doc = check_json(out)
    assert code == 1
    res = doc["invariants"]["step_sequence"]
    assert any("/vessel_1/vbar: message 43 is step 42 after step 42 (duplicated step(s) 42)" in v
               for v in res["violations"])


def test_the_completeness_rule_by_hand() -> None:
    """TopicSteps.shortfall, the one rule check (c) and the run's bag verification share."""
    from fleet_analysis.step_sequence import TopicSteps

    def steps(*k: int, plant: bool = False, per_step: int = 1) -> TopicSteps:
        return TopicSteps("/v/x", np.array(k, dtype=np.int64), 0, per_step=per_step, plant=plant)

    assert steps(0, 1, 2).shortfall(3, exact=True) == ""
    assert steps(0, 1, 2, 3).shortfall(3, exact=False) == ""      # the beginnings of step 3 may follow
    assert steps(0, 1, 2, 3).shortfall(3, exact=True) == "/v/x: 4 messages, expected 3 for steps 0..2"
    assert steps(0, 2).shortfall(3, exact=False) == (
        "/v/x: 2 messages, expected 3 for steps 0..2 (message 1 is step 2, expected step 1 (missing step(s) 1))")
    assert steps(0, 1, 1, 2).shortfall(3, exact=False).endswith("(duplicated step(s) 1))")
    assert steps(0, 1, 2, plant=True).shortfall(2, exact=True) == ""   # states t_0..t_2 close steps 0 and 1
    assert steps(0, 1, plant=True).shortfall(2, exact=True) == "/v/x: 2 messages, expected 3 for steps 0..1"
    assert steps(0, 0, 1, 1, per_step=2).shortfall(2, exact=True) == ""  # two sweep iterates per step
    off = TopicSteps("/v/x", np.array([0, 1], dtype=np.int64), 1)
    assert off.shortfall(2, exact=True) == "/v/x: 1 message(s) stamped off the step grid"


def test_a_part_its_process_could_not_close_is_named_and_the_run_checked_whole(run_dir: Path, tmp_path: Path) -> None:
    """Recorded by parts (run.py --recording parts), a killed process leaves its part unclosed; a part records
    every message before publishing it, so the bag still holds all the process sent: check names the part in a
    note and verifies the whole run. A message missing all the same is a failure of (c), not a gap."""
    period = load_scenario(SCENARIO).period_ns
    report = {"recording": "parts", "lost": {}, "parts": {
        "vessel_2.controller": {"messages": 1500, "truncated": True, "end_ns": 120 * period},
        "vessel_2.controller.1": {"messages": 1500, "truncated": False, "end_ns": 299 * period}}}
    meta = {"recording": "parts", "recording_report": json.dumps(report)}
    code, doc = check_json(rewrite_bag(run_dir / "bag", tmp_path / "whole", metadata=meta))
    assert code == 0, doc["verdict"]
    assert doc["complete"] and doc["steps"] == 300, doc["ends"]
    assert any("vessel_2.controller was not closed" in n and "holds every message" in n for n in doc["notes"]), doc
    holed = rewrite_bag(run_dir / "bag", tmp_path / "holed", metadata=meta,
                        edit=lambda t, n, raw: [] if (t == "/vessel_2/tau" and n == 121) else [raw])
    code, doc = check_json(holed)
    assert code == 1 and not doc["invariants"]["step_sequence"]["passed"], doc["verdict"]


def without_derived(run_dir: Path, dst: Path, edit: Edit | None = None) -> Path:
    """The run's bag as a run with ``publish_derived: false`` records it: no e1, e2, thetahat, v topics, and the
    recorded scenario says so."""
    bag = open_bag(run_dir / "bag")
    doc = yaml.safe_load(bag.attachments["scenario.yaml"].decode())
    doc["publish_derived"] = False
    return rewrite_bag(run_dir / "bag", dst, edit, attachments={"scenario.yaml": yaml.safe_dump(doc).encode()},
                       drop_topics=[f"/{ns}/{leaf}" for ns in NAMES for leaf in ("e1", "e2", "thetahat", "v")])


def test_a_run_without_the_derived_topics_is_checked_whole_and_derives_them_bit_for_bit(
        run_dir: Path, tmp_path: Path) -> None:
    """publish_derived false: check derives e1, e2 and the thetahat chain from the recorded inputs, the very bits
    the controllers computed (the in-process simulator's), and v from eta and vbar; (d) still covers every step's
    tau, alpha and alpha_dot, so a forged tau fails it."""
    from fleet_core.simulator import simulate

    out = without_derived(run_dir, tmp_path / "bag")
    code, doc = check_json(out)
    assert code == 0 and doc["complete"] and doc["steps"] == STEPS, doc["verdict"]
    law = doc["invariants"]["control_law"]
    assert "e1, e2, thetahat were not published" in law["reason"]
    assert set(law["details"]["mismatches"]) == {"alpha", "alpha_dot", "tau"}
    run = chk.load_recorded(out)
    ref = simulate(run.scenario, steps=STEPS)
    for name in ("e1", "e2", "thetahat", "thetahat_dot", "tau", "alpha"):
        assert same_bits(run[name], ref[name]), name
    assert np.abs(run["v"] - ref["v"]).max() < 1e-14
    forged = without_derived(run_dir, tmp_path / "forged",
                             set_field(run_dir / "bag", "/vessel_2/tau", 123, "wrench.force.y", lambda x: x + 1e-9))
    code, doc = check_json(forged)
    assert code == 1 and doc["invariants"]["control_law"]["details"]["mismatches"]["tau"] == 1, doc["verdict"]
    # a bag that lacks them while its scenario says they were published is incomplete, not derived
    holed = rewrite_bag(run_dir / "bag", tmp_path / "holed", drop_topics=["/vessel_1/e1"])
    proc = run_cli(holed)
    assert proc.returncode == 2 and "/vessel_1/e1" in proc.stderr, proc.stderr


def test_truncated_bag_is_checked_up_to_its_last_complete_step(run_dir: Path, tmp_path: Path) -> None:
    data = (run_dir / "bag" / "bag_0.mcap").read_bytes()
    (tmp_path / "bag").mkdir()
    cut = tmp_path / "bag" / "bag_0.mcap"  # a killed recorder: no metadata.yaml, no summary, a cut chunk
    cut.write_bytes(data[: int(len(data) * 0.6)])
    code, doc = check_json(tmp_path / "bag")
    # every step in the bag holds, but the run went on past the cut: PARTIAL, its own exit status
    assert code == EXIT_PARTIAL, doc
    assert doc["truncated"] and 0 < doc["steps"] < STEPS
    # "passed" is the verdict's PASS: a PARTIAL run is not passed, though no invariant failed
    assert not doc["passed"] and doc["failed"] == [] and not doc["complete"]
    assert doc["checked"].startswith(f"steps 0..{doc['steps'] - 1}") and doc["unchecked"].startswith(
        f"steps {doc['steps']}..{STEPS - 1}"), doc
    assert doc["verdict"].startswith("PARTIAL"), doc
    assert f"checked steps 0..{doc['steps'] - 1}" in doc["ends"] and "cut short" in doc["ends"]
    assert "bag_0.mcap is truncated" in doc["truncation"]
    proc = run_cli(tmp_path / "bag")
    assert proc.returncode == EXIT_PARTIAL and "the bag is cut short" in proc.stdout
    assert "result: PARTIAL: every invariant holds on steps 0.." in proc.stdout, proc.stdout


# ---------------------------------------------------------------- bad input: exit 2

def test_missing_path(tmp_path: Path) -> None:
    missing = tmp_path / "no_such_run"
    proc = run_cli(missing)
    assert proc.returncode == 2
    assert str(missing) in proc.stderr and "no such file" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_garbage_file(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an MCAP file at all\n" * 10)
    proc = run_cli(junk)
    assert proc.returncode == 2
    assert str(junk) in proc.stderr and "not an MCAP file" in proc.stderr
    code, doc = check_json(junk)
    assert code == 2 and str(junk) in doc["error"]


def test_file_truncated_to_nothing_usable(run_dir: Path, tmp_path: Path) -> None:
    data = (run_dir / "bag" / "bag_0.mcap").read_bytes()
    for n in (5, 300, 20000):
        path = tmp_path / f"cut{n}.mcap"
        path.write_bytes(data[:n])
        proc = run_cli(path)
        assert proc.returncode == 2, (n, proc.stdout, proc.stderr)
        assert str(path) in proc.stderr and "Traceback" not in proc.stderr
    assert "truncated" in run_cli(tmp_path / "cut20000.mcap").stderr


def test_bag_without_the_expected_topics(run_dir: Path, tmp_path: Path) -> None:
    out = rewrite_bag(run_dir / "bag", tmp_path / "bag", drop_topics=["/vessel_1/tau", "/leader/p0_dot"])
    proc = run_cli(out)
    assert proc.returncode == 2
    assert str(out) in proc.stderr and "/vessel_1/tau" in proc.stderr and "/leader/p0_dot" in proc.stderr
    assert "missing" in proc.stderr


def test_bag_without_recorded_scenario(run_dir: Path, tmp_path: Path) -> None:
    bag = open_bag(run_dir / "bag")
    out = tmp_path / "bag"
    with BagWriter(out, metadata=dict(bag.metadata)) as w:  # no attachments
        for name, info in bag.topics.items():
            w.add_topic(name, info.msgtype, info.offered_qos or QosSpec())
        for topic, t, raw in bag.raw_messages(["/vessel_1/tau"]):
            w.write(topic, t, raw)
    proc = run_cli(out)
    assert proc.returncode == 2 and str(out) in proc.stderr and "scenario.yaml" in proc.stderr


def test_scenario_mismatch(run_dir: Path, tmp_path: Path) -> None:
    doc = yaml.safe_load(SCENARIO.read_text(encoding="utf-8"))
    doc["followers"][1]["theta"] = 0.7
    doc["followers"][0]["gains"]["gamma"] = 0.35
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(doc), encoding="utf-8")
    load_scenario(other)  # valid on its own
    proc = run_cli(run_dir, "--scenario", other)
    assert proc.returncode == 2
    err = proc.stderr
    assert str(other) in err and str(run_dir / "bag") in err and "does not match" in err
    assert "followers[1].theta: recorded 0.5, file 0.7" in err
    assert "followers[0].gains.gamma: recorded 0.3, file 0.35" in err
    missing = tmp_path / "nope.yaml"
    proc = run_cli(run_dir, "--scenario", missing)
    assert proc.returncode == 2 and str(missing) in proc.stderr


def test_shorter_duration_override_is_a_note_not_a_mismatch(run_dir: Path, tmp_path: Path) -> None:
    doc = yaml.safe_load(SCENARIO.read_text(encoding="utf-8"))
    doc["duration"] = 3.0  # as with run.py --duration; the recorded one is the file's
    other = tmp_path / "short.yaml"
    other.write_text(yaml.safe_dump(doc), encoding="utf-8")
    code, out = check_json(run_dir, "--scenario", str(other))
    assert code == 0
    assert any("duration" in n for n in out["notes"])


def test_bag_of_the_earlier_thetahat_layout_is_still_checked(run_dir: Path, tmp_path: Path) -> None:
    """Bags recorded before thetahat became a JointState (vector.x/y/z of a Vector3Stamped) still check."""
    src = open_bag(run_dir / "bag")
    store = src.typestore
    T = store.types
    dst = tmp_path / "old_layout"
    with BagWriter(dst, metadata=dict(src.metadata), attachments=dict(src.attachments)) as w:
        for name, info in src.topics.items():
            old = name.endswith("/thetahat")
            w.add_topic(name, "geometry_msgs/msg/Vector3Stamped" if old else info.msgtype, info.offered_qos)
        for topic, t, raw in src.raw_messages():
            if topic.endswith("/thetahat"):
                js = store.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
                x, y, z = (float(v) for v in js.position)
                msg = T["geometry_msgs/msg/Vector3Stamped"](header=js.header, vector=T["geometry_msgs/msg/Vector3"](
                    x=x, y=y, z=z))
                raw = bytes(store.serialize_cdr(msg, "geometry_msgs/msg/Vector3Stamped"))
            w.write(topic, t, raw)
    code, doc = check_json(dst)
    assert code == 0 and doc["passed"], doc
    new, old = chk.load_recorded(run_dir), chk.load_recorded(dst)
    for name in ("thetahat", "thetahat_dot", "kappa"):
        assert same_bits(old[name], new[name]), name


# ---------------------------------------------------------------- one pipeline, one verdict

def test_every_run_mode_has_its_piece_and_a_bag_is_opened_once(run_dir: Path, monkeypatch: pytest.MonkeyPatch,
                                                                tmp_path: Path) -> None:
    """check and report open a run's bag once, whatever its mode (the mode is read from the bag)."""
    from fleet_analysis import recording
    from fleet_analysis.report import build_report
    from fleet_core.timing import RunMode

    assert set(chk.MODES) == set(RunMode) and all(m.mode is mode for mode, m in chk.MODES.items())
    opened: list[Path] = []
    real = recording.open_bag

    def counting(path: Path) -> Any:
        opened.append(Path(path))
        return real(path)

    monkeypatch.setattr(recording, "open_bag", counting)
    rep = chk.check_run(run_dir)
    assert rep.run.mode is RunMode.LOCKSTEP and rep.exit_code == 0 and len(opened) == 1
    _, rep = build_report(run_dir, out_dir=tmp_path / "report")
    assert rep.run.mode is RunMode.LOCKSTEP and rep.exit_code == 0 and len(opened) == 2, opened


def test_a_bag_with_an_unknown_mode_is_bad_input(run_dir: Path, tmp_path: Path) -> None:
    proc = run_cli(rewrite_bag(run_dir / "bag", tmp_path / "odd", metadata={"mode": "warp"}))
    assert proc.returncode == 2 and "metadata mode = 'warp': expected one of lockstep, free" in proc.stderr


# ---------------------------------------------------------------- a run that ended early is at best PARTIAL

def stamp_ns(raw: bytes) -> int:
    """The header stamp (or a Clock's time) of a CDR message: the first field after the encapsulation."""
    sec, nsec = struct.unpack_from("<iI", raw, 4)
    return sec * 1_000_000_000 + nsec


def with_stamp(raw: bytes, t_ns: int) -> bytes:
    return raw[:4] + struct.pack("<iI", t_ns // 1_000_000_000, t_ns % 1_000_000_000) + raw[12:]


def cut_after(until_ns: int, *, topics: Callable[[str], bool] = lambda t: True) -> Edit:
    """An edit that drops every message of ``topics`` stamped after ``until_ns`` (what a run that stopped there
    recorded)."""
    def edit(t: str, n: int, raw: bytes) -> list[bytes]:
        return [] if topics(t) and stamp_ns(raw) > until_ns else [raw]
    return edit


def chain(*edits: Edit) -> Edit:
    def edit(t: str, n: int, raw: bytes) -> list[bytes]:
        out = [raw]
        for e in edits:
            out = [x for r in out for x in e(t, n, r)]
        return out
    return edit


def first_index_after(bag_path: Path, topic: str, t_ns: int) -> int:
    return next(n for n, (_, _, raw) in enumerate(open_bag(bag_path).raw_messages([topic])) if stamp_ns(raw) >= t_ns)


def test_a_lockstep_run_that_ended_before_its_steps_is_partial_naming_the_first_non_finite_value(
        run_dir: Path, tmp_path: Path) -> None:
    """A bag that is not cut (its recorder closed it) but holds 100 of the 300 steps planned: PARTIAL, exit 3,
    saying which steps were not checked and naming the first value that is not finite (a diverged run)."""
    bag = run_dir / "bag"
    T_ns = 10_000_000
    inf_at = first_index_after(bag, "/vessel_2/v", 50 * T_ns)
    edit = chain(cut_after(100 * T_ns), set_field(bag, "/vessel_2/v", inf_at, "twist.linear.y", math.inf))
    # the recorder of a run that stopped there reports the steps it completed
    report = {**json.loads(open_bag(bag).metadata["recording_report"]), "complete_steps": 100}
    ended = {"recording_report": json.dumps(report)}
    # planned: the bag's steps metadata; without it, the recorded scenario's duration
    for name, meta, planned in (("ended", ended, STEPS),
                                ("ended_no_steps_metadata", {**ended, "steps": ""}, load_scenario(SCENARIO).steps)):
        short = rewrite_bag(bag, tmp_path / name, edit, metadata=meta)
        code, doc = check_json(short)
        assert code == EXIT_PARTIAL and not doc["passed"] and not doc["failed"] and not doc["complete"], doc["verdict"]
        assert doc["expected_steps"] == planned
        assert doc["steps"] == 100 and not doc["truncated"]
        assert doc["unchecked"].startswith("steps 100.."), doc["unchecked"]
        assert "the first non-finite value: /vessel_2/v sway = inf at t = 0.500 s" in doc["unchecked"], doc["unchecked"]
        proc = run_cli(short)
        assert proc.returncode == EXIT_PARTIAL and "result: PARTIAL" in proc.stdout, proc.stdout
        assert "every invariant holds on the whole run" not in proc.stdout


FREE_STEPS = 150  # 1.5 s of free-running


@pytest.fixture(scope="module")
def free_run_dir(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    domain = claim_domain(f"{request.node.nodeid}::free_run_dir")
    return record_run(tmp_path_factory.mktemp("check_free") / "run", domain, FREE_STEPS,
                      extra=("--mode", "free", "--no-report"))


def _fleet_topic(topic: str) -> bool:
    return topic.startswith(("/vessel_", "/leader/"))


def test_a_free_run_that_stopped_before_its_duration_is_partial_naming_the_first_non_finite_value(
        free_run_dir: Path, tmp_path: Path) -> None:
    """The issue's run: the fleet stopped (/fleet/stop) at 0.9 s of a 1.5 s scenario after a value went
    non-finite. check must not say the run holds on the whole run: PARTIAL, exit 3, why, and the value."""
    bag = free_run_dir / "bag"
    code, doc = check_json(free_run_dir)
    assert code == 0 and doc["complete"] and doc["mode"] == "free", doc["verdict"]  # the recording as it is
    stop = 900_000_000
    inf_at = first_index_after(bag, "/vessel_1/v", 600_000_000)

    def stop_early(t: str, n: int, raw: bytes) -> list[bytes]:
        return [with_stamp(raw, stop)] if t == "/fleet/stop" else [raw]

    edit = chain(cut_after(stop, topics=_fleet_topic), stop_early,
                 set_field(bag, "/vessel_1/v", inf_at, "twist.linear.x", -math.inf))
    short = rewrite_bag(bag, tmp_path / "stopped", edit)
    code, doc = check_json(short)
    assert code == EXIT_PARTIAL and not doc["complete"], doc["verdict"]
    assert all(r["passed"] for r in doc["invariants"]), doc["invariants"]
    assert doc["checked"] == "t = 0..0.900 s", doc["checked"]
    un = doc["unchecked"]
    assert "t = 0.900..1.500 s: the run ended at 0.900 s of its planned 1.500 s" in un, un
    assert "/fleet/stop at 0.900 s" in un and "the first non-finite value: /vessel_1/v surge = -inf at t = 0.6" in un, un
    assert doc["duration_s"] == 0.9 and doc["planned_duration_s"] == 1.5
    proc = run_cli(short)
    assert proc.returncode == EXIT_PARTIAL and "result: PARTIAL" in proc.stdout, proc.stdout
    assert "0.90 s of fleet time of the 1.50 s planned" in proc.stdout, proc.stdout
    assert "every invariant holds on the whole run" not in proc.stdout

    # the bag of a run whose recorder never had /fleet/stop: its end is where the recording ends
    nostop = rewrite_bag(bag, tmp_path / "nostop", cut_after(stop, topics=_fleet_topic), drop_topics=["/fleet/stop"])
    code, doc = check_json(nostop)
    assert code == EXIT_PARTIAL and "the bag holds no /fleet/stop" in doc["unchecked"], doc["verdict"]


def test_a_free_run_whose_controller_stopped_ticking_is_not_checked_after_its_last_tick(
        free_run_dir: Path, tmp_path: Path) -> None:
    """A controller that died at 0.2 s while the fleet ran on to 1.5 s: its ticks are checked up to then and
    the rest is named as not checked (PARTIAL), not passed as the whole run."""
    bag = free_run_dir / "bag"
    died = 200_000_000
    gone = {f"/vessel_2/{leaf}" for leaf in ("input_stamps", "tau", "e1", "e2", "thetahat")}
    short = rewrite_bag(bag, tmp_path / "died", cut_after(died, topics=gone.__contains__))
    code, doc = check_json(short)
    assert code == EXIT_PARTIAL and all(r["passed"] for r in doc["invariants"]), doc["verdict"]
    assert not doc["passed"] and doc["failed"] == [], doc["verdict"]  # no invariant failed, yet not a PASS
    last = re.search(r"t = ([\d.]+)\.\.1\.500 s of /vessel_2/controller: its last tick is at \1 s, the run stopped at "
                     r"1\.500 s", doc["unchecked"])
    assert last and 0.15 < float(last.group(1)) <= 0.2, doc["unchecked"]
    assert "vessel_1" not in doc["unchecked"] and "vessel_sim" not in doc["unchecked"], doc["unchecked"]


def test_a_free_run_whose_bag_was_cut_is_partial(free_run_dir: Path, tmp_path: Path) -> None:
    """A free-running bag cut mid-file (a killed recorder: no summary, a cut chunk): every tick it holds is
    checked, the rest of the run is named as not checked, exit 3."""
    data = (free_run_dir / "bag" / "bag_0.mcap").read_bytes()
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "bag_0.mcap").write_bytes(data[: int(len(data) * 0.7)])
    code, doc = check_json(tmp_path / "bag")
    assert code == EXIT_PARTIAL and not doc["complete"], doc.get("verdict", doc)
    assert all(r["passed"] for r in doc["invariants"]), doc["invariants"]
    assert "the bag is cut short" in doc["unchecked"], doc["unchecked"]
    proc = run_cli(tmp_path / "bag")
    assert proc.returncode == EXIT_PARTIAL and "every invariant holds on the whole run" not in proc.stdout
