"""Scenario files: one YAML document describing a whole run.

The loader checks everything before anything runs and reports every problem
with its field path (``followers[2].M``, list indices from 0) in one
:class:`~fleet_core.errors.ScenarioError`. Numbers may be written as YAML
numbers or as arithmetic strings over ``pi`` (``"100*pi"``, ``"pi/6"``;
:mod:`fleet_core.scenario_fields`); the sections are read by
:mod:`fleet_core.scenario_sections`. The README documents every field.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

from ._validate import Vec3
from .communication import CommunicationPolicy, parse_communication
from .controller import INITIAL_THETAHAT, VARIANTS, FollowerLaw, Gains
from .errors import GraphError, ScenarioError
from .faults import fault_problems
from .fleet import expand_fleet
from .graph import CommunicationGraph
from .layouts import PUBLISH_DERIVED
from .integrators import INTEGRATORS, RTOL, SUBSTEPS, IntegratorSpec, Plant
from .leader import Trajectory
from .quantizers import QuantizerSpec
from .requirements import Requirement, parse_requirements
from .scenario_fields import FieldChecker, join_path
from .scenario_sections import (OutsidePlant, parse_disturbance, parse_gains, parse_leader, parse_model,
                                parse_outside_plant, parse_plant_model, parse_quantizer, parse_thrusters)
from .signals import SinusoidSignal
from .thrusters import Thrusters
from .timing import CONTROL_PERIOD, FreeRunning, parse_free_running
from .vessel import INITIAL_ETA, INITIAL_V, THETA, VesselModel
from .yaml_file import YamlFileError, read_yaml

T = TypeVar("T")

NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
#: Stamps are integer nanoseconds k * T, so T must be a whole number of ns.
NS = 1_000_000_000


@dataclass(frozen=True)
class FollowerSpec:
    """One follower: its plant (model, true theta, xi), initial state, gains, quantizers."""

    name: str
    model: VesselModel
    theta: float
    eta0: Vec3
    v0: Vec3
    thetahat0: float
    gains: Gains
    quantizer: tuple[QuantizerSpec, ...]
    disturbance: SinusoidSignal
    #: the plant is an outside program (``plant:``, distributed free-running runs only; in-process runs
    #: simulate the model above)
    outside_plant: OutsidePlant | None = None
    #: model error: the plant's true model where it differs from the controller's ``model`` (``plant_model:``;
    #: None: the same), and thrusters between tau_cmd and the hull (``thrusters:``; None: tau as commanded)
    plant_model: VesselModel | None = None
    thrusters: Thrusters | None = None

    @property
    def plant(self) -> Plant:
        """The plant as it is: the true model (``plant_model``, else ``model``), the true theta, xi."""
        return Plant(self.plant_model or self.model, self.theta, self.disturbance)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``document`` is the parsed YAML it came from."""

    name: str
    description: str
    followers: tuple[FollowerSpec, ...]
    graph: CommunicationGraph
    leader: Trajectory
    control_period: float
    duration: float
    integrator: IntegratorSpec
    variant: str
    document: Mapping[str, Any] = field(repr=False)
    #: settings of the free-running mode (section ``free_running:``; defaults when absent)
    free_running: FreeRunning = field(default_factory=FreeRunning)
    #: whether the nodes publish the values nothing in the fleet reads (fleet_core.layouts.DERIVED_LEAVES:
    #: e1, e2, thetahat, v); without them check and report derive them from the recorded inputs
    publish_derived: bool = bool(PUBLISH_DERIVED.default)
    #: which messages go out and what their receivers hold (section ``communication:``;
    #: fleet_core.communication; the ``paper`` preset when absent)
    communication: CommunicationPolicy = field(default_factory=CommunicationPolicy)
    #: what the run must satisfy (section ``requirements:``; fleet_core.requirements), in file order
    requirements: tuple[Requirement, ...] = ()

    @property
    def N(self) -> int:
        return len(self.followers)

    @property
    def steps(self) -> int:
        """Number of control steps K: samples at t_k = k T for k = 0..K-1."""
        return steps_for(self.duration, self.control_period)

    @property
    def period_ns(self) -> int:
        return round(self.control_period * NS)

    def law(self, i: int) -> FollowerLaw:
        """The controller constants of follower i (0-based)."""
        f = self.followers[i]
        return FollowerLaw(
            f.model, f.gains, b=float(self.graph.b[i]),
            in_weights=[a for _, a in self.graph.in_neighbours(i)],
            out_weight_squares=self.graph.out_weight_squares(i), N=self.N, variant=self.variant,
        )

    def to_yaml(self) -> str:
        return yaml.safe_dump(dict(self.document), sort_keys=False)

    def with_duration(self, duration: float) -> "Scenario":
        """The same scenario over another horizon (for short test runs)."""
        doc = dict(self.document)
        doc["duration"] = float(duration)
        return parse_scenario(doc, source=f"{self.name} (duration {duration})")

    def with_publish_derived(self, publish: bool) -> "Scenario":
        """The same scenario with or without the derived topics (``run.py --[no-]publish-derived``)."""
        doc = dict(self.document)
        doc["publish_derived"] = bool(publish)
        return parse_scenario(doc, source=f"{self.name} (publish_derived {str(publish).lower()})")

    def with_communication(self, preset: str) -> "Scenario":
        """The scenario under a named policy (fleet_core.communication.PRESETS): its section replaced by it."""
        doc = dict(self.document)
        doc["communication"] = {"preset": preset}
        return parse_scenario(doc, source=f"{self.name} (communication {preset})")

    def outside_plants(self) -> list[OutsidePlant]:
        """The followers' outside plants (``followers[i].plant``), in follower order."""
        return [f.outside_plant for f in self.followers if f.outside_plant is not None]

    def with_free_running(self, free_running: FreeRunning) -> "Scenario":
        """The same scenario with other free-running settings (command-line overrides)."""
        doc = dict(self.document)
        doc["free_running"] = free_running.to_document()
        return parse_scenario(doc, source=f"{self.name} (free_running overrides)")


