"""The faults of a run checked against its plan, and written into its bag's metadata (before anything starts)."""

from __future__ import annotations

import shutil
from collections.abc import Mapping, Sequence

import yaml

from fleet_core.faults import Fault, HostSettings, KillProcess

from .fault_actions import RunContext, child_of, handler_of
from .link_faults import LinkSetup
from .processes import Child
from .rundir import RunPlan

__all__ = ["check_faults", "child_of", "faults_metadata", "record_in_metadata"]


def check_faults(faults: Sequence[Fault], plan: RunPlan, children: Sequence[Child], *, hosts: Sequence[str] | None,
                 respawn: bool) -> list[str]:
    """Problems of ``faults`` for this run (empty: they fit); checked before anything starts, each by the handler
    of its action (fleet_bringup.fault_actions)."""
    ctx = RunContext(plan, children, hosts, respawn)
    problems: list[str] = []
    for f in faults:
        if plan.mode not in f.record.modes:
            problems.append(f"fault '{f.describe()}': only in {' or '.join(f.record.modes)} runs (this one is "
                            f"{plan.mode})")
            continue
        problems += handler_of(f).check(f, ctx)
    if respawn and not any(isinstance(f.action, KillProcess) for f in faults):
        problems.append("--respawn: no kill fault to respawn from (add --fault kill:node=...,at=...)")
    if any(isinstance(f.action, HostSettings) and f.action.group == "link" and "loss" in f.action.settings
           for f in faults) \
            and shutil.which("nft") is None:
        problems.append("loss faults need nftables' 'nft' command (Debian package nftables; "
                        "scripts/bootstrap.sh installs it as root)")
    return problems


def record_in_metadata(plan: RunPlan, entries: Mapping[str, str]) -> None:
    """Add key=value entries to the recorder's bag metadata (its params file; before it starts)."""
    rec = next((n for n in plan.nodes if n.executable == "recorder"), None)
    if rec is None:
        return
    path = plan.run_dir / rec.params_file
    doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    params = doc[rec.fqn]["ros__parameters"]
    params["metadata"] = [*params.get("metadata", []), *(f"{k}={v}" for k, v in entries.items())]
    path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None), encoding="utf-8")


def faults_metadata(faults: Sequence[Fault], hosts: Mapping[str, str] | None, link: LinkSetup | None,
                    respawn: bool) -> dict[str, str]:
    """The bag metadata entries that say where everything ran and what went wrong on purpose."""
    out: dict[str, str] = {}
    if hosts is not None:
        by_host: dict[str, list[str]] = {}
        for fqn, h in hosts.items():
            by_host.setdefault(h, []).append(fqn)
        out["hosts"] = "; ".join(f"{h}: {', '.join(n)}" for h, n in by_host.items())
    if faults:
        out["faults"] = "; ".join(f.describe() for f in faults) + ("; --respawn" if respawn else "")
    if link is not None and link.lines:
        out["links"] = "; ".join(link.lines)
    return out
