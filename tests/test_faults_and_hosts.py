"""Fault declarations (fleet_core.faults), the scenario's faults: hook, hosts files, quantizer resume.

Pure Python, no ROS, no namespaces: the parsing and validation a user meets
first, with every error naming its field, and the exact resume of a
hysteresis quantizer from its last output.
"""

from __future__ import annotations


import numpy as np
import pytest
import yaml

from fleet_core.errors import QuantizerError, ScenarioError
from fleet_core.faults import FAULT_KINDS, Fault, FaultError, link_faults_of, parse_cli_fault, parse_faults
from fleet_core.params import quantizer_from_parameters, quantizer_parameters
from fleet_core.quantizers import HysteresisQuantizer
from fleet_core.scenario import parse_scenario

from fleet_bringup.hosts import HostsError, from_document, host_names, per_vessel

NODES = [("/leader/leader", "leader"), ("/vessel_1/vessel_sim", "vessel_1"), ("/vessel_1/controller", "vessel_1"),
         ("/vessel_2/vessel_sim", "vessel_2"), ("/vessel_2/controller", "vessel_2"), ("/recorder", "recorder"),
         ("/monitor", "monitor"), ("/lockstep", "lockstep")]


def test_faults_parse_with_their_fields() -> None:
    faults = parse_faults([
        {"kind": "loss", "host": "all", "percent": 5},
        {"kind": "rate", "host": "vessel_1", "kbit": 64},
        {"kind": "delay", "host": "vessel_2", "ms": 20},
        {"kind": "partition", "host": "vessel_2", "start": 10, "end": 20},
        {"kind": "kill", "node": "/vessel_1/controller", "at": 3},
        {"kind": "leader_silent", "start": 1, "end": 2.5},
    ])
    assert faults == (
        Fault("loss", host="all", percent=5.0), Fault("rate", host="vessel_1", kbit=64.0),
        Fault("delay", host="vessel_2", ms=20.0, jitter_ms=0.0),
        Fault("partition", host="vessel_2", start=10.0, end=20.0),
        Fault("kill", node="/vessel_1/controller", at=3.0), Fault("leader_silent", start=1.0, end=2.5),
    )
    assert [f.describe() for f in faults] == [
        "loss 5 % on host all", "rate 64 kbit/s on host vessel_1", "delay 20 ms +- 0 ms on host vessel_2",
        "partition of host vessel_2 over [10, 20] s", "kill /vessel_1/controller at 3 s",
        "leader silent over [1, 2.5] s"]
    assert parse_faults(None) == ()


def test_every_bad_field_is_named() -> None:
    with pytest.raises(FaultError) as err:
        parse_faults([
            {"kind": "loss", "host": "all", "percent": 101},
            {"kind": "rate", "host": "a", "kbit": 0},
            {"kind": "partition", "host": "a", "start": 5, "end": 5},
            {"kind": "kill", "node": "vessel_1/controller", "at": -1},
            {"kind": "delay", "host": "a", "ms": 1, "colour": "red"},
            {"kind": "warp"},
            {"kind": "loss", "host": "a"},
            "loss",
        ])
    text = str(err.value)
    for part in ("faults[0].percent: must lie in [0, 100], got 101",
                 "faults[1].kbit: must lie in (0, 1e+07], got 0",
                 "faults[2].end: must be > start (5), got 5",
                 "faults[3].node: expected a fully qualified node name", "faults[3].at: must be >= 0, got -1",
                 "faults[4].colour: unknown field for kind delay",
                 f"faults[5].kind: expected one of {', '.join(FAULT_KINDS)}, got 'warp'",  # (every kind, in order)
                 "faults[6].percent: required for kind loss",
                 "faults[7]: expected a mapping with a kind"):
        assert part in text, text
    with pytest.raises(FaultError, match="expected a list"):
        parse_faults({"kind": "loss"})


