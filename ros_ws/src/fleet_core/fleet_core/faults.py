"""Faults of a run: bad links and misbehaving processes, as declared data.

Declared in the scenario's ``faults:`` list or with ``run.py --fault``; no
ROS, no networking here (fleet_bringup.link_faults and fleet_bringup.fault_driver apply them).
Each entry is a mapping with a ``kind``:

======================  ==========================================  =============================================
kind                    fields                                      effect
======================  ==========================================  =============================================
``loss``                ``host``, ``percent`` in [0, 100]           drop that share of the packets in each direction
                                                                    of the host's link (nftables ``numgen``)
``rate``                ``host``, ``kbit`` > 0                      limit each direction of the link (tbf)
``delay``               ``host``, ``ms`` >= 0, ``jitter_ms`` >= 0   latency (netem where the kernel has it, else
                                                                    emulated in the receive path, labelled so)
``partition``           ``host``, ``start`` >= 0, ``end`` > start   the host's link down over [start, end]
``kill``                ``node`` (fully qualified), ``at`` >= 0     SIGKILL the node's process at ``at``
                                                                    (``--respawn``: start it again, resumed)
``leader_silent``       ``start`` >= 0, ``end`` > start             the leader's process stopped (SIGSTOP) over
                                                                    [start, end]
======================  ==========================================  =============================================

``host`` is a host name of the run or ``all``. Times are the run's time in
seconds: sim time in lockstep, fleet time in free-running mode. A window
fault starts when the run's time reaches ``start`` and lasts ``end - start``
seconds of wall-clock time (in lockstep a partition or a silent leader stops
sim time, so its end cannot be put on it).

Command line: ``--fault KIND:key=value,key=value``, e.g.
``--fault loss:host=all,percent=5`` or ``--fault kill:node=/vessel_1/controller,at=2``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .errors import FleetError

LINK_KINDS = ("loss", "rate", "delay")
WINDOW_KINDS = ("partition", "leader_silent")
KINDS = (*LINK_KINDS, "partition", "kill", "leader_silent")
ALL_HOSTS = "all"

#: Fields of each kind: (required, optional).
_FIELDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "loss": (("host", "percent"), ()),
    "rate": (("host", "kbit"), ()),
    "delay": (("host", "ms"), ("jitter_ms",)),
    "partition": (("host", "start", "end"), ()),
    "kill": (("node", "at"), ()),
    "leader_silent": (("start", "end"), ()),
}

#: Where a multi-host run records what its faulty links did (measured at the end of the run, one
#: diagnostic_msgs/DiagnosticArray): fleet_bringup publishes it, fleet_analysis reads it from the bag.
LINKS_TOPIC = "/fleet/links"


class FaultError(FleetError, ValueError):
    """A fault declaration is invalid; the message names the field."""


@dataclass(frozen=True)
class Fault:
    """One declared fault (fields not used by ``kind`` keep their defaults)."""

    kind: str
    host: str = ""
    node: str = ""
    percent: float = 0.0
    kbit: float = 0.0
    ms: float = 0.0
    jitter_ms: float = 0.0
    start: float = 0.0
    end: float = 0.0

    @property
    def at(self) -> float:
        return self.start

    def describe(self) -> str:
        """One line, as stored in the bag's metadata and shown in the report."""
        if self.kind == "loss":
            return f"loss {self.percent:g} % on host {self.host}"
        if self.kind == "rate":
            return f"rate {self.kbit:g} kbit/s on host {self.host}"
        if self.kind == "delay":
            return f"delay {self.ms:g} ms +- {self.jitter_ms:g} ms on host {self.host}"
        if self.kind == "partition":
            return f"partition of host {self.host} over [{self.start:g}, {self.end:g}] s"
        if self.kind == "kill":
            return f"kill {self.node} at {self.start:g} s"
        return f"leader silent over [{self.start:g}, {self.end:g}] s"


