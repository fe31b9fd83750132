"""Per-host bring-up: a run prepared for a hosts file, each host started by its own ``run --host``.

* ``run --prepare-only --hosts FILE --mode free`` writes ``hosts.yaml`` (who runs
  what, the domain, discovery and peers) and creates no namespace, as root or
  not; what the per-host bring-up cannot run is refused (exit 2, nothing left).
* End to end on emulated hosts: the paper example's hosts file (a shore with
  the fleet clock and the monitor, a coast station with the leader, one host per vessel: the issue's five
  hosts), each host a
  network namespace this module creates with fleet_bringup.netns, each started
  by its own ``run --host NAME --run-dir <its own copy>`` inside its namespace
  (no supervisor), free-running, ``--communication lean``, 5 % loss and
  64 kbit/s on every vessel host's link (fleet_bringup.link_faults: nftables and
  tbf, set once the fleet clock has sent /fleet/start, as the supervisor sets
  them: discovery over 64 kbit/s did not finish within 90 s, see
  docs/running.md). Every host exits 0 by itself; ``check R --parts DIR...``
  collects the copies' parts into one bag that check verifies over the whole
  run; the fleet tracks: RMS |p_i - p0| over the second half within the issue's 1.3x of
  the same run under the supervisor (``run --hosts FILE`` with the same links,
  one run shared by the module: the fleet's RMS, every vessel's samples; see TRACKING_MARGIN); the
  collection without one host's copy is PARTIAL (exit 3) naming the host.
* The same with clock faults on two hosts (boat_1 50 ms behind, boat_2 80 ms
  ahead and 100 ppm fast): every estimate within 1 ms of the injected offset,
  tracking as above; with ``--no-clock-correction`` check fails naming both hosts.
* A host that never appears: the fleet clock names it and fails the start after
  its (shortened) bounded wait; the others give up after theirs.

Durations: 36 s of fleet time (the paper example's followers have converged to their steady error by 4 s; the
second half, 18 s, is long enough that one episode of losses does not decide the ratio: see TRACKING_MARGIN).
Every namespace (and with it every link, qdisc and nft rule) is removed afterwards, also on failure.
Each run on its own ROS domain (ros_harness.claim_domain; the prepare-only tests start nothing: domain 42 is only
written into hosts.yaml).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

from ros_harness import (EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK, PAPER_SCENARIO, REPO_ROOT, claim_domain, cli_env,
                         run_cli, wait_until)

RUN_PY = REPO_ROOT / "scripts" / "run.py"
CHECK_PY = REPO_ROOT / "scripts" / "check.py"
#: the paper example on real machines, the issue's five hosts: a shore station (fleet clock, monitor), a coast
#: station with the leader, one computer per vessel
HOSTS = {"shore": ["/fleet_clock", "/monitor"], "coast": ["leader"], "boat_1": ["vessel_1"], "boat_2": ["vessel_2"],
         "boat_3": ["vessel_3"]}
BOATS = ("boat_1", "boat_2", "boat_3")
#: every host whose clock is measured against the shore's (the reference)
MEASURED = ("coast", *BOATS)
#: every vessel link: 5 % loss and 64 kbit/s each way (the shore's own link unconstrained)
LINK_FAULTS = tuple(f for h in BOATS for f in (f"loss:host={h},percent=5", f"rate:host={h},kbit=64"))
CLOCK_FAULTS = ("clock:host=boat_1,offset_ms=-50", "clock:host=boat_2,offset_ms=80,drift_ppm=100")
INJECTED_MS = {"coast": 0.0, "boat_1": -50.0, "boat_2": 80.0, "boat_3": 0.0}
DURATION_S = 36.0
RUN_TIMEOUT_S = 240.0
#: the per-host run's fleet RMS against the supervisor's reference run, one run of each: the issue's 1.3x, asserted.
#: Before the narrow-link Fast DDS profile (fleet_bringup.fastdds.NARROW_LINKS) the ratio was 0.71..2.52 over 16
#: pairs on four hosts (1.79 in a CI run at load 12-14, 2.52 once idle: the 64 kbit/s links full for seconds with
#: the participants' announcements and 20 ms repair rounds; docs/running.md, "What crosses a narrow link"), so
#: the test only reported it. With the profile, on these five hosts, 12 s runs: 0.78..1.29 in 16 pairs here, and
#: 1.35 in a CI run (per-host 0.0398 m, vessel_2 0.0587 m, against 0.0294 m): over a 6 s second half one episode
#: of losses or a stall decides the ratio (a fleet RMS of 0.0276..0.0362 m between runs of the same kind). 24 s
#: runs: 0.89..1.10 in 4 pairs (0.0293..0.0337 m), and an episode's share of the mean square falls with the
#: window's length, so the runs last 36 s (`bench_host_bringup.py --links lossy --reference --duration 36`).
TRACKING_MARGIN = 1.3
_counter = itertools.count()

needs_hosts = pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None,
                                 reason="emulated hosts need root and iproute2 (CI runs as root)")


def _hosts_file(where: Path, hosts: Mapping[str, Sequence[str]] = HOSTS) -> Path:
    path = where / "hosts_file.yaml"
    path.write_text(yaml.safe_dump({"hosts": {h: list(nodes) for h, nodes in hosts.items()}}), encoding="utf-8")
    return path


#: The namespace tag a prepare-only run is given (fleet_bringup.netns.FleetNetwork: FLEET_NETNS_TAG): had it made
#: namespaces, their names would carry it, whatever other runs on the machine make meanwhile
PREPARE_TAG = f"fl{os.getpid()}prep"


def tracking_scenario(where: Path) -> Path:
    """The paper example without its requirements, written into ``where``: the scenario of the runs that compare
    tracking. Its requirements are bounds with the margins of the lockstep run (max |p_i - p0| after 20 s 0.0538 m
    against 0.06); at 5 % loss and 64 kbit/s a free-running run passes them by chance or not (a 36 s per-host run's
    vessel_2 was 0.12 m off at 20.05 s), and what these runs compare is the two bring-ups, by their RMS."""
    doc = yaml.safe_load(PAPER_SCENARIO.read_text(encoding="utf-8"))
    del doc["requirements"]
    path = where / "paper_example_no_requirements.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return path


def _prepare(tmp_path: Path, run_dir: Path, *extra: str, domain: int = 42,
             hosts: Mapping[str, Sequence[str]] = HOSTS,
             scenario: Path = PAPER_SCENARIO) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(RUN_PY), str(scenario), "--mode", "free", "--prepare-only",
                           "--hosts", str(_hosts_file(tmp_path, hosts)), "--run-dir", str(run_dir), "--domain",
                           str(domain), *extra], capture_output=True, text=True, timeout=120, cwd=tmp_path,
                          check=False, env={**os.environ, "FLEET_NETNS_TAG": PREPARE_TAG})


def _check(run_dir: Path, *parts: Path, json_out: bool = False) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(CHECK_PY), str(run_dir), *(["--parts", *map(str, parts)] if parts else
                                                                          []), *(["--json"] if json_out else [])],
                          capture_output=True, text=True, timeout=180, check=False)


def test_prepare_for_hosts_writes_hosts_yaml_and_no_namespace(tmp_path: Path) -> None:
    from fleet_bringup.netns import list_namespaces

    run_dir = tmp_path / "run"
    out = _prepare(tmp_path, run_dir, "--duration", "5")
    assert out.returncode == EXIT_OK, out.stderr
    doc = yaml.safe_load((run_dir / "hosts.yaml").read_text(encoding="utf-8"))
    assert set(doc["hosts"]) == set(HOSTS)
    assert doc["clock_host"] == "shore" and "/fleet_clock" in doc["hosts"]["shore"]
    assert doc["network"] == {"domain": 42, "discovery": "SUBNET", "static_peers": ""}
    assert "/vessel_2/controller" in doc["hosts"]["boat_2"] and doc["hosts"]["coast"] == ["/leader/leader"]
    assert (run_dir / "clock.yaml").is_file()  # each host's processes' clock roles
    for h in HOSTS:
        assert f"run --host {h} --run-dir {run_dir.resolve()}" in out.stderr
    # none of its own (a global before/after comparison would see other runs' namespaces come and go)
    made = [n for n in (list_namespaces() if shutil.which("ip") else []) if PREPARE_TAG in n]
    assert not made, made


def test_a_clock_fault_goes_into_the_prepared_clock_setup(tmp_path: Path) -> None:
    from fleet_bringup.clock_setup import load_clock_setup

    run_dir = tmp_path / "run"
    out = _prepare(tmp_path, run_dir, *(a for f in CLOCK_FAULTS for a in ("--fault", f)))
    assert out.returncode == EXIT_OK, out.stderr
    setup = load_clock_setup(run_dir)
    assert setup is not None and setup.emulated  # one machine: the check compares with the injected offsets
    assert {h: (s.offset_ns, s.drift_ppm) for h, s in setup.shifts.items()} == {
        "boat_1": (-50_000_000, 0.0), "boat_2": (80_000_000, 100.0)}
    plain = _prepare(tmp_path, tmp_path / "plain")
    assert plain.returncode == EXIT_OK, plain.stderr
    setup = load_clock_setup(tmp_path / "plain")
    assert setup is not None and not setup.emulated and not setup.shifts  # real machines: truth unknown


@pytest.mark.parametrize(("extra", "named"), [
    (["--mode", "lockstep"], "the per-host bring-up runs free-running only"),
    (["--fault", "kill:node=/vessel_1/controller,at=2"], "faults and respawns are the supervisor's, clock faults "
                                                         "excepted (run without --prepare-only; kill "),
    (["--fault", "loss:host=boat_1,percent=5"], "loss 5 % on host boat_1"),
    (["--static-peers", "10.0.0.1;"], "--static-peers: entry 2"),
], ids=["lockstep", "kill", "loss", "bad-peer"])
def test_what_the_per_host_bring_up_cannot_run_is_refused(extra: list[str], named: str, tmp_path: Path) -> None:
    # lockstep has no /fleet_clock to place (the hosts file would be refused for that first): it goes to the shore
    hosts = {**HOSTS, "shore": ["/monitor"]} if "lockstep" in extra else HOSTS
    out = _prepare(tmp_path, tmp_path / "run", *extra, hosts=hosts)
    assert out.returncode == EXIT_BAD_INPUT, out.stderr
    assert named in out.stderr
    assert not (tmp_path / "run").exists()


def test_host_needs_a_prepared_run_and_one_of_its_hosts(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    assert _prepare(tmp_path, run_dir).returncode == EXIT_OK
    (tmp_path / "empty").mkdir()
    for argv, named in (([], "give a scenario, or --host NAME --run-dir R"),
                        (["--host", "boat_z", "--run-dir", str(run_dir)], "'boat_z' is no host of"),
                        (["--host", "boat_1", "--run-dir", str(tmp_path / "empty")], "holds no hosts.yaml")):
        out = subprocess.run([sys.executable, str(RUN_PY), *argv], capture_output=True, text=True, timeout=60,
                             check=False)
        assert out.returncode == EXIT_BAD_INPUT, out.stderr
        assert named in out.stderr


def test_the_hosts_that_never_appeared_are_those_with_no_node_heard_of() -> None:
    from fleet_bringup.host_run import unheard_hosts

    hosts = {"shore": ["/fleet_clock", "/leader/leader"], "boat_1": ["/vessel_1/controller", "/vessel_1/quantizer"],
             "boat_2": ["/vessel_2/controller"]}
    # boat_1's quantizer was heard of (up, waiting): boat_1 appeared; nothing of boat_2; the clock's host is up
    assert unheard_hosts(hosts, "shore", ["/vessel_1/controller", "/vessel_2/controller", "/fleet_clock"]) == [
        "boat_2"]
    assert unheard_hosts(hosts, "shore", []) == []


def test_a_host_names_the_processes_it_had_to_kill(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fleet_bringup import processes
    from fleet_bringup.host_run import killed_processes
    from fleet_bringup.processes import Child, stop_children

    monkeypatch.setattr(processes, "GRACE_S", 3.0)
    # a process that ignores SIGINT outlives the grace period and is killed; one that stops is not named. The
    # prompt one is waited for first, with the whole grace period (3 s: a loaded CI machine took over 1 s to
    # let it run its SIGINT handler once; waited for second, after the stubborn one's 1 s, it had 0.1 s)
    stubborn = subprocess.Popen([sys.executable, "-c", "import signal, sys, time; signal.signal(signal.SIGINT, "
                                 "signal.SIG_IGN); print('up', flush=True); time.sleep(120)"],
                                stdout=subprocess.PIPE, process_group=0)
    prompt = subprocess.Popen([sys.executable, "-c", "import signal, sys, time; signal.signal(signal.SIGINT, "
                               "lambda *_: sys.exit(0)); print('up', flush=True); time.sleep(120)"],
                              stdout=subprocess.PIPE, process_group=0)
    children = [Child(name, (), [], tmp_path / f"{name}.log", proc=p)
                for name, p in (("vessel_1.quantizer", prompt), ("vessel_1.controller", stubborn))]
    for p in (stubborn, prompt):
        assert p.stdout is not None and p.stdout.readline() == b"up\n"  # its handler is set
    notes = stop_children(children)
    assert killed_processes(children) == ["vessel_1.controller"], notes
    assert notes == ["vessel_1.controller did not stop within 3 s of SIGINT: killed"]


# --- end to end on emulated hosts --------------------------------------------------------------------------


@contextmanager
def emulated_hosts() -> Iterator[Any]:
    """The hosts as network namespaces on a bridge; every namespace, link and rule removed afterwards."""
    from fleet_bringup.netns import FleetNetwork, list_namespaces

    tag = f"fl{os.getpid()}h{next(_counter)}"
    net = FleetNetwork(list(HOSTS), tag=tag)
    net.create()
    try:
        yield net
    finally:
        problems = net.close()
        left = [n for n in list_namespaces() if n.startswith(f"fleet-{tag}-")]
        for name in left:
            subprocess.run(["ip", "netns", "del", name], check=False, capture_output=True)
        assert not problems and not left, (problems, left)


def _link_faults() -> Any:
    from fleet_core.faults import parse_cli_fault, parse_faults

    return parse_faults([parse_cli_fault(f) for f in LINK_FAULTS], "--fault")


@dataclass
class HostsRun:
    """What the per-host commands did: each host's exit status, log and copy of the run directory."""

    status: dict[str, int]
    logs: dict[str, str]
    copies: dict[str, Path]
    #: what the links did (fleet_bringup.link_faults.LinkCounts lines)
    links: list[str]