def steps_for(duration: float, period: float) -> int:
    """K = ceil(duration / T), tolerant to the rounding of duration / T."""
    return max(1, math.ceil(duration / period - 1e-9))


_FOLLOWER_KEYS = ("name", "M", "coriolis", "damping", "theta", "initial", "gains")
#: ``initial:`` of a follower: the plant's state, the controller's estimate (declared where they belong)
_INITIAL = (INITIAL_ETA, INITIAL_V, INITIAL_THETAHAT)


def _follower(ck: FieldChecker, value: Any, path: str, quant: tuple[QuantizerSpec, ...] | None,
              dist: SinusoidSignal | None) -> FollowerSpec | None:
    doc = ck.mapping(value, path, _FOLLOWER_KEYS, ("quantizer", "disturbance", "plant", "plant_model", "thrusters"))
    if doc is None:
        return None
    name = doc.get("name")
    if "name" in doc and (not isinstance(name, str) or not NAME_RE.match(name)):
        ck.fail(join_path(path, "name"), f"must match {NAME_RE.pattern} (it becomes a ROS namespace), got {name!r}")
        name = None
    model = parse_model(ck, doc, path)
    theta = ck.field_number(doc["theta"], join_path(path, "theta"), THETA) if "theta" in doc else None
    init = ck.mapping(doc["initial"], join_path(path, "initial"), [f.name for f in _INITIAL]) \
        if "initial" in doc else None
    eta0, v0, th0 = (ck.field(init[f.name], join_path(path, f"initial.{f.name}"), f) if init and f.name in init
                     else None for f in _INITIAL)
    gains = parse_gains(ck, doc["gains"], join_path(path, "gains")) if "gains" in doc else None
    if "quantizer" in doc:
        quant = parse_quantizer(ck, doc["quantizer"], join_path(path, "quantizer"))
    if "disturbance" in doc:
        dist = parse_disturbance(ck, doc["disturbance"], join_path(path, "disturbance"))
    outside = parse_outside_plant(ck, doc["plant"], join_path(path, "plant")) if "plant" in doc else None
    plant_model = (parse_plant_model(ck, doc["plant_model"], join_path(path, "plant_model"), model)
                   if "plant_model" in doc and model is not None else None)
    thrusters = parse_thrusters(ck, doc["thrusters"], join_path(path, "thrusters")) if "thrusters" in doc else None
    parts = (name, model, theta, eta0, v0, th0, gains, quant, dist)
    optional = {"plant": outside, "plant_model": plant_model, "thrusters": thrusters}
    if any(p is None for p in parts) or any(key in doc and v is None for key, v in optional.items()):
        return None
    return FollowerSpec(
        name=str(name), model=model, theta=theta, eta0=tuple(eta0), v0=tuple(v0),  # type: ignore[arg-type]
        thetahat0=th0, gains=gains, quantizer=quant, disturbance=dist,  # type: ignore[arg-type]
        outside_plant=outside, plant_model=plant_model, thrusters=thrusters,
    )


