"""Integration of eq. (1) over one control period under zero-order hold.

Within a period tau is constant and xi(t) is evaluated continuously
(INTERPRETATION section 6). The default is classical RK4 with a fixed number
of substeps: deterministic, allocation-free and the same operations on every
machine, which the bit-identity between in-process and distributed runs
needs. ``dop853`` (scipy, adaptive, rtol 1e-10) is the reference.

:data:`INTEGRATORS` is the table of the methods (fleet_core.kinds); the
fields of an :class:`IntegratorSpec` are declared once (:data:`SUBSTEPS`,
:data:`RTOL`): the scenario's ``integrator:`` section, the plant node's
parameters (:data:`INTEGRATOR_PARAMS`) and the docs read them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ._validate import Vec3
from .flat import ParamDecl
from .kinds import Field, Kinds
from .signals import SinusoidSignal
from .vessel import State6, VesselModel, rhs_kernel

#: RK4 substeps per control period.
SUBSTEPS = Field("substeps", "RK4 substeps per control period", 1.0, low=1.0, high=100_000.0, integer=True)
#: DOP853's relative tolerance (atol = rtol * 1e-2).
RTOL = Field("rtol", "DOP853 relative tolerance (atol = rtol * 1e-2)", 1e-10, low=1e-14, high=1e-2)


@dataclass(frozen=True)
class IntegratorSpec:
    """How the plant is integrated over one period.

    Attributes:
        method: ``"rk4"`` (fixed step) or ``"dop853"`` (scipy reference).
        substeps: RK4 substeps per control period (>= 1).
        rtol: relative tolerance of dop853; atol is ``rtol * 1e-2``.
    """

    method: str = "rk4"
    substeps: int = int(SUBSTEPS.default or 1)
    rtol: float = float(RTOL.default or 1e-10)

    @property
    def kind(self) -> IntegratorKind:
        """Its method's entry of :data:`INTEGRATORS`."""
        return INTEGRATORS[self.method]


@dataclass(frozen=True)
class Plant:
    """Everything the plant of one follower needs: model, true theta, xi(t)."""

    model: VesselModel
    theta: float
    disturbance: SinusoidSignal

    def __post_init__(self) -> None:
        object.__setattr__(self, "_minv", self.model.Minv)
        object.__setattr__(self, "_rhs", rhs_kernel(self.model, self._minv, self.theta))  # type: ignore[attr-defined]

    def rhs(self, t: float, state: State6, tau: Vec3) -> State6:
        xi = self.disturbance.value(t)
        return self._rhs(  # type: ignore[attr-defined, no-any-return]
            state[2], state[3], state[4], state[5], tau[0], tau[1], tau[2], xi[0], xi[1], xi[2])


def _rk4(plant: Plant, state: State6, tau: Vec3, t0: float, period: float, substeps: int) -> State6:
    """Classical RK4, ``substeps`` equal steps over the period (unrolled: hot path).

    The right-hand side does not read the position (x, y), so the stages pass
    only (psi, v) on; xi(t + h/2) is evaluated once for the two middle stages.
    """
    h = period / substeps
    h2 = 0.5 * h
    h6 = h / 6.0
    f = plant._rhs  # type: ignore[attr-defined]
    xi = plant.disturbance.value
    u0, u1, u2 = tau
    x0, x1, x2, x3, x4, x5 = state
    for n in range(substeps):
        t = t0 + n * h
        m0, m1, m2 = xi(t + h2)
        s0, s1, s2 = xi(t)
        a0, a1, a2, a3, a4, a5 = f(x2, x3, x4, x5, u0, u1, u2, s0, s1, s2)
        b0, b1, b2, b3, b4, b5 = f(x2 + h2 * a2, x3 + h2 * a3, x4 + h2 * a4, x5 + h2 * a5, u0, u1, u2, m0, m1, m2)
        c0, c1, c2, c3, c4, c5 = f(x2 + h2 * b2, x3 + h2 * b3, x4 + h2 * b4, x5 + h2 * b5, u0, u1, u2, m0, m1, m2)
        s0, s1, s2 = xi(t + h)
        d0, d1, d2, d3, d4, d5 = f(x2 + h * c2, x3 + h * c3, x4 + h * c4, x5 + h * c5, u0, u1, u2, s0, s1, s2)
        x0 = x0 + h6 * (a0 + 2.0 * b0 + 2.0 * c0 + d0)
        x1 = x1 + h6 * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
        x2 = x2 + h6 * (a2 + 2.0 * b2 + 2.0 * c2 + d2)
        x3 = x3 + h6 * (a3 + 2.0 * b3 + 2.0 * c3 + d3)
        x4 = x4 + h6 * (a4 + 2.0 * b4 + 2.0 * c4 + d4)
        x5 = x5 + h6 * (a5 + 2.0 * b5 + 2.0 * c5 + d5)
    return (x0, x1, x2, x3, x4, x5)


