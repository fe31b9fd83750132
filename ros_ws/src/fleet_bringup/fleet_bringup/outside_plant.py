"""Outside plants (a follower's ``plant:``, docs/plant_contract.md): checked, resolved to a command line.

ROS-free. Before anything is written or started, :func:`resolve_outside_plants`
resolves every outside plant to its command line (the one the supervisor
starts in the follower's namespace, written into the plan) and lists every
problem with its field path (the run then exits with status 2): a run that is
not free-running, a program that is not found, a package or executable the
ament index does not know.

``{package, executable}`` is looked up as ``ros2 run`` does: the package's
marker ``share/ament_index/resource_index/packages/<package>`` under a
prefix of AMENT_PREFIX_PATH, the program ``<prefix>/lib/<package>/<executable>``
(ament_index_python, which does the same, is not in the PyPI-wheel venv).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from pathlib import Path

from fleet_core.scenario import Scenario
from fleet_core.scenario_sections import OutsidePlant
from fleet_core.timing import RunMode

#: the one run mode outside plants are supported in (lockstep needs the plant in the step handshake)
OUTSIDE_PLANT_MODE = RunMode.FREE


class OutsidePlantError(ValueError):
    """An outside plant cannot be started; the message names the scenario field."""


def package_prefix(package: str, environ: Mapping[str, str]) -> Path | None:
    """The first prefix of AMENT_PREFIX_PATH that holds ``package`` (its ament index marker), or None."""
    for prefix in filter(None, environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        if (Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return Path(prefix)
    return None


def plant_command(spec: OutsidePlant, environ: Mapping[str, str] | None = None) -> list[str]:
    """The command line of an outside plant, its program an absolute path.

    Raises:
        OutsidePlantError: the program, the package or the executable is not found (field path named).
    """
    env = os.environ if environ is None else environ
    if spec.command:
        program = shutil.which(spec.command[0], path=env.get("PATH"))
        if program is None:
            raise OutsidePlantError(f"{spec.command_path or spec.path}[0]: program {spec.command[0]!r} not found (not on PATH, not an "
                                    "executable file)")
        return [os.path.abspath(program), *spec.command[1:]]  # not resolved further: a link (sh) stays a link
    prefix = package_prefix(spec.package, env)
    if prefix is None:
        raise OutsidePlantError(f"{spec.path}.package: unknown package {spec.package!r} (not in the ament index of "
                                f"AMENT_PREFIX_PATH={env.get('AMENT_PREFIX_PATH', '')!r})")
    exe = prefix / "lib" / spec.package / spec.executable
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        raise OutsidePlantError(f"{spec.path}.executable: package {spec.package!r} has no executable "
                                f"{spec.executable!r} (looked for {exe})")
    return [str(exe), *spec.args]


def resolve_outside_plants(scenario: Scenario, mode: str, environ: Mapping[str, str] | None = None,
                           ) -> tuple[dict[str, list[str]], list[str]]:
    """(follower -> command line, problems as ``field: reason`` lines) of the scenario's outside plants
    for a run in ``mode``; the command lines are the plan's (rundir.prepare_run), resolved once."""
    commands: dict[str, list[str]] = {}
    problems = []
    for follower in scenario.followers:
        spec = follower.outside_plant
        if spec is None:
            continue
        if mode != OUTSIDE_PLANT_MODE:
            problems.append(f"{spec.path}: an outside plant runs only in the free-running mode (--mode free): "
                            "lockstep needs every plant in its step handshake, which a plant on its own clock "
                            "cannot join (docs/plant_contract.md)")
            continue
        try:
            commands[follower.name] = plant_command(spec, environ)
        except OutsidePlantError as exc:
            problems.append(str(exc))
    return commands, problems
