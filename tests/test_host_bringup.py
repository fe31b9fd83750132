"""Per-host bring-up: a run prepared for a hosts file, each host started by its own ``run --host``.

* ``run --prepare-only --hosts FILE --mode free`` writes ``hosts.yaml`` (who runs
  what, the domain, discovery and peers) and creates no namespace, as root or
  not; what the per-host bring-up cannot run is refused (exit 2, nothing left).
* Four emulated hosts (network namespaces this test creates with
  fleet_bringup.netns; a copy of the run directory per host), each started by
  its own ``run --host NAME`` process inside its namespace: paper example,
  free-running; every host exits 0 by itself, ``check R --parts ...`` collects
  the hosts' parts into one bag and passes over the whole run; the same
  collection without one host's copy is PARTIAL (exit 3) naming the host.

Domains 153 (the hosts' run), 176 (a host that never appears).
"""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml

from ros_harness import EXIT_BAD_INPUT, EXIT_OK, PAPER_SCENARIO, REPO_ROOT, claim_domain, cli_env

RUN_PY = REPO_ROOT / "scripts" / "run.py"
CHECK_PY = REPO_ROOT / "scripts" / "check.py"
HOSTS = {"boat_a": ["vessel_1"], "boat_b": ["vessel_2"], "boat_c": ["vessel_3"], "shore": ["leader"]}
_counter = itertools.count()


def _hosts_file(tmp_path: Path) -> Path:
    path = tmp_path / "hosts.yaml"
    path.write_text(yaml.safe_dump({"hosts": HOSTS}), encoding="utf-8")
    return path


def _prepare(tmp_path: Path, run_dir: Path, *extra: str, domain: int = 153) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, str(RUN_PY), str(PAPER_SCENARIO), "--mode", "free", "--prepare-only",
                           "--hosts", str(_hosts_file(tmp_path)), "--run-dir", str(run_dir), "--domain", str(domain),
                           *extra], capture_output=True, text=True, timeout=120, cwd=tmp_path, check=False)


def test_prepare_for_hosts_writes_hosts_yaml_and_no_namespace(tmp_path: Path) -> None:
    from fleet_bringup.netns import list_namespaces

    before = set(list_namespaces()) if shutil.which("ip") else set()
    run_dir = tmp_path / "run"
    out = _prepare(tmp_path, run_dir, "--duration", "5")
    assert out.returncode == EXIT_OK, out.stderr
    doc = yaml.safe_load((run_dir / "hosts.yaml").read_text(encoding="utf-8"))
    assert set(doc["hosts"]) == set(HOSTS)
    assert doc["clock_host"] == "shore" and "/fleet_clock" in doc["hosts"]["shore"]
    assert doc["network"] == {"domain": 153, "discovery": "SUBNET", "static_peers": ""}
    assert "/vessel_2/controller" in doc["hosts"]["boat_b"]
    for h in HOSTS:
        assert f"run --host {h} --run-dir {run_dir.resolve()}" in out.stderr
    assert (set(list_namespaces()) if shutil.which("ip") else set()) == before


@pytest.mark.parametrize(("extra", "named"), [
    (["--mode", "lockstep"], "the per-host bring-up runs free-running only"),
    (["--fault", "kill:node=/vessel_1/controller,at=2"], "faults and respawns are the supervisor's"),
    (["--static-peers", "10.0.0.1;"], "--static-peers: entry 2"),
], ids=["lockstep", "fault", "bad-peer"])
def test_what_the_per_host_bring_up_cannot_run_is_refused(extra: list[str], named: str, tmp_path: Path) -> None:
    out = _prepare(tmp_path, tmp_path / "run", *extra)
    assert out.returncode == EXIT_BAD_INPUT, out.stderr
    assert named in out.stderr
    assert not (tmp_path / "run").exists()


