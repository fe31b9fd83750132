"""Requirements: signal temporal logic (STL) formulas over the fleet's signals.

A scenario's ``requirements:`` section maps a name to a formula in RTAMT's
STL syntax, e.g. ``bounded: "always[20:300](err < 0.05)"`` (time bounds in
seconds of fleet time), or to ``{formula: ..., followers: [names]}`` to hold
it for some followers only. Every formula is evaluated for each follower it
concerns, over that follower's signals (:data:`SIGNALS`, one table), sampled
on the run's tick grid t_k = k T.

Why two libraries and a layer of our own: RTAMT (PyPI ``rtamt``) is the
field's library and gives the language: its parser reads the formula here,
so what parses is what RTAMT accepts. Its offline discrete-time interpreter is
a Python loop per sample and per window (31 s for four formulas on one
follower over the paper horizon), so the parsed formula is evaluated with
NumPy / SciPy instead: bounded ``always`` / ``eventually`` are sliding-window
minima / maxima (``scipy.ndimage.minimum_filter1d`` / ``maximum_filter1d``,
O(n) in the trace whatever the window). The semantics are RTAMT's discrete-time
offline ones, finite traces included (a window cut by the end of the trace
is taken over what remains; an empty one is +inf for ``always``, -inf for
``eventually``); ``tests/test_requirements.py`` holds this evaluation equal to
RTAMT's own on short traces for every operator supported here.

The robustness of a requirement for a follower is the formula's robustness
at t = 0; the requirement holds when it is >= 0 for every follower it
concerns (its fleet robustness: the minimum over them). A time bound is taken
at the nearest tick of the run's period. The first time of a
violation is where the formula's outermost ``always`` (through ``and``) first
sees its operand negative; for any other formula, t = 0.
"""

from __future__ import annotations

import logging
import math
import re
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .communication import TOPIC_KINDS
from .errors import RequirementError

Array = NDArray[np.float64]

NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


# --------------------------------------------------------------------------- the signals


@dataclass(frozen=True)
class FollowerTrace:
    """What one follower's signals are computed from, on the tick grid t_k = k T (K rows).

    ``age`` is the largest age [s] of the inputs the controller used at each
    tick (free-running; None: every input was of its own tick, as in lockstep
    and in-process). ``rates`` are the messages per second the follower sent
    of each kind (fleet_core.communication.TOPIC_KINDS) over the run.
    """

    eta: Array  # (K, 3)
    p0: Array  # (K, 3)
    tau: Array  # (K, 3)
    thetahat: Array  # (K,)
    age: Array | None = None  # (K,)
    rates: Mapping[str, float] = field(default_factory=dict)

    @property
    def K(self) -> int:
        return int(self.eta.shape[0])


@dataclass(frozen=True)
class Signal:
    """One signal a formula may name: its unit, its meaning and how it is computed from a trace."""

    name: str
    unit: str
    description: str
    compute: Callable[[FollowerTrace], Array] = field(repr=False, compare=False)


def _component(name: str, i: int) -> Callable[[FollowerTrace], Array]:
    def err(tr: FollowerTrace) -> Array:
        return np.ascontiguousarray(tr.eta[:, i] - tr.p0[:, i])

    def tau(tr: FollowerTrace) -> Array:
        return np.ascontiguousarray(tr.tau[:, i])

    return err if name == "err" else tau


def _age(tr: FollowerTrace) -> Array:
    return np.zeros(tr.K) if tr.age is None else np.asarray(tr.age, dtype=np.float64)


def _rate(kind: str) -> Callable[[FollowerTrace], Array]:
    return lambda tr: np.full(tr.K, float(tr.rates.get(kind, math.nan)))


