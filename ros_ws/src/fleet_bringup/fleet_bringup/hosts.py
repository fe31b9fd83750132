"""Which emulated host each node of a run lives on (``run.py --hosts``).

``--hosts per-vessel``: one host per follower (its plant, quantizer and
controller), one for the leader, and ``shore`` for the supervisor (which
hosts ``/lockstep``), the recorder, the graph monitor and the live view (``--live``).

``--hosts FILE``: a YAML mapping ``hosts: {<host>: [<entry>, ...]}`` where an
entry is a node's fully qualified name (``/vessel_1/controller``) or a group
name standing for all its nodes (a follower name such as ``vessel_1``, or
``leader``). ``/lockstep`` (``/fleet_clock``), ``/recorder``, ``/monitor`` and ``/live_view`` that no host lists
go to ``shore``. Every other node must be on exactly one host::

    hosts:
      boat_a: [vessel_1, vessel_2]          # two vessels share a computer
      boat_b: [vessel_3]
      coast:  [leader, /lockstep, /recorder, /monitor]
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from fleet_core.yaml_file import YamlFileError, read_yaml

from .netns import valid_host_name

PER_VESSEL = "per-vessel"
SHORE = "shore"
#: Nodes of the run that are not part of the fleet (they go to shore unless placed).
INFRA_NODES = ("/lockstep", "/fleet_clock", "/recorder", "/monitor", "/live_view")


class HostsError(ValueError):
    """A hosts file or mapping is invalid; the message names the entry."""


def per_vessel(nodes: Iterable[tuple[str, str]]) -> dict[str, str]:
    """fqn -> host for (fqn, group) pairs: each group on its own host, infrastructure on shore."""
    out = {}
    for fqn, group in nodes:
        out[fqn] = SHORE if fqn in INFRA_NODES else group
    return out


def load_hosts_file(path: Path) -> Any:
    try:
        return read_yaml(path, "hosts file")
    except YamlFileError as exc:
        raise HostsError(f"hosts file {path}: {exc}") from exc


def from_document(doc: Any, nodes: Iterable[tuple[str, str]], source: str = "hosts file") -> dict[str, str]:
    """fqn -> host from a parsed hosts document; every problem named in one HostsError."""
    nodes = list(nodes)
    fqns = [f for f, _ in nodes]
    groups: dict[str, list[str]] = {}
    for fqn, group in nodes:
        groups.setdefault(group, []).append(fqn)
    problems: list[str] = []
    if not isinstance(doc, Mapping) or set(doc) != {"hosts"} or not isinstance(doc["hosts"], Mapping):
        raise HostsError(f"{source}: expected a mapping with the single key 'hosts' (host -> list of nodes)")
    out: dict[str, str] = {}
    for host, entries in doc["hosts"].items():
        if not isinstance(host, str) or not valid_host_name(host):
            problems.append(f"hosts.{host}: host names must match [a-z][a-z0-9_]{{0,31}}")
            continue
        if not isinstance(entries, list) or not entries:
            problems.append(f"hosts.{host}: expected a non-empty list of node names or groups")
            continue
        for j, entry in enumerate(entries):
            where = f"hosts.{host}[{j}]"
            if isinstance(entry, str) and entry in fqns:
                members = [entry]
            elif isinstance(entry, str) and entry in groups and not entry.startswith("/"):
                members = groups[entry]
            else:
                problems.append(f"{where}: {entry!r} is no node or group of this run "
                                f"(groups: {', '.join(g for g in groups if not g.startswith('/'))})")
                continue
            for m in members:
                if m in out and out[m] != host:
                    problems.append(f"{where}: {m} is already on host {out[m]}")
                out[m] = host
    for fqn in fqns:
        if fqn not in out:
            if fqn in INFRA_NODES:
                out[fqn] = SHORE
            else:
                problems.append(f"node {fqn} is on no host")
    if problems:
        raise HostsError(f"invalid {source}:\n  " + "\n  ".join(problems))
    return out


def resolve(spec: str, nodes: Iterable[tuple[str, str]]) -> dict[str, str]:
    """``--hosts`` value (``per-vessel`` or a file) -> fqn -> host."""
    nodes = list(nodes)
    if spec == PER_VESSEL:
        return per_vessel(nodes)
    return from_document(load_hosts_file(Path(spec)), nodes, source=f"hosts file {spec}")


def host_names(mapping: Mapping[str, str]) -> list[str]:
    """The hosts of a mapping, in first-use order (shore last)."""
    names = list(dict.fromkeys(h for h in mapping.values() if h != SHORE))
    return names + ([SHORE] if SHORE in mapping.values() else [])
