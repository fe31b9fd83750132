#!/usr/bin/env python3
"""Regenerate the sections of docs/ that mirror the code: topics, frames, node parameters (docs/interfaces.md),
the tables of kinds (quantizers, trajectories, disturbances, integrators: docs/scenarios_and_studies.md; send
modes: docs/communication.md; faults: docs/running.md), each from its table in fleet_core (fleet_core.kinds).

    python tools/gen_docs.py --write    # update the docs in place
    python tools/gen_docs.py --check    # exit 1 if a generated section is out of date (a test runs this)

Sections sit between ``<!-- BEGIN GENERATED: name -->`` and
``<!-- END GENERATED: name -->`` markers.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any


DOCS = Path(__file__).resolve().parent.parent / "docs"
INTERFACES = DOCS / "interfaces.md"

NODE_MODULES = [
    ("vessel_sim", "/<vessel>/vessel_sim", "vessel_sim.node"),
    ("plant_adapter (vessel_sim, followers with an outside plant)", "/<vessel>/plant_adapter", "vessel_sim.adapter"),
    ("quantizer_node", "/<vessel>/quantizer", "quantizer_node.node"),
    ("vessel_controller", "/<vessel>/controller", "vessel_controller.node"),
    ("leader_node", "/leader/leader", "leader_node.node"),
    ("lockstep (fleet_runtime)", "/lockstep", "fleet_runtime.lockstep"),
    ("recorder (fleet_runtime)", "/recorder", "fleet_runtime.recorder"),
    ("monitor (fleet_runtime)", "/monitor", "fleet_runtime.graph_monitor"),
    ("fleet_clock (fleet_runtime, free-running mode)", "/fleet_clock", "fleet_runtime.fleet_clock"),
    ("live_view (fleet_runtime, run.py --live)", "/live_view", "fleet_runtime.live_view"),
]


def topics_section() -> str:
    from fleet_ros.topics import TOPIC_TABLE

    lines = ["| topic | type | publisher | subscribers | fields |", "|---|---|---|---|---|"]
    for t in TOPIC_TABLE:
        lines.append(f"| `{t.name}` | `{t.type}` | {t.publisher} | {t.subscribers} | {t.fields} |")
    return "\n".join(lines)


def frames_section() -> str:
    """Frame and unit of every value of every per-step topic, from fleet_core.layouts."""
    from fleet_core.layouts import FOLLOWER_QUANTITIES, LEADER_QUANTITIES

    lines = ["| topic | type | header.frame_id | fields = value [unit] | what it is |", "|---|---|---|---|---|"]
    rows = [(f"/{{ns}}/{leaf}", q) for leaf, q in FOLLOWER_QUANTITIES.items()]
    rows += [(f"/leader/{leaf}", q) for leaf, q in LEADER_QUANTITIES.items()]
    for topic, q in rows:
        if q.named:
            values = ", ".join(f"`{q.fields[0]}[{i}]` = {v} [{u}] (`name[{i}]` = `{v}`)"
                               for i, (v, u) in enumerate(zip(q.values, q.units)))
        else:
            values = ", ".join(f"`{f}` = {v} [{u}]" for f, v, u in zip(q.fields, q.values, q.units))
        lines.append(f"| `{topic}` | `{q.msgtype}` | {f'`{q.frame}`' if q.frame else 'none'} | {values} | {q.meaning} |")
    return "\n".join(lines)


def _fmt(value: object) -> str:
    return f"`{value!r}`".replace("|", "\\|")


def params_section() -> str:
    out = []
    for package, fqn, module in NODE_MODULES:
        mod = importlib.import_module(module)
        out.append(f"**{package}** — node `{fqn}`\n")
        out.append("| parameter | default | range | changeable | description |")
        out.append("|---|---|---|---|---|")
        for spec in mod.PARAMS:
            rng = f"[{spec.low:g}, {spec.high:g}]" if spec.low is not None and spec.high is not None else ""
            out.append(f"| `{spec.name}` | {_fmt(spec.default)} | {rng} | {'no' if spec.read_only else 'yes'} "
                       f"| {spec.description} |")
        out.append("")
    return "\n".join(out).rstrip()


def _cell(text: str) -> str:
    """Text in a Markdown table cell (a | would end the cell)."""
    return text.replace("|", "\\|")


def _field_text(f: Any, per: str = "") -> str:
    """A declared field (fleet_core.kinds.Field) as the kinds tables show it."""
    rng = f.range_text()
    unit = f" [{f.unit}]" if f.unit and not f.unit.startswith("of ") else ""
    return f"`{f.name}`{per}{unit}{' ' + rng if rng else ''}{' (whole number)' if f.integer else ''}"


def quantizer_kinds_section() -> str:
    from fleet_core.quantizers import QUANTIZER_KINDS

    lines = ["| `quantizer.kind` | fields (a number, or 6: one per component eta.x, eta.y, eta.psi, vbar.x, "
             "vbar.y, vbar.r) | what it is |", "|---|---|---|"]
    for k in QUANTIZER_KINDS.values():
        fields = "; ".join(_cell(f"{_field_text(f)}: {f.description}") for f in k.fields) or "none"
        resume = "" if k.resumable else " Its memory does not follow from its output: `run.py --respawn` " \
                                          "cannot resume its quantizer node (refused before the start)."
        lines.append(f"| `{k.name}` | {fields} | {_cell(k.description)}.{resume} |")
    return "\n".join(lines)


def fault_kinds_section() -> str:
    from fleet_core.faults import FAULT_KINDS
    from fleet_core.timing import RUN_MODES

    lines = ["| kind | fields | what happens |", "|---|---|---|"]
    for k in FAULT_KINDS.values():
        target = {"host": "`host` (a host or `all`)" if k.all_hosts else "`host`",
                  "node": "`node` (fully qualified, e.g. `/vessel_1/controller`)"}.get(k.target, "")
        fields = [target] if target else []
        fields += [_field_text(f) + ("" if f.default is None else f" (default {f.default:g})") for f in k.fields]
        only = "" if set(k.modes) == set(RUN_MODES) else f" (only in {' or '.join(k.modes)} runs)"
        lines.append(f"| `{k.name}` | {_cell(', '.join(fields))} | {_cell(k.effect)}{only} |")
    return "\n".join(lines)


def send_modes_section() -> str:
    from fleet_core.communication import SEND_MODES

    lines = ["| `send` | an event is | `threshold`, `relative` apply | receivers hold the current value |",
             "|---|---|---|---|"]
    for m in SEND_MODES.values():
        lines.append(f"| `{m.name}` | {_cell(m.description)} | {'yes' if m.thresholds else 'no'} "
                     f"| {'yes, unless `min_interval` holds it back' if m.holds_current else 'no'} |")
    return "\n".join(lines)


def trajectory_kinds_section() -> str:
    from fleet_core.leader import TRAJECTORY_KINDS
    from fleet_core.signals import DISTURBANCE_KINDS

    lines = ["| section | `kind` | fields | what it is |", "|---|---|---|---|"]
    for k in TRAJECTORY_KINDS.values():
        lines.append(f"| `leader` | `{k.name}` | {_cell(k.fields)} | {_cell(k.description)} |")
    for d in DISTURBANCE_KINDS.values():
        lines.append(f"| `disturbance` | `{d.name}` | {_cell(', '.join(f'`{f}`' for f in d.keys) or 'none')} "
                     f"| {_cell(d.description)} |")
    return "\n".join(lines)


def integrators_section() -> str:
    from fleet_core.integrators import INTEGRATORS, RTOL, SUBSTEPS

    lines = ["| `integrator.method` | what it is |", "|---|---|"]
    lines += [f"| `{k.name}`{' (default)' if i == 0 else ''} | {_cell(k.description)} |"
              for i, k in enumerate(INTEGRATORS.values())]
    lines += ["", "| field | range | default | meaning |", "|---|---|---|---|"]
    lines += [f"| `integrator.{f.name}` | {f.range_text()}{' (whole number)' if f.integer else ''} | {f.default:g} "
              f"| {_cell(f.description)} |" for f in (SUBSTEPS, RTOL)]
    return "\n".join(lines)


#: file -> {section name -> what writes it}
SECTIONS: dict[Path, dict[str, Callable[[], str]]] = {
    INTERFACES: {"topics": topics_section, "frames": frames_section, "parameters": params_section},
    DOCS / "scenarios_and_studies.md": {"quantizer kinds": quantizer_kinds_section,
                                        "trajectory kinds": trajectory_kinds_section,
                                        "integrators": integrators_section},
    DOCS / "running.md": {"fault kinds": fault_kinds_section},
    DOCS / "communication.md": {"send modes": send_modes_section},
}


def render(path: Path, text: str) -> str:
    for name, make in SECTIONS[path].items():
        pattern = re.compile(rf"(<!-- BEGIN GENERATED: {name} -->).*?(<!-- END GENERATED: {name} -->)", re.S)
        if not pattern.search(text):
            raise SystemExit(f"docs/{path.name} has no GENERATED: {name} markers")
        text = pattern.sub(lambda m: m.group(1) + "\n" + make() + "\n" + m.group(2), text)
    return text


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--write", action="store_true")
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args()
    stale = []
    for path in SECTIONS:
        text = path.read_text(encoding="utf-8")
        new = render(path, text)
        if args.write:
            path.write_text(new, encoding="utf-8")
        elif new != text:
            stale.append(f"docs/{path.name}")
    if stale:
        print(f"{', '.join(stale)} out of date: run python tools/gen_docs.py --write", file=sys.stderr)
        return 1
    if not args.write:
        print("the generated sections of docs/ are up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
