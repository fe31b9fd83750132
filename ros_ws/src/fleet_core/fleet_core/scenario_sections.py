"""The sections of a scenario document: quantizer, leader, disturbance, vessel model, gains, outside plant,
the plant's model error (plant model, thrusters).

Each ``parse_*`` reads one section with a :class:`~fleet_core.scenario_fields.FieldChecker`
and returns what it builds, or None after reporting its problems (with their
field paths) to the checker.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .controller import GAIN_FIELDS, Gains
from .flat import ParamDecl
from .layouts import WORLD
from .odometry import STAMP_SOURCES
from .leader import TRAJECTORY_KINDS, Trajectory
from .quantizers import COMPONENTS, QUANTIZER_KINDS, QuantizerSpec
from .scenario_fields import FieldChecker, join_path
from .signals import SinusoidSignal, parse_signal
from .thrusters import LAG, NO_LIMIT, SATURATION, Thrusters
from .vessel import VesselModel



def parse_quantizer(ck: FieldChecker, value: Any, path: str) -> tuple[QuantizerSpec, ...] | None:
    """``{kind: K, <field>: x or [x per component], ...}`` with the fields kind K declares
    (fleet_core.quantizers.QUANTIZER_KINDS), each checked against its declared range."""
    if not isinstance(value, Mapping) or "kind" not in value:
        ck.fail(join_path(path, "kind") if isinstance(value, Mapping) else path,
                "missing" if isinstance(value, Mapping) else "expected a mapping with a kind")
        return None
    name = ck.choice(value["kind"], join_path(path, "kind"), QUANTIZER_KINDS)
    if name is None:
        return None
    kind = QUANTIZER_KINDS[name]
    names = [f.name for f in kind.fields]
    doc = ck.mapping(value, path, ("kind", *names))
    if doc is None or any(n not in doc for n in names):
        return None
    per_component: dict[str, list[float]] = {}
    for f in kind.fields:
        raw, p = doc[f.name], join_path(path, f.name)
        if isinstance(raw, (list, tuple)):
            vec = ck.vector(raw, p, len(COMPONENTS))
        else:
            num = ck.number(raw, p)
            vec = None if num is None else [num] * len(COMPONENTS)
        if vec is None:
            return None
        why = next((w for w in map(f.problem, vec) if w is not None), None)
        if why is not None:
            ck.fail(p, why if not isinstance(raw, (list, tuple)) else f"{why.rsplit(', got', 1)[0]}, got {raw}")
            return None
        per_component[f.name] = vec
    return tuple(QuantizerSpec(name, **{n: per_component[n][c] for n in names}) for c in range(len(COMPONENTS)))


def parse_leader(ck: FieldChecker, value: Any, path: str) -> Trajectory | None:
    """``leader: {kind: K, ...}`` by its kind's entry of fleet_core.leader.TRAJECTORY_KINDS."""
    kind = ck.kind_of(value, path, TRAJECTORY_KINDS)
    out: Trajectory | None = kind.parse(ck, value, path) if kind is not None else None
    return out


def parse_disturbance(ck: FieldChecker, value: Any, path: str) -> SinusoidSignal | None:
    """``disturbance: {kind: K, ...}`` by its kind's entry of fleet_core.signals.DISTURBANCE_KINDS."""
    return parse_signal(ck, value, path)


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
    """``gains:`` with every field of fleet_core.controller.GAIN_FIELDS, each checked against its range."""
    doc = ck.mapping(value, path, [f.name for f in GAIN_FIELDS])
    if doc is None or any(f.name not in doc for f in GAIN_FIELDS):
        return None
    values: dict[str, Any] = {f.name: ck.field(doc[f.name], join_path(path, f.name), f) for f in GAIN_FIELDS}
    if any(v is None for v in values.values()):
        return None
    return Gains(**values)