def _dop853(plant: Plant, state: State6, tau: Vec3, t0: float, period: float, rtol: float) -> State6:
    from scipy.integrate import solve_ivp  # imported lazily: only the reference path needs scipy

    sol = solve_ivp(
        lambda t, y: plant.rhs(t, tuple(y), tau), (t0, t0 + period), np.array(state),
        method="DOP853", rtol=rtol, atol=rtol * 1e-2,
    )
    if not sol.success:  # pragma: no cover - DOP853 on this smooth ODE does not fail
        raise RuntimeError(f"DOP853 failed over [{t0}, {t0 + period}]: {sol.message}")
    y = sol.y[:, -1]
    return (float(y[0]), float(y[1]), float(y[2]), float(y[3]), float(y[4]), float(y[5]))


@dataclass(frozen=True)
class IntegratorKind:
    """One integration method: its name, what it is, and the period step it runs."""

    name: str
    description: str
    step: Callable[[Plant, State6, Vec3, float, float, IntegratorSpec], State6]
    #: it takes ``substeps`` fixed steps per period (a period may be cut into them: fleet_core.thrusters)
    fixed_steps: bool = False
    #: it runs on NumPy lanes (plain arithmetic on its arguments: fleet_core.lanes)
    lanes: bool = False


#: The integration methods (fleet_core.kinds); the first is the default.
INTEGRATORS: Kinds[IntegratorKind] = Kinds("integrator method", [
    IntegratorKind("rk4", "classical RK4, `substeps` fixed steps per period: deterministic, the same operations on "
                          "every machine (the bit-identity of the run modes needs it)",
                   lambda plant, state, tau, t0, period, spec: _rk4(plant, state, tau, t0, period, spec.substeps),
                   fixed_steps=True, lanes=True),
    IntegratorKind("dop853", "scipy's adaptive DOP853 at `rtol`: the reference",
                   lambda plant, state, tau, t0, period, spec: _dop853(plant, state, tau, t0, period, spec.rtol)),
])

#: The plant node's integrator parameters.
INTEGRATOR_PARAMS: tuple[ParamDecl, ...] = (
    ParamDecl("integrator.method", IntegratorSpec.method, f"{' or '.join(INTEGRATORS)} (the first is the default; "
              "docs/scenarios_and_studies.md)"),
    ParamDecl.of_field("integrator.substeps", SUBSTEPS, IntegratorSpec.substeps),
    ParamDecl.of_field("integrator.rtol", RTOL, IntegratorSpec.rtol),
)


def integrate_period(
    plant: Plant, state: State6, tau: Vec3, t0: float, period: float, spec: IntegratorSpec,
) -> State6:
    """State at ``t0 + period`` from ``state`` at ``t0`` with tau held (ZOH), by the spec's method."""
    return INTEGRATORS[spec.method].step(plant, state, tau, t0, period, spec)
