"""run's exit status is its own check's; command-line lists are bad input like the scenario's.

* A run that checks exits with the status of its check: a clean run 0 as
  ``check`` of its run directory; a run whose check fails (an intruder on
  /vessel_1/tau, the graph monitor off, so only the offline check sees it:
  invariant (d)) exits 1, as ``check`` does, and its report says FAILED.
* An empty or malformed entry of a list option (``--fault``, ``--static-peers``,
  ``--hosts``) is named, exit 2, nothing started, no run directory left.

Each run on its own domain (ros_harness.claim_domain; the intruder on the run's), none for the bad input
(nothing starts).
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from ros_harness import (
    EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK, PAPER_SCENARIO, REPO_ROOT, claim_domain, cli_env, run_cli,
)

pytestmark = pytest.mark.timeout(300)

CHECK_PY = REPO_ROOT / "scripts" / "check.py"


def _check(run_dir: Path) -> int:
    return subprocess.run([sys.executable, str(CHECK_PY), str(run_dir)], capture_output=True, timeout=120,
                          check=False).returncode


def test_a_clean_run_exits_with_its_check_s_status(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "run"
    result = run_cli(PAPER_SCENARIO, ["--steps", "20", "--group", "all", "--quiet", "--run-dir", str(run_dir),
                                      "--domain", str(domain)], domain=domain, timeout=180, cwd=tmp_path)
    assert result.returncode == EXIT_OK, result.describe()
    assert _check(run_dir) == EXIT_OK
    assert (run_dir / "report" / "report.md").is_file()


def test_a_run_whose_check_fails_exits_1(tmp_path: Path, request: pytest.FixtureRequest) -> None:
    domain = claim_domain(request.node.nodeid)
    run_dir = tmp_path / "run"
    intruder = subprocess.Popen([sys.executable, str(REPO_ROOT / "tests" / "inject_tau.py"), "/vessel_1/tau"],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=cli_env(domain),
                                start_new_session=True)
    try:
        assert intruder.stdout is not None
        first = intruder.stdout.readline().decode(errors="replace")  # bounded: it exits after 60 s
        assert first.startswith("publishing"), first
        result = run_cli(PAPER_SCENARIO, ["--mode", "free", "--duration", "3", "--group", "all", "--no-monitor",
                                          "--quiet", "--run-dir", str(run_dir), "--domain", str(domain)],
                         domain=domain, timeout=180, cwd=tmp_path)
    finally:
        intruder.send_signal(signal.SIGINT)
        intruder.communicate(timeout=30)
    # the supervisor saw nothing wrong (no monitor): the status is the check's
    assert "finished: free-running" in result.stderr, result.describe()
    assert result.returncode == EXIT_FAILURE, result.describe()
    assert _check(run_dir) == EXIT_FAILURE
    assert "FAILED" in (run_dir / "report" / "report.md").read_text(encoding="utf-8")


@pytest.mark.parametrize(("args", "named"), [
    (["--fault", ""], "--fault: entry 1 is empty"),
    (["--fault", "kill:node=/vessel_1/controller,at=3", "--fault", " "], "--fault: entry 2 is empty"),
    (["--fault", "loss:host=all,,percent=5"], "expected key=value, got ''"),
    (["--static-peers", "10.0.0.1;;10.0.0.2"], "--static-peers: entry 2 of '10.0.0.1;;10.0.0.2' is empty"),
    (["--static-peers", "10.0.0.300"], "--static-peers: '10.0.0.300' is neither an IP address nor a host name"),
    (["--static-peers", "boat a"], "--static-peers: 'boat a' is neither"),
    (["--hosts", ""], "--hosts: empty"),
], ids=["fault-empty", "fault-second-empty", "fault-empty-field", "peers-empty-entry", "peers-bad-address",
        "peers-bad-name", "hosts-empty"])
def test_bad_list_values_exit_2_leaving_nothing(args: list[str], named: str, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    from fleet_bringup.run_cli import main

    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        status = main([str(PAPER_SCENARIO), "--run-dir", str(tmp_path / "run"), *args])
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
    err = capsys.readouterr().err
    assert status == EXIT_BAD_INPUT, err
    assert named in err, err
    assert list(tmp_path.iterdir()) == []