@dataclass(frozen=True)
class OutsidePlant:
    """A follower's plant replaced by an outside program (``followers[i].plant``, docs/plant_contract.md).

    Either ``command`` (a command line) or ``package`` + ``executable`` (looked up in the ament index by
    the orchestration, with ``args`` after it); the adapter's settings (its parameters of the same names).
    ``path`` is the field path, for the orchestration's errors.
    """

    path: str
    command: tuple[str, ...] = ()
    package: str = ""
    executable: str = ""
    args: tuple[str, ...] = ()
    odom_topic: str = "plant/odom"
    stamps: str = "system"
    frame_id: str = WORLD
    child_frame_id: str = ""
    #: field path of the command line (``path``, or ``path.command`` in the mapping form)
    command_path: str = ""


#: The outside-plant adapter's parameters (vessel_sim.adapter), their defaults those of :class:`OutsidePlant`.
ADAPTER_PARAMS: tuple[ParamDecl, ...] = (
    ParamDecl("odom_topic", OutsidePlant.odom_topic, "the outside plant's nav_msgs/Odometry topic (relative: in the "
              "follower's namespace)"),
    ParamDecl("stamps", OutsidePlant.stamps, f"what the plant's header.stamp is: {', '.join(STAMP_SOURCES)} "
              "(system: system clock; fleet: fleet time; receipt: ignored, stamped at arrival)"),
    ParamDecl("frame_id", OutsidePlant.frame_id, "header.frame_id the plant's pose is in (the world frame)"),
    ParamDecl("child_frame_id", OutsidePlant.child_frame_id, "child_frame_id of the plant's twist ('' : "
              "{ns}/base_link)"),
)


def _strings(ck: FieldChecker, value: Any, path: str, *, non_empty: bool) -> tuple[str, ...] | None:
    if not isinstance(value, (list, tuple)) or (non_empty and not value):
        ck.fail(path, f"expected a {'non-empty ' if non_empty else ''}list of strings, got {value!r}")
        return None
    bad = [j for j, x in enumerate(value) if not isinstance(x, str) or not x]
    if bad:
        ck.fail(f"{path}[{bad[0]}]", f"expected a non-empty string, got {value[bad[0]]!r}")
        return None
    return tuple(value)


_ADAPTER_KEYS = ("odom_topic", "stamps", "frame_id", "child_frame_id")


def parse_outside_plant(ck: FieldChecker, value: Any, path: str) -> OutsidePlant | None:
    """``plant: [program, arg, ...]``, ``plant: {command: [...]}`` or ``plant: {package: P, executable: E,
    args: [...]}``; a mapping may also give the adapter's ``odom_topic``, ``stamps``, ``frame_id``,
    ``child_frame_id``."""
    if not isinstance(value, Mapping):
        command = _strings(ck, value, path, non_empty=True)
        return OutsidePlant(path, command=command) if command is not None else None
    by_package = "command" not in value
    required = ("package", "executable") if by_package else ("command",)
    doc = ck.mapping(value, path, required, (("args",) if by_package else ()) + _ADAPTER_KEYS)
    if doc is None or any(k not in doc for k in required):
        return None
    settings: dict[str, Any] = {}
    for key in _ADAPTER_KEYS:
        if key not in doc:
            continue
        raw = doc[key]
        if key == "stamps":
            settings[key] = ck.choice(raw, join_path(path, key), STAMP_SOURCES)
        elif isinstance(raw, str) and (raw or key == "child_frame_id"):
            settings[key] = raw
        else:
            ck.fail(join_path(path, key), f"expected a non-empty string, got {raw!r}")
            settings[key] = None
    if any(v is None for v in settings.values()):
        return None
    if not by_package:
        command = _strings(ck, doc["command"], join_path(path, "command"), non_empty=True)
        return None if command is None else OutsidePlant(path, command=command, command_path=join_path(path, "command"),
                                                         **settings)
    names = {}
    for key in ("package", "executable"):
        raw = doc[key]
        if not isinstance(raw, str) or not raw or "/" in raw:
            ck.fail(join_path(path, key), f"expected a {key} name (a non-empty string without /), got {raw!r}")
            return None
        names[key] = raw
    args = _strings(ck, doc.get("args", []), join_path(path, "args"), non_empty=False)
    if args is None:
        return None
    return OutsidePlant(path, package=names["package"], executable=names["executable"], args=args, **settings)


