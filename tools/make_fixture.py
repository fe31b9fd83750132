#!/usr/bin/env python3
"""make_fixture: (re)record the small paper-example run that tests/test_replay.py replays.

    python tools/make_fixture.py [--steps 300] [--domain D] [--out tests/fixtures/paper_example_3s]

It runs ``scripts/run.py scenarios/paper_example.yaml --steps 300 --group all
--no-report`` (3 s of sim time) into a temporary run directory and copies the
parts a replay needs into the fixture directory, replacing it:

    bag/            the rosbag2 MCAP recording (metadata.yaml + bag_0.mcap)
    params/         the generated parameter files (the controllers' are used)
    scenario.yaml, graph.yaml, nodes.yaml, version.txt   as the run wrote them
    fixture.yaml    how it was made, and ``source_sha256``: a hash of the code
                    that determines the controllers' outputs (see SOURCES)

The replay test checks that a fresh controller fed the recorded inputs
reproduces the recorded outputs bit for bit, so the fixture must come from the
current controller code: regenerate it whenever that code changes (the test
says so when the hash differs). Exit status: 0 done, 1 the run failed or the
fixture is too large (> 5 MB), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "paper_example.yaml"
DEFAULT_OUT = ROOT / "tests" / "fixtures" / "paper_example_3s"
MAX_BYTES = 5 * 1024 * 1024
RUN_TIMEOUT_S = 300.0

#: What determines a controller's outputs from its inputs (and the recorded run
#: as a whole): hashed into fixture.yaml as source_sha256.
SOURCES = (
    "ros_ws/src/fleet_core/fleet_core",
    "ros_ws/src/vessel_controller/vessel_controller",
    "ros_ws/src/fleet_ros/fleet_ros",
    "scenarios/paper_example.yaml",
)


def source_hash(root: Path = ROOT) -> str:
    """sha256 over the path and content of every .py / .yaml file of SOURCES."""
    h = hashlib.sha256()
    for entry in SOURCES:
        p = root / entry
        files = [p] if p.is_file() else sorted(
            f for f in p.rglob("*") if f.is_file() and f.suffix in (".py", ".yaml") and "__pycache__" not in f.parts)
        for f in files:
            h.update(f.relative_to(root).as_posix().encode() + b"\0")
            h.update(f.read_bytes() + b"\0")
    return h.hexdigest()


def dir_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def record(run_dir: Path, steps: int, domain: int | None) -> None:
    argv = [sys.executable, str(ROOT / "scripts" / "run.py"), str(SCENARIO), "--steps", str(steps),
            "--run-dir", str(run_dir), "--group", "all", "--no-report", "--quiet"]
    if domain is not None:
        argv += ["--domain", str(domain)]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)
    proc = subprocess.Popen(argv, env=env, cwd=ROOT, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        out, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            out, _ = proc.communicate(timeout=15)
        raise RuntimeError(f"run.py did not finish within {RUN_TIMEOUT_S:g} s:\n{out.decode(errors='replace')}")
    finally:
        try:  # nothing of the run may outlive it
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    if proc.returncode != 0:
        raise RuntimeError(f"run.py exited with status {proc.returncode}:\n{out.decode(errors='replace')}")


def refresh_install() -> None:
    """In venv mode the nodes run the pip-installed copy of ros_ws/src: update it first,
    so the recording comes from the code that source_sha256 describes."""
    if os.environ.get("PROJECT_ROS_MODE") != "venv":
        return
    proc = subprocess.run(["bash", str(ROOT / "scripts" / "bootstrap.sh")], cwd=ROOT, capture_output=True,
                          text=True, timeout=900)
    if proc.returncode != 0:
        raise RuntimeError(f"scripts/bootstrap.sh failed:\n{proc.stdout}{proc.stderr}")


def make_fixture(out: Path, steps: int, domain: int | None) -> int:
    """Record and install the fixture; returns its size in bytes."""
    import yaml

    refresh_install()

    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="make_fixture-") as tmp:
        run_dir = Path(tmp) / "run"
        record(run_dir, steps, domain)
        stage = Path(tmp) / "fixture"
        stage.mkdir()
        shutil.copytree(run_dir / "bag", stage / "bag")
        shutil.copytree(run_dir / "params", stage / "params")
        for name in ("scenario.yaml", "graph.yaml", "nodes.yaml", "version.txt"):
            if (run_dir / name).is_file():
                shutil.copy2(run_dir / name, stage / name)
        version = (run_dir / "version.txt").read_text(encoding="utf-8").strip() \
            if (run_dir / "version.txt").is_file() else ""
        info = {
            "fixture": "paper example, recorded by scripts/run.py, replayed by tests/test_replay.py",
            "regenerate": "python tools/make_fixture.py" + (f" --steps {steps}" if steps != 300 else ""),
            "scenario": "scenarios/paper_example.yaml",
            "steps": steps,
            "group": "all",
            "software_version": version,
            "source_sha256": source_hash(),
            "sources": list(SOURCES),
            "made": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
        }
        (stage / "fixture.yaml").write_text(yaml.safe_dump(info, sort_keys=False), encoding="utf-8")
        size = dir_size(stage)
        if size > MAX_BYTES:
            raise RuntimeError(f"fixture would be {size} bytes, more than {MAX_BYTES}; use fewer --steps")
        old = out.with_name(out.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        if out.exists():
            out.rename(old)
        shutil.move(str(stage), str(out))
        if old.exists():
            shutil.rmtree(old)
    return size


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="make_fixture", description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=300, help="control steps to record (default 300 = 3 s)")
    p.add_argument("--domain", type=int, help="ROS_DOMAIN_ID of the recording run (default: a free one)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"fixture directory (default {DEFAULT_OUT})")
    args = p.parse_args(argv)
    if args.steps < 1:
        print(f"error: --steps must be >= 1, got {args.steps}", file=sys.stderr)
        return 2
    try:
        size = make_fixture(args.out, args.steps, args.domain)
    except (RuntimeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(f"fixture {args.out}: {size} bytes ({size / 1024 / 1024:.2f} MB), {args.steps} steps", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