def run_hosts(net: Any, prepared: Path, where: Path, *, hosts: Sequence[str] = tuple(HOSTS), links: bool = True,
              extra: Mapping[str, Sequence[str]] | None = None, timeout: float = RUN_TIMEOUT_S) -> HostsRun:
    """Start ``run --host H --run-dir <H's own copy of prepared>`` in each host's namespace and wait for all.

    ``links``: 5 % loss and 64 kbit/s on every vessel link from the moment the fleet clock has sent
    /fleet/start (its log says so), as the supervisor sets them in a free-running run."""
    from fleet_bringup.link_faults import apply_link_faults, measure_links

    setup = apply_link_faults(net, _link_faults()) if links else None
    env = cli_env(None)
    env.pop("ROS_DOMAIN_ID", None)  # the run directory holds the domain
    copies = {h: where / f"copy_{h}" for h in hosts}  # every machine's copy of the run directory
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs = {h: where / f"{h}.log" for h in hosts}
    try:
        for h in hosts:
            shutil.copytree(prepared, copies[h])
            with open(logs[h], "wb") as log:
                procs[h] = subprocess.Popen([*net.exec_prefix(h), sys.executable, str(RUN_PY), "--host", h,
                                             "--run-dir", str(copies[h]), *(extra or {}).get(h, ())],
                                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=log, env=env,
                                            start_new_session=True)
        if setup is not None:
            def started() -> bool:
                return ("every node ready" in logs["shore"].read_text(errors="replace")
                        or any(p.poll() is not None for p in procs.values()))
            wait_until(started, timeout, interval=0.02, what="the fleet clock's start")
            setup.apply()
        status = {h: p.wait(timeout=timeout) for h, p in procs.items()}
        lines = [line for c in measure_links(net, setup)[0] for line in c.lines()] if setup is not None else []
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait(timeout=30)
    return HostsRun(status, {h: p.read_text(errors="replace") for h, p in logs.items()}, copies, lines)


