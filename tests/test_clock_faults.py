"""The clock fault, and clocks that disagree across emulated hosts: measured in-band, corrected, shown by check.

The kind (fleet_core.faults, one entry of FAULT_KINDS): ``clock:host=NAME,offset_ms=X,drift_ppm=Y`` parses,
describes itself and gives its host the group of settings that fleet_bringup.clock_setup reads; a clock fault
that cannot be emulated (lockstep, the shore's reference clock, ``host=all``, no hosts) is refused before
anything starts (exit 2).

Free-running paper example over emulated hosts (``--hosts per-vessel``, network namespaces, the supervisor),
with the ``clock`` fault on two hosts: vessel_1's clock 50 ms behind the shore's, vessel_2's 80 ms ahead and
running fast (emulated by shifting every reading of the clock in the hosts' processes:
fleet_ros.time_source), 100 ppm as in the issue, 1000 ppm in the corrected run (CORRECTED_DRIFT_PPM).

* corrected (the default): every host's estimate, recorded in the bag, is within 1 ms of the injected offset
  at the time it holds over the whole run, its drift within the estimator's resolution; check passes; the
  fleet tracks within 1.3x of the same run without the faults;
* ``--no-clock-correction``: the offsets are still measured and recorded, and check fails naming the hosts
  (the (clocks) check: uncorrected offsets beyond the bound, and inputs used before their stamp).

Needs root and iproute2 (CI runs as root); each run on its own ROS domain and namespace tag.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="needs the ROS 2 venv: scripts/bootstrap.sh && . scripts/env.sh")

from ros_harness import EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK, PAPER_SCENARIO, claim_domain, run_cli  # noqa: E402

from test_multihost import netns_tag  # noqa: E402,F401 (the fixture: each run's namespaces, none left behind)

needs_hosts = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None,
                                 reason="multi-host runs need root and iproute2 (CI runs as root)")
pytestmark = [pytest.mark.timeout(600)]

RUN_TIMEOUT_S = 240.0
DURATION_S = 12.0
CLOCK_FAULTS = ("clock:host=vessel_1,offset_ms=-50", "clock:host=vessel_2,offset_ms=80,drift_ppm=100")
#: vessel_2's drift in the corrected run. The estimator resolves a drift only to about 4 x uncertainty / span
#: (a line through intervals of +- the uncertainty): the estimates of a 12 s run span 12-13 s, their uncertainty
#: is 0.3-0.5 ms here at load 7, so 100-160 ppm, and more on a slower machine. Against 100 ppm a drift estimated
#: as 0 would pass; against 1000 ppm it cannot (the bound below is at most half of it: an estimator patched to
#: report drift 0 failed it, |0 - 1000| > 109 ppm).
CORRECTED_DRIFT_PPM = 1000.0
CORRECTED_FAULTS = (CLOCK_FAULTS[0], f"clock:host=vessel_2,offset_ms=80,drift_ppm={CORRECTED_DRIFT_PPM:g}")


def test_the_clock_kind_parses_describes_itself_and_sets_its_hosts_clock() -> None:
    from fleet_bringup.clock_setup import clock_faults
    from fleet_core.faults import FaultError, host_environment, parse_cli_fault, parse_faults

    faults = parse_faults([parse_cli_fault(f) for f in CLOCK_FAULTS])
    assert [f.describe() for f in faults] == ["clock of host vessel_1 off by -50 ms, drift +0 ppm",
                                              "clock of host vessel_2 off by +80 ms, drift +100 ppm"]
    host_of = {"/vessel_1/controller": "vessel_1", "/vessel_2/controller": "vessel_2", "/fleet_clock": "shore"}
    assert clock_faults(faults, host_of) == {"vessel_1": (-50.0, 0.0), "vessel_2": (80.0, 100.0)}
    assert host_environment(faults, ["vessel_1", "vessel_2"]) == {}  # its own group, not the environment
    with pytest.raises(FaultError, match=r"faults\[0\]\.offset_ms: required for kind clock"):
        parse_faults([{"kind": "clock", "host": "vessel_1", "drift_ppm": 5}])
    with pytest.raises(FaultError, match=r"faults\[0\]\.drift_ppm"):
        parse_faults([{"kind": "clock", "host": "vessel_1", "offset_ms": 1, "drift_ppm": 2e6}])


@needs_hosts
@pytest.mark.parametrize(("args", "message"), [
    (["--fault", "clock:host=shore,offset_ms=5"], "it holds /fleet_clock, the fleet's reference clock"),
    (["--fault", "clock:host=all,offset_ms=5"], "a clock names one host"),
    (["--mode", "lockstep", "--fault", "clock:host=vessel_1,offset_ms=5"], "only with --mode free"),
    (["--fault", "clock:host=boat_9,offset_ms=5"], "no host 'boat_9'"),
])
def test_a_clock_fault_that_cannot_be_emulated_is_refused_before_anything_starts(
        tmp_path: Path, args: list[str], message: str) -> None:
    run_dir = tmp_path / "refused"
    mode = [] if "--mode" in args else ["--mode", "free"]
    result = run_cli(PAPER_SCENARIO, [*mode, "--duration", "2", "--hosts", "per-vessel", "--run-dir", str(run_dir),
                                      *args], domain=None, timeout=60.0, cwd=tmp_path)
    assert result.returncode == EXIT_BAD_INPUT, result.describe()
    assert message in result.stderr, result.stderr
    assert not run_dir.exists()


def test_a_clock_fault_needs_hosts(tmp_path: Path) -> None:
    result = run_cli(PAPER_SCENARIO, ["--mode", "free", "--duration", "2", "--fault", "clock:host=vessel_1,offset_ms=5",
                                      "--run-dir", str(tmp_path / "r")], domain=None, timeout=60.0, cwd=tmp_path)
    assert result.returncode == EXIT_BAD_INPUT, result.describe()
    assert "needs --hosts" in result.stderr, result.stderr


def _run(tmp_path: Path, name: str, domain: int, *extra: str) -> tuple[int, str, Path]:
    run_dir = tmp_path / name
    result = run_cli(PAPER_SCENARIO, [
        "--mode", "free", "--duration", f"{DURATION_S:g}", "--hosts", "per-vessel", "--group", "vessel",
        "--domain", str(domain), "--run-dir", str(run_dir), "--no-report", "--quiet", *extra,
    ], domain=domain, timeout=RUN_TIMEOUT_S, cwd=tmp_path)
    return result.returncode, result.describe(), run_dir


def _check(run_dir: Path):  # noqa: ANN202 (a FreeReport)
    from fleet_analysis.check import analyse_free_run

    rep = analyse_free_run(run_dir, window_start=DURATION_S / 2)
    assert rep is not None
    return rep


@needs_hosts
def test_clock_faults_are_measured_and_corrected(tmp_path: Path, request: pytest.FixtureRequest,
                                                 netns_tag: str) -> None:
    from fleet_analysis.clocks import clocks_dict

    domain = claim_domain(request.node.nodeid)
    code, text, base_dir = _run(tmp_path, "base", domain)
    assert code == EXIT_OK, text
    faults = [a for f in CORRECTED_FAULTS for a in ("--fault", f)]
    code, text, run_dir = _run(tmp_path, "faulty", domain, *faults)
    assert code == EXIT_OK, text
    base, rep = _check(base_dir), _check(run_dir)
    assert rep.exit_code == EXIT_OK, [(r.name, r.reason, r.violations) for r in rep.invariants]
    clocks = clocks_dict(rep.clocks)
    assert set(clocks) == {"leader", "vessel_1", "vessel_2", "vessel_3"}, clocks
    injected = {"vessel_1": (-50.0, 0.0), "vessel_2": (80.0, CORRECTED_DRIFT_PPM), "vessel_3": (0.0, 0.0),
                "leader": (0.0, 0.0)}
    spans = {r.host: (r.t_ref[-1] - r.t_ref[0]) / 1e9 for r in rep.clocks}
    for host, c in clocks.items():
        assert c["corrected"] is True
        assert (c["injected_offset_ms"], c["injected_drift_ppm"]) == injected[host], (host, c)
        # every estimate made while the fleet ran, and the last, against the injected offset at the time it holds
        # (the emulated drift runs from when the run was planned: vessel_2's offset grows through the set-up too)
        assert c["error_ms_max_running"] is not None and c["error_ms_max_running"] <= 1.0, (host, c)
        assert abs(c["error_ms"]) <= 1.0, (host, c)
        # the drift, within what the estimator resolves over the span of the estimates' own times (the
        # exchanges it fits span at least that), and never more than half the injected drift
        assert spans[host] > 0.0, (host, c)
        resolution_ppm = 4.0 * c["uncertainty_ms"] / spans[host] * 1e3
        bound_ppm = min(resolution_ppm, CORRECTED_DRIFT_PPM / 2.0)
        assert abs(c["drift_ppm"] - injected[host][1]) <= bound_ppm, (host, bound_ppm, spans[host], c)
    clock_check = next(r for r in rep.invariants if r.name == "clocks")
    assert clock_check.passed, clock_check.violations
    # the fleet tracks as without the faults: RMS |p_i - p0| over the second half within 1.3x
    for ns, d in rep.tracking.items():
        b = base.tracking[ns]["rms"]
        assert d["rms"] <= 1.3 * b, f"{ns}: RMS {d['rms']:.5f} m with the clock faults, {b:.5f} m without"
        assert np.isfinite(d["rms"])


@needs_hosts
def test_without_correction_check_shows_the_clock_error(tmp_path: Path, request: pytest.FixtureRequest,
                                                        netns_tag: str) -> None:
    from fleet_analysis.clocks import clocks_dict

    domain = claim_domain(request.node.nodeid)
    faults = [a for f in CLOCK_FAULTS for a in ("--fault", f)]
    code, text, run_dir = _run(tmp_path, "uncorrected", domain, "--no-clock-correction", *faults)
    assert code == EXIT_OK, text  # the run itself completes (--no-report: checked below)
    rep = _check(run_dir)
    assert rep.exit_code == EXIT_FAILURE
    clocks = clocks_dict(rep.clocks)
    for host, offset_ms in (("vessel_1", -50.0), ("vessel_2", 80.0)):
        c = clocks[host]
        assert c["corrected"] is False
        assert c["injected_offset_ms"] == offset_ms, (host, c)
        # measured all the same: within 1 ms of the injected offset at the time the estimate holds (vessel_2's
        # 100 ppm run from when the run was planned: its offset is 80 ms plus 0.1 ms per second since)
        assert abs(c["error_ms"]) <= 1.0, (host, c)
    clock_check = next(r for r in rep.invariants if r.name == "clocks")
    assert not clock_check.passed
    text = "\n".join(clock_check.violations)
    assert "host vessel_1: its clock is -5" in text and "host vessel_2: its clock is +8" in text, text
    assert "did not correct it" in text
    # the evidence that needs no estimate: vessel_1 (50 ms behind) uses the leader's p0 before its stamp
    assert "ms before their stamp" in text, text
    # the other invariants still hold: the bag is consistent, only its clocks are not
    assert all(r.passed for r in rep.invariants if r.name != "clocks"), [
        (r.name, r.reason) for r in rep.invariants if not r.passed]
