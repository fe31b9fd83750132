"""Per-host bring-up: a run prepared for a hosts file, each host started by its own ``run --host``.

* ``run --prepare-only --hosts FILE --mode free`` writes ``hosts.yaml`` (who runs
  what, the domain, discovery and peers) and creates no namespace, as root or
  not; what the per-host bring-up cannot run is refused (exit 2, nothing left).
* ``run --host`` needs a run directory prepared for hosts and one of its hosts
  (exit 2 otherwise, nothing started).

No ROS graph is started here (fleet_bag's tests collect parts of several hosts).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from ros_harness import EXIT_BAD_INPUT, EXIT_OK, PAPER_SCENARIO, REPO_ROOT

RUN_PY = REPO_ROOT / "scripts" / "run.py"
HOSTS = {"boat_a": ["vessel_1"], "boat_b": ["vessel_2"], "boat_c": ["vessel_3"], "shore": ["leader"]}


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
    assert (run_dir / "clock.yaml").is_file()  # each host's processes' clock roles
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