def test_command_line_faults() -> None:
    assert parse_cli_fault("loss:host=all,percent=5") == {"kind": "loss", "host": "all", "percent": 5.0}
    assert parse_cli_fault("kill:node=/vessel_1/controller,at=2") == {
        "kind": "kill", "node": "/vessel_1/controller", "at": 2.0}
    assert parse_faults([parse_cli_fault("leader_silent:start=1,end=2")]) == (Fault("leader_silent", start=1.0, end=2.0),)
    with pytest.raises(FaultError, match="expected key=value, got 'percent'"):
        parse_cli_fault("loss:host=all,percent")


def test_a_named_host_overrides_all() -> None:
    faults = parse_faults([{"kind": "loss", "host": "b", "percent": 20}, {"kind": "loss", "host": "all", "percent": 5},
                           {"kind": "rate", "host": "a", "kbit": 16}])
    assert link_faults_of(faults, ["a", "b", "c"]) == {"a": {"loss": 5.0, "kbit": 16.0}, "b": {"loss": 20.0},
                                                       "c": {"loss": 5.0}}


def test_scenario_faults_section_is_validated(paper_scenario: object) -> None:
    doc = dict(paper_scenario.document)  # type: ignore[attr-defined]
    doc["faults"] = [{"kind": "loss", "host": "all", "percent": 5}]
    assert parse_scenario(doc).document["faults"] == doc["faults"]
    doc["faults"] = [{"kind": "loss", "host": "all", "percent": -1}]
    with pytest.raises(ScenarioError, match=r"faults\[0\]\.percent: must lie in \[0, 100\]"):
        parse_scenario(doc)


# --- hosts ----------------------------------------------------------------------------------


def test_per_vessel_hosts() -> None:
    mapping = per_vessel(NODES)
    assert mapping == {"/leader/leader": "leader", "/vessel_1/vessel_sim": "vessel_1",
                       "/vessel_1/controller": "vessel_1", "/vessel_2/vessel_sim": "vessel_2",
                       "/vessel_2/controller": "vessel_2", "/recorder": "shore", "/monitor": "shore",
                       "/lockstep": "shore"}
    assert host_names(mapping) == ["leader", "vessel_1", "vessel_2", "shore"]


def test_hosts_file_groups_nodes_and_names_its_errors() -> None:
    doc = yaml.safe_load("hosts: {boat: [vessel_1, vessel_2], coast: [leader, /lockstep]}")
    mapping = from_document(doc, NODES)
    assert mapping["/vessel_2/controller"] == "boat" and mapping["/lockstep"] == "coast"
    assert mapping["/recorder"] == "shore"  # infrastructure not placed goes ashore
    with pytest.raises(HostsError) as err:
        from_document({"hosts": {"boat": ["vessel_1", "/vessel_1/controller"], "other": ["/vessel_1/controller"],
                                 "9x": ["leader"], "empty": []}}, NODES)
    text = str(err.value)
    for part in ("hosts.other[0]: /vessel_1/controller is already on host boat", "hosts.9x: host names must match",
                 "hosts.empty: expected a non-empty list", "node /vessel_2/controller is on no host"):
        assert part in text, text
    with pytest.raises(HostsError, match="single key 'hosts'"):
        from_document({"boat": ["vessel_1"]}, NODES)


# --- resuming a quantizer ---------------------------------------------------------------------


def test_memory_from_the_last_output_resumes_the_quantizer_exactly(paper_scenario: object) -> None:
    params = quantizer_parameters(paper_scenario, 0)  # type: ignore[arg-type]
    live = quantizer_from_parameters(params)
    rng = np.random.default_rng(7)
    states = np.cumsum(rng.normal(0.0, 0.05, (600, 6)), axis=0)
    for row in states[:300]:
        out = live(tuple(row[:3]), tuple(row[3:]))
    resumed = quantizer_from_parameters({**params, "initial_memory": live.memory_for(*out)})
    assert resumed.memory() == live.memory()
    for row in states[300:]:
        a, b = live(tuple(row[:3]), tuple(row[3:])), resumed(tuple(row[:3]), tuple(row[3:]))
        assert np.array(a[0] + a[1]).view(np.uint64).tolist() == np.array(b[0] + b[1]).view(np.uint64).tolist()