def test_host_needs_a_prepared_run_and_one_of_its_hosts(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    assert _prepare(tmp_path, run_dir).returncode == EXIT_OK
    (tmp_path / "empty").mkdir()
    for argv, named in (([], "give a scenario, or --host NAME --run-dir R"),
                        (["--host", "boat_z", "--run-dir", str(run_dir)], "'boat_z' is no host of"),
                        (["--host", "boat_a", "--run-dir", str(tmp_path / "empty")], "holds no hosts.yaml")):
        out = subprocess.run([sys.executable, str(RUN_PY), *argv], capture_output=True, text=True, timeout=60,
                             check=False)
        assert out.returncode == EXIT_BAD_INPUT, out.stderr
        assert named in out.stderr


@pytest.fixture
def network(monkeypatch: pytest.MonkeyPatch) -> Iterator[object]:
    """Four namespaces on a bridge (the test's own, removed afterwards, also on failure)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("emulated hosts need root and iproute2 (CI runs as root)")
    from fleet_bringup.netns import FleetNetwork, list_namespaces

    tag = f"fl{os.getpid()}h{next(_counter)}"
    net = FleetNetwork(list(HOSTS), tag=tag)
    net.create()
    try:
        yield net
    finally:
        problems = net.close()
        left = [n for n in list_namespaces() if n.startswith(f"fleet-{tag}-")]
        assert not problems and not left, (problems, left)


@pytest.mark.timeout(400)
def test_every_host_started_by_its_own_command_and_the_parts_collected(
        tmp_path: Path, request: pytest.FixtureRequest, network: object) -> None:
    from fleet_bringup.netns import FleetNetwork

    assert isinstance(network, FleetNetwork)
    domain = claim_domain(153, request.node.nodeid)
    prepared = tmp_path / "prepared"
    out = _prepare(tmp_path, prepared, "--duration", "8", domain=domain)
    assert out.returncode == EXIT_OK, out.stderr
    copies = {h: tmp_path / f"copy_{h}" for h in HOSTS}  # every machine's copy of the run directory
    for h, d in copies.items():
        shutil.copytree(prepared, d)
    env = cli_env(None)
    env.pop("ROS_DOMAIN_ID", None)  # the run directory holds the domain
    procs = {h: subprocess.Popen([*network.exec_prefix(h), sys.executable, str(RUN_PY), "--host", h,
                                  "--run-dir", str(d)], stdout=subprocess.DEVNULL,
                                 stderr=open(tmp_path / f"{h}.log", "wb"), env=env, start_new_session=True)  # noqa: SIM115
             for h, d in copies.items()}
    try:
        status = {h: p.wait(timeout=240) for h, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait(timeout=30)
    logs = {h: (tmp_path / f"{h}.log").read_text(errors="replace") for h in HOSTS}
    assert status == {h: 0 for h in HOSTS}, logs
    for h, d in copies.items():
        assert (d / "parts" / h / "host.yaml").is_file()
        assert not any(p.name != h for p in (d / "parts").iterdir())  # each host recorded only its own part
    # the shore's copy collects every host's part and checks the whole run
    shore = copies["shore"]
    check = subprocess.run([sys.executable, str(CHECK_PY), str(shore), "--parts", *map(str, copies.values())],
                           capture_output=True, text=True, timeout=180, check=False)
    assert check.returncode == EXIT_OK, check.stdout[-3000:] + check.stderr
    assert "collected" in check.stderr and "of 4 of 4 hosts" in check.stderr
    assert "every invariant holds on the whole run" in check.stdout
    # a host missing from the collection: PARTIAL, named
    lacking = tmp_path / "lacking"
    shutil.copytree(prepared, lacking)
    check = subprocess.run([sys.executable, str(CHECK_PY), str(lacking), "--parts",
                            *(str(d) for h, d in copies.items() if h != "boat_b")],
                           capture_output=True, text=True, timeout=180, check=False)
    assert check.returncode == 3, check.stdout[-3000:] + check.stderr
    assert "host boat_b: missing" in check.stderr


@pytest.mark.timeout(300)
def test_every_host_waits_bounded_and_a_host_that_never_appears_is_named(
        tmp_path: Path, request: pytest.FixtureRequest, network: object) -> None:
    from fleet_bringup.netns import FleetNetwork

    assert isinstance(network, FleetNetwork)
    domain = claim_domain(176, request.node.nodeid)
    prepared = tmp_path / "prepared"
    assert _prepare(tmp_path, prepared, "--duration", "5", domain=domain).returncode == EXIT_OK
    clock_params = prepared / "params" / "root.fleet_clock.yaml"
    doc = yaml.safe_load(clock_params.read_text(encoding="utf-8"))
    doc["/fleet_clock"]["ros__parameters"]["startup_timeout"] = 8.0  # the clock's bounded wait, shortened
    clock_params.write_text(yaml.safe_dump(doc), encoding="utf-8")
    started = [h for h in HOSTS if h != "boat_b"]  # boat_b never appears
    env = cli_env(None)
    env.pop("ROS_DOMAIN_ID", None)
    procs = {}
    for h in started:
        shutil.copytree(prepared, tmp_path / f"copy_{h}")
        procs[h] = subprocess.Popen([*network.exec_prefix(h), sys.executable, str(RUN_PY), "--host", h, "--run-dir",
                                     str(tmp_path / f"copy_{h}"), "--start-timeout", "15"],
                                    stdout=subprocess.DEVNULL, stderr=open(tmp_path / f"{h}.log", "wb"),  # noqa: SIM115
                                    env=env, start_new_session=True)
    try:
        status = {h: p.wait(timeout=120) for h, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait(timeout=30)
    logs = {h: (tmp_path / f"{h}.log").read_text(errors="replace") for h in started}
    assert status == {h: 1 for h in started}, logs
    assert "host(s) boat_b never appeared" in logs["shore"], logs["shore"]
    assert "no /fleet/start within 15 s" in logs["boat_a"], logs["boat_a"]