_SIGNAL_LIST = [
    Signal("err", "m", "tracking error |p_i - p0| = |eta_i - p0| (eq. 19 with p_i = eta_i)",
           lambda tr: np.asarray(np.linalg.norm(tr.eta - tr.p0, axis=1))),
    *(Signal(f"err_{c}", u, f"tracking error component {c}: eta_i.{c} - p0.{c}", _component("err", i))
      for i, (c, u) in enumerate((("x", "m"), ("y", "m"), ("psi", "rad")))),
    Signal("tau", "N, N m", "|tau_i|, the Euclidean norm of the control input (20)",
           lambda tr: np.asarray(np.linalg.norm(tr.tau, axis=1))),
    *(Signal(f"tau_{c}", u, f"control input component: {what} (body frame)", _component("tau", i))
      for i, (c, u, what) in enumerate((("surge", "N", "surge force"), ("sway", "N", "sway force"),
                                        ("yaw", "N m", "yaw moment")))),
    Signal("thetahat", "1", "|thetahat_i|, the damping estimate (26) used at t_k",
           lambda tr: np.abs(np.asarray(tr.thetahat, dtype=np.float64))),
    Signal("age", "s", "largest age of the inputs the controller used at the tick (free-running; 0 in "
           "lockstep and in-process, where every input is of its own tick)", _age),
    *(Signal(f"rate_{kind}", "1/s", f"messages per second of {kind} the follower sent (mean over the run)",
             _rate(kind)) for kind in TOPIC_KINDS),
]
#: Every signal a formula may name, by name (docs/python_api.md and docs/scenarios_and_studies.md list them).
SIGNALS: dict[str, Signal] = {s.name: s for s in _SIGNAL_LIST}


# --------------------------------------------------------------------------- the formula, evaluated


def _rev_acc(x: Array, op: Any) -> Array:
    return np.asarray(op.accumulate(x[::-1])[::-1])


