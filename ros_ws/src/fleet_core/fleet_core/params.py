"""Flat parameter sets of the ROS nodes, and the core objects they stand for.

A ROS parameter is a scalar or a flat array of one type, so every node's
configuration is written here as a ``dict[str, ParamValue]``: the
orchestration generates each node's parameter file from a scenario with the
``*_parameters`` functions, and each node rebuilds its core objects from its
declared parameters with the matching ``*_from_parameters`` function. Both
directions live in this one module, so they cannot drift apart, and a round
trip is tested without ROS. Inconsistent parameters raise
:class:`~fleet_core.errors.ParameterError` naming the parameter.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from ._validate import Vec3
from .communication import (DEFAULT_PRESET, KINDS, OWN_Q_MODES, PRESETS, RELIABILITIES, RULE_FIELDS, SEND_MODES, CommunicationPolicy,
                            parse_communication)
from .errors import ParameterError
from .flat import ParamDecl, Params, ParamValue, field_number, field_value, field_vector, floats, integer, number, seq as _seq, vec as _vec
from .controller import GAIN_FIELDS, INITIAL_THETAHAT, FollowerLaw, Gains
from .graph import ALPHA_SWEEPS, FOLLOWERS, WEIGHT
from .integrators import INTEGRATORS, IntegratorSpec, Plant
from .leader import Trajectory, trajectory_from_parameters, trajectory_kind_of
from .quantizers import COMPONENTS, PAPER_QUANTIZER, QUANTIZER_FIELDS, QUANTIZER_KINDS, QuantizerSpec, StateQuantizer
from .scenario import Scenario
from .signals import signal_kind_from_parameters, signal_kind_parameters
from .thrusters import LAG, NO_LIMIT, SATURATION, Thrusters
from .timing import CONTROL_PERIOD
from .vessel import INITIAL_ETA, INITIAL_V, THETA, VesselModel

def _flat3x3(m: tuple[Vec3, Vec3, Vec3]) -> list[float]:
    return [float(x) for row in m for x in row]


def _vec3(p: Mapping[str, ParamValue], key: str) -> Vec3:
    v = _vec(p, key)
    return (v[0], v[1], v[2])


def _control_period(p: Mapping[str, ParamValue]) -> float:
    return field_number(p, CONTROL_PERIOD.name, CONTROL_PERIOD)


#: The controller node's parameters of its follower beside the model and the gains: ``initial.thetahat``.
CONTROLLER_INITIAL_PARAMS: tuple[ParamDecl, ...] = (ParamDecl.of_field("initial.thetahat", INITIAL_THETAHAT),)


#: The vessel model's parameters (``M``, ``coriolis``, ``damping.*``), declared once for the two nodes that hold
#: one: the plant (the true model) and the controller (the model it uses); defaults: a unit, undamped hull.
MODEL_PARAMS: tuple[ParamDecl, ...] = (
    ParamDecl("M", [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
              "inertia matrix M row-major (Table 1) [kg, kg m, kg m^2]; symmetric positive definite"),
    ParamDecl("coriolis", [1.0, 0.0, 1.0], "(l1, l2, l3) of C(v): c1 = l1 v2 + l2 r, c2 = l3 v1"),
    ParamDecl("damping.d11", [0.0, 0.0], "(a0, a1): Gamma_11 = a0 + a1 v1 (Table 2)"),
    ParamDecl("damping.d", [0.0, 0.0, 0.0], "(b0, b1, b2): Gamma_22..33 = b0 + b1 v2 + b2 r (Table 2)"),
)


def _model_parameters(model: VesselModel) -> Params:
    return {
        "M": _flat3x3(model.M), "coriolis": list(model.coriolis),
        "damping.d11": list(model.d11), "damping.d": list(model.d),
    }


def _model_from_parameters(p: Mapping[str, ParamValue]) -> VesselModel:
    m = _vec(p, "M", 9)
    return VesselModel.from_arrays(
        [m[0:3], m[3:6], m[6:9]], _vec(p, "coriolis"), _vec(p, "damping.d11", 2), _vec(p, "damping.d"),
    )


# --- plant (vessel_sim) --------------------------------------------------------------


@dataclass(frozen=True)
class PlantConfig:
    plant: Plant
    eta0: Vec3
    v0: Vec3
    integrator: IntegratorSpec
    control_period: float
    #: thrusters between tau_cmd and the hull (None: tau applied as commanded)
    thrusters: Thrusters | None = None


#: The thrusters' saturation as a parameter: 0 stands for no limit (a ROS parameter has no infinity).
_SATURATION_PARAM = replace(SATURATION, description=f"{SATURATION.description}; 0: no limit", low_open=False,
                            default=0.0)

#: The plant node's parameters of its follower beside the model (MODEL_PARAMS), the integrator and the
#: disturbance: ``theta``, ``initial.*`` (fleet_core.vessel) and ``thrusters.*`` (fleet_core.thrusters).
PLANT_PARAMS: tuple[ParamDecl, ...] = (
    ParamDecl.of_field("theta", THETA),
    *(ParamDecl.of_field(f"initial.{f.name}", f) for f in (INITIAL_ETA, INITIAL_V)),
    ParamDecl.of_field("thrusters.saturation", _SATURATION_PARAM, description=f"model error: {_SATURATION_PARAM.description}"),
    ParamDecl.of_field("thrusters.lag", LAG, description=f"model error: {LAG.description} (0: none)"),
)


def _thruster_parameters(thrusters: Thrusters | None) -> Params:
    """thrusters.* (none at all without thrusters: the parameter file is as it was); 0 stands for no limit."""
    if thrusters is None:
        return {}
    return {"thrusters.saturation": [0.0 if s == NO_LIMIT else float(s) for s in thrusters.saturation],
            "thrusters.lag": float(thrusters.lag)}


def _thrusters_from_parameters(p: Mapping[str, ParamValue]) -> Thrusters | None:
    if "thrusters.saturation" not in p and "thrusters.lag" not in p:
        return None
    sat = (field_vector(p, "thrusters.saturation", _SATURATION_PARAM) if "thrusters.saturation" in p
           else (0.0,) * SATURATION.size)
    lag = field_number(p, "thrusters.lag", LAG) if "thrusters.lag" in p else 0.0
    if all(s == 0.0 for s in sat) and lag == 0.0:
        return None
    return Thrusters((sat[0] or NO_LIMIT, sat[1] or NO_LIMIT, sat[2] or NO_LIMIT), lag)


def plant_parameters(scenario: Scenario, i: int) -> Params:
    f = scenario.followers[i]
    return {
        "control_period": scenario.control_period,
        **_model_parameters(f.plant_model or f.model),  # the true model (the controller's, unless plant_model)
        THETA.name: f.theta,
        f"initial.{INITIAL_ETA.name}": list(f.eta0), f"initial.{INITIAL_V.name}": list(f.v0),
        "integrator.method": scenario.integrator.method,
        "integrator.substeps": scenario.integrator.substeps,
        "integrator.rtol": scenario.integrator.rtol,
        **signal_kind_parameters("disturbance", f.disturbance),
        "publish_derived": scenario.publish_derived,
        **_thruster_parameters(f.thrusters),
    }


def plant_from_parameters(p: Mapping[str, ParamValue]) -> PlantConfig:
    plant = Plant(_model_from_parameters(p), field_number(p, THETA.name, THETA),
                  signal_kind_from_parameters("disturbance", p))
    method = str(p["integrator.method"])
    if method not in INTEGRATORS:
        raise ParameterError(f"integrator.method: {INTEGRATORS.unknown(method)}")
    spec = IntegratorSpec(method, integer(p, "integrator.substeps"), number(p, "integrator.rtol"))
    return PlantConfig(plant, _vec3(p, "initial.eta"), _vec3(p, "initial.v"), spec, _control_period(p),
                       _thrusters_from_parameters(p))


# --- quantizer (quantizer_node) -----------------------------------------------------


def _quantizer_field_decls() -> tuple[ParamDecl, ...]:
    out = []
    for name, f in QUANTIZER_FIELDS.items():
        users = [k.name for k in QUANTIZER_KINDS.values() if f in k.fields]
        default = f.cast(PAPER_QUANTIZER.values.get(name, f.default or 0.0))
        out.append(ParamDecl(name, [default] * len(COMPONENTS),
                             f"{' / '.join(users)}: {f.description} per component ({', '.join(COMPONENTS)}); "
                             f"{f.range_text()}"))
    return tuple(out)


#: The quantizer node's parameters of its quantizer: the kind, one array per field of any kind
#: (fleet_core.quantizers.QUANTIZER_FIELDS; a kind reads its own), the memory to start from.
QUANTIZER_PARAMS: tuple[ParamDecl, ...] = (
    ParamDecl("kind", PAPER_QUANTIZER.kind, f"quantizer kind: {', '.join(QUANTIZER_KINDS)} (all six components)"),
    *_quantizer_field_decls(),
    ParamDecl("initial_memory", [0] * len(COMPONENTS), "memory of each component quantizer to start from (0: a "
              "fresh one; hysteresis: its level code); restores a saved memory"),
)


def quantizer_parameters(scenario: Scenario, i: int) -> Params:
    specs = scenario.followers[i].quantizer
    kinds = {s.kind for s in specs}
    if len(kinds) != 1:  # pragma: no cover - the scenario format has one kind per follower
        raise ParameterError("one quantizer kind per follower")
    out: Params = {"kind": specs[0].kind}
    for name, f in QUANTIZER_FIELDS.items():  # every column (a kind's own fields, the others at their default)
        column: list[float] = [float(s.values.get(name, f.default or 0.0)) for s in specs]
        out[name] = [int(v) for v in column] if f.integer else column
    out["initial_memory"] = [0] * len(COMPONENTS)
    return out


def quantizer_from_parameters(p: Mapping[str, ParamValue]) -> StateQuantizer:
    kind_name = str(p["kind"])
    if kind_name not in QUANTIZER_KINDS:
        raise ParameterError(f"kind: {QUANTIZER_KINDS.unknown(kind_name)}")
    kind = QUANTIZER_KINDS[kind_name]
    cols = {f.name: _vec(p, f.name, len(COMPONENTS)) for f in kind.fields}
    for f in kind.fields:
        for c, v in enumerate(cols[f.name]):
            why = f.problem(v)
            if why is not None:
                raise ParameterError(f"{f.name}[{c}] ({COMPONENTS[c]}): {why}")
    quant = StateQuantizer([QuantizerSpec(kind_name, **{name: col[c] for name, col in cols.items()})
                            for c in range(len(COMPONENTS))])
    memory = _seq(p, "initial_memory")
    codes = [m for m in memory if isinstance(m, int) and not isinstance(m, bool)]
    if len(codes) != len(memory):
        raise ParameterError(f"initial_memory: expected integers, got {list(memory)}")
    quant.restore(codes)
    return quant


# --- controller (vessel_controller) -------------------------------------------------


@dataclass(frozen=True)
class ControllerConfig:
    law: FollowerLaw
    neighbours: tuple[str, ...]
    receives_leader: bool
    thetahat0: float
    alpha_sweeps: int
    control_period: float


def _gain_parameters(gains: Gains) -> Params:
    """``gains.<field>`` of every field of GAIN_FIELDS."""
    out: Params = {}
    for f in GAIN_FIELDS:
        value = getattr(gains, f.name)
        out[f"gains.{f.name}"] = [float(x) for x in value] if f.size else float(value)
    return out


def _gains_from_parameters(p: Mapping[str, ParamValue]) -> Gains:
    # each field as GAIN_FIELDS declares it: a number or a Vec3
    values: dict[str, Any] = {f.name: field_value(p, f"gains.{f.name}", f) for f in GAIN_FIELDS}
    return Gains(**values)


#: The controller node's row of the graph (fleet_core.graph's fields): N, b_i, its in-neighbours and their
#: weights, its out-neighbours' weights, the sweeps of the neighbour iteration. ROS arrays cannot be empty in a
#: parameter file: [""] / [0.0] mark "none".
GRAPH_PARAMS: tuple[ParamDecl, ...] = (
    ParamDecl.of_field("followers", FOLLOWERS),
    ParamDecl.of_field("leader_weight", WEIGHT, description="b_i: > 0 iff this follower receives p0 from the leader"),
    ParamDecl("neighbours", [""], "namespaces of the in-neighbours k (a_ik > 0); [''] for none"),
    ParamDecl("neighbour_weights", [WEIGHT.cast(WEIGHT.default or 0.0)],
              "a_ik of each in-neighbour, in the order of neighbours"),
    ParamDecl("out_neighbour_weights", [WEIGHT.cast(WEIGHT.default or 0.0)],
              "a_ki of the followers receiving from this one (Cbar2); [0.0] for none"),
    ParamDecl.of_field("alpha_sweeps", ALPHA_SWEEPS),
)


def controller_parameters(scenario: Scenario, i: int) -> Params:
    f = scenario.followers[i]
    g = scenario.graph
    nbrs = g.in_neighbours(i)
    out_w = [float(g.A[k, i]) for k in range(g.N) if g.A[k, i] > 0]
    sweeps = 1 if g.is_acyclic else g.jacobi_sweeps()
    return {
        "control_period": scenario.control_period,
        "followers": scenario.N,
        "leader_weight": float(g.b[i]),
        # ROS arrays cannot be empty in a parameter file: [""] / [0.0] mark "none"
        "neighbours": [scenario.followers[k].name for k, _ in nbrs] or [""],
        "neighbour_weights": [a for _, a in nbrs] or [0.0],
        "out_neighbour_weights": out_w or [0.0],
        **_model_parameters(f.model),
        **_gain_parameters(f.gains),
        f"initial.{INITIAL_THETAHAT.name}": f.thetahat0,
        "variant": scenario.variant,
        "alpha_sweeps": sweeps,
        "publish_derived": scenario.publish_derived,
    }


def controller_from_parameters(p: Mapping[str, ParamValue]) -> ControllerConfig:
    names = tuple(str(n) for n in _seq(p, "neighbours") if n != "")
    weights = list(floats(p, "neighbour_weights"))[: len(names)]
    if len(weights) != len(names):
        raise ParameterError("neighbour_weights: expected one weight per neighbour")
    out_w = [w for w in floats(p, "out_neighbour_weights") if w > 0]
    gains = _gains_from_parameters(p)
    b = field_number(p, "leader_weight", WEIGHT)
    law = FollowerLaw(
        _model_from_parameters(p), gains, b=b, in_weights=weights,
        out_weight_squares=float(sum(w * w for w in out_w)), N=int(field_number(p, "followers", FOLLOWERS)),
        variant=str(p["variant"]),
    )
    return ControllerConfig(law, names, b > 0, field_number(p, "initial.thetahat", INITIAL_THETAHAT),
                            int(field_number(p, "alpha_sweeps", ALPHA_SWEEPS)), _control_period(p))


# --- leader (leader_node) -----------------------------------------------------------


def leader_parameters(scenario: Scenario) -> Params:
    """``control_period`` and the trajectory's ``trajectory.*`` (its kind's entry of TRAJECTORY_KINDS)."""
    tr = scenario.leader
    return {"control_period": scenario.control_period, **trajectory_kind_of(tr).parameters(tr)}


def leader_from_parameters(p: Mapping[str, ParamValue]) -> Trajectory:
    return trajectory_from_parameters(p)


# --- communication policy (quantizer_node, vessel_controller, leader_node) -----------


def _communication_decls() -> tuple[ParamDecl, ...]:
    paper = PRESETS[DEFAULT_PRESET]  # the defaults: the paper preset, as a node without a parameter file runs
    out = [ParamDecl("communication.preset", paper.preset, "name of the preset the policy started from (for the logs)"),
           ParamDecl("communication.reliability", paper.reliability,
                     f"free mode: DDS reliability of the event-triggered topics: {' or '.join(RELIABILITIES)}"),
           ParamDecl("communication.own_q", paper.own_q,
                     f"what a controller holds of its own q: {' or '.join(OWN_Q_MODES)} (current: on board, the q "
                     "rules govern only what the out-neighbours hold)")]
    thresholds = " or ".join(m for m in SEND_MODES if SEND_MODES[m].thresholds)
    for kind in KINDS:
        rule = paper.rule(kind)
        out.append(ParamDecl(f"communication.{kind}.send", rule.send,
                             f"{kind}: when it goes out: {', '.join(SEND_MODES)} (fleet_core.communication)"))
        for name, f in RULE_FIELDS.items():
            value = getattr(rule, name)
            only = f", {thresholds}" if name in ("threshold", "relative") else ""
            bounds = f.bounds() if name != "threshold" else None
            out.append(ParamDecl(f"communication.{kind}.{name}", list(value) if name == "threshold" else value,
                                 f"{kind}{only}: {f.description}", *(bounds or (None, None))))
    return tuple(out)


#: The communication policy's parameters of a node (:func:`communication_parameters`): one rule per kind of
#: message, the defaults those of the ``paper`` preset.
COMMUNICATION_PARAMS: tuple[ParamDecl, ...] = _communication_decls()



def communication_parameters(policy: CommunicationPolicy) -> Params:
    """``communication.reliability`` and ``communication.<kind>.<field>`` of every kind (fleet_core.communication)."""
    out: Params = {"communication.preset": policy.preset, "communication.reliability": policy.reliability,
                   "communication.own_q": policy.own_q}
    for kind in KINDS:
        rule = policy.rule(kind)
        out.update({f"communication.{kind}.send": rule.send,
                    f"communication.{kind}.threshold": list(rule.threshold),
                    f"communication.{kind}.relative": rule.relative,
                    f"communication.{kind}.heartbeat": rule.heartbeat,
                    f"communication.{kind}.min_interval": rule.min_interval})
    return out


def communication_from_parameters(p: Mapping[str, ParamValue]) -> CommunicationPolicy:
    """The policy of :func:`communication_parameters`, checked as a scenario's section is."""
    doc: dict[str, object] = {"reliability": p["communication.reliability"], "own_q": p["communication.own_q"]}
    for kind in KINDS:
        send = str(p[f"communication.{kind}.send"])
        rule: dict[str, object] = {"send": send, "heartbeat": number(p, f"communication.{kind}.heartbeat"),
                                   "min_interval": number(p, f"communication.{kind}.min_interval")}
        if send in SEND_MODES and SEND_MODES[send].thresholds:
            rule.update(threshold=list(_vec(p, f"communication.{kind}.threshold")),
                        relative=number(p, f"communication.{kind}.relative"))
        doc[kind] = rule
    policy, problems = parse_communication(doc)
    if policy is None:
        raise ParameterError("; ".join(f"{path}: {why}" for path, why in problems))
    return replace(policy, preset=str(p.get("communication.preset", DEFAULT_PRESET)))
