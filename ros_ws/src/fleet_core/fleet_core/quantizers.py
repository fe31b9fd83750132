"""State quantizers of Remark 2 and eq. (44), applied per component.

Every quantizer maps one real component to its quantized value through
``__call__``. The hysteresis quantizer has memory (its current output level);
the others are memoryless. ``memory()`` / ``restore()`` save and restore that
memory (an ``int`` level code; 0 for memoryless quantizers) so a quantizer
node can be restarted where it stopped.

Levels of the logarithmic and hysteresis quantizers: ``u_j = rho^(1-j) u_min``,
``j = 1, 2, ...``, ``rho = (1 - delta) / (1 + delta)``.

:data:`QUANTIZER_KINDS` is the table of the kinds (fleet_core.kinds): each
:class:`QuantizerKind` names its class, declares its fields (with their
ranges) and says what it is. The scenario's ``quantizer:`` section, the
quantizer node's parameters (fleet_core.params, fleet_ros.node_params) and the
docs table (tools/gen_docs.py) are derived from it: a new kind is a class and
its entry here.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from .errors import QuantizerError
from .kinds import Field, Kinds, UnknownKind, fields_union


class ComponentQuantizer(Protocol):
    """Quantizer of one scalar signal component."""

    kind: str

    def __call__(self, x: float) -> float: ...

    def in_output_set(self, value: float) -> bool: ...

    def memory(self) -> int: ...

    def memory_after(self, value: float) -> int:
        """The memory of this quantizer right after it output ``value`` (what a resumed one restores).

        Raises:
            QuantizerError: ``value`` is no output of it, or its output does not determine its memory.
        """
        ...

    def restore(self, memory: int) -> None: ...

    def reset(self) -> None: ...


class IdentityQuantizer:
    """q(x) = x: quantization switched off."""

    kind = "identity"

    def __call__(self, x: float) -> float:
        return x

    def in_output_set(self, value: float) -> bool:
        return math.isfinite(value)

    def memory(self) -> int:
        return 0

    def memory_after(self, value: float) -> int:
        return 0

    def restore(self, memory: int) -> None:
        if memory != 0:
            raise QuantizerError(f"identity quantizer has no memory, got {memory}")

    def reset(self) -> None:
        pass


class UniformQuantizer:
    """q(x) = Delta round(x / Delta), ``|q(x) - x| <= Delta / 2`` (Remark 2).

    ``round`` is Python's round-half-to-even, identically everywhere.
    """

    kind = "uniform"

    def __init__(self, step: float) -> None:
        if not (math.isfinite(step) and step > 0.0):
            raise QuantizerError(f"step: must be > 0, got {step}")
        self.step = step

    def __call__(self, x: float) -> float:
        return self.step * round(x / self.step)

    def in_output_set(self, value: float) -> bool:
        n = value / self.step
        return math.isfinite(n) and self.step * round(n) == value

    def memory(self) -> int:
        return 0

    def memory_after(self, value: float) -> int:
        return 0

    def restore(self, memory: int) -> None:
        if memory != 0:
            raise QuantizerError(f"uniform quantizer has no memory, got {memory}")

    def reset(self) -> None:
        pass


def _check_log_params(u_min: float, delta: float, u_name: str) -> float:
    if not (math.isfinite(u_min) and u_min > 0.0):
        raise QuantizerError(f"{u_name}: must be > 0, got {u_min}")
    if not (0.0 < delta < 1.0):
        raise QuantizerError(f"delta: must lie in (0, 1), got {delta}")
    return (1.0 - delta) / (1.0 + delta)


class _Levels:
    """Lazily extended table of u_j = rho^(1-j) u_min (index 0 holds u_1)."""

    def __init__(self, u_min: float, rho: float) -> None:
        self.u_min = u_min
        self.rho = rho
        self.values = [u_min]

    def __getitem__(self, j: int) -> float:
        """u_j for j >= 1."""
        while j > len(self.values):
            try:
                self.values.append(self.u_min * self.rho ** (-len(self.values)))
            except OverflowError:
                raise QuantizerError(
                    f"input out of range: level u_{len(self.values) + 1} overflows a float") from None
        return self.values[j - 1]

    def index_of(self, a: float) -> int:
        """Smallest j >= 1 whose log interval (u_j/(1+d), u_j/(1-d)] holds a > u_1/(1+d)."""
        ratio = a / self.u_min
        if not math.isfinite(ratio):
            raise QuantizerError(f"input out of range: {a}")
        j = max(1, int(math.log(ratio) / math.log(1.0 / self.rho)))
        return j


class LogarithmicQuantizer:
    """Memoryless logarithmic quantizer (Remark 2, INTERPRETATION section 5).

    ``q(x) = sign(x) u_j`` for ``u_j/(1+delta) < |x| <= u_j/(1-delta)``,
    0 for ``|x| <= u_min/(1+delta)``; ``|q(x) - x| <= delta |x|``.
    """

    kind = "logarithmic"

    def __init__(self, u_min: float, delta: float) -> None:
        self.rho = _check_log_params(u_min, delta, "u_min")
        self.u_min = u_min
        self.delta = delta
        self._levels = _Levels(u_min, self.rho)

    def __call__(self, x: float) -> float:
        a = abs(x)
        levels, d = self._levels, self.delta
        if not a > levels[1] / (1.0 + d):
            return 0.0
        j = levels.index_of(a)
        # The estimate from logarithms can be off by one near a boundary; the
        # exact interval comparisons below settle it.
        while j > 1 and a <= levels[j] / (1.0 + d):
            j -= 1
        while a > levels[j] / (1.0 - d):
            j += 1
        return math.copysign(levels[j], x)

    def in_output_set(self, value: float) -> bool:
        if value == 0.0:
            return True
        if not math.isfinite(value):
            return False
        return _is_level(self._levels, abs(value), with_upper=False, delta=self.delta)

    def memory(self) -> int:
        return 0

    def memory_after(self, value: float) -> int:
        return 0

    def restore(self, memory: int) -> None:
        if memory != 0:
            raise QuantizerError(f"logarithmic quantizer has no memory, got {memory}")

    def reset(self) -> None:
        pass


def _is_level(levels: _Levels, a: float, *, with_upper: bool, delta: float) -> bool:
    try:
        j = levels.index_of(max(a, levels.u_min))
        for cand in range(max(1, j - 2), j + 3):
            if levels[cand] == a or (with_upper and levels[cand] * (1.0 + delta) == a):
                return True
    except QuantizerError:  # beyond the largest level a float can hold
        return False
    return False


class HysteresisQuantizer:
    """Hysteresis quantizer with memory, eq. (44) (INTERPRETATION section 5).

    Output set ``{0, +-u_j, +-u_j (1+delta)}`` with ``u_1 = chi0``. The memory
    is a signed level code ``n``: 0 for output 0, ``sign * (2j - 1)`` for
    ``sign * u_j`` and ``sign * 2j`` for ``sign * u_j (1+delta)``. On each sample
    the transitions below are applied until none fires, so a large jump
    crosses several levels; ``a = sign * x`` is the input seen from the
    current side, so a sign change walks down through the dead zone:

    * 0 -> u_1 when ``|x| > u_1`` (side chosen by the sign of x);
    * u_1 -> 0 when ``a < u_1 / (1+delta)``;
    * u_j -> u_j (1+delta) when ``a > u_j / (1-delta)``;
    * u_j (1+delta) -> u_j when ``a <= u_j``;
    * u_j (1+delta) -> u_(j+1) when ``a > u_(j+1)``;
    * u_(j+1) -> u_j (1+delta) when ``a <= u_(j+1) / (1+delta)``.

    For monotone inputs this is exactly the ``x_dot > 0`` / ``x_dot < 0``
    branches of (44). A fresh quantizer starts at output 0, so its first
    sample follows the rising branch from 0.
    """

    kind = "hysteresis"

    def __init__(self, chi0: float, delta: float) -> None:
        self.rho = _check_log_params(chi0, delta, "chi0")
        self.chi0 = chi0
        self.delta = delta
        self._levels = _Levels(chi0, self.rho)
        # Per level code m >= 1 (index m): output value, the threshold above
        # which it moves up (a > up[m]) and the one at or below which it moves
        # down (a <= down[m]; strictly below for m = 1). Index 0 is unused.
        self._value: list[float] = [0.0]
        self._upper: list[float] = [0.0]
        self._lower: list[float] = [0.0]
        self._grow(8)
        self._n = 0

    def _grow(self, m_max: int) -> None:
        levels, d = self._levels, self.delta
        for m in range(len(self._value), m_max + 1):
            j = (m + 1) // 2
            # all three computed before any is stored, so a level overflow
            # (QuantizerError) cannot leave the three tables misaligned
            if m % 2 == 1:  # u_j
                entry = (levels[j], levels[j] / (1.0 - d), levels[j] / (1.0 + d))
            else:  # u_j (1 + delta)
                entry = (levels[j] * (1.0 + d), levels[j + 1], levels[j])
            self._value.append(entry[0])
            self._upper.append(entry[1])
            self._lower.append(entry[2])
        self._size = len(self._value)  # read on every sample: cheaper than len()

    def __call__(self, x: float) -> float:
        n = self._n
        upper, lower = self._upper, self._lower
        # Fast path, the common case: no transition fires and the output stays.
        # It is the loop below's stay condition, not(a > upper[m]) and
        # not(a <= lower[m] and (m > 1 or a < lower[1])), written out.
        size = self._size
        if 0 < n < size:
            if x <= upper[n] and (x > lower[n] if n > 1 else x >= lower[1]):
                return self._value[n]
        elif 0 < -n < size:
            a = -x
            if a <= upper[-n] and (a > lower[-n] if n < -1 else a >= lower[1]):
                return -self._value[-n]
        if n == 0:
            if not abs(x) > self._value[1]:
                return 0.0
            n = 1 if x > 0 else -1
        while True:
            m = n if n > 0 else -n
            a = x if n > 0 else -x
            if m + 1 >= len(upper):
                self._grow(2 * m + 2)
                upper, lower = self._upper, self._lower
            if a > upper[m]:
                m += 1
            elif a <= lower[m] and (m > 1 or a < lower[1]):
                m -= 1
            else:
                break
            if m == 0:
                # back in the dead zone: decide afresh from 0 (a sign change
                # walks through it to the other side)
                if not abs(x) > self._value[1]:
                    n = 0
                    break
                n = 1 if x > 0 else -1
                continue
            n = m if n > 0 else -m
        self._n = n
        return 0.0 if n == 0 else (self._value[n] if n > 0 else -self._value[-n])

    def level_value(self, n: int) -> float:
        """Output value of level code ``n``."""
        if n == 0:
            return 0.0
        if abs(n) >= len(self._value):
            self._grow(abs(n))
        return self._value[n] if n > 0 else -self._value[-n]

    def in_output_set(self, value: float) -> bool:
        if value == 0.0:
            return True
        if not math.isfinite(value):
            return False
        return _is_level(self._levels, abs(value), with_upper=True, delta=self.delta)

    def code_of(self, value: float) -> int:
        """The level code whose output is exactly ``value`` (a published q): the memory to restore.

        Raises:
            QuantizerError: ``value`` is no output of this quantizer.
        """
        if value == 0.0:
            return 0
        a = abs(value)
        if not math.isfinite(a) or a < self._value[1]:
            raise QuantizerError(f"{value!r} is not an output of this hysteresis quantizer")
        m = 1
        while True:
            if m >= len(self._value):
                self._grow(2 * m)
            if self._value[m] == a:
                return m if value > 0 else -m
            if self._value[m] > a:
                raise QuantizerError(f"{value!r} is not an output of this hysteresis quantizer")
            m += 1

    def memory(self) -> int:
        return self._n

    def memory_after(self, value: float) -> int:
        return self.code_of(value)

    def restore(self, memory: int) -> None:
        if isinstance(memory, bool) or not isinstance(memory, int):
            raise QuantizerError(f"hysteresis memory must be an int level code, got {memory!r}")
        self._n = memory

    def reset(self) -> None:
        self._n = 0


class ZoomingQuantizer:
    """Dynamic "zooming" uniform quantizer in the sense of Brockett and Liberzon (IEEE TAC 45(7), 2000).

    A uniform quantizer with a fixed number of levels, ``2 levels + 1``
    (``n = -levels .. levels``), whose step is scaled by a zoom variable:
    ``s_j = step_min zoom^j``, ``j = 0 .. zoom_steps``. At each sample
    ``q(x) = s_j n`` with ``n = round(x / s_j)`` clipped to ``[-levels,
    levels]``, then the zoom moves one level from ``n`` alone (what the
    receiver gets, so a decoder can track it):

    * ``|n| = levels`` (saturated, at the edge of the range): zoom out,
      ``j + 1`` (at most ``zoom_steps``);
    * ``2 zoom |n| <= levels`` (within half the range of the finer step):
      zoom in, ``j - 1`` (at least 0);
    * otherwise the step stays (the gap between the two is a hysteresis: no
      chattering between two steps).

    Where it does not saturate, ``|q(x) - x| <= s_j / 2``; a bounded input
    (``|x| <= levels s_J``) is captured and then tracked with a step that
    follows ``|x|``: between ``|x| / levels`` and ``2 zoom |x| / levels`` (a
    relative precision like a logarithmic quantizer's, from a fixed
    ``log2(2 levels + 1)`` bits per value), down to ``step_min / 2`` near 0.
    A fresh quantizer starts zoomed out (``j = zoom_steps``), so a first
    sample in range is not saturated. Its memory is the count of zoom-ins
    from there, ``zoom_steps - j``; it does not follow from one output
    (``q = 0`` or ``s_j n = s_(j+1) n / zoom`` fit several), so a quantizer node
    of this kind is not respawned from its last values.
    """

    kind = "zooming"

    def __init__(self, step_min: float, levels: int, zoom: float, zoom_steps: int) -> None:
        if not (math.isfinite(step_min) and step_min > 0.0):
            raise QuantizerError(f"step_min: must be > 0, got {step_min}")
        if isinstance(levels, bool) or not isinstance(levels, int) or levels < 1:
            raise QuantizerError(f"levels: must be a whole number >= 1, got {levels!r}")
        if not (math.isfinite(zoom) and zoom > 1.0):
            raise QuantizerError(f"zoom: must be > 1, got {zoom}")
        if isinstance(zoom_steps, bool) or not isinstance(zoom_steps, int) or not 0 <= zoom_steps <= 64:
            raise QuantizerError(f"zoom_steps: must be a whole number in [0, 64], got {zoom_steps!r}")
        self.step_min, self.levels, self.zoom, self.zoom_steps = step_min, levels, zoom, zoom_steps
        steps = [step_min]
        for _ in range(zoom_steps):
            steps.append(steps[-1] * zoom)
        if not math.isfinite(steps[-1] * levels):
            raise QuantizerError(f"zoom_steps: the coarsest range levels * step_min * zoom^{zoom_steps} overflows")
        #: s_j for j = 0 .. zoom_steps (the products above, once: every sample uses these very floats)
        self.steps = tuple(steps)
        self._j = zoom_steps

    def __call__(self, x: float) -> float:
        s = self.steps[self._j]
        r = x / s
        if not math.isfinite(r):
            raise QuantizerError(f"input out of range: {x}")
        n = round(r)
        L = self.levels
        if n > L:
            n = L
        elif n < -L:
            n = -L
        a = n if n >= 0 else -n
        if a == L:
            if self._j < self.zoom_steps:
                self._j += 1
        elif 2.0 * self.zoom * a <= L and self._j > 0:
            self._j -= 1
        return s * n

    def in_output_set(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        for s in self.steps:
            n = round(value / s)
            if abs(n) <= self.levels and s * n == value:
                return True
        return False

    def memory(self) -> int:
        return self.zoom_steps - self._j

    def memory_after(self, value: float) -> int:
        raise QuantizerError("a zooming quantizer's memory (its zoom) does not follow from its output")

    def restore(self, memory: int) -> None:
        if isinstance(memory, bool) or not isinstance(memory, int) or not 0 <= memory <= self.zoom_steps:
            raise QuantizerError(f"zooming memory must be a zoom-in count in 0..{self.zoom_steps}, got {memory!r}")
        self._j = self.zoom_steps - memory

    def reset(self) -> None:
        self._j = self.zoom_steps


@dataclass(frozen=True)
class QuantizerKind:
    """One kind of component quantizer: its class, its declared fields and what it is (the docs say it)."""

    name: str
    #: builds the quantizer from its fields' values (keyword arguments named as the fields)
    build: Callable[..., ComponentQuantizer]
    #: what it does, for the docs table (Markdown)
    description: str
    fields: tuple[Field, ...] = ()
    #: field values of a sensible instance (the docs show it; the table-driven tests run every kind with it)
    example: Mapping[str, float] = field(default_factory=dict)
    #: whether its memory after a sample follows from the sample's output (memory_after): a killed
    #: quantizer node of this kind can be respawned from its last published values (run.py --respawn)
    resumable: bool = True


_DELTA = Field("delta", "logarithmic ratio parameter delta (rho = (1 - delta) / (1 + delta))", 0.0,
               low=0.0, high=1.0, low_open=True, high_open=True)

#: The kinds of component quantizer (fleet_core.kinds).
QUANTIZER_KINDS: Kinds[QuantizerKind] = Kinds("quantizer kind", [
    QuantizerKind("identity", IdentityQuantizer, "q(x) = x: quantization switched off"),
    QuantizerKind("uniform", UniformQuantizer, "q(x) = step round(x / step); |q(x) - x| <= step / 2 (Remark 2)",
                  (Field("step", "uniform step Delta", 0.0, low=0.0, low_open=True, unit="of the component"),),
                  {"step": 0.02}),
    QuantizerKind("logarithmic", LogarithmicQuantizer,
                  "memoryless, levels u_j = rho^(1-j) u_min: q(x) = sign(x) u_j for u_j/(1+delta) < |x| <= "
                  "u_j/(1-delta), 0 below u_min/(1+delta); |q(x) - x| <= delta |x| (Remark 2)",
                  (Field("u_min", "smallest logarithmic level u_min", 0.0, low=0.0, low_open=True,
                         unit="of the component"), _DELTA), {"u_min": 0.02, "delta": 0.05}),
    QuantizerKind("hysteresis", HysteresisQuantizer,
                  "the hysteresis quantizer of (44) with memory (its output level), levels u_j with u_1 = chi0, "
                  "output set {0, +-u_j, +-u_j (1+delta)}: a small oscillation inside a band never switches it",
                  (Field("chi0", "hysteresis dead-zone size chi0 = u_1", 0.0, low=0.0, low_open=True,
                         unit="of the component"), _DELTA), {"chi0": 0.02, "delta": 0.05}),
    QuantizerKind("zooming", ZoomingQuantizer,
                  "dynamic uniform quantizer of Brockett and Liberzon: 2 levels + 1 values n s_j, the step "
                  "s_j = step_min zoom^j zoomed out one level after a saturated sample (|n| = levels) and in one "
                  "level after a sample within half the finer range (2 zoom |n| <= levels), from n alone; "
                  "|q(x) - x| <= s_j / 2 unsaturated, the step following |x| (fixed bits per value, relative "
                  "precision); starts zoomed out",
                  (Field("step_min", "finest step s_0", 0.0, low=0.0, low_open=True, unit="of the component"),
                   Field("levels", "levels on each side of 0 (range levels * s_j)", 1.0, low=1.0, integer=True),
                   Field("zoom", "zoom factor s_(j+1) / s_j", 2.0, low=1.0, low_open=True),
                   Field("zoom_steps", "zoom levels above the finest (s_J = step_min zoom^J)", 0.0, low=0.0,
                         high=64.0, integer=True)),
                  {"step_min": 0.001, "levels": 64, "zoom": 2.0, "zoom_steps": 12}, resumable=False),
])

#: Every field of every kind, by name (one flat ROS parameter per field: fleet_core.params).
QUANTIZER_FIELDS: dict[str, Field] = fields_union(k.fields for k in QUANTIZER_KINDS.values())


class QuantizerSpec:
    """Kind and field values of one component quantizer: ``QuantizerSpec("hysteresis", chi0=0.02, delta=0.05)``.

    The fields are those its kind declares (:data:`QUANTIZER_KINDS`), read as
    attributes (``spec.chi0``); :meth:`build` makes the quantizer (which checks
    the values).
    """

    __slots__ = ("kind", "values")

    def __init__(self, kind: str, **values: float) -> None:
        self.kind = kind
        self.values: Mapping[str, float] = dict(values)

    def __getattr__(self, name: str) -> float:
        if name.startswith("__") or name in QuantizerSpec.__slots__:  # (unpickling: before values is set)
            raise AttributeError(name)
        try:
            return self.values[name]
        except KeyError:
            raise AttributeError(f"{self.kind} quantizer has no field {name!r}") from None

    def __eq__(self, other: object) -> bool:
        return isinstance(other, QuantizerSpec) and (self.kind, dict(self.values)) == (other.kind, dict(other.values))

    def __hash__(self) -> int:
        return hash((self.kind, tuple(sorted(self.values.items()))))

    def __repr__(self) -> str:
        return f"QuantizerSpec({self.kind!r}{''.join(f', {k}={v!r}' for k, v in self.values.items())})"

    def __getstate__(self) -> tuple[str, dict[str, float]]:
        return self.kind, dict(self.values)

    def __setstate__(self, state: tuple[str, dict[str, float]]) -> None:
        self.kind, self.values = state

    @property
    def kind_record(self) -> QuantizerKind:
        """Its kind's entry in :data:`QUANTIZER_KINDS`.

        Raises:
            QuantizerError: an unknown kind.
        """
        try:
            return QUANTIZER_KINDS.lookup(self.kind)
        except UnknownKind as exc:
            raise QuantizerError(f"kind: {exc}") from None

    def build(self) -> ComponentQuantizer:
        kind = self.kind_record
        names = {f.name for f in kind.fields}
        if set(self.values) != names:
            raise QuantizerError(f"{kind.name}: expected the fields {sorted(names)}, got {sorted(self.values)}")
        args: dict[str, Any] = {f.name: f.cast(self.values[f.name]) for f in kind.fields}
        return kind.build(**args)


#: Section V: hysteresis with chi0 = 0.02, delta = 0.05 on all six components (the quantizer node's defaults).
PAPER_QUANTIZER = QuantizerSpec("hysteresis", chi0=0.02, delta=0.05)

#: Names of the six quantized components of one follower, in order.
COMPONENTS = ("eta.x", "eta.y", "eta.psi", "vbar.x", "vbar.y", "vbar.r")


class StateQuantizer:
    """The six component quantizers of one follower: q(eta) and q(vbar)."""

    def __init__(self, specs: Sequence[QuantizerSpec]) -> None:
        if len(specs) != 6:
            raise QuantizerError(f"expected 6 component specs, got {len(specs)}")
        self.specs = tuple(specs)
        self.parts = [spec.build() for spec in specs]
        # the parts' bound __call__ methods: calling those skips the call slot
        # of the instance on every sample (hot path)
        self._calls = tuple(part.__call__ for part in self.parts)

    def __call__(
        self, eta: tuple[float, float, float], vbar: tuple[float, float, float],
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        q0, q1, q2, q3, q4, q5 = self._calls
        return (q0(eta[0]), q1(eta[1]), q2(eta[2])), (q3(vbar[0]), q4(vbar[1]), q5(vbar[2]))

    def memory(self) -> list[int]:
        return [part.memory() for part in self.parts]

    def memory_for(self, q_eta: Sequence[float], q_vbar: Sequence[float]) -> list[int]:
        """The memory that last output (q_eta, q_vbar): restoring it resumes this quantizer exactly.

        A hysteresis quantizer's memory is its output level (level codes); the
        memoryless kinds have none (0).

        Raises:
            QuantizerError: a value is no output of its component quantizer, or its kind's memory does not
                follow from its output (``QuantizerKind.resumable``).
        """
        values = [*q_eta, *q_vbar]
        if len(values) != 6:
            raise QuantizerError(f"expected 3 + 3 quantized values, got {len(q_eta)} + {len(q_vbar)}")
        return [part.memory_after(v) for part, v in zip(self.parts, values)]

    def restore(self, memory: Sequence[int]) -> None:
        if len(memory) != 6:
            raise QuantizerError(f"memory: expected 6 level codes, got {len(memory)}")
        for part, code in zip(self.parts, memory):
            part.restore(int(code))

    def reset(self) -> None:
        for part in self.parts:
            part.reset()
