"""Thrusters between the controller and the hull: saturation and a first-order lag (a model error).

The paper's plant (1) takes tau as commanded. A real vessel's thrusters
limit it and follow it with a delay; a follower's ``thrusters:`` field
(scenario) puts both between the controller's tau_cmd and the hull::

    |tau_j| <= s_j                                    (saturation, per component)
    T_lag d(tau_applied)/dt = sat(tau_cmd) - tau_applied   (first-order lag, tau_applied(0) = 0)

Saturating before the lag keeps ``|tau_applied_j| <= s_j`` too (the lag's
output is a running average of its inputs). Within a control period
sat(tau_cmd) is held (ZOH), so the lag has the exact solution
``tau_applied(t0 + s) = u + (tau_applied(t0) - u) exp(-s / T_lag)``;
the plant is integrated over each RK4 substep (``integrator.substeps``)
with tau_applied held at its exact mean over that substep, and the lag state
advances exactly. With ``T_lag = 0`` the saturated command is applied at once.
A follower without ``thrusters:`` never comes here: its plant integrates
tau_cmd exactly as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ._validate import Vec3
from .integrators import IntegratorSpec, Plant, integrate_period
from .kinds import Field
from .vessel import State6

NO_LIMIT = math.inf

#: The fields of a follower's ``thrusters:`` (fleet_core.scenario_sections.parse_thrusters) and of the plant
#: node's ``thrusters.*`` parameters (fleet_core.params.PLANT_PARAMS), declared once. A parameter writes no
#: limit as 0 (a ROS parameter has no infinity); the lag's descriptor stops at an hour.
SATURATION = Field("saturation", "|tau_j| <= limit per component (surge [N], sway [N], yaw [N m])",
                   low=0.0, low_open=True, size=3)
LAG = Field("lag", "thruster time constant T_lag [s] of T_lag d(tau_applied)/dt = tau_cmd - tau_applied", 0.0,
            low=0.0, unit="s", ros_range=(0.0, 3600.0))


def saturate(tau: Vec3, limits: Vec3) -> Vec3:
    """Each component of ``tau`` clipped to [-limit, limit] (an infinite limit: unchanged)."""
    return (max(-limits[0], min(limits[0], tau[0])), max(-limits[1], min(limits[1], tau[1])),
            max(-limits[2], min(limits[2], tau[2])))


def lag_response(start: Vec3, target: Vec3, h: float, lag: float) -> tuple[Vec3, Vec3]:
    """(mean over [0, h], value at h) of ``lag x' = target - x`` from ``x(0) = start``, per component.

    x(s) = target + (start - target) exp(-s / lag); its mean over [0, h] is
    target + (start - target) (lag / h) (1 - exp(-h / lag)). ``lag == 0``: x = target at once.
    """
    if lag == 0.0:
        return target, target
    a = math.exp(-h / lag)
    m = lag / h * (1.0 - a)
    mean = (target[0] + (start[0] - target[0]) * m, target[1] + (start[1] - target[1]) * m,
            target[2] + (start[2] - target[2]) * m)
    end = (target[0] + (start[0] - target[0]) * a, target[1] + (start[1] - target[1]) * a,
           target[2] + (start[2] - target[2]) * a)
    return mean, end


@dataclass(frozen=True)
class Thrusters:
    """Saturation limits s_j [N, N, N m] (``NO_LIMIT``: none) and the lag time constant T_lag [s] (0: none)."""

    saturation: Vec3 = (NO_LIMIT, NO_LIMIT, NO_LIMIT)
    lag: float = 0.0

    def integrate(self, plant: Plant, state: State6, applied: Vec3, tau_cmd: Vec3, t0: float, period: float,
                  spec: IntegratorSpec) -> tuple[State6, Vec3]:
        """(state, tau_applied) at ``t0 + period`` from (state, tau_applied) at ``t0`` under tau_cmd held."""
        u = saturate(tau_cmd, self.saturation)
        if self.lag == 0.0:
            return integrate_period(plant, state, u, t0, period, spec), u
        pieces = spec.substeps if spec.kind.fixed_steps else 1
        h = period / pieces
        one = replace(spec, substeps=1)
        for j in range(pieces):
            mean, applied = lag_response(applied, u, h, self.lag)
            state = integrate_period(plant, state, mean, t0 + j * h, h, one)
        return state, applied