def test_code_of_refuses_values_outside_the_output_set() -> None:
    q = HysteresisQuantizer(0.02, 0.05)
    assert q.code_of(0.0) == 0
    assert q.code_of(q.level_value(-7)) == -7 and q.code_of(q.level_value(12)) == 12
    with pytest.raises(QuantizerError, match="not an output"):
        q.code_of(0.03)
    with pytest.raises(QuantizerError, match="not an output"):
        q.code_of(0.001)


def test_a_rate_limit_comes_on_at_one_instant_and_never_on_exempt_traffic() -> None:
    """Until the last rule every packet takes the unlimited class; the exemption's filter precedes the catch-all
    (with the limited class as htb's default, the recorder's traffic crossed it before its filter existed)."""
    from fleet_bringup.link_faults import shaping_commands

    cmds = shaping_commands("eth0", 1000, "10.0.0.5", "dst")
    assert cmds[0][-2:] == ["default", "10"], cmds[0]
    assert ["rate", "10gbit"] == cmds[1][-2:]
    assert "1000kbit" in cmds[2]
    exempt, catch_all = cmds[-2], cmds[-1]
    assert exempt[exempt.index("dst") + 1] == "10.0.0.5/32" and exempt[-1] == "1:10"
    assert catch_all[catch_all.index("match"):] == ["match", "u32", "0", "0", "flowid", "1:20"]
    assert exempt[exempt.index("prio") + 1] < catch_all[catch_all.index("prio") + 1]
    assert not any(c[-1] == "1:20" for c in cmds[:-1] if c[1] == "filter")
    assert shaping_commands("eth0", 64, None, "dst") == [
        ["tc", "qdisc", "add", "dev", "eth0", "root", "tbf", "rate", "64kbit", "burst", "1600", "latency", "100ms"]]


# --- the table of fault kinds (fleet_core.faults.FAULT_KINDS) and the handlers of their actions ---------------


def test_every_action_of_the_table_has_its_handler_and_windows_are_checked() -> None:
    from fleet_core.faults import FAULT_KINDS
    from fleet_bringup.fault_actions import HANDLERS, handler_of

    for kind in FAULT_KINDS.values():
        assert type(kind.action) in HANDLERS, f"{kind.name}: no handler for {type(kind.action).__name__}"
        names = {f.name for f in kind.fields}
        assert not kind.action.window or {"start", "end"} <= names, kind.name
        entry = {"kind": kind.name, **({kind.target: "/vessel_1/controller" if kind.target == "node" else "a"}
                                       if kind.target else {}),
                 **{f.name: (f.low if f.low is not None and not f.low_open else 1.0) + (1.0 if f.name == "end" else 0.0)
                    for f in kind.fields}}
        (fault,) = parse_faults([entry])
        assert fault.kind == kind.name and handler_of(fault) is HANDLERS[type(kind.action)]
        assert fault.describe()  # every value of the summary is a field of the kind


