"""Sums of sinusoids: the disturbance xi(t) of eq. (1) and the paper's p0(t).

A component is ``sum_j A_j f_j(w_j t + phi_j)`` with ``f_j`` in {sin, cos};
its derivative is exact: ``sum_j A_j w_j f_j'(w_j t + phi_j)``.

Also here: the ``components:`` form a scenario writes a signal in
(:func:`parse_components`), its flat node parameters (parallel per-term
arrays: :func:`signal_parameters`), and :data:`DISTURBANCE_KINDS`, the table of
the kinds of disturbance (``none``, ``sinusoid``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from ._validate import Vec3
from .errors import ParameterError
from .flat import ParamDecl, Params, ParamValue, seq
from .kinds import Kinds
from .scenario_fields import FieldChecker, join_path



@dataclass(frozen=True)
class TermFunction:
    """A function a sinusoid term may use: f and its derivative f' = sign * g."""

    name: str
    f: Callable[[float], float]
    g: Callable[[float], float]
    sign: float


#: The functions a term may use (fleet_core.kinds): sin' = cos, cos' = -sin.
FUNCTIONS: Kinds[TermFunction] = Kinds("sinusoid function", [
    TermFunction("sin", math.sin, math.cos, 1.0),
    TermFunction("cos", math.cos, math.sin, -1.0),
])

#: Entries of the value memo before it is cleared (an RK4 period with n
#: substeps evaluates xi at 2n + 1 distinct times).
_MEMO_SIZE = 64


@dataclass(frozen=True)
class SinusoidTerm:
    """One term ``amplitude * function(frequency * t + phase)``.

    Attributes:
        amplitude: in the unit of the signal.
        frequency: angular frequency [rad/s].
        phase: [rad].
        function: ``"sin"`` or ``"cos"``.
    """

    amplitude: float
    frequency: float
    phase: float
    function: str = "sin"

    def __post_init__(self) -> None:
        if self.function not in FUNCTIONS:
            raise ValueError(f"function: {FUNCTIONS.unknown(self.function)}")

    def value(self, t: float) -> float:
        return self.amplitude * FUNCTIONS[self.function].f(self.frequency * t + self.phase)

    def derivative(self, t: float) -> float:
        fn = FUNCTIONS[self.function]
        # sign * amplitude is exact (a sign change): the same bits as -amplitude * frequency * sin(arg)
        return fn.sign * self.amplitude * self.frequency * fn.g(self.frequency * t + self.phase)


@dataclass(frozen=True)
class SinusoidSignal:
    """A 3-vector signal whose components are sums of :class:`SinusoidTerm`."""

    components: tuple[tuple[SinusoidTerm, ...], tuple[SinusoidTerm, ...], tuple[SinusoidTerm, ...]]

    def __post_init__(self) -> None:
        # Flattened (amplitude, frequency, phase, function) per component, and a
        # small memo {t: value}: RK4 evaluates xi at t, t + h/2 (twice) and
        # t + h, and every follower of a scenario shares one disturbance
        # object, so all followers after the first find their values there.
        flat = tuple(
            tuple((tm.amplitude, tm.frequency, tm.phase, FUNCTIONS[tm.function].f) for tm in comp)
            for comp in self.components
        )
        object.__setattr__(self, "_flat", flat)
        object.__setattr__(self, "_memo", {})

    def value(self, t: float) -> Vec3:
        memo = self._memo  # type: ignore[attr-defined]
        value = memo.get(t)
        if value is not None:
            return value  # type: ignore[no-any-return]
        out = [0.0, 0.0, 0.0]
        for c, comp in enumerate(self._flat):  # type: ignore[attr-defined]
            acc = 0.0
            for amp, freq, phase, fn in comp:
                acc += amp * fn(freq * t + phase)
            out[c] = acc
        value = (out[0], out[1], out[2])
        if len(memo) >= _MEMO_SIZE:
            memo.clear()
        memo[t] = value
        return value

    def derivative(self, t: float) -> Vec3:
        c0, c1, c2 = self.components
        return (
            sum((term.derivative(t) for term in c0), 0.0),
            sum((term.derivative(t) for term in c1), 0.0),
            sum((term.derivative(t) for term in c2), 0.0),
        )

    @staticmethod
    def zero() -> "SinusoidSignal":
        return SinusoidSignal(((), (), ()))


