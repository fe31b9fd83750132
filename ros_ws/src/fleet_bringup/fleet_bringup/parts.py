"""Recording by parts (``run.py --recording parts``): where each process's part goes, and the merge.

Every process of the run (each child, and the supervisor for the step
master's topics) records what it publishes into ``<run>/parts/<process>/``
(fleet_ros.recording). After the run, once every process has exited, the
parts are merged into ``<run>/bag`` (fleet_bag.merge_bags) with the run's
metadata and attachments, the ones the recorder node would have written (its
parameter file still holds them), and the parts are removed. A part its
process could not close (killed) is merged up to its last message (parts
have no chunks: each message reaches the operating system as it is written),
and the run says so.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import yaml

from fleet_bag import BagError, merge_bags, open_bag
from fleet_ros.recording import PART_ENV

from .rundir import RunPlan

PARTS_DIR = "parts"
#: The supervisor's own part: the step master's topics (/lockstep/tick, /clock, /fleet/start, /fleet/stop, ...).
SUPERVISOR_PART = "supervisor"


def recorded_by_parts(plan: RunPlan) -> bool:
    return plan.bag_dir is not None and plan.recording == "parts"


def part_env(plan: RunPlan, process: str) -> dict[str, str]:
    """The environment that makes ``process`` record its part ({} when the run records otherwise)."""
    if not recorded_by_parts(plan):
        return {}
    return {PART_ENV: str(plan.run_dir / PARTS_DIR / process)}


def bag_metadata(plan: RunPlan) -> tuple[dict[str, str], dict[str, bytes]]:
    """The run's bag metadata and attachments, from the recorder node's parameter file."""
    rec = next(n for n in plan.nodes if n.executable == "recorder")
    params = yaml.safe_load((plan.run_dir / rec.params_file).read_text(encoding="utf-8"))[rec.fqn]["ros__parameters"]
    metadata = dict(item.partition("=")[::2] for item in params.get("metadata", []) if item)
    metadata["recording"] = "parts"
    attachments = {Path(p).name: Path(p).read_bytes() for p in params.get("attachments", []) if p}
    return metadata, attachments


def merge_parts(plan: RunPlan) -> tuple[bool, list[str]]:
    """Merge the run's parts into its bag; (ok, lines for the terminal). The parts go once merged."""
    assert plan.bag_dir is not None
    parts_dir = plan.run_dir / PARTS_DIR
    sources = sorted(p for p in parts_dir.iterdir() if p.is_dir()) if parts_dir.is_dir() else []
    if not sources:
        return False, [f"no recorded part in {parts_dir}: no process recorded anything"]
    try:
        metadata, attachments = bag_metadata(plan)
        # what each part holds, in the bag (check names a cut part; nothing was lost on the way to a part)
        held: dict[str, Any] = {}
        for src in sources:
            part = open_bag(src)
            held[src.name] = {"messages": part.message_count, "truncated": part.truncated,
                              "end_ns": part.end_time_ns}
        metadata["recording_report"] = json.dumps({"recording": "parts", "lost": {}, "parts": held})
        summary = merge_bags(sources, plan.bag_dir, metadata=metadata, attachments=attachments)
    except (BagError, OSError, KeyError, yaml.YAMLError) as exc:
        return False, [f"merging the parts in {parts_dir} into {plan.bag_dir} failed: {exc} (the parts are kept)"]
    total = sum(s.messages for s in summary)
    lines = [f"bag: merged {len(summary)} parts ({total} messages, recorded where they were published) "
             f"into {plan.bag_dir}"]
    for s in summary:
        if s.truncated:
            end = f"its last message at {s.end_ns / 1e9:.3f} s" if s.end_ns is not None else "no message"
            lines.append(f"part {s.path.name} was not closed (its process was killed): merged up to {end}, "
                         "the last message it sent (a part records each message before publishing it)")
    shutil.rmtree(parts_dir)
    return True, lines
