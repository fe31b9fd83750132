"""fleet_core.timing: node clocks, the free_running section, graph levels (no ROS)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from conftest import PAPER_SCENARIO, REPO_ROOT
from fleet_core.errors import ScenarioError
from fleet_core.scenario import load_scenario, parse_scenario
from fleet_core.timing import FreeRunning, NodeClock, graph_levels, ns_to_seconds, parse_free_running


def test_node_clock_grid_by_hand() -> None:
    c = NodeClock(period_ns=10_000_000, phase_ns=3_000_000)
    assert [c.due(j) for j in range(3)] == [3_000_000, 13_000_000, 23_000_000]
    assert c.next_tick(-500_000_000) == 0          # before the start: the first tick
    assert c.next_tick(3_000_000) == 0             # due exactly now
    assert c.next_tick(3_000_001) == 1
    assert c.next_tick(13_000_000) == 1
    assert c.tick_of(12_999_999) == 0              # a late tick belongs to the last due one
    assert c.tick_of(13_000_000) == 1
    with pytest.raises(ValueError, match="period_ns"):
        NodeClock(period_ns=0)


def test_seconds_of_whole_nanoseconds_are_exact() -> None:
    assert ns_to_seconds(10_000_000) == 0.01
    assert ns_to_seconds(1) == 1e-9


def test_default_clocks_and_the_controllers_deadlines_by_graph_level(paper_scenario: object) -> None:
    sc = load_scenario(PAPER_SCENARIO)
    g = sc.graph
    levels = graph_levels([[k for k, _ in g.in_neighbours(i)] for i in range(g.N)], g.topological_order())
    assert levels == [0, 1, 0]  # leader -> 1 -> 2, leader -> 3
    fr = sc.free_running
    T = sc.control_period
    assert fr.clock_of("leader", T) == NodeClock(10_000_000, 0)
    assert fr.clock_of("vessel_2/vessel_sim", T) == NodeClock(10_000_000, 0)
    # a controller's tick j is due at its plant's sample j; it ticks when that sample is in, at the latest
    # at its deadline, later by level (an in-neighbour's alpha of the period comes later), at most 0.45 T
    assert fr.clock_of("vessel_1/controller", T, levels[0]) == NodeClock(10_000_000, 0)
    assert fr.clock_of("vessel_2/controller", T, levels[1]) == NodeClock(10_000_000, 0)
    assert fr.deadline_of(T, levels[0]) == 3_000_000 and fr.deadline_of(T, levels[1]) == 3_500_000
    assert fr.deadline_of(T, 7) == 4_500_000
    # cyclic graph: one level
    assert graph_levels([[1], [0]], None) == [0, 0]


def test_per_node_clock_overrides() -> None:
    fr, problems = parse_free_running(
        {"publish": "every_step", "clocks": {"vessel_1/controller": {"period": 0.011, "phase": 0.004}}},
        ["vessel_1"])
    assert problems == [] and fr is not None
    assert fr.publish == "every_step"
    assert fr.clock_of("vessel_1/controller", 0.01) == NodeClock(11_000_000, 4_000_000)
    # a controller's default phase is its plant's
    fr, _ = parse_free_running({"clocks": {"vessel_1/vessel_sim": {"phase": 0.003}}}, ["vessel_1"])
    assert fr is not None and fr.clock_of("vessel_1/controller", 0.01) == NodeClock(10_000_000, 3_000_000)


@pytest.mark.parametrize("section, path", [
    ({"publish": "sometimes"}, "free_running.publish"),
    ({"heartbeat_period": 0}, "free_running.heartbeat_period"),
    ({"heartbeat_period": 2.0, "max_input_age": 1.0}, "free_running.max_input_age"),
    ({"controller_offset": 1.5}, "free_running.controller_offset"),
    ({"clocks": {"vessel_9/controller": {"period": 0.01}}}, "free_running.clocks.vessel_9/controller"),
    ({"clocks": {"leader": {"period": -1}}}, "free_running.clocks.leader.period"),
    ({"clocks": {"leader": {"speed": 2}}}, "free_running.clocks.leader"),
    ({"heartbeat": 1.0}, "free_running.heartbeat"),
    ({"max_input_age": True}, "free_running.max_input_age"),
    ("fast", "free_running"),
])
def test_bad_free_running_sections_are_named(section: object, path: str) -> None:
    doc = load_scenario(PAPER_SCENARIO).document
    bad = dict(doc, free_running=section)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(bad, source="bad.yaml")
    assert path in str(info.value)


@pytest.mark.parametrize("name", ["max_input_age", "start_lead", "controller_offset", "level_offset",
                                  "heartbeat_period", "clocks.period", "clocks.phase"])
def test_every_free_running_field_is_one_declaration(name: str) -> None:
    """fleet_core.timing's Fields: FreeRunning's default, the scenario check (its reason) and the node parameter
    that carries the field (its default and its range) come from one declaration."""
    from fleet_core import timing as TM

    f = {"max_input_age": TM.MAX_INPUT_AGE, "start_lead": TM.START_LEAD, "controller_offset": TM.CONTROLLER_OFFSET,
         "level_offset": TM.LEVEL_OFFSET, "heartbeat_period": TM.HEARTBEAT_PERIOD, "clocks.period": TM.CLOCK_PERIOD,
         "clocks.phase": TM.CLOCK_PHASE}[name]
    if not name.startswith("clocks."):
        assert getattr(FreeRunning(), name) == f.default
    bad = (f.high or 0.0) * 2 + 1.0
    section = {"clocks": {"leader": {f.name: bad}}} if name.startswith("clocks.") else {f.name: bad}
    why = f.problem(bad)
    assert why is not None
    with pytest.raises(ScenarioError) as info:
        parse_scenario(dict(load_scenario(PAPER_SCENARIO).document, free_running=section))
    path = f"free_running.clocks.leader.{f.name}" if name.startswith("clocks.") else f"free_running.{name}"
    assert (path, why) in info.value.problems
    decls = {d.name: d for d in (TM.MAX_INPUT_AGE_PARAM, TM.START_LEAD_PARAM, *TM.timing_decls())}
    decl = decls.get({"clocks.period": "timing.period", "clocks.phase": "timing.phase"}.get(name, name))
    if decl is not None:  # the node parameter: the field's range (a clock's period: 0 for "the control period")
        bounds = f.bounds()
        assert decl.high == (bounds[1] if bounds is not None else f.high)
        assert decl.default == (0.0 if name == "clocks.period" else f.default)


def test_free_running_round_trips_through_the_scenario() -> None:
    sc = load_scenario(PAPER_SCENARIO)
    fr = sc.free_running.with_overrides(heartbeat_period=0.5, max_input_age=0.8, publish="every_step")
    again = sc.with_free_running(fr)
    assert again.free_running == fr
    assert FreeRunning().with_overrides(publish=None) == FreeRunning()
    with pytest.raises(ValueError, match="max_input_age"):
        sc.free_running.with_overrides(heartbeat_period=5.0)


@pytest.mark.parametrize("args, flag", [
    (["--publish", "every_step"], "--publish"),
    (["--mode", "free", "--rate", "2"], "--rate"),
    (["--mode", "free", "--heartbeat", "3"], "max_input_age"),
])
def test_run_cli_refuses_free_mode_options_that_do_not_fit(args: list[str], flag: str, tmp_path: object) -> None:
    proc = subprocess.run([sys.executable, str(REPO_ROOT / "scripts" / "run.py"), str(PAPER_SCENARIO), *args,
                           "--prepare-only", "--run-dir", str(tmp_path) + "/run"],  # type: ignore[operator]
                          capture_output=True, text=True, timeout=120, cwd=REPO_ROOT)
    assert proc.returncode == 2, proc.stderr
    assert flag in proc.stderr