def _second_half_rms(run_dir: Path) -> dict[str, float]:
    """RMS |p_i - p0| of each vessel over the second half of the run (fleet_analysis's tracking)."""
    from fleet_analysis.check import analyse_free_run

    rep = analyse_free_run(run_dir, window_start=DURATION_S / 2)
    assert rep is not None
    return {ns: float(d["rms"]) for ns, d in rep.tracking.items()}


def fleet_rms(rms: Mapping[str, float]) -> float:
    """The fleet's RMS |p_i - p0| (over every vessel and sample of the window: the vessels' RMS combined)."""
    return math.sqrt(sum(r * r for r in rms.values()) / len(rms))


def _assert_tracks_as_supervised(run_dir: Path, reference: Mapping[str, float]) -> None:
    """The fleet's RMS within TRACKING_MARGIN (the issue's 1.3x) of the supervisor's run (the fleet's: per vessel,
    the last of the chain, vessel_2, varies most between two runs of either kind)."""
    rms = _second_half_rms(run_dir)
    assert set(rms) == set(reference)
    ratio = fleet_rms(rms) / fleet_rms(reference)
    what = (f"the fleet's RMS {fleet_rms(rms):.5f} m per host, {fleet_rms(reference):.5f} m under the supervisor "
            f"(ratio {ratio:.2f}); per vessel {rms} vs {reference}")
    print(what)  # the figure, for `pytest -rP` (benchmarks/bench_host_bringup.py prints the same pairs)
    assert ratio <= TRACKING_MARGIN, what