def paper_disturbance() -> SinusoidSignal:
    """xi(t) of Section V (INTERPRETATION section 1), the same for every follower."""
    return SinusoidSignal((
        (SinusoidTerm(0.2, 0.05, 0.125 * math.pi, "sin"),),
        (SinusoidTerm(0.1, 0.01, 0.0, "cos"),),
        (SinusoidTerm(0.01, 0.02, 0.0, "sin"), SinusoidTerm(0.01, 0.01, 0.0, "cos")),
    ))


# --- a signal in a scenario and in a node's parameters -------------------------------------------------------


def parse_components(ck: FieldChecker, value: Any, path: str) -> SinusoidSignal | None:
    """``components: [[terms of x], [terms of y], [terms of psi]]``, each term ``{amplitude, frequency, phase:
    0, function: sin}``."""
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
            func = ck.choice(doc.get("function", next(iter(FUNCTIONS))), join_path(tpath, "function"), FUNCTIONS)
            if amp is None or freq is None or phase is None or func is None:
                ok = False
                continue
            out.append(SinusoidTerm(amp, freq, phase, func))
        comps.append(tuple(out))
    if not ok:
        return None
    return SinusoidSignal((comps[0], comps[1], comps[2]))


def signal_parameters(prefix: str, signal: SinusoidSignal) -> Params:
    """A sum of sinusoids as parallel arrays, one entry per term (``{prefix}.component`` .. ``.function``)."""
    comp, amp, freq, phase, func = [], [], [], [], []
    for c, terms in enumerate(signal.components):
        for term in terms:
            comp.append(c)
            amp.append(float(term.amplitude))
            freq.append(float(term.frequency))
            phase.append(float(term.phase))
            func.append(term.function)
    return {f"{prefix}.component": comp, f"{prefix}.amplitude": amp, f"{prefix}.frequency": freq,
            f"{prefix}.phase": phase, f"{prefix}.function": func}


def signal_from_parameters(prefix: str, p: Mapping[str, ParamValue]) -> SinusoidSignal:
    comp = seq(p, f"{prefix}.component")
    cols = [seq(p, f"{prefix}.{k}") for k in ("amplitude", "frequency", "phase", "function")]
    if any(len(c) != len(comp) for c in cols):
        raise ParameterError(f"{prefix}: component, amplitude, frequency, phase and function must have equal lengths")
    parts: list[list[SinusoidTerm]] = [[], [], []]
    for c, a, f, ph, fn in zip(comp, *cols):
        if int(c) not in (0, 1, 2):
            raise ParameterError(f"{prefix}.component: entries must be 0, 1 or 2, got {c}")
        if fn not in FUNCTIONS:
            raise ParameterError(f"{prefix}.function: entries must be sin or cos, got {fn!r}")
        parts[int(c)].append(SinusoidTerm(float(a), float(f), float(ph), str(fn)))
    return SinusoidSignal((tuple(parts[0]), tuple(parts[1]), tuple(parts[2])))


def signal_decls(prefix: str, unit: str) -> tuple[ParamDecl, ...]:
    """The node parameters of :func:`signal_parameters` (a ROS array cannot be empty: one zero term by default)."""
    return (
        ParamDecl(f"{prefix}.component", [0], "sinusoid, per term: component 0 (x), 1 (y) or 2 (psi)"),
        ParamDecl(f"{prefix}.amplitude", [0.0], f"sinusoid, per term: amplitude [{unit}]"),
        ParamDecl(f"{prefix}.frequency", [0.0], "sinusoid, per term: angular frequency [rad/s]"),
        ParamDecl(f"{prefix}.phase", [0.0], "sinusoid, per term: phase [rad]"),
        ParamDecl(f"{prefix}.function", [next(iter(FUNCTIONS))], f"sinusoid, per term: {' or '.join(FUNCTIONS)}"),
    )


