"""Scenario files: one YAML document describing a whole run.

The loader checks everything before anything runs and reports every problem
with its field path (``followers[2].M``, list indices from 0) in one
:class:`~fleet_core.errors.ScenarioError`. Numbers may be written as YAML
numbers or as arithmetic strings over ``pi`` (``"100*pi"``, ``"pi/6"``).
The README documents every field.
"""

from __future__ import annotations

import ast
import math
import operator
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml

from ._validate import Vec3
from .controller import VARIANTS, FollowerLaw, Gains
from .errors import GraphError, ScenarioError, TrajectoryError
from .faults import fault_problems
from .fleet import expand_fleet
from .graph import CommunicationGraph
from .integrators import INTEGRATORS, IntegratorSpec, Plant
from .leader import CircleTrajectory, LineTrajectory, SinusoidTrajectory, Trajectory, WaypointTrajectory
from .quantizers import COMPONENTS, QUANTIZER_KINDS, QuantizerSpec
from .signals import SinusoidSignal, SinusoidTerm
from .timing import FreeRunning, parse_free_running
from .vessel import VesselModel

T = TypeVar("T")

LEADER_KINDS = ("sinusoid", "line", "circle", "waypoints")
DISTURBANCE_KINDS = ("none", "sinusoid")
NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
MAX_SUBSTEPS = 100_000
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

    @property
    def plant(self) -> Plant:
        return Plant(self.model, self.theta, self.disturbance)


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

    def with_free_running(self, free_running: FreeRunning) -> "Scenario":
        """The same scenario with other free-running settings (command-line overrides)."""
        doc = dict(self.document)
        doc["free_running"] = free_running.to_document()
        return parse_scenario(doc, source=f"{self.name} (free_running overrides)")


def steps_for(duration: float, period: float) -> int:
    """K = ceil(duration / T), tolerant to the rounding of duration / T."""
    return max(1, math.ceil(duration / period - 1e-9))


# --- numbers --------------------------------------------------------------------

_BINOPS: dict[type, Callable[[float, float], float]] = {
    ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
    ast.Div: operator.truediv, ast.Pow: operator.pow,
}


def _eval_expr(node: ast.AST) -> float:
    if isinstance(node, ast.Expression):
        return _eval_expr(node.body)
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
        return float(node.value)
    if isinstance(node, ast.Name) and node.id == "pi":
        return math.pi
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        return _BINOPS[type(node.op)](_eval_expr(node.left), _eval_expr(node.right))
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _eval_expr(node.operand)
        return -value if isinstance(node.op, ast.USub) else value
    raise ValueError("only numbers, pi and + - * / ** are allowed")


