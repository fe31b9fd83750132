"""Leader trajectories p0(t) with exact derivatives p0_dot(t) (Section III/V).

p0 lives in the same space as eta: (x [m], y [m], psi [rad]); p0_dot in the
space of vbar: (x_dot [m/s], y_dot [m/s], psi_dot [rad/s]). Every trajectory
returns exact values at any t (INTERPRETATION section 6: leader values are
exact at t_k).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Protocol

from ._validate import Vec3
from .errors import TrajectoryError
from .signals import SinusoidSignal, SinusoidTerm


class Trajectory(Protocol):
    """A leader trajectory: p0(t) and its exact time derivative."""

    def p0(self, t: float) -> Vec3: ...

    def p0_dot(self, t: float) -> Vec3: ...


@dataclass(frozen=True)
class SinusoidTrajectory:
    """Each component a sum of sinusoids; the paper's p0 is one (Section V)."""

    signal: SinusoidSignal

    def p0(self, t: float) -> Vec3:
        return self.signal.value(t)

    def p0_dot(self, t: float) -> Vec3:
        return self.signal.derivative(t)


def paper_trajectory() -> SinusoidTrajectory:
    """p0(t) = (sin(0.02t + pi/4), cos(0.02t + pi/6), 0.5 sin(0.02t + pi/8))."""
    return SinusoidTrajectory(SinusoidSignal((
        (SinusoidTerm(1.0, 0.02, 0.25 * math.pi, "sin"),),
        (SinusoidTerm(1.0, 0.02, math.pi / 6, "cos"),),
        (SinusoidTerm(0.5, 0.02, 0.125 * math.pi, "sin"),),
    )))


@dataclass(frozen=True)
class LineTrajectory:
    """Constant velocity: p0(t) = start + velocity t."""

    start: Vec3
    velocity: Vec3

    def p0(self, t: float) -> Vec3:
        s, v = self.start, self.velocity
        return (s[0] + v[0] * t, s[1] + v[1] * t, s[2] + v[2] * t)

    def p0_dot(self, t: float) -> Vec3:
        return self.velocity


@dataclass(frozen=True)
class CircleTrajectory:
    """Circle of ``radius`` [m] about ``center`` at ``rate`` [rad/s].

    Position angle ``phi = rate t + phase``; heading psi is the tangent
    direction ``phi + sign(rate) pi/2`` (unwrapped, so psi_dot = rate).
    """

    center: tuple[float, float]
    radius: float
    rate: float
    phase: float = 0.0

    def __post_init__(self) -> None:
        if not self.radius > 0.0:
            raise TrajectoryError(f"radius: must be > 0, got {self.radius}")
        if self.rate == 0.0:
            raise TrajectoryError("rate: must be non-zero")

    def p0(self, t: float) -> Vec3:
        phi = self.rate * t + self.phase
        return (
            self.center[0] + self.radius * math.cos(phi),
            self.center[1] + self.radius * math.sin(phi),
            phi + math.copysign(0.5 * math.pi, self.rate),
        )

    def p0_dot(self, t: float) -> Vec3:
        phi = self.rate * t + self.phase
        return (
            -self.radius * self.rate * math.sin(phi),
            self.radius * self.rate * math.cos(phi),
            self.rate,
        )


@dataclass(frozen=True)
class WaypointTrajectory:
    """Piecewise-linear interpolation through ``points`` at strictly rising ``times``.

    The derivative is the slope of the segment that *starts* at t (the
    right derivative): at a corner t = t_j it is the slope of the outgoing
    segment [t_j, t_(j+1)], which is what a zero-order-hold controller
    sampling at t_j should follow next. Before ``times[0]`` the leader rests
    at ``points[0]``, from ``times[-1]`` on it rests at ``points[-1]``; the
    derivative is zero there.
    """

    times: tuple[float, ...]
    points: tuple[Vec3, ...]

    def __post_init__(self) -> None:
        if len(self.times) < 2 or len(self.times) != len(self.points):
            raise TrajectoryError("waypoints: need at least two times and as many points")
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise TrajectoryError("times: must be strictly increasing")

    def _segment(self, t: float) -> int:
        """Index j of the segment [t_j, t_(j+1)) holding t, or -1 / len-1 outside."""
        return bisect.bisect_right(self.times, t) - 1

    def p0(self, t: float) -> Vec3:
        j = self._segment(t)
        if j < 0:
            return self.points[0]
        if j >= len(self.times) - 1:
            return self.points[-1]
        t0, t1 = self.times[j], self.times[j + 1]
        a, b = self.points[j], self.points[j + 1]
        w = (t - t0) / (t1 - t0)
        return (a[0] + w * (b[0] - a[0]), a[1] + w * (b[1] - a[1]), a[2] + w * (b[2] - a[2]))

    def p0_dot(self, t: float) -> Vec3:
        j = self._segment(t)
        if j < 0 or j >= len(self.times) - 1:
            return (0.0, 0.0, 0.0)
        dt = self.times[j + 1] - self.times[j]
        a, b = self.points[j], self.points[j + 1]
        return ((b[0] - a[0]) / dt, (b[1] - a[1]) / dt, (b[2] - a[2]) / dt)
