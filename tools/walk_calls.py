#!/usr/bin/env python3
"""Walk a command's calls module by module: how often control returns to a module it already left.

    python tools/walk_calls.py fleet_bringup.run_cli -- scenarios/paper_example.yaml --steps 20 --run-dir /tmp/w
    python tools/walk_calls.py --follow fleet_bringup,fleet_core fleet_bringup.run_cli -- ...

Runs ``<module>.main(argv)`` under ``sys.setprofile`` and follows every Python
call and return. A *stop* is a stretch of consecutive events in one module
of the workspace packages (``fleet_*``); code outside them (the standard
library, rclpy, numpy) is transparent, and a call into a package not followed
(``--follow``, default fleet_bringup) is one stop named by its package, not followed
inside (the offline check, the bag library, the node classes the supervisor
hosts: their own structure is not the bring-up's); a function that one frame
calls again (a loop over nodes, a property) counts only at its first call. The supervisor's run loop
(``Supervisor.run``) is one stop too: what it spins is the fleet, not the
bring-up. Printed: the stops in order, then ``stops``, ``returns`` (stops in a
module visited and left before) and ``modules``.
"""

from __future__ import annotations

import importlib
import sys
from types import FrameType
from typing import Any

FOLLOWED = ["fleet_bringup"]
OPAQUE_FUNCTIONS = {("fleet_bringup.supervisor", "run")}


def _package(module: str) -> str:
    return module.split(".", 1)[0]


def main(argv: list[str]) -> int:
    if argv[:1] in (["--help"], ["-h"], []):
        print("usage: walk_calls.py [--follow PKG,...] MODULE -- ARGV...\n" + (__doc__ or ""))
        return 0
    if argv[:1] == ["--follow"]:
        FOLLOWED[:] = argv[1].split(",")
        argv = argv[2:]
    if "--" in argv:
        i = argv.index("--")
        target, args = argv[:i], argv[i + 1:]
    else:
        target, args = argv[:1], argv[1:]
    if len(target) != 1:
        print("usage: walk_calls.py MODULE -- ARGV...", file=sys.stderr)
        return 2
    mod = importlib.import_module(target[0])
    stops: list[str] = []
    opaque: list[FrameType] = []  # the frame whose inside is one stop, while control is inside it

    called: dict[int, set[tuple[str, str]]] = {}  # id(caller frame) -> (module, function) it called already

    def caller_of(frame: FrameType) -> FrameType | None:
        f = frame.f_back
        while f is not None:
            name = f.f_globals.get("__name__", "")
            if isinstance(name, str) and name.startswith("fleet_"):
                return f
            f = f.f_back
        return None

    def label_of(frame: FrameType | None) -> str | None:
        """The stop of the nearest frame of a workspace module at or above ``frame``."""
        while frame is not None:
            name = frame.f_globals.get("__name__", "")
            if isinstance(name, str) and name.startswith("fleet_"):
                return name if _package(name) in FOLLOWED else _package(name)
            frame = frame.f_back
        return None

    def visit(label: str | None) -> None:
        if label is not None and (not stops or stops[-1] != label):
            stops.append(label)

    def profile(frame: FrameType, event: str, _arg: Any) -> None:
        if event not in ("call", "return"):
            return
        if opaque:
            if event == "return" and frame is opaque[0]:
                opaque.clear()
                visit(label_of(frame.f_back))
            return
        name = frame.f_globals.get("__name__", "")
        if not isinstance(name, str) or not name.startswith("fleet_"):
            return  # transparent: the standard library, rclpy, numpy
        if event == "return":
            called.pop(id(frame), None)
            visit(label_of(frame.f_back))  # control is back in the caller
            return
        caller = caller_of(frame)
        if caller is not None:
            # a loop calling one function again and again (a property, a helper per node) is one stop
            key = (name, frame.f_code.co_name)
            seen_here = called.setdefault(id(caller), set())
            if key in seen_here:
                opaque.append(frame)
                return
            seen_here.add(key)
        if frame.f_code.co_name == "<module>":
            opaque.append(frame)  # an import runs the module's top level: no call of the walk
        elif (name, frame.f_code.co_name) in OPAQUE_FUNCTIONS:
            visit(f"{name}.{frame.f_code.co_name}")
            opaque.append(frame)
        elif _package(name) not in FOLLOWED:
            visit(_package(name))
            opaque.append(frame)
        else:
            visit(name)

    sys.setprofile(profile)
    try:
        status = mod.main(args)
    finally:
        sys.setprofile(None)
    seen: set[str] = set()
    returns = 0
    for k, s in enumerate(stops):
        mark = ""
        if s in seen:
            returns += 1
            mark = "  <- back"
        seen.add(s)
        print(f"{k + 1:4d} {s}{mark}")
    print(f"stops {len(stops)}  returns {returns}  modules {len(seen)}  (exit status of the command: {status})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
