"""Communication policies (fleet_core.communication) and the in-process simulator under them.

Hand-computed event sequences for every rule; the scenario section's errors by
field path; the paper preset gives the simulator's series bit for bit as
sending every value every tick; lanes and one-by-one count the same messages;
under ``lean`` the controllers hold what the rules let through, and the fleet
still tracks with far fewer messages; the commands take ``--communication``.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from fleet_core.communication import (PRESETS, TOPIC_KINDS, CommunicationPolicy, EventGate, EventRule,
                                      parse_communication)
from fleet_core.errors import ScenarioError
from fleet_core.scenario import load_scenario, parse_scenario
from fleet_core.simulator import SimulationResult, neighbour_alpha, simulate, simulate_many

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "scenarios" / "paper_example.yaml"
CYCLIC = REPO / "scenarios" / "cyclic_example.yaml"
T = 0.01


def offer_all(rule: EventRule, values: list[tuple[float, float, float]]) -> tuple[list[tuple[float, ...]], EventGate]:
    gate = EventGate(rule, T)
    return [gate.offer(k, x) for k, x in enumerate(values)], gate


def v(x: float) -> tuple[float, float, float]:
    return (x, 0.0, 0.0)


# --- the rules, by hand ---------------------------------------------------------------


def test_ticks_round_up_but_keep_whole_multiples() -> None:
    assert EventRule(heartbeat=1.0, min_interval=0.05).ticks(T) == (100, 5)
    assert EventRule(heartbeat=0.0, min_interval=0.015).ticks(T) == (0, 2)
    assert EventRule(min_interval=0.001).ticks(T) == (0, 1)


def test_on_delta_sends_a_move_beyond_the_threshold_and_holds_the_rest() -> None:
    rule = EventRule("on_delta", threshold=(0.1, 0.1, 0.1))
    held, gate = offer_all(rule, [v(0.0), v(0.05), v(0.1), v(0.11), v(0.15), v(0.0)])
    # first tick sends; 0.05 and 0.1 are within 0.1 of 0; 0.11 is beyond; 0.15 within 0.1 of 0.11; 0 beyond
    assert held == [v(0.0), v(0.0), v(0.0), v(0.11), v(0.11), v(0.0)]
    assert gate.messages == 3 and gate.heartbeats == 0


def test_relative_threshold_grows_with_the_value_sent() -> None:
    rule = EventRule("on_delta", threshold=(0.01, 0.01, 0.01), relative=0.5)
    held, gate = offer_all(rule, [v(10.0), v(14.0), v(16.0), v(0.0)])
    # |14 - 10| = 4 <= max(0.01, 5): held; |16 - 10| = 6 > 5: sent; |0 - 16| = 16 > 8: sent
    assert held == [v(10.0), v(10.0), v(16.0), v(0.0)]
    assert gate.messages == 3


def test_heartbeat_sends_the_current_value_after_its_time_without_a_message() -> None:
    rule = EventRule("on_delta", threshold=(1.0, 1.0, 1.0), heartbeat=0.03)  # 3 ticks
    held, gate = offer_all(rule, [v(0.0), v(0.1), v(0.2), v(0.3), v(0.4), v(0.5), v(0.6)])
    assert held == [v(0.0), v(0.0), v(0.0), v(0.3), v(0.3), v(0.3), v(0.6)]
    assert (gate.messages, gate.heartbeats) == (3, 2)


def test_minimum_inter_event_time_defers_an_event_to_the_first_tick_allowed() -> None:
    rule = EventRule("on_change", min_interval=0.03)  # 3 ticks
    held, gate = offer_all(rule, [v(0.0), v(1.0), v(2.0), v(3.0), v(3.0), v(4.0), v(4.0), v(4.0)])
    # sent at 0; 1 and 2 wait; at k = 3 the gap is 3: 3.0 goes; 4.0 at k = 5 waits until k = 6
    assert held == [v(0.0), v(0.0), v(0.0), v(3.0), v(3.0), v(3.0), v(4.0), v(4.0)]
    assert gate.messages == 3


def test_every_tick_with_a_minimum_interval_is_a_lower_rate() -> None:
    held, gate = offer_all(EventRule("every_tick", min_interval=0.02), [v(float(k)) for k in range(7)])
    assert held == [v(0.0), v(0.0), v(2.0), v(2.0), v(4.0), v(4.0), v(6.0)]
    assert gate.messages == 4


def test_on_change_hands_receivers_the_very_bits_of_the_current_value() -> None:
    held, gate = offer_all(EventRule("on_change", heartbeat=1.0), [v(0.0), (-0.0, 0.0, 0.0), v(0.0)])
    assert np.array(held).view(np.uint64).tolist() == np.array([v(0.0), (-0.0, 0.0, 0.0), v(0.0)]).view(
        np.uint64).tolist()
    assert gate.messages == 1  # -0.0 is no change


def test_neighbour_alpha_computes_from_what_the_neighbours_hold() -> None:
    scenario = load_scenario(PAPER)
    laws = [scenario.law(i) for i in range(scenario.N)]
    neighbours = [[k for k, _ in scenario.graph.in_neighbours(i)] for i in range(scenario.N)]
    order = scenario.graph.topological_order()
    e1 = [(0.1 * (i + 1), -0.2, 0.05) for i in range(scenario.N)]
    e1_dot = [(0.01, 0.02 * i, -0.03) for i in range(scenario.N)]
    zero = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    held = neighbour_alpha(laws, neighbours, order, 1, e1, e1_dot, lambda i, al: zero)
    alone = [laws[i].virtual_control(e1[i], e1_dot[i], [zero] * len(neighbours[i])) for i in range(scenario.N)]
    assert held == alone  # every neighbour held at zero: as if none had sent
    assert any(neighbours) and neighbour_alpha(laws, neighbours, order, 1, e1, e1_dot) != alone


# --- the scenario section -------------------------------------------------------------


def test_no_section_and_preset_paper_are_the_paper_policy() -> None:
    assert parse_communication(None) == (PRESETS["paper"], [])
    assert parse_communication({"preset": "paper"}) == (PRESETS["paper"], [])
    assert PRESETS["paper"].is_paper and not PRESETS["lean"].is_paper
    assert load_scenario(PAPER).communication.is_paper


def test_kind_fields_override_the_preset_field_by_field() -> None:
    policy, problems = parse_communication({"preset": "lean", "alpha": {"min_interval": 0.2}})
    assert problems == [] and policy is not None
    assert policy.alpha == EventRule("on_delta", threshold=PRESETS["lean"].alpha.threshold,
                                     relative=PRESETS["lean"].alpha.relative, heartbeat=1.0, min_interval=0.2)
    assert policy.q_vbar == PRESETS["lean"].q_vbar and policy.preset == "lean"
    # the written-out section gives the same policy back
    assert parse_communication(policy.to_document()) == (policy, [])


@pytest.mark.parametrize(("section", "path", "fragment"), [
    ("fast", "communication", "expected a mapping"),
    ({"preset": "leanest"}, "communication.preset", "expected one of: paper, lean"),
    ({"alpha_ddot": {}}, "communication.alpha_ddot", "unknown key"),
    ({"alpha": {"send": "sometimes"}}, "communication.alpha.send", "expected one of: every_tick"),
    ({"alpha": {"send": "on_delta"}}, "communication.alpha", "needs a threshold or relative above 0"),
    ({"q_eta": {"threshold": 0.1}}, "communication.q_eta", "on_delta only"),
    ({"alpha": {"send": "on_delta", "threshold": [0.1, -1, 0]}}, "communication.alpha.threshold", ">= 0"),
    ({"alpha": {"send": "on_delta", "threshold": [0.1, 0.1]}}, "communication.alpha.threshold", "3 of them"),
    ({"q_vbar": {"min_interval": -0.1}}, "communication.q_vbar.min_interval", "[0, 3600]"),
    ({"q_vbar": {"heartbeat": True}}, "communication.q_vbar.heartbeat", "got True"),
    ({"alpha": {"often": 1}}, "communication.alpha.often", "unknown key"),
], ids=["not-a-mapping", "preset", "kind", "send", "delta-without-threshold", "threshold-on-change",
        "negative-threshold", "two-thresholds", "negative-interval", "bool-heartbeat", "rule-key"])
def test_bad_sections_are_named_errors(section: Any, path: str, fragment: str) -> None:
    doc = yaml.safe_load(PAPER.read_text(encoding="utf-8"))
    doc["communication"] = section
    with pytest.raises(ScenarioError) as err:
        parse_scenario(doc)
    assert any(p == path and fragment in reason for p, reason in err.value.problems), err.value.problems


def test_a_graph_with_cycles_refuses_a_held_alpha() -> None:
    doc = yaml.safe_load(CYCLIC.read_text(encoding="utf-8"))
    assert not parse_scenario(doc).graph.is_acyclic
    parse_scenario({**doc, "communication": {"preset": "paper", "q_vbar": {"min_interval": 0.05}}})
    with pytest.raises(ScenarioError) as err:
        parse_scenario({**doc, "communication": {"preset": "lean"}})
    assert {p for p, _ in err.value.problems} == {"communication.alpha", "communication.alpha_dot"}


def test_a_graph_with_cycles_runs_and_counts_alpha_sent_on_change() -> None:
    doc = {**yaml.safe_load(CYCLIC.read_text(encoding="utf-8")), "duration": 2.0}
    on_change = parse_scenario({**doc, "communication": {"alpha": {"send": "on_change", "heartbeat": 0.5},
                                                         "alpha_dot": {"send": "on_change"}}})
    every = simulate(parse_scenario(doc), lanes=False)
    counted = simulate(on_change, lanes=False)
    assert same_bits(every, counted)  # held on change is the current value: the same run
    K = len(every.t)
    for kind in ("alpha", "alpha_dot"):
        changes = np.count_nonzero(np.any(np.diff(every[kind], axis=0) != 0.0, axis=2), axis=0)
        assert (counted.messages[kind] >= 1 + changes).all() and (counted.messages[kind] <= K).all()


# --- the simulator under a policy -----------------------------------------------------


def short(policy: dict[str, Any] | None, duration: float = 20.0) -> Any:
    doc = yaml.safe_load(PAPER.read_text(encoding="utf-8"))
    doc["duration"] = duration
    if policy is not None:
        doc["communication"] = policy
    return parse_scenario(doc)


def same_bits(a: SimulationResult, b: SimulationResult) -> bool:
    return set(a.series) == set(b.series) and all(
        np.array_equal(a[name].view(np.uint64), b[name].view(np.uint64)) for name in a.series)


def test_paper_policy_is_every_value_every_tick_bit_for_bit() -> None:
    every = {kind: {"send": "every_tick", "heartbeat": 0} for kind in TOPIC_KINDS}
    paper, all_sent = simulate(short(None)), simulate(short(every))
    assert same_bits(paper, all_sent)
    K = len(paper.t)
    assert all((all_sent.messages[kind] == K).all() for kind in TOPIC_KINDS)
    assert (paper.messages["alpha"] == K).all()
    # q on change: one message per change of any component, plus a heartbeat after 1 s without one
    for kind in ("q_eta", "q_vbar"):
        q = paper[kind]
        changes = np.count_nonzero(np.any(np.diff(q, axis=0) != 0.0, axis=2), axis=0)
        assert ((paper.messages[kind] >= 1 + changes) & (paper.messages[kind] <= 1 + changes + K // 100)).all()


def test_lanes_and_one_by_one_count_the_same_messages() -> None:
    scenario = short(None, 5.0)
    one, lanes = simulate(scenario, lanes=False), simulate(scenario, lanes=True)
    assert same_bits(one, lanes)
    assert all(np.array_equal(one.messages[k], lanes.messages[k]) for k in TOPIC_KINDS)
    # a held value is stepped one follower at a time: lanes=True falls back and gives the same
    lean = short({"preset": "lean"}, 5.0)
    a, b = simulate(lean, lanes=False), simulate(lean, lanes=True)
    assert same_bits(a, b) and all(np.array_equal(a.messages[k], b.messages[k]) for k in TOPIC_KINDS)


def test_side_by_side_each_scenario_counts_under_its_own_rules() -> None:
    scenarios = [short(None, 3.0), short({"q_eta": {"heartbeat": 0.1}, "q_vbar": {"heartbeat": 0.0}}, 3.0)]
    together = simulate_many(scenarios, record="all")
    for scenario, result in zip(scenarios, together):
        alone = simulate(scenario, lanes=False)
        assert same_bits(alone, result)
        assert all(np.array_equal(alone.messages[k], result.messages[k]) for k in TOPIC_KINDS)
    # a heartbeat every 0.1 s instead of 1 s: more q(eta) messages; none at all: fewer q(vbar) (or as many)
    assert (together[1].messages["q_eta"] > together[0].messages["q_eta"]).all()
    assert (together[1].messages["q_vbar"] <= together[0].messages["q_vbar"]).all()


def test_under_lean_the_controllers_hold_what_the_rules_let_through() -> None:
    lean = PRESETS["lean"]
    result = simulate(short({"preset": "lean"}))
    for kind in ("q_eta", "q_vbar"):
        q = result[kind]  # what the controllers held
        _, gap = lean.rule(kind).ticks(T)
        for i in range(q.shape[1]):
            changes = np.flatnonzero(np.any(np.diff(q[:, i], axis=0) != 0.0, axis=1)) + 1
            assert len(changes) > 10
            assert np.diff(changes).min() >= gap, (kind, i)
            if kind == "q_vbar":  # on delta: each change moved a component beyond the threshold, or was a heartbeat
                heartbeat = lean.q_vbar.ticks(T)[0]
                moved = np.abs(q[changes, i] - q[changes - 1, i]).max(axis=1) > lean.q_vbar.threshold[0]
                beat = np.diff(np.concatenate(([0], changes))) >= heartbeat
                assert (moved | beat).all() and moved.sum() > 10
        assert (result.messages[kind] <= len(q) // gap + 1).all()


def test_lean_tracks_with_an_eighth_of_the_messages() -> None:
    figures = {}
    for name in ("paper", "lean"):
        result = simulate(short({"preset": name}, 60.0), record="metrics")
        err = np.linalg.norm(result["eta"] - result["p0"][:, None, :], axis=2)[result.t >= 30.0]
        figures[name] = (float(np.sqrt((err ** 2).mean(axis=0)).max()),
                         float(sum(result.messages[k].sum() for k in TOPIC_KINDS)))
    (rms_paper, msg_paper), (rms_lean, msg_lean) = figures["paper"], figures["lean"]
    assert msg_lean * 8 <= msg_paper, figures
    assert rms_lean <= 1.5 * rms_paper, figures


def test_messages_survive_save_and_load(tmp_path: Path) -> None:
    result = simulate(short({"preset": "lean"}, 2.0))
    back = SimulationResult.load(result.save(tmp_path / "run"))
    assert back.scenario.communication == result.scenario.communication
    assert all(np.array_equal(back.messages[k], result.messages[k]) for k in TOPIC_KINDS)


def test_with_communication_replaces_the_section() -> None:
    scenario = short({"preset": "paper", "alpha": {"min_interval": 0.5}})
    assert scenario.with_communication("lean").communication == PRESETS["lean"]
    assert scenario.with_communication("paper").communication == CommunicationPolicy()


# --- the commands ---------------------------------------------------------------------


def simulate_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(REPO / "scripts" / "simulate.py"), *args], capture_output=True,
                          text=True, timeout=300, check=False)


def test_simulate_runs_a_named_policy_and_reports_its_messages(tmp_path: Path) -> None:
    done = simulate_cli(str(PAPER), "--duration", "5", "--communication", "lean", "--json")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["communication"]["preset"] == "lean"
    rates = [f["messages_per_s"] for f in out["followers"]]
    assert len(rates) == 3 and all(0 < r["all"] < 60 and set(r) == {*TOPIC_KINDS, "all"} for r in rates)
    text = simulate_cli(str(PAPER), "--duration", "1", "--communication", "paper")
    assert text.returncode == 0 and "| vessel_1 | " in text.stdout and "paper policy" in text.stdout


def test_simulate_refuses_an_unknown_policy_with_exit_2() -> None:
    done = simulate_cli(str(PAPER), "--duration", "1", "--communication", "leaner")
    assert done.returncode == 2
    assert "communication.preset: unknown 'leaner'" in done.stderr and "Traceback" not in done.stderr


def test_a_scenario_file_with_a_bad_section_exits_2(tmp_path: Path) -> None:
    doc = yaml.safe_load(PAPER.read_text(encoding="utf-8"))
    bad = copy.deepcopy(doc)
    bad["communication"] = {"alpha": {"send": "on_delta"}}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad), encoding="utf-8")
    done = simulate_cli(str(path))
    assert done.returncode == 2 and "communication.alpha: send: on_delta needs" in done.stderr


# --- the leader's messages, reliability, node parameters (issue 14: every message a vessel link carries) ----


def test_the_leader_kinds_hold_p0_and_count_its_messages() -> None:
    every = simulate(short({"preset": "paper"}), record="metrics")
    assert every.leader_messages == {"p0": len(every.t), "p0_dot": len(every.t)}
    held = simulate(short({"preset": "paper", "p0": {"send": "on_delta", "threshold": 0.005, "heartbeat": 1.0},
                           "p0_dot": {"send": "on_delta", "threshold": 0.002, "heartbeat": 1.0}}), record="metrics")
    # the trajectory moves 0.02 m/s at most: a message about every 0.25 s (heartbeats included), not every tick
    span = len(held.t) * T
    assert 1.0 <= held.leader_messages["p0"] / span <= 6.0, held.leader_messages
    assert 1.0 <= held.leader_messages["p0_dot"] / span <= 1.5, held.leader_messages
    # the series keep the exact trajectory (tracking is measured against it); the controllers held less
    assert np.array_equal(held["p0"].view(np.uint64), every["p0"].view(np.uint64))
    assert not np.array_equal(held["eta"].view(np.uint64), every["eta"].view(np.uint64))


@pytest.mark.parametrize(("section", "path"), [
    ({"reliability": "sometimes"}, "communication.reliability"),
    ({"reliability": "best_effort", "alpha": {"send": "on_change"}}, "communication.alpha.heartbeat"),
    ({"p0": {"send": "on_delta"}}, "communication.p0"),
    ({"leader": {}}, "communication.leader"),
])
def test_bad_reliability_and_leader_rules_are_named(section: dict[str, Any], path: str) -> None:
    policy, problems = parse_communication(section)
    assert policy is None and any(p == path for p, _ in problems), problems


def test_every_preset_survives_the_node_parameters() -> None:
    from fleet_core.params import communication_from_parameters, communication_parameters

    for name, policy in PRESETS.items():
        assert communication_from_parameters(communication_parameters(policy)) == policy, name
    assert PRESETS["lean"].reliability == "best_effort" and PRESETS["paper"].reliability == "reliable"


def test_free_running_overrides_reach_the_q_rules_only() -> None:
    from fleet_core.communication import free_running_policy

    lean = PRESETS["lean"]
    beat = free_running_policy(lean, "on_change", 0.5)
    assert beat.q_eta.heartbeat == beat.q_vbar.heartbeat == 0.5 and beat.alpha == lean.alpha
    assert free_running_policy(lean, "on_change", None) == lean  # unset: the policy's own heartbeats
    every = free_running_policy(lean, "every_step", 1.0)
    assert every.q_eta == every.q_vbar == EventRule() and every.p0 == lean.p0


def test_own_q_current_reads_the_own_quantizer_on_board() -> None:
    """own_q current: a controller's own q is the quantizer's output; its out-neighbours hold what the rules send.
    A q(vbar) sent at most every 0.3 s destabilises a loop that feeds it back (held), not one that reads it on
    board (current)."""
    from fleet_core.errors import DivergenceError

    rules = {"q_vbar": {"send": "on_delta", "threshold": 0.2, "min_interval": 0.3, "heartbeat": 1.0}}
    with pytest.raises(DivergenceError):
        simulate(short({"preset": "paper", **rules}), record="metrics")
    current = simulate(short({"preset": "paper", "own_q": "current", **rules}), record="metrics")
    err = np.linalg.norm(current["eta"] - current["p0"][:, None, :], axis=2)[current.t >= 10.0]
    assert err.max() < 0.1, err.max()
    # what crosses the links: at most one q(vbar) every 0.3 s
    assert (current.messages["q_vbar"] <= len(current.t) // 30 + 1).all()
    policy, problems = parse_communication({"own_q": "somewhere"})
    assert policy is None and problems[0][0] == "communication.own_q"


# --- the table of send modes (fleet_core.communication.SEND_MODES): every mode, section to node parameters ----

from fleet_core.communication import SEND_MODES  # noqa: E402


@pytest.mark.parametrize("mode", list(SEND_MODES))
def test_every_send_mode_parses_round_trips_and_gates_as_declared(mode: str) -> None:
    from fleet_core.communication import EventGate, parse_communication
    from fleet_core.params import COMMUNICATION_PARAMS, communication_from_parameters, communication_parameters

    m = SEND_MODES[mode]
    rule_doc: dict[str, object] = {"send": mode, "heartbeat": 1.0}
    if m.thresholds:
        rule_doc["threshold"] = 0.05
    policy, problems = parse_communication({"q_vbar": rule_doc})
    assert policy is not None and not problems, problems
    flat = communication_parameters(policy)
    assert set(flat) == {d.name for d in COMMUNICATION_PARAMS}
    assert communication_from_parameters(flat) == policy
    # what the gate does is what the mode declares
    gate = EventGate(policy.q_vbar, 0.01)
    xs = [(0.001 * k, 0.0, 0.0) for k in range(50)]  # a slow ramp: a change every tick, below the threshold
    held = [gate.offer(k, x) for k, x in enumerate(xs)]
    if m.always or not m.thresholds:
        assert held == xs and gate.messages == 50  # every tick / every change: the current value
    else:
        assert held != xs and gate.messages < 50
    assert policy.q_vbar.holds_current(0.01) == m.holds_current
    if not m.thresholds:
        bad, problems = parse_communication({"q_vbar": {"send": mode, "threshold": 0.1}})
        assert bad is None and "apply to send: on_delta only" in problems[0][1]