class _Checker:
    """Collects (path, reason) problems while reading a document."""

    def __init__(self) -> None:
        self.problems: list[tuple[str, str]] = []

    def fail(self, path: str, reason: str) -> None:
        self.problems.append((path, reason))

    def mapping(self, value: Any, path: str, required: Sequence[str], optional: Sequence[str] = ()) -> dict[str, Any] | None:
        if not isinstance(value, Mapping):
            self.fail(path or "<document>", f"expected a mapping, got {type(value).__name__}")
            return None
        for key in required:
            if key not in value:
                self.fail(_join(path, key), "missing")
        allowed = set(required) | set(optional)
        for key in value:
            if key not in allowed:
                self.fail(_join(path, str(key)), f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return dict(value)

    def number(self, value: Any, path: str, *, positive: bool = False, unit_interval: bool = False) -> float | None:
        if isinstance(value, bool) or value is None:
            self.fail(path, f"expected a number, got {value!r}")
            return None
        if isinstance(value, (int, float)):
            try:
                out = float(value)
            except OverflowError:
                self.fail(path, "number too large for a float")
                return None
        elif isinstance(value, str):
            try:
                result = _eval_expr(ast.parse(value, mode="eval"))
            except (SyntaxError, ValueError, ZeroDivisionError, OverflowError, TypeError, RecursionError) as exc:
                self.fail(path, f"cannot read {value!r} as a number: {exc}")
                return None
            if not isinstance(result, float):  # e.g. (-8)**0.5 is complex
                self.fail(path, f"cannot read {value!r} as a number: not a real number")
                return None
            out = result
        else:
            self.fail(path, f"expected a number, got {type(value).__name__}")
            return None
        if not math.isfinite(out):
            self.fail(path, f"must be finite, got {out}")
            return None
        if positive and not out > 0:
            self.fail(path, f"must be > 0, got {out}")
            return None
        if unit_interval and not 0 < out < 1:
            self.fail(path, f"must lie in (0, 1), got {out}")
            return None
        return out

    def vector(self, value: Any, path: str, size: int | None = None, *, positive: bool = False) -> list[float] | None:
        if not isinstance(value, (list, tuple)):
            self.fail(path, f"expected a list of {size if size else 'some'} numbers, got {type(value).__name__}")
            return None
        if size is not None and len(value) != size:
            self.fail(path, f"expected {size} numbers, got {len(value)}")
            return None
        out = [self.number(x, f"{path}[{j}]", positive=positive) for j, x in enumerate(value)]
        if any(x is None for x in out):
            return None
        return [x for x in out if x is not None]

    def matrix(self, value: Any, path: str, rows: int | None, cols: int | None) -> np.ndarray | None:
        if not isinstance(value, (list, tuple)) or not all(isinstance(r, (list, tuple)) for r in value):
            self.fail(path, "expected a list of rows")
            return None
        if rows is not None and len(value) != rows:
            self.fail(path, f"expected {rows} rows, got {len(value)}")
            return None
        width = cols if cols is not None else len(value)
        data = []
        for j, row in enumerate(value):
            vec = self.vector(row, f"{path}[{j}]", width)
            if vec is None:
                return None
            data.append(vec)
        return np.array(data, dtype=np.float64)

    def choice(self, value: Any, path: str, options: Sequence[str]) -> str | None:
        if value not in options:
            self.fail(path, f"unknown {value!r}, expected one of: {', '.join(options)}")
            return None
        return str(value)


def read_number(value: Any) -> float:
    """A number as scenario files write them: a YAML number or an arithmetic string over pi.

    Raises:
        ValueError: not a finite real number (the reason says why).
    """
    ck = _Checker()
    out = ck.number(value, "value")
    if out is None:
        raise ValueError(ck.problems[0][1])
    return out


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


# --- parts ------------------------------------------------------------------------

_QUANT_PARAMS = {"identity": (), "uniform": ("step",), "logarithmic": ("u_min", "delta"), "hysteresis": ("chi0", "delta")}


def _quantizer(ck: _Checker, value: Any, path: str) -> tuple[QuantizerSpec, ...] | None:
    if not isinstance(value, Mapping) or "kind" not in value:
        ck.fail(_join(path, "kind") if isinstance(value, Mapping) else path,
                "missing" if isinstance(value, Mapping) else "expected a mapping with a kind")
        return None
    kind = ck.choice(value["kind"], _join(path, "kind"), QUANTIZER_KINDS)
    if kind is None:
        return None
    names = _QUANT_PARAMS[kind]
    doc = ck.mapping(value, path, ("kind", *names))
    if doc is None or any(n not in doc for n in names):
        return None
    per_component: dict[str, list[float]] = {}
    for n in names:
        raw, p = doc[n], _join(path, n)
        if isinstance(raw, (list, tuple)):
            vec = ck.vector(raw, p, 6, positive=True)
        else:
            num = ck.number(raw, p, positive=True)
            vec = None if num is None else [num] * 6
        if vec is None:
            return None
        if n == "delta" and not all(0 < d < 1 for d in vec):
            ck.fail(p, f"must lie in (0, 1), got {raw}")
            return None
        per_component[n] = vec
    return tuple(
        QuantizerSpec(kind=kind, **{n: per_component[n][c] for n in names})
        for c in range(len(COMPONENTS))
    )


def _terms(ck: _Checker, value: Any, path: str) -> SinusoidSignal | None:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        ck.fail(path, "expected three components, each a list of sinusoid terms")
        return None
    comps: list[tuple[SinusoidTerm, ...]] = []
    ok = True
    for c, terms in enumerate(value):
        cpath = f"{path}[{c}]"
        if not isinstance(terms, (list, tuple)):
            ck.fail(cpath, "expected a list of terms")
            ok = False
            continue
        out = []
        for j, term in enumerate(terms):
            tpath = f"{cpath}[{j}]"
            doc = ck.mapping(term, tpath, ("amplitude", "frequency"), ("phase", "function"))
            if doc is None:
                ok = False
                continue
            amp = ck.number(doc.get("amplitude"), _join(tpath, "amplitude")) if "amplitude" in doc else None
            freq = ck.number(doc.get("frequency"), _join(tpath, "frequency")) if "frequency" in doc else None
            phase = ck.number(doc.get("phase", 0.0), _join(tpath, "phase"))
            func = ck.choice(doc.get("function", "sin"), _join(tpath, "function"), ("sin", "cos"))
            if amp is None or freq is None or phase is None or func is None:
                ok = False
                continue
            out.append(SinusoidTerm(amp, freq, phase, func))
        comps.append(tuple(out))
    if not ok:
        return None
    return SinusoidSignal((comps[0], comps[1], comps[2]))


def _leader(ck: _Checker, value: Any, path: str) -> Trajectory | None:
    if not isinstance(value, Mapping) or "kind" not in value:
        ck.fail(path, "expected a mapping with a kind")
        return None
    kind = ck.choice(value["kind"], _join(path, "kind"), LEADER_KINDS)
    if kind == "sinusoid":
        doc = ck.mapping(value, path, ("kind", "components"))
        sig = _terms(ck, doc["components"], _join(path, "components")) if doc and "components" in doc else None
        return SinusoidTrajectory(sig) if sig else None
    if kind == "line":
        doc = ck.mapping(value, path, ("kind", "start", "velocity"))
        if not doc or "start" not in doc or "velocity" not in doc:
            return None
        start = ck.vector(doc["start"], _join(path, "start"), 3)
        vel = ck.vector(doc["velocity"], _join(path, "velocity"), 3)
        return LineTrajectory(tuple(start), tuple(vel)) if start and vel else None  # type: ignore[arg-type]
    if kind == "circle":
        doc = ck.mapping(value, path, ("kind", "center", "radius", "rate"), ("phase",))
        if not doc or any(k not in doc for k in ("center", "radius", "rate")):
            return None
        center = ck.vector(doc["center"], _join(path, "center"), 2)
        radius = ck.number(doc["radius"], _join(path, "radius"), positive=True)
        rate = ck.number(doc["rate"], _join(path, "rate"))
        phase = ck.number(doc.get("phase", 0.0), _join(path, "phase"))
        if rate == 0.0:
            ck.fail(_join(path, "rate"), "must be non-zero")
            return None
        if center is None or radius is None or rate is None or phase is None:
            return None
        return CircleTrajectory((center[0], center[1]), radius, rate, phase)
    if kind == "waypoints":
        doc = ck.mapping(value, path, ("kind", "times", "points"))
        if not doc or "times" not in doc or "points" not in doc:
            return None
        times = ck.vector(doc["times"], _join(path, "times"))
        points = ck.matrix(doc["points"], _join(path, "points"), len(times) if times else None, 3)
        if times is None or points is None:
            return None
        try:
            return WaypointTrajectory(tuple(times), tuple(tuple(float(x) for x in p) for p in points))  # type: ignore[misc]
        except TrajectoryError as exc:
            ck.fail(path, str(exc))
    return None


def _disturbance(ck: _Checker, value: Any, path: str) -> SinusoidSignal | None:
    if not isinstance(value, Mapping) or "kind" not in value:
        ck.fail(path, "expected a mapping with a kind")
        return None
    kind = ck.choice(value["kind"], _join(path, "kind"), DISTURBANCE_KINDS)
    if kind == "none":
        ck.mapping(value, path, ("kind",))
        return SinusoidSignal.zero()
    if kind == "sinusoid":
        doc = ck.mapping(value, path, ("kind", "components"))
        if doc and "components" in doc:
            return _terms(ck, doc["components"], _join(path, "components"))
    return None


def _model(ck: _Checker, doc: Mapping[str, Any], path: str) -> VesselModel | None:
    M = ck.matrix(doc["M"], _join(path, "M"), 3, 3) if "M" in doc else None
    cor = ck.vector(doc["coriolis"], _join(path, "coriolis"), 3) if "coriolis" in doc else None
    damp = ck.mapping(doc["damping"], _join(path, "damping"), ("d11", "d")) if "damping" in doc else None
    d11 = ck.vector(damp["d11"], _join(path, "damping.d11"), 2) if damp and "d11" in damp else None
    d = ck.vector(damp["d"], _join(path, "damping.d"), 3) if damp and "d" in damp else None
    if M is not None:
        if not np.array_equal(M, M.T):
            ck.fail(_join(path, "M"), "must be symmetric (m23 = m32)")
            M = None
        elif float(np.linalg.eigvalsh(M).min()) <= 0.0:
            ck.fail(_join(path, "M"), f"must be positive definite (eigenvalues {np.linalg.eigvalsh(M).round(6).tolist()})")
            M = None
    if M is None or cor is None or d11 is None or d is None:
        return None
    return VesselModel.from_arrays(M, cor, d11, d)


def _gains(ck: _Checker, value: Any, path: str) -> Gains | None:
    keys = ("C1", "C2", "d_K", "d_1", "varsigma", "gamma")
    doc = ck.mapping(value, path, keys)
    if doc is None or any(k not in doc for k in keys):
        return None
    C1 = ck.vector(doc["C1"], _join(path, "C1"), 3, positive=True)
    C2 = ck.vector(doc["C2"], _join(path, "C2"), 3, positive=True)
    scal = {k: ck.number(doc[k], _join(path, k), positive=True) for k in keys[2:]}
    if C1 is None or C2 is None or any(v is None for v in scal.values()):
        return None
    return Gains(C1=tuple(C1), C2=tuple(C2), **scal)  # type: ignore[arg-type]


_FOLLOWER_KEYS = ("name", "M", "coriolis", "damping", "theta", "initial", "gains")


def _follower(ck: _Checker, value: Any, path: str, quant: tuple[QuantizerSpec, ...] | None,
              dist: SinusoidSignal | None) -> FollowerSpec | None:
    doc = ck.mapping(value, path, _FOLLOWER_KEYS, ("quantizer", "disturbance"))
    if doc is None:
        return None
    name = doc.get("name")
    if "name" in doc and (not isinstance(name, str) or not NAME_RE.match(name)):
        ck.fail(_join(path, "name"), f"must match {NAME_RE.pattern} (it becomes a ROS namespace), got {name!r}")
        name = None
    model = _model(ck, doc, path)
    theta = ck.number(doc["theta"], _join(path, "theta")) if "theta" in doc else None
    init = ck.mapping(doc["initial"], _join(path, "initial"), ("eta", "v", "thetahat")) if "initial" in doc else None
    eta0 = ck.vector(init["eta"], _join(path, "initial.eta"), 3) if init and "eta" in init else None
    v0 = ck.vector(init["v"], _join(path, "initial.v"), 3) if init and "v" in init else None
    th0 = ck.number(init["thetahat"], _join(path, "initial.thetahat")) if init and "thetahat" in init else None
    gains = _gains(ck, doc["gains"], _join(path, "gains")) if "gains" in doc else None
    if "quantizer" in doc:
        quant = _quantizer(ck, doc["quantizer"], _join(path, "quantizer"))
    if "disturbance" in doc:
        dist = _disturbance(ck, doc["disturbance"], _join(path, "disturbance"))
    parts = (name, model, theta, eta0, v0, th0, gains, quant, dist)
    if any(p is None for p in parts):
        return None
    return FollowerSpec(
        name=str(name), model=model, theta=theta, eta0=tuple(eta0), v0=tuple(v0),  # type: ignore[arg-type]
        thetahat0=th0, gains=gains, quantizer=quant, disturbance=dist,  # type: ignore[arg-type]
    )


_TOP_REQUIRED = ("name", "control_period", "duration", "graph", "quantizer", "leader", "disturbance", "followers")
_TOP_OPTIONAL = ("description", "integrator", "controller", "free_running", "fleet", "faults")


def expand_document(document: Any, source: str = "<scenario>") -> Any:
    """The document with a ``fleet:`` section expanded (:mod:`fleet_core.fleet`); else as is.

    Raises:
        ScenarioError: the fleet section is invalid (``fleet.*`` field paths).
    """
    if not (isinstance(document, Mapping) and "fleet" in document):
        return document
    ck = _Checker()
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
    ck = _Checker()
    doc = ck.mapping(document, "", _TOP_REQUIRED, _TOP_OPTIONAL)
    if doc is None:
        raise ScenarioError(source, ck.problems)
    name = doc.get("name")
    if "name" in doc and not isinstance(name, str):
        ck.fail("name", "expected a string")
    description = doc.get("description", "")
    if not isinstance(description, str):
        ck.fail("description", "expected a string")
    period = ck.number(doc["control_period"], "control_period", positive=True) if "control_period" in doc else None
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
            substeps = idoc.get("substeps", 1)
            if isinstance(substeps, bool) or not isinstance(substeps, int) or not 1 <= substeps <= MAX_SUBSTEPS:
                ck.fail("integrator.substeps", f"must be an integer in 1..{MAX_SUBSTEPS}, got {substeps!r}")
                substeps = 1
            rtol = ck.number(idoc.get("rtol", 1e-10), "integrator.rtol", positive=True)
            if rtol is not None and not 1e-14 <= rtol <= 1e-2:
                ck.fail("integrator.rtol", f"must lie in [1e-14, 1e-2], got {rtol}")
                rtol = None
            if method and rtol:
                integ = IntegratorSpec(method, substeps, rtol)
    variant = "paper"
    if "controller" in doc:
        cdoc = ck.mapping(doc["controller"], "controller", (), ("variant",))
        if cdoc and "variant" in cdoc:
            variant = ck.choice(cdoc["variant"], "controller.variant", VARIANTS) or "paper"

    quant = _quantizer(ck, doc["quantizer"], "quantizer") if "quantizer" in doc else None
    leader = _leader(ck, doc["leader"], "leader") if "leader" in doc else None
    dist = _disturbance(ck, doc["disturbance"], "disturbance") if "disturbance" in doc else None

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

    if "faults" in doc:  # the faults of a run (fleet_core.faults); orchestration applies them
        for fpath, reason in fault_problems(doc["faults"], "faults"):
            ck.fail(fpath, reason)
    free_running, free_problems = parse_free_running(
        doc.get("free_running"), [f.name for f in followers if f is not None])
    for fpath, reason in free_problems:
        ck.fail(fpath, reason)

    if ck.problems:
        raise ScenarioError(source, ck.problems)
    assert period is not None and duration is not None and graph is not None and leader is not None
    assert free_running is not None
    return Scenario(
        name=str(name), description=str(description),
        followers=tuple(f for f in followers if f is not None), graph=graph, leader=leader,
        control_period=period, duration=duration, integrator=integ, variant=variant,
        document=dict(doc), free_running=free_running,
    )


#: A scenario is a page of YAML; a file far larger is not one (and is not read into memory).
MAX_FILE_BYTES = 16 * 1024 * 1024


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario YAML file.

    Raises:
        ScenarioError: the file is missing, not YAML, or invalid (every
            problem listed with its field path).
    """
    p = Path(path)
    try:
        if p.exists() and not p.is_file():  # a directory, a FIFO, /dev/zero: nothing to read
            raise ScenarioError(str(p), [("<file>", "not a regular file")])
        if p.exists() and p.stat().st_size > MAX_FILE_BYTES:
            raise ScenarioError(str(p), [("<file>", f"{p.stat().st_size} bytes: larger than any scenario "
                                                    f"({MAX_FILE_BYTES} bytes at most)")])
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(str(p), [("<file>", f"cannot read: {exc.strerror or exc}")]) from exc
    except UnicodeDecodeError as exc:
        raise ScenarioError(str(p), [("<file>", f"not a UTF-8 text file (byte {exc.start}): "
                                                "a scenario is a YAML text file")]) from exc
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ScenarioError(str(p), [("<file>", f"not valid YAML: {exc}")]) from exc
    except RecursionError as exc:
        raise ScenarioError(str(p), [("<file>", "YAML nested too deeply")]) from exc
    return parse_scenario(document, source=str(p))