# --- the kinds of disturbance ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SignalKind:
    """One kind of disturbance xi(t) (and of the signal a sinusoid leader follows): how a scenario writes it,
    whether a signal is of it, and its node parameters (beside ``{prefix}.kind``)."""

    name: str
    #: what it is and its fields, for the docs
    description: str
    #: the section's fields beside ``kind`` -> the signal (None after reporting to the checker)
    parse: Callable[[FieldChecker, Mapping[str, Any], str], SinusoidSignal | None]
    #: whether a signal is written as this kind (the first kind of the table that holds it is used)
    holds: Callable[[SinusoidSignal], bool]
    parameters: Callable[[str, SinusoidSignal], Params]
    from_parameters: Callable[[str, Mapping[str, ParamValue]], SinusoidSignal]
    keys: tuple[str, ...] = ()


def _parse_sinusoid(ck: FieldChecker, doc: Mapping[str, Any], path: str) -> SinusoidSignal | None:
    return parse_components(ck, doc["components"], join_path(path, "components"))


#: The kinds of disturbance (fleet_core.kinds), in the scenario's ``disturbance:`` and a node's
#: ``{prefix}.kind`` parameter.
DISTURBANCE_KINDS: Kinds[SignalKind] = Kinds("disturbance kind", [
    SignalKind("none", "xi(t) = 0", lambda ck, doc, path: SinusoidSignal.zero(),
               lambda sig: not any(sig.components), lambda prefix, sig: {},
               lambda prefix, p: SinusoidSignal.zero()),
    SignalKind("sinusoid", "`components`: 3 lists of terms, each component the sum of its `{amplitude, frequency "
               "[rad/s], phase [rad] (default 0), function: sin|cos (default sin)}`",
               _parse_sinusoid, lambda sig: True, signal_parameters, signal_from_parameters, ("components",)),
])


def parse_signal(ck: FieldChecker, value: Any, path: str) -> SinusoidSignal | None:
    """A ``{kind: K, ...}`` signal section (the disturbance), by its kind's entry."""
    kind = ck.kind_of(value, path, DISTURBANCE_KINDS)
    if kind is None:
        return None
    doc = ck.mapping(value, path, ("kind", *kind.keys))
    if doc is None or any(k not in doc for k in kind.keys):
        return None
    return kind.parse(ck, doc, path)


def signal_kind_parameters(prefix: str, signal: SinusoidSignal) -> Params:
    """``{prefix}.kind`` and the parameters of the first kind that holds ``signal``."""
    kind = next(k for k in DISTURBANCE_KINDS.values() if k.holds(signal))
    return {f"{prefix}.kind": kind.name, **kind.parameters(prefix, signal)}


def signal_kind_from_parameters(prefix: str, p: Mapping[str, ParamValue]) -> SinusoidSignal:
    name = p.get(f"{prefix}.kind", "none")
    if not isinstance(name, str) or name not in DISTURBANCE_KINDS:
        raise ParameterError(f"{prefix}.kind: {DISTURBANCE_KINDS.unknown(name)}")
    return DISTURBANCE_KINDS[name].from_parameters(prefix, p)


def signal_kind_decls(prefix: str, unit: str) -> tuple[ParamDecl, ...]:
    """``{prefix}.kind`` (default none) and the per-term arrays."""
    return (ParamDecl(f"{prefix}.kind", "none", f"{' or '.join(DISTURBANCE_KINDS)}: xi(t) as a sum of sinusoids per "
                                                "component"),
            *signal_decls(prefix, unit))