_TOP_REQUIRED = ("name", "control_period", "duration", "graph", "quantizer", "leader", "disturbance", "followers")
_TOP_OPTIONAL = ("description", "integrator", "controller", "free_running", "fleet", "faults", "publish_derived",
                 "communication", "requirements")


def expand_document(document: Any, source: str = "<scenario>") -> Any:
    """The document with a ``fleet:`` section expanded (:mod:`fleet_core.fleet`); else as is.

    Raises:
        ScenarioError: the fleet section is invalid (``fleet.*`` field paths).
    """
    if not (isinstance(document, Mapping) and "fleet" in document):
        return document
    ck = FieldChecker()
    expanded = expand_fleet(document, ck)
    if expanded is None or ck.problems:
        raise ScenarioError(source, ck.problems or [("fleet", "cannot be expanded")])
    return expanded


_FOLLOWER_PATH = re.compile(r"^followers\[(\d+)\](.*)$")


def _fleet_paths(problems: Sequence[tuple[str, str]]) -> list[tuple[str, str]]:
    """Problems of an expanded fleet, named by the fleet fields they come from.

    ``followers[3].gains.C1`` comes from ``fleet.template.gains.C1`` (or its
    spread), ``graph.*`` from ``fleet.graph``; one line per template field and
    reason, listing the followers it concerns.
    """
    merged: dict[tuple[str, str], list[str]] = {}
    for path, reason in problems:
        m = _FOLLOWER_PATH.match(path)
        if m:
            key = (f"fleet.template{m.group(2)}", reason)
            merged.setdefault(key, []).append(f"followers[{m.group(1)}]")
        elif path == "graph" or path.startswith("graph."):
            merged.setdefault(("fleet.graph", reason), [])
        else:
            merged.setdefault((path, reason), [])
    out = []
    for (path, reason), where in merged.items():
        if where:
            shown = ", ".join(where[:3]) + (f" and {len(where) - 3} more" if len(where) > 3 else "")
            reason = f"{reason} (in {shown} after expansion)"
        out.append((path, reason))
    return out


def parse_scenario(document: Any, source: str = "<scenario>") -> Scenario:
    """Validate a parsed YAML document and build the :class:`Scenario`.

    A ``fleet:`` section is expanded first; the scenario's ``document`` is
    then the expanded one (what runs).

    Raises:
        ScenarioError: listing every problem found, each with its field path.
    """
    if not (isinstance(document, Mapping) and "fleet" in document):
        return _parse_expanded(document, source)
    expanded = expand_document(document, source)
    try:
        return _parse_expanded(expanded, source)
    except ScenarioError as exc:
        raise ScenarioError(source, _fleet_paths(exc.problems)) from None


