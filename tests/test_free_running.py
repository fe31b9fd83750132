"""The free-running mode end to end: own clocks, q sent only on change, the check of its bag.

* a short free-running run of the paper example tracks, its bag passes the
  free-running invariants (every published q is the quantizer's value at its
  sample and no change went unpublished; every controller output recomputed
  bit for bit from the inputs it held), q messages are fewer than the ticks
  and each is a change or a heartbeat; and the check fails when a recorded
  value is altered or a q message is dropped;
* a leader that goes silent is reported stale by the controllers that use it
  within max_input_age (plus a tick), and Ctrl-C then leaves a complete bag;
* a controller and a quantizer killed and respawned (process per node, one
  namespace per vessel) from their spares rejoin once their edges are matched,
  resume from the recorded state, the check verifies every tick after it and
  names the window they were down with its length, and the fleet tracks.

Every wait is bounded; each test has its own ROS_DOMAIN_ID.
"""

from __future__ import annotations

import signal
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fleet_analysis.verdict import EXIT_PARTIAL
from ros_harness import EXIT_OK, PAPER_SCENARIO, LiveRun, RosProbe, assert_free_run_tracks, claim_domain, run_cli
from test_multihost import netns_tag  # noqa: F401 - the fixture: no namespace of a test left behind

pytest.importorskip("rclpy")

FREE_ARGS = ["--mode", "free", "--no-report", "--quiet"]
PLANT = "vessel_sim"  # the built-in plant node (its process log with --group node: logs/<ns>.<node>.log)


def _check(run_dir: Path) -> Any:
    from fleet_analysis.check import analyse_free_run

    rep = analyse_free_run(run_dir)
    assert rep is not None, "the bag was not recognised as free-running"
    return rep