def _entry(ck: FieldChecker, value: Any, path: str, base: Any) -> Any:
    """An entry of ``plant_model``: absolute (the shape of ``base``) or ``{scale: k}`` (k > 0 times ``base``)."""
    if isinstance(value, Mapping):
        doc = ck.mapping(value, path, ("scale",))
        k = ck.number(doc["scale"], join_path(path, "scale"), positive=True) if doc and "scale" in doc else None
        return None if k is None else np.asarray(base, dtype=np.float64) * k
    shape = np.shape(base)
    if len(shape) == 2:
        return ck.matrix(value, path, shape[0], shape[1])
    vec = ck.vector(value, path, shape[0])
    return None if vec is None else np.array(vec)


def parse_plant_model(ck: FieldChecker, value: Any, path: str, model: VesselModel) -> VesselModel | None:
    """``plant_model:``: the true model of the plant, each entry overriding the controller's ``model``.

    Keys (each optional): ``M`` (3 x 3), ``coriolis`` (3), ``damping: {d11: 2, d: 3}`` or ``damping: {scale:
    k}``; each entry absolute or ``{scale: k}`` (k times the controller's entry).
    """
    doc = ck.mapping(value, path, (), ("M", "coriolis", "damping"))
    if doc is None:
        return None
    M = _entry(ck, doc["M"], join_path(path, "M"), model.M) if "M" in doc else np.array(model.M)
    cor = _entry(ck, doc["coriolis"], join_path(path, "coriolis"), model.coriolis) if "coriolis" in doc \
        else np.array(model.coriolis)
    d11: Any = np.array(model.d11)
    d: Any = np.array(model.d)
    if "damping" in doc:
        dpath = join_path(path, "damping")
        raw = doc["damping"]
        if isinstance(raw, Mapping) and "scale" in raw:
            k = ck.number(raw["scale"], join_path(dpath, "scale"), positive=True)
            ck.mapping(raw, dpath, ("scale",))
            d11, d = (None, None) if k is None else (d11 * k, d * k)
        else:
            damp = ck.mapping(raw, dpath, (), ("d11", "d"))
            if damp is None:
                return None
            if "d11" in damp:
                d11 = _entry(ck, damp["d11"], join_path(dpath, "d11"), model.d11)
            if "d" in damp:
                d = _entry(ck, damp["d"], join_path(dpath, "d"), model.d)
    if M is None or cor is None or d11 is None or d is None:
        return None
    if not np.array_equal(M, M.T) or float(np.linalg.eigvalsh(M).min()) <= 0.0:
        ck.fail(join_path(path, "M"), "must be symmetric positive definite")
        return None
    return VesselModel.from_arrays(M, cor, d11, d)


def parse_thrusters(ck: FieldChecker, value: Any, path: str) -> Thrusters | None:
    """``thrusters: {saturation: s or [s1, s2, s3] (> 0), lag: T_lag (>= 0, s)}``, at least one of the two
    (fleet_core.thrusters.SATURATION, LAG)."""
    doc = ck.mapping(value, path, (), (SATURATION.name, LAG.name))
    if doc is None:
        return None
    if not doc:
        ck.fail(path, "give saturation and/or lag")
        return None
    sat: Any = (NO_LIMIT, NO_LIMIT, NO_LIMIT)
    if "saturation" in doc:
        spath = join_path(path, "saturation")
        raw = doc["saturation"]
        if isinstance(raw, (list, tuple)):
            sat = ck.field_vector(raw, spath, SATURATION)
        else:  # one limit for the three components
            num = ck.field_number(raw, spath, SATURATION)
            sat = None if num is None else [num] * SATURATION.size
    lag = ck.field_number(doc.get("lag", LAG.default), join_path(path, "lag"), LAG)
    if sat is None or lag is None:
        return None
    return Thrusters((float(sat[0]), float(sat[1]), float(sat[2])), float(lag))