def _forward_window(x: Array, a: int, b: int, fill: float, big: bool) -> Array:
    """out[i] = min (max if ``big``) of x[i + a .. i + b], the window cut at the end of x; ``fill`` if empty."""
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    n = len(x)
    w = b - a + 1
    filt = maximum_filter1d if big else minimum_filter1d
    # origin -(w // 2): output i looks at x[i .. i + w - 1]; beyond the end: the constant ``fill``
    z = filt(x, size=w, mode="constant", cval=fill, origin=-(w // 2)) if n else x
    out = np.full(n, fill)
    if a < n:
        out[: n - a] = z[a:]
    return out


def _backward_window(x: Array, a: int, b: int, fill: float, big: bool) -> Array:
    """out[i] = min (max) of x[i - b .. i - a], the window cut at the start of x; ``fill`` if empty."""
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    n = len(x)
    w = b - a + 1
    filt = maximum_filter1d if big else minimum_filter1d
    z = filt(x, size=w, mode="constant", cval=fill, origin=(w - 1) // 2) if n else x
    out = np.full(n, fill)
    if a < n:
        out[a:] = z[: n - a]
    return out


class Formula:
    """A node of a parsed formula. ``rob(env, steps)`` is its robustness at every tick."""

    children: tuple["Formula", ...] = ()

    def rob(self, env: Mapping[str, Array], steps: Callable[[Fraction], int], n: int) -> Array:
        raise NotImplementedError

    def variables(self) -> set[str]:
        out: set[str] = set()
        for c in self.children:
            out |= c.variables()
        return out


@dataclass(frozen=True)
class Var(Formula):
    name: str

    def rob(self, env: Mapping[str, Array], steps: Callable[[Fraction], int], n: int) -> Array:
        return env[self.name]

    def variables(self) -> set[str]:
        return {self.name}


@dataclass(frozen=True)
class Const(Formula):
    value: float

    def rob(self, env: Mapping[str, Array], steps: Callable[[Fraction], int], n: int) -> Array:
        return np.full(n, self.value)


_UNARY: dict[str, Callable[[Array], Array]] = {
    "Abs": np.abs, "Sqrt": np.sqrt, "Exp": np.exp, "Neg": np.negative,
    # untimed future / past operators (RTAMT's offline semantics: over the rest of, or all of, the trace)
    "Always": lambda x: _rev_acc(x, np.minimum), "Eventually": lambda x: _rev_acc(x, np.maximum),
    "Historically": lambda x: np.minimum.accumulate(x), "Once": lambda x: np.maximum.accumulate(x),
    "Previous": lambda x: np.concatenate(([math.inf], x[:-1])),
    "StrongPrevious": lambda x: np.concatenate(([-math.inf], x[:-1])),
    "Next": lambda x: np.concatenate((x[1:], [math.inf])),
    "StrongNext": lambda x: np.concatenate((x[1:], [-math.inf])),
    "Rise": lambda x: np.minimum(-np.concatenate(([-math.inf], x[:-1])), x),
    "Fall": lambda x: np.minimum(np.concatenate(([math.inf], x[:-1])), -x),
}


def _until(left: Array, right: Array) -> Array:
    out = np.empty(len(left))
    nxt = -math.inf
    for i in range(len(left) - 1, -1, -1):  # one pass; no window, so no filter to borrow
        nxt = max(min(float(left[i]), nxt), float(right[i]))
        out[i] = nxt
    return out


def _since(left: Array, right: Array) -> Array:
    out = np.empty(len(left))
    prev = -math.inf
    for i in range(len(left)):
        prev = max(min(float(left[i]), prev), float(right[i]))
        out[i] = prev
    return out


_BINARY: dict[str, Callable[[Array, Array], Array]] = {
    "Addition": np.add, "Subtraction": np.subtract, "Multiplication": np.multiply, "Division": np.divide,
    "Pow": np.power,
    "Conjunction": np.minimum, "Disjunction": np.maximum,
    "Implies": lambda a, b: np.maximum(-a, b), "Iff": lambda a, b: -np.abs(a - b),
    "Xor": lambda a, b: np.abs(a - b), "Until": _until, "Since": _since,
    # predicates, by RTAMT's StlComparisonOperator name
    "LESS": lambda a, b: b - a, "LEQ": lambda a, b: b - a, "GREATER": lambda a, b: a - b,
    "GEQ": lambda a, b: a - b, "EQUAL": lambda a, b: -np.abs(a - b), "NEQ": lambda a, b: np.abs(a - b),
}


@dataclass(frozen=True)
class Unary(Formula):
    op: str
    child: Formula

    @property
    def children(self) -> tuple[Formula, ...]:  # type: ignore[override]
        return (self.child,)

    def rob(self, env: Mapping[str, Array], steps: Callable[[Fraction], int], n: int) -> Array:
        return _UNARY[self.op](self.child.rob(env, steps, n))


@dataclass(frozen=True)
class Binary(Formula):
    op: str
    left: Formula
    right: Formula

    @property
    def children(self) -> tuple[Formula, ...]:  # type: ignore[override]
        return (self.left, self.right)

    def rob(self, env: Mapping[str, Array], steps: Callable[[Fraction], int], n: int) -> Array:
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            return np.asarray(_BINARY[self.op](self.left.rob(env, steps, n), self.right.rob(env, steps, n)),
                              dtype=np.float64)


#: timed operator -> (future window?, maximum?, value of an empty window)
_TIMED = {"TimedAlways": (True, False, math.inf), "TimedEventually": (True, True, -math.inf),
          "TimedHistorically": (False, False, math.inf), "TimedOnce": (False, True, -math.inf)}


@dataclass(frozen=True)
class Timed(Formula):
    op: str
    begin: Fraction  # [s]
    end: Fraction
    child: Formula

    @property
    def children(self) -> tuple[Formula, ...]:  # type: ignore[override]
        return (self.child,)

    def rob(self, env: Mapping[str, Array], steps: Callable[[Fraction], int], n: int) -> Array:
        future, big, fill = _TIMED[self.op]
        x = self.child.rob(env, steps, n)
        window = _forward_window if future else _backward_window
        return window(np.asarray(x, dtype=np.float64), steps(self.begin), steps(self.end), fill, big)


def _convert(node: Any) -> Formula:
    """RTAMT's AST node -> our own node (by class name: RTAMT's visitor dispatches the same way)."""
    kind = type(node).__name__
    kids = list(getattr(node, "children", []))
    if kind == "Variable":
        if getattr(node, "field", ""):
            raise RequirementError(f"{node.var}.{node.field}: signals have no fields")
        return Var(str(node.var))
    if kind == "Constant":
        return Const(float(node.val))
    if kind == "Predicate":
        return Binary(str(node.operator.name), _convert(kids[0]), _convert(kids[1]))
    if kind in _TIMED:
        if getattr(node, "begin_unit", "") not in ("", "s") or getattr(node, "end_unit", "") not in ("", "s"):
            raise RequirementError(f"{node.name}: write time bounds in seconds (no unit, or s)")
        return Timed(kind, Fraction(node.begin), Fraction(node.end), _convert(kids[0]))
    # (RTAMT's own visitors read children[0] of a unary node and [0], [1] of a binary one; its parser may
    # append a child twice)
    if kind in _UNARY and kids:
        return Unary(kind, _convert(kids[0]))
    if kind in _BINARY and len(kids) >= 2:
        return Binary(kind, _convert(kids[0]), _convert(kids[1]))
    raise RequirementError(f"operator {kind} ({getattr(node, 'name', '?')}) is not supported here; supported: "
                           "arithmetic (+ - * / pow abs sqrt exp), comparisons, not and or implies iff xor, "
                           "always eventually historically once (bounded or not), until since (unbounded), "
                           "prev next rise fall")


@contextmanager
def _quiet_root_logger() -> Iterator[None]:
    # RTAMT warns through the root logger about every variable it declares itself
    previous = logging.root.manager.disable
    logging.disable(logging.WARNING)
    try:
        yield
    finally:
        logging.disable(previous)


def parse_formula(text: str) -> Formula:
    """Parse one STL formula with RTAMT's parser; the signals it names must be in :data:`SIGNALS`.

    Raises:
        RequirementError: the formula does not parse, names an unknown signal or uses an operator not
            supported here.
    """
    if not isinstance(text, str) or not text.strip():
        raise RequirementError("expected a formula (a non-empty string)")
    with warnings.catch_warnings():  # its antlr runtime imports typing.io (deprecated)
        warnings.simplefilter("ignore", DeprecationWarning)
        import rtamt

    spec = rtamt.StlDiscreteTimeSpecification()
    for name in SIGNALS:
        spec.declare_var(name, "float")
    spec.spec = text
    try:
        with _quiet_root_logger():
            spec.parse()
    except KeyError as exc:  # RTAMT's parser looks every identifier up among the declared variables
        raise RequirementError(f"unknown signal {exc.args[0]!r} (signals: {', '.join(SIGNALS)})") from None
    except Exception as exc:  # RTAMT raises its RTAMTException (and antlr's) with the position
        raise RequirementError(f"does not parse: {str(exc).replace('RTAMT Exception: ', '').strip()}") from None
    specs = list(spec.ast.specs)
    if len(specs) != 1:
        raise RequirementError(f"expected one formula, got {len(specs)}")
    return _convert(specs[0])


# --------------------------------------------------------------------------- requirements


@dataclass(frozen=True)
class Requirement:
    """One named requirement: its formula's text, the parsed formula, whom it concerns."""

    name: str
    text: str
    formula: Formula = field(repr=False, compare=False)
    #: the followers it concerns (None: every follower)
    followers: tuple[str, ...] | None = None

    @property
    def signals(self) -> set[str]:
        return self.formula.variables()

    def to_document(self) -> Any:
        return self.text if self.followers is None else {"formula": self.text, "followers": list(self.followers)}


def _bound_problem(formula: Formula) -> str | None:
    """A reversed time bound (a bound between ticks is taken at the nearest tick: :func:`step_counter`)."""
    if isinstance(formula, Timed) and formula.end < formula.begin:
        return f"time bound [{formula.begin}:{formula.end}]: begin after end"
    for c in formula.children:
        why = _bound_problem(c)
        if why:
            return why
    return None


def parse_requirements(document: Any, follower_names: Sequence[str],
                       path: str = "requirements") -> tuple[tuple[Requirement, ...], list[tuple[str, str]]]:
    """The ``requirements:`` section: (requirements, problems as (field path, reason))."""
    if document is None:
        return (), []
    if not isinstance(document, Mapping):
        return (), [(path, "expected a mapping from a name to a formula")]
    out: list[Requirement] = []
    problems: list[tuple[str, str]] = []
    for name, value in document.items():
        where = f"{path}.{name}"
        if not isinstance(name, str) or not NAME_RE.match(name):
            problems.append((f"{path}", f"requirement name {name!r} must match {NAME_RE.pattern}"))
            continue
        followers: tuple[str, ...] | None = None
        text = value
        if isinstance(value, Mapping):
            unknown = sorted(set(map(str, value)) - {"formula", "followers"})
            if unknown or "formula" not in value:
                problems.append((where, "expected a formula, or {formula: ..., followers: [names]}"
                                 + (f"; unknown key(s): {', '.join(unknown)}" if unknown else "")))
                continue
            text = value["formula"]
            raw = value.get("followers")
            if not isinstance(raw, list) or not raw or not all(isinstance(f, str) for f in raw):
                problems.append((f"{where}.followers", "expected a non-empty list of follower names"))
                continue
            missing = [f for f in raw if f not in follower_names]
            for j, f in enumerate(raw):
                if f in missing:
                    problems.append((f"{where}.followers[{j}]", f"no follower {f!r} (followers: "
                                     f"{', '.join(follower_names)})"))
            if missing:
                continue
            followers = tuple(raw)
        try:
            formula = parse_formula(text)
        except RequirementError as exc:
            problems.append((where, str(exc)))
            continue
        why = _bound_problem(formula)
        if why:
            problems.append((where, why))
            continue
        out.append(Requirement(name, str(text), formula, followers))
    return tuple(out), problems


@dataclass(frozen=True)
class FollowerVerdict:
    """A requirement evaluated for one follower."""

    follower: str
    robustness: float
    #: first time [s] the requirement is seen violated (None: it holds)
    first_violation_s: float | None

    @property
    def holds(self) -> bool:
        return self.robustness >= 0.0


@dataclass(frozen=True)
class RequirementResult:
    """A requirement evaluated over the followers it concerns."""

    name: str
    formula: str
    followers: tuple[FollowerVerdict, ...]

    @property
    def robustness(self) -> float:
        """The fleet's robustness: the smallest over the followers (nan if none was evaluated)."""
        return min((f.robustness for f in self.followers), default=math.nan)

    @property
    def holds(self) -> bool:
        return bool(self.followers) and all(f.holds for f in self.followers)

    @property
    def vacuous(self) -> bool:
        """Holds with robustness +inf: the run has no sample in the formula's windows (it ends before them)."""
        return self.holds and self.robustness == math.inf

    @property
    def violations(self) -> list[FollowerVerdict]:
        """The followers that violate it, earliest violation first."""
        bad = [f for f in self.followers if not f.holds]
        return sorted(bad, key=lambda f: (f.first_violation_s if f.first_violation_s is not None else 0.0))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (a robustness of +-inf, an empty window, or nan is null there; ``holds`` says which)."""
        def num(x: float) -> float | None:
            return x if math.isfinite(x) else None

        return {"name": self.name, "formula": self.formula, "holds": self.holds, "vacuous": self.vacuous,
                "robustness": num(self.robustness),
                "followers": {f.follower: {"robustness": num(f.robustness), "first_violation_s": f.first_violation_s}
                              for f in self.followers}}


def _first_violation(formula: Formula, env: Mapping[str, Array], steps: Callable[[Fraction], int], n: int,
                     i0: int = 0) -> int:
    """Index of the first tick at which ``formula`` (evaluated from tick i0) is seen violated."""
    if isinstance(formula, Binary) and formula.op == "Conjunction":
        found = [_first_violation(c, env, steps, n, i0) for c in formula.children
                 if c.rob(env, steps, n)[i0] < 0]
        return min(found, default=i0)
    if isinstance(formula, Timed) and formula.op == "TimedAlways":
        lo, hi = i0 + steps(formula.begin), min(i0 + steps(formula.end), n - 1)
        child = formula.child.rob(env, steps, n)
        bad = np.flatnonzero(child[lo:hi + 1] < 0)
        return _first_violation(formula.child, env, steps, n, lo + int(bad[0])) if len(bad) else i0
    if isinstance(formula, Unary) and formula.op == "Always":
        bad = np.flatnonzero(formula.child.rob(env, steps, n)[i0:] < 0)
        return _first_violation(formula.child, env, steps, n, i0 + int(bad[0])) if len(bad) else i0
    return i0


def step_counter(period: float) -> Callable[[Fraction], int]:
    """Seconds -> ticks of ``period``: the nearest tick (RTAMT refuses a bound between ticks; a scenario whose
    control period a study changes keeps its requirements, taken at the nearest tick)."""
    return lambda seconds: int(round(float(seconds) / period))


def evaluate_follower(requirement: Requirement, trace: FollowerTrace, period: float) -> tuple[float, int | None]:
    """(robustness at t = 0, index of the first violated tick or None) of one follower's trace."""
    n = trace.K
    if n == 0:
        return math.nan, None
    env = {name: SIGNALS[name].compute(trace) for name in requirement.signals}
    steps = step_counter(period)
    rob = requirement.formula.rob(env, steps, n)
    r0 = float(rob[0])
    return r0, (None if r0 >= 0.0 or math.isnan(r0) else _first_violation(requirement.formula, env, steps, n))


def evaluate_requirements(requirements: Sequence[Requirement], traces: Mapping[str, FollowerTrace],
                          period: float, t0: float = 0.0) -> list[RequirementResult]:
    """Every requirement for each follower it concerns; ``traces`` by follower name, in follower order.

    ``t0``: fleet time of the first row (first violation times are t0 + index * period).
    """
    out = []
    for req in requirements:
        verdicts = []
        for name in (req.followers or tuple(traces)):
            rob, first = evaluate_follower(req, traces[name], period)
            verdicts.append(FollowerVerdict(name, rob, None if first is None else t0 + first * period))
        out.append(RequirementResult(req.name, req.text, tuple(verdicts)))
    return out


def requirements_table(results: Sequence[RequirementResult]) -> str:
    """A Markdown table: each requirement, its formula, robustness, and where it is first violated."""
    lines = ["| requirement | formula | robustness | verdict |", "|---|---|---:|---|"]
    for r in results:
        if r.vacuous:
            verdict = "holds vacuously (no sample in its window: the run ends before it)"
        elif r.holds:
            verdict = "holds"
        elif not r.followers:
            verdict = "not evaluated"
        else:
            verdict = "VIOLATED: " + ", ".join(
                f"{v.follower} from t = {v.first_violation_s:.2f} s (robustness {v.robustness:.4g})"
                for v in r.violations if v.first_violation_s is not None)
        lines.append(f"| {r.name} | `{r.formula}` | {r.robustness:.4g} | {verdict} |")
    return "\n".join(lines)


def violated(results: Sequence[RequirementResult]) -> list[str]:
    """Names of the requirements that do not hold."""
    return [r.name for r in results if not r.holds]


def fleet_traces(names: Sequence[str], eta: Array, p0: Array, tau: Array, thetahat: Array, *,
                 messages: Mapping[str, Any] | None = None, span_s: float | None = None,
                 age: Array | None = None) -> dict[str, FollowerTrace]:
    """Each follower's trace from a run's series on the tick grid, by follower name.

    ``eta`` and ``tau`` (K, N, 3), ``p0`` (K, 3), ``thetahat`` (K, N), ``age`` (K, N) [s] or None;
    ``messages``: per kind, the (N,) counts each follower sent over ``span_s`` seconds.
    """
    rates: list[dict[str, float]] = [{} for _ in names]
    if messages and span_s:
        for kind, counts in messages.items():
            for i, c in enumerate(np.asarray(counts).reshape(-1)[: len(names)]):
                rates[i][kind] = float(c) / span_s
    return {name: FollowerTrace(eta=eta[:, i], p0=p0, tau=tau[:, i], thetahat=thetahat[:, i],
                                age=None if age is None else age[:, i], rates=rates[i])
            for i, name in enumerate(names)}


def evaluate_run(requirements: Sequence[Requirement], names: Sequence[str], period: float, eta: Array, p0: Array,
                 tau: Array, thetahat: Array, *, messages: Mapping[str, Any] | None = None,
                 age: Array | None = None, t0: float = 0.0) -> list[RequirementResult]:
    """:func:`evaluate_requirements` over a run's series (:func:`fleet_traces`; rates over K periods)."""
    traces = fleet_traces(names, eta, p0, tau, thetahat, messages=messages, span_s=len(eta) * period, age=age)
    return evaluate_requirements(requirements, traces, period, t0)


#: the series (fleet_core.simulator names) the signals are computed from
TRACE_SERIES = ("eta", "p0", "tau", "thetahat")


def evaluate_series(requirements: Sequence[Requirement], names: Sequence[str], period: float,
                    series: Mapping[str, Array], messages: Mapping[str, Any] | None = None) -> list[RequirementResult]:
    """:func:`evaluate_run` over a mapping holding :data:`TRACE_SERIES` (a simulation result's ``series``)."""
    return evaluate_run(requirements, names, period, series["eta"], series["p0"], series["tau"], series["thetahat"],
                        messages=messages)


class SeriesCollector:
    """The :data:`TRACE_SERIES` of a run handed over block by block (``simulate(on_block=...)``), kept."""

    def __init__(self) -> None:
        self.blocks: dict[str, list[Array]] = {name: [] for name in TRACE_SERIES}

    def __call__(self, k0: int, block: Mapping[str, Array]) -> None:
        for name in TRACE_SERIES:
            self.blocks[name].append(np.array(block[name]))

    def series(self) -> dict[str, Array]:
        return {name: np.concatenate(parts) for name, parts in self.blocks.items() if parts}