@pytest.fixture(scope="module")
def supervised_rms(tmp_path_factory: pytest.TempPathFactory) -> dict[str, float]:
    """The reference: the same run under the supervisor (``run --hosts FILE``, the same links), second-half RMS."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("emulated hosts need root and iproute2 (CI runs as root)")
    from fleet_bringup.netns import list_namespaces

    where = tmp_path_factory.mktemp("supervised")
    domain = claim_domain("tests/test_host_bringup.py::supervised_rms")
    tag = f"fl{os.getpid()}s{next(_counter)}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FLEET_NETNS_TAG", tag)
        try:
            result = run_cli(tracking_scenario(where), [
                "--mode", "free", "--communication", "lean", "--duration", f"{DURATION_S:g}",
                "--hosts", str(_hosts_file(where)), "--domain", str(domain), "--run-dir", str(where / "run"),
                "--no-report", "--quiet", *(a for f in LINK_FAULTS for a in ("--fault", f))],
                domain=domain, timeout=RUN_TIMEOUT_S, cwd=where)
        finally:
            left = [n for n in list_namespaces() if n.startswith(f"fleet-{tag}-")]
            for name in left:
                subprocess.run(["ip", "netns", "del", name], check=False, capture_output=True)
    assert not left, f"network namespaces left behind (now removed): {left}"
    assert result.returncode == EXIT_OK, result.describe()
    return _second_half_rms(where / "run")


def _clocks(check: subprocess.CompletedProcess[str]) -> dict[str, Any]:
    clocks = json.loads(check.stdout)["clocks"]
    assert set(clocks) == set(MEASURED), clocks  # every host but the shore (the reference) measured
    return dict(clocks)


@needs_hosts
@pytest.mark.timeout(600)
def test_every_host_started_by_its_own_command_and_the_parts_collected(
        tmp_path: Path, request: pytest.FixtureRequest, supervised_rms: dict[str, float]) -> None:
    domain = claim_domain(request.node.nodeid)
    prepared = tmp_path / "prepared"
    out = _prepare(tmp_path, prepared, "--duration", f"{DURATION_S:g}", "--communication", "lean", domain=domain,
                   scenario=tracking_scenario(tmp_path))
    assert out.returncode == EXIT_OK, out.stderr
    with emulated_hosts() as net:
        run = run_hosts(net, prepared, tmp_path)
    assert run.status == {h: EXIT_OK for h in HOSTS}, run.logs
    for h, d in run.copies.items():
        assert (d / "parts" / h / "host.yaml").is_file()
        assert [p.name for p in (d / "parts").iterdir()] == [h]  # each host recorded only its own part
    # the shore's copy collects every host's part and checks the whole run
    shore = run.copies["shore"]
    check = _check(shore, *run.copies.values(), json_out=True)
    assert check.returncode == EXIT_OK, check.stdout[-3000:] + check.stderr
    assert f"of {len(HOSTS)} of {len(HOSTS)} hosts" in check.stderr, check.stderr
    report = json.loads(check.stdout)
    assert report["complete"] and not report["unchecked"], report["verdict"]
    # one machine's clock: every host's true offset is 0; estimated at 5 % loss within 1 ms
    for h, c in _clocks(check).items():
        assert c["corrected"] and abs(c["offset_ms"]) <= 1.0, (h, c)
    _assert_tracks_as_supervised(shore, supervised_rms)
    # a host missing from the collection: PARTIAL, named
    lacking = tmp_path / "lacking"
    shutil.copytree(prepared, lacking)
    check = _check(lacking, *(d for h, d in run.copies.items() if h != "boat_2"))
    assert check.returncode == 3, check.stdout[-3000:] + check.stderr
    assert "host boat_2: missing" in check.stderr, check.stderr


@needs_hosts
@pytest.mark.timeout(600)
@pytest.mark.parametrize("correction", ["on", "off"])
def test_clock_faults_across_hosts_are_measured_and_corrected_or_reported(
        correction: str, tmp_path: Path, request: pytest.FixtureRequest,
        supervised_rms: dict[str, float]) -> None:
    domain = claim_domain(request.node.nodeid)
    prepared = tmp_path / "prepared"
    out = _prepare(tmp_path, prepared, "--duration", f"{DURATION_S:g}", "--communication", "lean",
                   *(a for f in CLOCK_FAULTS for a in ("--fault", f)),
                   *(["--no-clock-correction"] if correction == "off" else []), domain=domain,
                   scenario=tracking_scenario(tmp_path))
    assert out.returncode == EXIT_OK, out.stderr
    with emulated_hosts() as net:
        run = run_hosts(net, prepared, tmp_path)
    assert run.status == {h: EXIT_OK for h in HOSTS}, run.logs
    shore = run.copies["shore"]
    check = _check(shore, *run.copies.values(), json_out=True)
    clocks = _clocks(check)
    report = json.loads(check.stdout)
    clock_check = next(r for r in report["invariants"] if r["name"] == "clocks")
    for h, c in clocks.items():
        assert c["injected_offset_ms"] == INJECTED_MS[h], (h, c)
        # every estimate made while the fleet ran, and the last, against the injected offset at its time
        assert c["error_ms_max_running"] is not None and c["error_ms_max_running"] <= 1.0, (h, c)
        assert abs(c["error_ms"]) <= 1.0, (h, c)
        assert c["corrected"] is (correction == "on"), (h, c)
    # the drift is the slope through intervals of +- the uncertainty over a span of at least the run: it resolves
    # to about 4 x uncertainty / span (a 12 s run at 0.3-0.5 ms: 100-170 ppm, errors of 21 and 65 ppm were seen;
    # a 36 s run: 33-56 ppm)
    resolution_ppm = 4.0 * clocks["boat_2"]["uncertainty_ms"] / DURATION_S * 1e3
    assert abs(clocks["boat_2"]["drift_ppm"] - 100.0) <= resolution_ppm, (resolution_ppm, clocks["boat_2"])
    if correction == "on":
        assert check.returncode == EXIT_OK, check.stdout[-3000:] + check.stderr
        assert clock_check["passed"], clock_check
        _assert_tracks_as_supervised(shore, supervised_rms)
        return
    # uncorrected: check reports the inconsistency, naming both hosts; everything else still holds
    assert check.returncode == EXIT_FAILURE, check.stdout[-3000:] + check.stderr
    assert not clock_check["passed"], clock_check
    text = "\n".join(clock_check["violations"])
    assert "host boat_1: its clock is -5" in text and "host boat_2: its clock is +8" in text, text
    assert "did not correct it" in text and "ms before their stamp" in text, text
    assert all(r["passed"] for r in report["invariants"] if r["name"] != "clocks"), report["invariants"]


@needs_hosts
@pytest.mark.timeout(300)
def test_a_host_that_never_appears_is_named_and_every_wait_is_bounded(
        tmp_path: Path, request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    prepared = tmp_path / "prepared"
    assert _prepare(tmp_path, prepared, "--duration", "5", domain=domain).returncode == EXIT_OK
    clock_params = prepared / "params" / "root.fleet_clock.yaml"
    doc = yaml.safe_load(clock_params.read_text(encoding="utf-8"))
    # the clock's bounded wait, shortened, but past the time every present host's nodes take to report on a slow
    # machine: every host none of whose nodes has reported by then is named as never appeared (at 8 s, on a busy
    # 2-core machine, two controllers had not yet reported at 2 s); the boats give up first, at their own 15 s
    doc["/fleet_clock"]["ros__parameters"]["startup_timeout"] = 20.0
    clock_params.write_text(yaml.safe_dump(doc), encoding="utf-8")
    started = [h for h in HOSTS if h != "boat_2"]  # boat_2 never appears
    with emulated_hosts() as net:
        run = run_hosts(net, prepared, tmp_path, hosts=started, links=False,
                        extra={h: ("--start-timeout", "15") for h in started}, timeout=120)
    assert run.status == {h: EXIT_FAILURE for h in started}, run.logs
    assert "host(s) boat_2 never appeared" in run.logs["shore"], run.logs["shore"]
    assert "no /fleet/start within 15 s" in run.logs["boat_1"], run.logs["boat_1"]
    manifest = yaml.safe_load((run.copies["boat_1"] / "parts" / "boat_1" / "host.yaml").read_text(encoding="utf-8"))
    assert manifest["status"] == EXIT_FAILURE and "no /fleet/start" in manifest["message"]