def test_a_new_kind_is_one_entry_and_reaches_its_hosts_environment() -> None:
    """A kind registered in the table (here a stand-in for a clock fault, with a HostSettings action) parses,
    describes itself, and sets its fields in the environment of its host's processes, or in a group of settings
    of its own that a part of the bring-up reads: no code but the entry."""
    from fleet_core.faults import FAULT_KINDS, FaultKind, HostSettings, host_environment, host_settings
    from fleet_core.kinds import Field

    kind = FaultKind("skew_test", "host", (Field("offset_ms", "offset", None), Field("drift_ppm", "drift", 0.0)),
                     HostSettings("environment", {"FLEET_TEST_OFFSET_MS": "offset_ms",
                                                  "FLEET_TEST_DRIFT_PPM": "drift_ppm"}),
                     "clock of {host} off by {offset_ms:g} ms", "test only")
    FAULT_KINDS.register(kind)
    try:
        faults = parse_faults([parse_cli_fault("skew_test:host=b,offset_ms=-25"),
                               {"kind": "skew_test", "host": "all", "offset_ms": 3, "drift_ppm": 40}])
        assert faults[0].describe() == "clock of b off by -25 ms"
        assert host_environment(faults, ["a", "b"]) == {
            "a": {"FLEET_TEST_OFFSET_MS": "3", "FLEET_TEST_DRIFT_PPM": "40"},
            "b": {"FLEET_TEST_OFFSET_MS": "-25", "FLEET_TEST_DRIFT_PPM": "0"}}  # the named host overrides all
        assert host_settings(faults, ["a", "b"], "clock") == {"a": {}, "b": {}}  # (another group)
        with pytest.raises(FaultError, match=r"faults\[0\]\.offset_ms: required for kind skew_test"):
            parse_faults([{"kind": "skew_test", "host": "a"}])
    finally:
        del FAULT_KINDS._by_name["skew_test"]


def test_a_fault_kind_cannot_be_registered_twice() -> None:
    from fleet_core.faults import FAULT_KINDS

    with pytest.raises(ValueError, match="registered twice"):
        FAULT_KINDS.register(FAULT_KINDS["loss"])


def test_respawn_is_refused_for_a_quantizer_whose_memory_does_not_follow_from_its_output(
        paper_scenario: object, tmp_path: object) -> None:
    """QuantizerKind.resumable: a killed zooming quantizer cannot be resumed from its last values (refused before
    the start, by the kill's handler); a hysteresis one can."""
    from fleet_bringup.fault_plan import check_faults
    from fleet_bringup.processes import plan_children
    from fleet_bringup.rundir import prepare_run

    kill = parse_faults([{"kind": "kill", "node": "/vessel_1/quantizer", "at": 1}])
    for section, refused in (({"kind": "zooming", "step_min": 0.001, "levels": 64, "zoom": 2, "zoom_steps": 12}, True),
                             (None, False)):
        doc = dict(paper_scenario.document)  # type: ignore[attr-defined]
        if section is not None:
            doc["quantizer"] = section
        plan = prepare_run(parse_scenario(doc), tmp_path / f"run_{refused}", steps=10)  # type: ignore[operator]
        problems = check_faults(kill, plan, plan_children(plan, "node"), hosts=None, respawn=True)
        assert any("cannot resume this quantizer" in p for p in problems) == refused, problems


def test_a_kind_limited_to_some_run_modes_is_refused_in_the_others(paper_scenario: object, tmp_path: object) -> None:
    """FaultKind.modes: checked for every kind before the start (a clock fault, say, exists only free-running)."""
    from fleet_core.faults import FAULT_KINDS, FaultKind, HostSettings
    from fleet_core.kinds import Field
    from fleet_bringup.fault_plan import check_faults
    from fleet_bringup.processes import plan_children
    from fleet_bringup.rundir import prepare_run

    FAULT_KINDS.register(FaultKind("free_only_test", "host", (Field("x", "x", None),), HostSettings("test", {"x": "x"}),
                                   "x {x:g} on {host}", "test only", modes=("free",)))
    try:
        faults = parse_faults([{"kind": "free_only_test", "host": "a", "x": 1}])
        plan = prepare_run(paper_scenario, tmp_path / "run", steps=10)  # type: ignore[arg-type, operator]
        problems = check_faults(faults, plan, plan_children(plan, "node"), hosts=["a"], respawn=False)
        assert problems == ["fault 'x 1 on a': only in free runs (this one is lockstep)"]
    finally:
        del FAULT_KINDS._by_name["free_only_test"]
