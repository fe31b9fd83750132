"""The sections of a scenario document: quantizer, leader, disturbance, vessel model, gains.

Each ``parse_*`` reads one section with a :class:`~fleet_core.scenario_fields.FieldChecker`
and returns what it builds, or None after reporting its problems (with their
field paths) to the checker.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .controller import Gains
from .errors import TrajectoryError
from .leader import CircleTrajectory, LineTrajectory, SinusoidTrajectory, Trajectory, WaypointTrajectory
from .quantizers import COMPONENTS, QUANTIZER_KINDS, QuantizerSpec
from .scenario_fields import FieldChecker, join_path
from .signals import SinusoidSignal, SinusoidTerm
from .vessel import VesselModel

LEADER_KINDS = ("sinusoid", "line", "circle", "waypoints")
DISTURBANCE_KINDS = ("none", "sinusoid")

_QUANT_PARAMS = {"identity": (), "uniform": ("step",), "logarithmic": ("u_min", "delta"), "hysteresis": ("chi0", "delta")}


def parse_quantizer(ck: FieldChecker, value: Any, path: str) -> tuple[QuantizerSpec, ...] | None:
    if not isinstance(value, Mapping) or "kind" not in value:
        ck.fail(join_path(path, "kind") if isinstance(value, Mapping) else path,
                "missing" if isinstance(value, Mapping) else "expected a mapping with a kind")
        return None
    kind = ck.choice(value["kind"], join_path(path, "kind"), QUANTIZER_KINDS)
    if kind is None:
        return None
    names = _QUANT_PARAMS[kind]
    doc = ck.mapping(value, path, ("kind", *names))
    if doc is None or any(n not in doc for n in names):
        return None
    per_component: dict[str, list[float]] = {}
    for n in names:
        raw, p = doc[n], join_path(path, n)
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


def _terms(ck: FieldChecker, value: Any, path: str) -> SinusoidSignal | None:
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
            amp = ck.number(doc.get("amplitude"), join_path(tpath, "amplitude")) if "amplitude" in doc else None
            freq = ck.number(doc.get("frequency"), join_path(tpath, "frequency")) if "frequency" in doc else None
            phase = ck.number(doc.get("phase", 0.0), join_path(tpath, "phase"))
            func = ck.choice(doc.get("function", "sin"), join_path(tpath, "function"), ("sin", "cos"))
            if amp is None or freq is None or phase is None or func is None:
                ok = False
                continue
            out.append(SinusoidTerm(amp, freq, phase, func))
        comps.append(tuple(out))
    if not ok:
        return None
    return SinusoidSignal((comps[0], comps[1], comps[2]))


def parse_leader(ck: FieldChecker, value: Any, path: str) -> Trajectory | None:
    if not isinstance(value, Mapping) or "kind" not in value:
        ck.fail(path, "expected a mapping with a kind")
        return None
    kind = ck.choice(value["kind"], join_path(path, "kind"), LEADER_KINDS)
    if kind == "sinusoid":
        doc = ck.mapping(value, path, ("kind", "components"))
        sig = _terms(ck, doc["components"], join_path(path, "components")) if doc and "components" in doc else None
        return SinusoidTrajectory(sig) if sig else None
    if kind == "line":
        doc = ck.mapping(value, path, ("kind", "start", "velocity"))
        if not doc or "start" not in doc or "velocity" not in doc:
            return None
        start = ck.vector(doc["start"], join_path(path, "start"), 3)
        vel = ck.vector(doc["velocity"], join_path(path, "velocity"), 3)
        return LineTrajectory(tuple(start), tuple(vel)) if start and vel else None  # type: ignore[arg-type]
    if kind == "circle":
        doc = ck.mapping(value, path, ("kind", "center", "radius", "rate"), ("phase",))
        if not doc or any(k not in doc for k in ("center", "radius", "rate")):
            return None
        center = ck.vector(doc["center"], join_path(path, "center"), 2)
        radius = ck.number(doc["radius"], join_path(path, "radius"), positive=True)
        rate = ck.number(doc["rate"], join_path(path, "rate"))
        phase = ck.number(doc.get("phase", 0.0), join_path(path, "phase"))
        if rate == 0.0:
            ck.fail(join_path(path, "rate"), "must be non-zero")
            return None
        if center is None or radius is None or rate is None or phase is None:
            return None
        return CircleTrajectory((center[0], center[1]), radius, rate, phase)
    if kind == "waypoints":
        doc = ck.mapping(value, path, ("kind", "times", "points"))
        if not doc or "times" not in doc or "points" not in doc:
            return None
        times = ck.vector(doc["times"], join_path(path, "times"))
        points = ck.matrix(doc["points"], join_path(path, "points"), len(times) if times else None, 3)
        if times is None or points is None:
            return None
        try:
            return WaypointTrajectory(tuple(times), tuple(tuple(float(x) for x in p) for p in points))  # type: ignore[misc]
        except TrajectoryError as exc:
            ck.fail(path, str(exc))
    return None


def parse_disturbance(ck: FieldChecker, value: Any, path: str) -> SinusoidSignal | None:
    if not isinstance(value, Mapping) or "kind" not in value:
        ck.fail(path, "expected a mapping with a kind")
        return None
    kind = ck.choice(value["kind"], join_path(path, "kind"), DISTURBANCE_KINDS)
    if kind == "none":
        ck.mapping(value, path, ("kind",))
        return SinusoidSignal.zero()
    if kind == "sinusoid":
        doc = ck.mapping(value, path, ("kind", "components"))
        if doc and "components" in doc:
            return _terms(ck, doc["components"], join_path(path, "components"))
    return None


def parse_model(ck: FieldChecker, doc: Mapping[str, Any], path: str) -> VesselModel | None:
    M = ck.matrix(doc["M"], join_path(path, "M"), 3, 3) if "M" in doc else None
    cor = ck.vector(doc["coriolis"], join_path(path, "coriolis"), 3) if "coriolis" in doc else None
    damp = ck.mapping(doc["damping"], join_path(path, "damping"), ("d11", "d")) if "damping" in doc else None
    d11 = ck.vector(damp["d11"], join_path(path, "damping.d11"), 2) if damp and "d11" in damp else None
    d = ck.vector(damp["d"], join_path(path, "damping.d"), 3) if damp and "d" in damp else None
    if M is not None:
        if not np.array_equal(M, M.T):
            ck.fail(join_path(path, "M"), "must be symmetric (m23 = m32)")
            M = None
        elif float(np.linalg.eigvalsh(M).min()) <= 0.0:
            ck.fail(join_path(path, "M"), f"must be positive definite (eigenvalues {np.linalg.eigvalsh(M).round(6).tolist()})")
            M = None
    if M is None or cor is None or d11 is None or d is None:
        return None
    return VesselModel.from_arrays(M, cor, d11, d)


def parse_gains(ck: FieldChecker, value: Any, path: str) -> Gains | None:
    keys = ("C1", "C2", "d_K", "d_1", "varsigma", "gamma")
    doc = ck.mapping(value, path, keys)
    if doc is None or any(k not in doc for k in keys):
        return None
    C1 = ck.vector(doc["C1"], join_path(path, "C1"), 3, positive=True)
    C2 = ck.vector(doc["C2"], join_path(path, "C2"), 3, positive=True)
    scal = {k: ck.number(doc[k], join_path(path, k), positive=True) for k in keys[2:]}
    if C1 is None or C2 is None or any(v is None for v in scal.values()):
        return None
    return Gains(C1=tuple(C1), C2=tuple(C2), **scal)  # type: ignore[arg-type]