def _number(value: Any, path: str, problems: list[tuple[str, str]], *, low: float = 0.0,
            high: float = math.inf, strict_low: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        problems.append((path, f"expected a finite number, got {value!r}"))
        return 0.0
    v = float(value)
    if v < low or (strict_low and v == low) or v > high:
        lo = f"> {low:g}" if strict_low else f">= {low:g}"
        problems.append((path, f"must be {lo}" + (f" and <= {high:g}" if math.isfinite(high) else "") + f", got {v:g}"))
    return v


def fault_problems(document: Any, path: str = "faults") -> list[tuple[str, str]]:
    """Every problem of a ``faults:`` list, as (field path, reason); empty when valid."""
    return _parse(document, path)[1]


def parse_faults(document: Any, path: str = "faults") -> tuple[Fault, ...]:
    """The faults of a ``faults:`` list (None: no faults).

    Raises:
        FaultError: naming every invalid field.
    """
    faults, problems = _parse(document, path)
    if problems:
        raise FaultError("; ".join(f"{p}: {r}" for p, r in problems))
    return faults


def _parse(document: Any, path: str) -> tuple[tuple[Fault, ...], list[tuple[str, str]]]:
    problems: list[tuple[str, str]] = []
    if document is None:
        return (), problems
    if not isinstance(document, list):
        return (), [(path, "expected a list of faults, each a mapping with a kind")]
    out = []
    for i, entry in enumerate(document):
        p = f"{path}[{i}]"
        if not isinstance(entry, Mapping):
            problems.append((p, f"expected a mapping with a kind, got {entry!r}"))
            continue
        kind = entry.get("kind")
        if kind not in _FIELDS:
            problems.append((f"{p}.kind", f"expected one of {', '.join(KINDS)}, got {kind!r}"))
            continue
        required, optional = _FIELDS[kind]
        missing = [f for f in required if f not in entry]
        for f in missing:
            problems.append((f"{p}.{f}", f"required for kind {kind}"))
        unknown = sorted(set(entry) - {"kind", *required, *optional})
        for f in unknown:
            problems.append((f"{p}.{f}", f"unknown field for kind {kind} (fields: {', '.join(required + optional)})"))
        if missing:
            continue
        fields: dict[str, Any] = {}
        if "host" in required:
            host = entry["host"]
            if not isinstance(host, str) or not host:
                problems.append((f"{p}.host", f"expected a host name or {ALL_HOSTS!r}, got {host!r}"))
            fields["host"] = str(host)
        if kind == "loss":
            fields["percent"] = _number(entry["percent"], f"{p}.percent", problems, high=100.0)
        elif kind == "rate":
            fields["kbit"] = _number(entry["kbit"], f"{p}.kbit", problems, strict_low=True, high=1e7)
        elif kind == "delay":
            fields["ms"] = _number(entry["ms"], f"{p}.ms", problems, high=60_000.0)
            fields["jitter_ms"] = _number(entry.get("jitter_ms", 0.0), f"{p}.jitter_ms", problems, high=60_000.0)
        elif kind == "kill":
            node = entry["node"]
            if not isinstance(node, str) or not node.startswith("/") or node.endswith("/"):
                problems.append((f"{p}.node", f"expected a fully qualified node name like /vessel_1/controller, "
                                              f"got {node!r}"))
            fields["node"] = str(node)
            fields["start"] = _number(entry["at"], f"{p}.at", problems)
        else:  # windows
            start = _number(entry["start"], f"{p}.start", problems)
            end = _number(entry["end"], f"{p}.end", problems)
            if end <= start:
                problems.append((f"{p}.end", f"must be > start ({start:g}), got {end:g}"))
            fields.update(start=start, end=end)
        out.append(Fault(kind, **fields))
    return tuple(out), problems


def parse_cli_fault(text: str) -> dict[str, Any]:
    """``KIND:key=value,...`` as the mapping a ``faults:`` entry would be (numbers as floats).

    Raises:
        FaultError: malformed text.
    """
    kind, sep, rest = text.partition(":")
    if not kind:
        raise FaultError(f"--fault {text!r}: expected KIND:key=value,... with KIND in {', '.join(KINDS)}")
    entry: dict[str, Any] = {"kind": kind.strip()}
    if sep and rest.strip():
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            if not eq or not key.strip():
                raise FaultError(f"--fault {text!r}: expected key=value, got {item!r}")
            v: Any = value.strip()
            try:
                v = float(v)
            except ValueError:
                pass
            entry[key.strip()] = v
    return entry


def link_faults_of(faults: Sequence[Fault], hosts: Sequence[str]) -> dict[str, dict[str, float]]:
    """Per host: the link settings (loss percent, rate kbit, delay ms, jitter ms) that apply.

    A fault naming one host overrides an ``all`` one of the same kind.
    """
    out: dict[str, dict[str, float]] = {h: {} for h in hosts}
    for specific in (False, True):
        for f in faults:
            if f.kind not in LINK_KINDS or (f.host != ALL_HOSTS) != specific:
                continue
            targets = hosts if f.host == ALL_HOSTS else [f.host]
            for h in targets:
                if f.kind == "loss":
                    out[h]["loss"] = f.percent
                elif f.kind == "rate":
                    out[h]["kbit"] = f.kbit
                else:
                    out[h]["delay_ms"] = f.ms
                    out[h]["jitter_ms"] = f.jitter_ms
    return out