def _parse_expanded(document: Any, source: str) -> Scenario:
    ck = FieldChecker()
    doc = ck.mapping(document, "", _TOP_REQUIRED, _TOP_OPTIONAL)
    if doc is None:
        raise ScenarioError(source, ck.problems)
    name = doc.get("name")
    if "name" in doc and not isinstance(name, str):
        ck.fail("name", "expected a string")
    description = doc.get("description", "")
    if not isinstance(description, str):
        ck.fail("description", "expected a string")
    period = ck.field_number(doc["control_period"], "control_period", CONTROL_PERIOD) if "control_period" in doc else None
    if period is not None and (abs(period * NS - round(period * NS)) > 1e-6 or round(period * NS) < 1):
        ck.fail("control_period", f"must be a whole number of nanoseconds (stamps are k*T), got {period}")
    duration = ck.number(doc["duration"], "duration", positive=True) if "duration" in doc else None
    if period is not None and duration is not None and duration < period:
        ck.fail("duration", f"must be at least one control period ({period} s), got {duration}")

    integ = IntegratorSpec()
    if "integrator" in doc:
        idoc = ck.mapping(doc["integrator"], "integrator", ("method",), ("substeps", "rtol"))
        if idoc and "method" in idoc:
            method = ck.choice(idoc["method"], "integrator.method", INTEGRATORS)
            substeps = idoc.get("substeps", IntegratorSpec.substeps)
            if isinstance(substeps, bool) or not isinstance(substeps, int) or SUBSTEPS.problem(substeps) is not None:
                ck.fail("integrator.substeps", f"must be an integer in {SUBSTEPS.low:g}..{SUBSTEPS.high:g}, got {substeps!r}")
                substeps = IntegratorSpec.substeps
            rtol = ck.number(idoc.get("rtol", IntegratorSpec.rtol), "integrator.rtol", positive=True)
            why = RTOL.problem(rtol) if rtol is not None else None
            if why is not None:
                ck.fail("integrator.rtol", why)
                rtol = None
            if method and rtol:
                integ = IntegratorSpec(method, substeps, rtol)
    variant = VARIANTS[0]
    if "controller" in doc:
        cdoc = ck.mapping(doc["controller"], "controller", (), ("variant",))
        if cdoc and "variant" in cdoc:
            variant = ck.choice(cdoc["variant"], "controller.variant", VARIANTS) or VARIANTS[0]

    quant = parse_quantizer(ck, doc["quantizer"], "quantizer") if "quantizer" in doc else None
    leader = parse_leader(ck, doc["leader"], "leader") if "leader" in doc else None
    dist = parse_disturbance(ck, doc["disturbance"], "disturbance") if "disturbance" in doc else None

    followers: list[FollowerSpec | None] = []
    raw_followers = doc.get("followers")
    if "followers" in doc:
        if not isinstance(raw_followers, list) or not raw_followers:
            ck.fail("followers", "expected a non-empty list")
            raw_followers = []
        for i, fdoc in enumerate(raw_followers):
            followers.append(_follower(ck, fdoc, f"followers[{i}]", quant, dist))
        names = [f.name for f in followers if f is not None]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            ck.fail("followers", f"names must be unique, repeated: {', '.join(dupes)}")

    graph = None
    n = len(raw_followers) if isinstance(raw_followers, list) else 0
    if "graph" in doc:
        gdoc = ck.mapping(doc["graph"], "graph", ("adjacency", "leader_weights"))
        if gdoc and "adjacency" in gdoc and "leader_weights" in gdoc:
            A = ck.matrix(gdoc["adjacency"], "graph.adjacency", n or None, n or None)
            b = ck.vector(gdoc["leader_weights"], "graph.leader_weights", n or None)
            if A is not None and b is not None:
                fnames = tuple(
                    (f.name if f is not None else f"followers[{i}]") for i, f in enumerate(followers)
                ) if len(followers) == len(b) else ()
                try:
                    graph = CommunicationGraph(A, np.array(b), fnames)
                except GraphError as exc:
                    ck.fail("graph", str(exc))

    publish_derived = doc.get("publish_derived", PUBLISH_DERIVED.default)
    if not isinstance(publish_derived, bool):
        ck.fail("publish_derived", f"expected true or false, got {publish_derived!r}")
    if "faults" in doc:  # the faults of a run (fleet_core.faults); orchestration applies them
        for fpath, reason in fault_problems(doc["faults"], "faults"):
            ck.fail(fpath, reason)
    free_running, free_problems = parse_free_running(
        doc.get("free_running"), [f.name for f in followers if f is not None])
    for fpath, reason in free_problems:
        ck.fail(fpath, reason)

    communication, comm_problems = parse_communication(doc.get("communication"))
    for cpath, reason in comm_problems:
        ck.fail(cpath, reason)
    if communication is not None and graph is not None and period is not None and not graph.is_acyclic:
        for kind in ("alpha", "alpha_dot"):
            if not communication.rule(kind).holds_current(period):
                ck.fail(f"communication.{kind}", "must be sent every tick or on change on a graph with cycles "
                        "(there alpha is exchanged in sweeps within a tick; fleet_core.simulator.neighbour_alpha)")

    requirements, req_problems = parse_requirements(
        doc.get("requirements"), [f.name for f in followers if f is not None])
    for rpath, reason in req_problems:
        ck.fail(rpath, reason)

    if ck.problems:
        raise ScenarioError(source, ck.problems)
    assert period is not None and duration is not None and graph is not None and leader is not None
    assert free_running is not None
    return Scenario(
        name=str(name), description=str(description),
        followers=tuple(f for f in followers if f is not None), graph=graph, leader=leader,
        control_period=period, duration=duration, integrator=integ, variant=variant,
        document=dict(doc), free_running=free_running, publish_derived=bool(publish_derived),
        communication=communication or CommunicationPolicy(), requirements=requirements,
    )


#: A scenario is a page of YAML; a file far larger is not one (and is not read into memory).


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file.

    Raises:
        ScenarioError: the file is missing, not YAML, or invalid (every
            problem listed with its field path).
    """
    p = Path(path)
    try:
        document = read_yaml(p, "scenario")
    except YamlFileError as exc:
        raise ScenarioError(str(p), [("<file>", str(exc))]) from exc
    return parse_scenario(document, source=str(p))
