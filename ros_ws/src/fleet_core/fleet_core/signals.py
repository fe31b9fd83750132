"""Sums of sinusoids: the disturbance xi(t) of eq. (1) and the paper's p0(t).

A component is ``sum_j A_j f_j(w_j t + phi_j)`` with ``f_j`` in {sin, cos};
its derivative is exact: ``sum_j A_j w_j f_j'(w_j t + phi_j)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ._validate import Vec3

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

    def value(self, t: float) -> float:
        arg = self.frequency * t + self.phase
        if self.function == "sin":
            return self.amplitude * math.sin(arg)
        return self.amplitude * math.cos(arg)

    def derivative(self, t: float) -> float:
        arg = self.frequency * t + self.phase
        if self.function == "sin":
            return self.amplitude * self.frequency * math.cos(arg)
        return -self.amplitude * self.frequency * math.sin(arg)


@dataclass(frozen=True)
class SinusoidSignal:
    """A 3-vector signal whose components are sums of :class:`SinusoidTerm`."""

    components: tuple[tuple[SinusoidTerm, ...], tuple[SinusoidTerm, ...], tuple[SinusoidTerm, ...]]

    def __post_init__(self) -> None:
        # Flattened (amplitude, frequency, phase, is_sin) per component, and a
        # small memo {t: value}: RK4 evaluates xi at t, t + h/2 (twice) and
        # t + h, and every follower of a scenario shares one disturbance
        # object, so all followers after the first find their values there.
        flat = tuple(
            tuple((tm.amplitude, tm.frequency, tm.phase, tm.function == "sin") for tm in comp)
            for comp in self.components
        )
        object.__setattr__(self, "_flat", flat)
        object.__setattr__(self, "_memo", {})

    def value(self, t: float) -> Vec3:
        memo = self._memo  # type: ignore[attr-defined]
        value = memo.get(t)
        if value is not None:
            return value  # type: ignore[no-any-return]
        sin, cos = math.sin, math.cos
        out = [0.0, 0.0, 0.0]
        for c, comp in enumerate(self._flat):  # type: ignore[attr-defined]
            acc = 0.0
            for amp, freq, phase, is_sin in comp:
                acc += amp * (sin(freq * t + phase) if is_sin else cos(freq * t + phase))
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
