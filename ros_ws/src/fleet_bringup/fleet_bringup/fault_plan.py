"""The faults of a run checked against its plan, and written into its bag's metadata (before anything starts)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import yaml

from fleet_core.faults import ALL_HOSTS, Fault
from fleet_ros.topics import CONTROLLER_NODE, LEADER_NODE, QUANTIZER_NODE

from .link_faults import LinkSetup
from .processes import Child
from .rundir import RunPlan

#: The nodes --respawn can resume (fleet_bringup.resume_tracker).
RESPAWNABLE = (CONTROLLER_NODE, QUANTIZER_NODE)


def check_faults(faults: Sequence[Fault], plan: RunPlan, children: Sequence[Child], *, hosts: Sequence[str] | None,
                 respawn: bool) -> list[str]:
    """Problems of ``faults`` for this run (empty: they fit); checked before anything starts."""
    problems: list[str] = []
    fqns = {n.fqn for n in plan.nodes}
    for f in faults:
        if f.kind in ("loss", "rate", "delay", "partition"):
            if hosts is None:
                problems.append(f"fault '{f.describe()}' needs --hosts (links exist only between emulated hosts)")
            elif f.host != ALL_HOSTS and f.host not in hosts:
                problems.append(f"fault '{f.describe()}': no host {f.host!r} (hosts: {', '.join(hosts)})")
            elif f.kind == "partition" and f.host == ALL_HOSTS:
                problems.append(f"fault '{f.describe()}': a partition names one host")
        if f.kind == "kill":
            if f.node not in fqns:
                problems.append(f"fault '{f.describe()}': no node {f.node} in this run")
                continue
            child = child_of(children, f.node)
            name = f.node.rsplit("/", 1)[-1]
            if respawn and name not in RESPAWNABLE:
                problems.append(f"fault '{f.describe()}': --respawn resumes only controller and quantizer nodes")
            if respawn and name == QUANTIZER_NODE and not _quantizer_resumable(plan, f.node):
                problems.append(f"fault '{f.describe()}': --respawn cannot resume this quantizer: its kind's memory "
                                "does not follow from its last published values")
            if respawn and child is not None and len(child.nodes) > 1:
                problems.append(f"fault '{f.describe()}': the node shares process {child.name} with others; "
                                "use --group node to kill and respawn it alone")
        if f.kind == "leader_silent":
            child = child_of(children, f"/leader/{LEADER_NODE}")
            if child is None or len(child.nodes) > 1:
                problems.append(f"fault '{f.describe()}': the leader must have its own process (--group node "
                                "or vessel)")
    return problems


def _quantizer_resumable(plan: RunPlan, fqn: str) -> bool:
    """Whether the quantizer node ``fqn``'s kinds can resume from its last outputs (QuantizerKind.resumable)."""
    ns = fqn.strip("/").rpartition("/")[0]
    return all(s.kind_record.resumable for f in plan.scenario.followers if f.name == ns for s in f.quantizer)


def child_of(children: Sequence[Child], fqn: str) -> Child | None:
    """The process that holds node ``fqn`` (None: no such node)."""
    for c in children:
        if any(n.fqn == fqn for n in c.nodes):
            return c
    return None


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