def assert_a_flipped_tau_bit_fails(run: Any, topic: str, column: int) -> None:
    """(d) fails on ``run`` with the lowest bit of one tau component flipped mid-run (``run`` is restored)."""
    from fleet_analysis import free_invariants

    tau = run.streams[topic]
    bad_values = tau.values.copy()
    bad_values.view(np.uint64)[len(bad_values) // 2, column] ^= np.uint64(1)
    run.streams[topic] = replace(tau, values=bad_values)
    inv_d, _, _ = free_invariants.check_controllers(run)
    run.streams[topic] = tau
    assert not inv_d.passed and topic in inv_d.reason, inv_d.reason


def _copy_run(run: Any) -> Any:
    """A copy of a FreeRun that a restart can be applied to (fleet_analysis.restarts) leaving ``run`` as it is."""
    return replace(run, streams=dict(run.streams), set_aside=dict(run.set_aside), notes=list(run.notes),
                   windows={k: list(v) for k, v in run.windows.items()},
                   controllers={k: replace(c, resumes=dict(c.resumes)) for k, c in run.controllers.items()})


def assert_an_input_of_a_down_window_is_named_not_failed(run: Any) -> Any:
    """A restart of /vessel_1/controller put into ``run`` in memory: killed at a tick whose alpha vessel_2's
    controller used and whose tau never left (the tick half done), back 0.3 s later. (d) checks vessel_2's tick
    from the alpha the dead process recorded (set aside); with that alpha gone from the bag too, the tick is
    named not verifiable (in the down window), and (d) still passes; the same alpha missing with no down window
    fails. Returns the result of the case named not verifiable, and its run."""
    from fleet_analysis import free_invariants
    from fleet_analysis.free_load import Stream
    from fleet_analysis.restarts import Restart, apply_restart

    ct2 = run.controllers["vessel_2"]
    col = ct2.topics.index("/vessel_1/alpha")
    ticks1 = run.controllers["vessel_1"].ticks
    # a tick of vessel_1 mid-run whose alpha vessel_2 used
    used = [int(s) for s in ct2.inputs[len(ct2.ticks) // 2:, col].tolist() if s in set(ticks1.tolist())]
    s = used[0]
    back = int(ticks1[np.searchsorted(ticks1, s + 300_000_000)])
    th = run.streams["/vessel_1/thetahat"] if "/vessel_1/thetahat" in run.streams else None
    state = {"thetahat": repr(float(th.values[th.stamps == back][0, 0]))} if th is not None else {}
    if th is None:  # thetahat not published: the value (d) recomputes for that tick
        free_invariants.check_controllers(run)
        rec = run.recomputed_thetahat["vessel_1"]
        state = {"thetahat": repr(float(rec.values[rec.stamps == back][0, 0]))}
    restart = Restart("/vessel_1/controller", killed_ns=s + 1, from_ns=back, state=state)

    def without(r: Any, topic: str, table: str = "streams") -> None:
        where = getattr(r, table)
        st = where[topic]
        where[topic] = Stream(st.stamps[st.stamps != s], st.values[st.stamps != s])

    killed = _copy_run(run)
    without(killed, "/vessel_1/tau")  # the tick half done: its tau never left
    apply_restart(killed, restart)
    assert s in killed.set_aside["/vessel_1/alpha"].stamps
    inv, checked, _ = free_invariants.check_controllers(killed)
    assert inv.passed and "not verifiable" not in inv.reason, inv.reason  # checked from the set-aside alpha
    without(killed, "/vessel_1/alpha", "set_aside")  # the neighbour got it, the bag did not
    inv_blind, checked_blind, _ = free_invariants.check_controllers(killed)
    assert inv_blind.passed, inv_blind.reason
    assert "not verifiable" in inv_blind.reason and "/vessel_2/controller" in inv_blind.reason, inv_blind.reason
    assert inv_blind.details["unverifiable"] and checked_blind < checked, (checked_blind, checked)
    lost = _copy_run(run)  # the same alpha missing, no restart: a failure
    without(lost, "/vessel_1/alpha")
    inv_lost, _, when = free_invariants.check_controllers(lost)
    assert not inv_lost.passed and "/vessel_1/alpha" in inv_lost.reason and "is not in the bag" in inv_lost.reason
    return inv_blind, killed


def test_free_run_tracks_sends_q_on_change_and_its_bag_checks(tmp_path: Path, request: Any) -> None:
    from fleet_analysis import free_invariants

    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "free"
    duration = 6.0
    result = run_cli(PAPER_SCENARIO, [*FREE_ARGS, "--duration", str(duration), "--group", "vessel",
                                      "--run-dir", str(run_dir), "--domain", str(domain)],
                     domain=domain, timeout=240)
    assert result.returncode == EXIT_OK, result.describe()
    assert "every topic of the run is recorded" in result.stderr, result.describe()
    # per vessel: the on-board chain runs in the plant's tick (fleet_runtime.chain), every topic still published
    for ns in ("vessel_1", "vessel_2", "vessel_3"):
        log = (run_dir / "logs" / f"{ns}.log").read_text(encoding="utf-8")
        assert "on board: plant -> quantizer -> controller in the plant's tick" in log, log[-2000:]
    rep = _check(run_dir)
    assert [r.passed for r in rep.invariants[:3]] == [True, True, True], [r.reason for r in rep.invariants]
    assert rep.verdict.complete and rep.exit_code == EXIT_OK, rep.verdict.headline  # every tick was checked
    for topic in ("eta", "vbar", "v", "q_eta", "q_vbar", "tau", "alpha", "alpha_dot", "e1", "e2", "thetahat",
                  "input_stamps"):
        assert rep.run.bag.topics[f"/vessel_2/{topic}"].count > 0, topic

    # bounded tracking error after the transient, close to the lockstep run's
    # 200 plant samples are due in [4, 6] s; a loaded host may skip a few ticks
    # margin 50 % over the lockstep (in-process) error, as tests/test_multihost.py: measured ratio 0.9-1.2,
    # idle or beside two busy cores
    # at least half of the last 2 s's 200 plant samples: a plant starved of CPU misses ticks (126 of 200 in a
    # fresh-clone CI run at load average 20), one that stalls delivers none
    assert_free_run_tracks(rep, settle_s=4.0, min_samples=100, margin=1.5)

    # the quantizers sent fewer messages than samples, each one a change or a heartbeat
    for ns, c in rep.quantizer_counts.items():
        for leaf in ("q_eta", "q_vbar"):
            sent, changes, repeats = c[f"{leaf}_messages"], c[f"{leaf}_changes"], c[f"{leaf}_heartbeats"]
            assert sent < c["samples"], f"{ns} {leaf}: {sent} messages for {c['samples']} samples"
            assert sent == changes + repeats, f"{ns} {leaf}: {sent} != {changes} changes + {repeats} heartbeats"
            # heartbeats every second, also during the start-up wait before fleet time 0
            assert repeats <= duration + 20, f"{ns} {leaf}: {repeats} repeats"
        assert c["q_eta_messages"] < 0.3 * c["samples"], c

    # the check can fail: one bit of one tau, and one dropped q change
    run = rep.run
    assert_a_flipped_tau_bit_fails(run, "/vessel_2/tau", 0)
    q = run.streams["/vessel_1/q_eta"]
    # a change (not a heartbeat) whose sample no other message carries: a heartbeat due right after a
    # change repeats it with the same stamp, and then the change is still in the bag
    stamps, count = np.unique(q.stamps, return_counts=True)
    alone = np.isin(q.stamps, stamps[count == 1])
    change = 1 + int(np.flatnonzero((q.values[1:] != q.values[:-1]).any(axis=1) & alone[1:])[0])
    run.streams["/vessel_1/q_eta"] = replace(q, stamps=np.delete(q.stamps, change),
                                             values=np.delete(q.values, change, axis=0))
    inv_b, _, when = free_invariants.check_quantizers(run)
    assert not inv_b.passed and "is not in the bag" in inv_b.reason and when == q.stamps[change]
    run.streams["/vessel_1/q_eta"] = q
    # a recorder that says it lost samples, a vessel_1 vbar sample lost late in the run and, earlier, a q_eta
    # message its rule does not send: (b) stops at vessel_1's unpaired samples (it cannot replay them) and never
    # sees the early one; the part before the unpaired sample is checked again and cut again at it (CI, stop
    # 29: (b) FAILED "not in the bag" on the part the check had kept as clean); the verdict PARTIAL up to it
    lossy = _copy_run(run)
    lossy.lost = {"/vessel_1/vbar": 1}
    vbar, eta_stamps = run.streams["/vessel_1/vbar"], run.streams["/vessel_1/eta"].stamps
    late = len(vbar.stamps) * 3 // 4
    lossy.streams["/vessel_1/vbar"] = replace(vbar, stamps=np.delete(vbar.stamps, late),
                                              values=np.delete(vbar.values, late, axis=0))
    odd = int(eta_stamps[(eta_stamps > q.stamps[len(q.stamps) // 4]) & ~np.isin(eta_stamps, q.stamps)][0])
    k = int(np.searchsorted(q.stamps, odd))
    lossy.streams["/vessel_1/q_eta"] = replace(q, stamps=np.insert(q.stamps, k, odd),
                                               values=np.insert(q.values, k, q.values[k - 1], axis=0))
    assert odd < vbar.stamps[late]
    results, _, checked = free_invariants.check_invariants(lossy)
    assert all(r.passed for r in results), [r.reason for r in results]
    assert checked.checked_until_ns == odd, (checked.checked_until_ns, odd, int(vbar.stamps[late]))
    # a tick that used an input of a down window the bag lacks: named, not failed; the chain goes on from the
    # thetahat_dot it recorded, so the verdict stays complete
    inv_d, _ = assert_an_input_of_a_down_window_is_named_not_failed(run)
    assert not inv_d.details["unchecked"], inv_d.details


def test_a_free_run_without_the_derived_topics_checks_every_tick(tmp_path: Path, request: Any) -> None:
    """--no-publish-derived in the free-running mode: e1, e2, thetahat, v are neither published nor recorded;
    (d) recomputes tau, alpha and alpha_dot of every tick with thetahat stepped over the ticks' times, and a
    flipped bit of tau fails it."""
    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "free"
    result = run_cli(PAPER_SCENARIO, [*FREE_ARGS, "--duration", "3", "--group", "all", "--no-publish-derived",
                                      "--run-dir", str(run_dir), "--domain", str(domain)],
                     domain=domain, timeout=240)
    assert result.returncode == EXIT_OK, result.describe()
    rep = _check(run_dir)
    assert not {t for t in rep.run.bag.topics if t.rsplit("/", 1)[-1] in ("e1", "e2", "thetahat", "v")}
    assert [r.passed for r in rep.invariants[:3]] == [True, True, True], [r.reason for r in rep.invariants]
    assert rep.verdict.complete and rep.exit_code == EXIT_OK, rep.verdict.headline
    assert "e1, e2, thetahat not published" in rep.invariants[1].reason
    ticks = sum(len(c.ticks) for c in rep.run.controllers.values())
    assert f"{ticks} controller ticks recomputed" in rep.invariants[1].reason, (ticks, rep.invariants[1].reason)
    assert_a_flipped_tau_bit_fails(rep.run, "/vessel_3/tau", 1)
    # without thetahat recorded, a tick of a down window not verifiable ends vessel_2's chain: NOT checked, PARTIAL
    inv_d, killed = assert_an_input_of_a_down_window_is_named_not_failed(rep.run)
    assert inv_d.details["unchecked"] and "/vessel_2/controller from" in inv_d.details["unchecked"][0], inv_d.details
    partial = replace(rep, run=killed, invariants=[rep.invariants[0], inv_d, *rep.invariants[2:]])
    assert not partial.verdict.complete and partial.exit_code == EXIT_PARTIAL, partial.verdict.headline


def test_silent_leader_is_reported_stale_and_ctrl_c_leaves_a_complete_bag(tmp_path: Path, request: Any) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from fleet_ros.qos import DIAGNOSTICS_QOS

    domain = claim_domain(request.node.nodeid)
    max_age = 0.4
    run_dir = tmp_path / "silent"
    with LiveRun(PAPER_SCENARIO, run_dir, domain=domain,
                 args=[*FREE_ARGS, "--duration", "120", "--group", "vessel", "--heartbeat", "0.2",
                       "--max-input-age", str(max_age)]) as live, RosProbe(domain) as probe:
        reports: list[tuple[str, str, dict[str, str]]] = []

        def on_diag(msg: Any) -> None:
            for s in msg.status:
                reports.append((s.name, s.message, {kv.key: kv.value for kv in s.values}))

        probe.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, DIAGNOSTICS_QOS)
        probe.spin_until(lambda: any(n == "/vessel_1/controller" and m == "running" for n, m, _ in reports),
                         90, what=lambda: f"vessel_1's controller running\n{live.describe()}")
        request_ = SetParameters.Request(parameters=[Parameter(
            name="silent", value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=True))])
        response = probe.call(SetParameters, "/leader/leader/set_parameters", request_)
        assert response.results[0].successful
        start = len(reports)

        def stale_report() -> tuple[str, str, dict[str, str]] | None:
            for r in reports[start:]:
                if r[0] == "/vessel_1/controller" and "/leader/p0" in r[1] and r[1].startswith("stale"):
                    return r
            return None

        name, message, values = probe.spin_until(stale_report, 30, what=lambda: f"a stale report\n{live.describe()}")
        age = float(values["age /leader/p0"])
        # reported at the first tick after the limit: at most one period (plus jitter) late
        assert max_age < age <= max_age + 0.15, f"reported at age {age} s: {message}"
        assert live.stop(signal.SIGINT) == 130, live.describe()
    rep = _check(run_dir)
    assert [r.passed for r in rep.invariants[:3]] == [True, True, True], [r.reason for r in rep.invariants]
    # stopped by Ctrl-C long before its 120 s: every tick up to the stop holds, the rest was not run (PARTIAL)
    assert not rep.verdict.complete and rep.exit_code == EXIT_PARTIAL, rep.verdict.headline
    assert "the run was stopped before its duration" in (rep.verdict.unchecked or ""), rep.verdict.headline
    stale = {ns: ct.stale_ticks for ns, ct in rep.run.controllers.items()}
    assert stale["vessel_1"] > 0 and stale["vessel_3"] > 0, stale  # b_i > 0: they use p0
    assert stale["vessel_2"] == 0, stale  # no leader input: nothing stale
    # no windup while blind: every stale tick is recorded as not adapting, and thetahat stands still over the
    # ticks after one ((d) above recomputed the chain with exactly that)
    ct = rep.run.controllers["vessel_1"]
    assert ct.adapt is not None
    stale_ticks = np.flatnonzero(~ct.adapt)
    assert len(stale_ticks) >= ct.stale_ticks > 0, (len(stale_ticks), ct.stale_ticks)
    th = rep.run.streams["/vessel_1/thetahat"]
    idx, found = th.lookup(ct.ticks[stale_ticks[stale_ticks + 1 < len(ct.ticks)] + 1])
    before, _ = th.lookup(ct.ticks[stale_ticks[stale_ticks + 1 < len(ct.ticks)]])
    assert found.all() and (th.values[idx, 0].view(np.uint64) == th.values[before, 0].view(np.uint64)).all()


def test_a_starved_recorder_is_reported_and_the_check_stops_at_the_gap(tmp_path: Path, request: Any) -> None:
    """The recorder frozen (SIGSTOP: a CPU-starved process) while the fleet runs 0.8 s: it loses samples, DDS
    reports them, the bag says so, and the check verifies the run up to the first discrepancy."""
    import os

    from geometry_msgs.msg import WrenchStamped

    from fleet_ros.qos import INPUT_QOS

    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "starved"
    with LiveRun(PAPER_SCENARIO, run_dir, domain=domain,
                 args=[*FREE_ARGS, "--duration", "10", "--group", "vessel"]) as live, RosProbe(domain) as probe:
        taus: list[int] = []
        probe.node.create_subscription(WrenchStamped, "/vessel_1/tau", lambda m: taus.append(m.header.stamp.sec),
                                       INPUT_QOS)
        probe.spin_until(lambda: len(taus) >= 100, 120, what=lambda: f"the fleet running\n{live.describe()}")
        recorder = live.node_process("fleet_runtime.recorder")
        os.kill(recorder.pid, signal.SIGSTOP)
        try:  # the stimulus: 80 control ticks (0.8 s) without the recorder
            frozen_at = len(taus)
            probe.spin_until(lambda: len(taus) >= frozen_at + 80 or not live.running(), 60, what="80 more ticks")
        finally:
            os.kill(recorder.pid, signal.SIGCONT)
        assert live.wait(120) == EXIT_OK, live.describe()
    rep = _check(run_dir)
    assert sum(rep.run.lost.values()) > 0, "the recorder reported no lost sample although it was frozen for 0.8 s"
    assert all(r.passed for r in rep.invariants), [r.reason for r in rep.invariants]
    assert all("incomplete recording" in r.reason for r in rep.invariants), [r.reason for r in rep.invariants]
    assert any(n.startswith("incomplete recording") for n in rep.run.notes), rep.run.notes
    # the invariants hold on the part checked, and the verdict says the rest was not: PARTIAL, exit 3
    assert not rep.verdict.complete and rep.exit_code == EXIT_PARTIAL, rep.verdict.headline
    assert rep.verdict.headline.startswith("PARTIAL") and "NOT checked: t = " in rep.verdict.headline


@pytest.mark.xfail(reason="issue 23 item 3 target (20 of 20 beside a busy core) not counted yet with the loop's "
                          "priority (free_running.nice; docs/free_running.md, The loop's priority beside a loaded "
                          "machine: 10 of 10 restarts of the issue's command tracked there, at load average 8-21); "
                          "at normal priority 4 of 10 had, the others diverged at the start (the loop delay past "
                          "the law's 40 ms) or after a restart 1.5-2.2 s long",
                   strict=False)
@pytest.mark.parametrize("victim", ["/vessel_1/controller", "/vessel_3/quantizer"])
def test_a_free_running_respawn_rejoins_resumes_and_checks(tmp_path: Path, request: Any, netns_tag: str,
                                                           victim: str) -> None:
    """A controller or quantizer killed at 5 s (the fleet has converged) and respawned, process per node, one
    network namespace per vessel: the new process (the spare started with the run, fleet_ros.spare) acts only
    once its edges are matched again, resumes from the state recorded (the bag says which), the check verifies
    every tick after it from there (a resumed thetahat one ulp off fails (d)) and shows the window it was down,
    named with its length, and the fleet tracks again after it.

    The bounds. Down: at most 1.5 s (measured beside a busy core, bench_starts.py: 0.43-1.47 s for a controller,
    0.57-2.24 s for a quantizer; a fresh process took 3-4 s on a loaded machine): offline (the in-process law with the controller cut, its
    plant holding the last tau 0.5 s, then zero) the paper example diverged after outages of 1.5-2 s when the
    last tau before the kill was one of the large ones a loaded free-running run produces, and recovered from
    1 s ones. Tracking: in the outage the hull coasts (0.36 m off after 1.3 s down, measured) and the law
    brings it back in about a second (measured: within the lockstep run's error 1 s after the resume), so from
    2 s after the resume on each follower's error is within 1.5x the lockstep run's largest error over the same
    window: the bound the start itself meets 4 s after fleet time 0 (test_free_run_tracks_...)."""
    from fleet_analysis import free_invariants

    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "free"
    result = run_cli(PAPER_SCENARIO, [*FREE_ARGS, "--duration", "12", "--group", "node", "--hosts", "per-vessel",
                                      "--fault", f"kill:node={victim},at=5", "--respawn",
                                      "--run-dir", str(run_dir), "--domain", str(domain)],
                     domain=domain, timeout=300, cwd=tmp_path)
    assert result.returncode == EXIT_OK, result.describe()
    assert f"respawned {victim}" in result.stderr and "its spare" in result.stderr, result.describe()
    rep = _check(run_dir)
    assert all(r.passed for r in rep.invariants), [r.reason for r in rep.invariants]
    assert rep.verdict.complete and rep.exit_code == EXIT_OK, rep.verdict.headline
    down = [n for n in rep.run.notes if n.startswith(f"{victim} down from ")]
    assert len(down) == 1 and "respawned, resumed from " in down[0], rep.run.notes
    state = "thetahat = " if victim.endswith("controller") else "memory = "
    assert state in down[0], down[0]
    resumed = next(w for ws in rep.run.windows.values() for w in ws if w.node == victim)
    assert resumed.end_ns is not None and 5e9 < resumed.end_ns < 9e9, resumed
    down_s = (resumed.end_ns - resumed.start_ns) / 1e9
    print(down[0])
    assert f"({down_s:.3f} s down)" in down[0], down[0]  # named with its length
    assert down_s < 1.5, down[0]
    assert_free_run_tracks(rep, settle_s=resumed.end_ns / 1e9 + 2.0, min_samples=200, margin=1.5)
    if victim.endswith("controller"):  # its plant held the last tau for tau_timeout, then applied zero, until the new one
        plant_log = (run_dir / "logs" / f"vessel_1.{PLANT}.log").read_text(encoding="utf-8")
        zero = "(tau_timeout 0.5 s): applying zero" in plant_log
        # down well past tau_timeout: zero applied; down less (a respawn of 0.36 s was seen): the plant may have
        # held the last tau throughout; zero applied either way means the new tau was heard again
        assert zero or down_s < 0.5 + 0.1, plant_log[-2000:]
        assert not zero or "tau heard again at fleet time" in plant_log, plant_log[-2000:]
        # (d) starts the chain from the recorded resume: one ulp off there fails it
        ct = rep.run.controllers["vessel_1"]
        (first, value), = ct.resumes.items()
        ct.resumes[first] = float(np.nextafter(value, np.inf))
        inv_d, _, when = free_invariants.check_controllers(rep.run)
        assert not inv_d.passed and when == ct.ticks[first], (inv_d.reason, when, ct.ticks[first])
