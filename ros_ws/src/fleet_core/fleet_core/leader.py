"""Leader trajectories p0(t) with exact derivatives p0_dot(t) (Section III/V).

p0 lives in the same space as eta: (x [m], y [m], psi [rad]); p0_dot in the
space of vbar: (x_dot [m/s], y_dot [m/s], psi_dot [rad/s]). Every trajectory
returns exact values at any t (INTERPRETATION section 6: leader values are
exact at t_k).

:data:`TRAJECTORY_KINDS` is the table of the kinds (fleet_core.kinds): each
:class:`TrajectoryKind` names its class and carries how a scenario writes
it, its description and the leader node's parameters of it (declared, written
and read back), so the scenario parser, fleet_core.params, the leader node and
the docs table (tools/gen_docs.py) all read it.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from ._validate import Vec3
from .errors import ParameterError, TrajectoryError
from .flat import ParamDecl, Params, ParamValue, floats, number, vec
from .kinds import Kinds
from .scenario_fields import FieldChecker, join_path
from .signals import (SinusoidSignal, SinusoidTerm, parse_components, signal_decls, signal_kind_from_parameters,
                      signal_kind_parameters)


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


# --- the table of trajectory kinds -----------------------------------------------------------------------------


@dataclass(frozen=True)
class TrajectoryKind:
    """One kind of leader trajectory: its class, its scenario fields, its description and its node parameters."""

    name: str
    cls: type
    #: fields of the ``leader:`` section (beside ``kind``), for the docs
    fields: str
    description: str
    #: the section (a mapping with this kind) -> the trajectory (None after reporting to the checker)
    parse: Callable[[FieldChecker, Mapping[str, Any], str], Any]
    #: the leader node's parameters of it (``trajectory.*``; the kind is ``trajectory.kind``)
    params: tuple[ParamDecl, ...]
    parameters: Callable[[Any], Params]
    from_parameters: Callable[[Mapping[str, ParamValue]], Any]
    #: other values of ``trajectory.kind`` that stand for it (a sinusoid without terms is written ``none``)
    aliases: tuple[str, ...] = ()


def _section(ck: FieldChecker, value: Mapping[str, Any], path: str, required: tuple[str, ...],
             optional: tuple[str, ...] = ()) -> dict[str, Any] | None:
    doc = ck.mapping(value, path, ("kind", *required), optional)
    return None if doc is None or any(k not in doc for k in required) else doc


T = TypeVar("T")


def _build(ck: FieldChecker, path: str, make: Callable[[], T]) -> T | None:
    """The trajectory ``make`` builds, or None with its TrajectoryError reported at the section."""
    try:
        return make()
    except TrajectoryError as exc:
        ck.fail(path, str(exc))
        return None


def _parse_sinusoid(ck: FieldChecker, value: Mapping[str, Any], path: str) -> SinusoidTrajectory | None:
    doc = _section(ck, value, path, ("components",))
    sig = parse_components(ck, doc["components"], join_path(path, "components")) if doc else None
    return SinusoidTrajectory(sig) if sig else None


def _parse_line(ck: FieldChecker, value: Mapping[str, Any], path: str) -> LineTrajectory | None:
    doc = _section(ck, value, path, ("start", "velocity"))
    if doc is None:
        return None
    start = ck.vector(doc["start"], join_path(path, "start"), 3)
    vel = ck.vector(doc["velocity"], join_path(path, "velocity"), 3)
    return LineTrajectory((start[0], start[1], start[2]), (vel[0], vel[1], vel[2])) if start and vel else None


def _parse_circle(ck: FieldChecker, value: Mapping[str, Any], path: str) -> CircleTrajectory | None:
    doc = _section(ck, value, path, ("center", "radius", "rate"), ("phase",))
    if doc is None:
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
    return _build(ck, path, lambda: CircleTrajectory((center[0], center[1]), radius, rate, phase))


def _parse_waypoints(ck: FieldChecker, value: Mapping[str, Any], path: str) -> WaypointTrajectory | None:
    doc = _section(ck, value, path, ("times", "points"))
    if doc is None:
        return None
    times = ck.vector(doc["times"], join_path(path, "times"))
    points = ck.matrix(doc["points"], join_path(path, "points"), len(times) if times else None, 3)
    if times is None or points is None:
        return None
    pts = tuple((float(p[0]), float(p[1]), float(p[2])) for p in points)
    return _build(ck, path, lambda: WaypointTrajectory(tuple(times), pts))


def _waypoints_from(p: Mapping[str, ParamValue]) -> WaypointTrajectory:
    times = floats(p, "trajectory.times")
    flat = floats(p, "trajectory.points")
    if len(flat) != 3 * len(times):
        raise ParameterError("trajectory.points: expected 3 numbers per time")
    return WaypointTrajectory(times, tuple((flat[3 * j], flat[3 * j + 1], flat[3 * j + 2]) for j in range(len(times))))


def _vec2(p: Mapping[str, ParamValue], key: str) -> tuple[float, float]:
    v = vec(p, key, 2)
    return (v[0], v[1])


def _vec3(p: Mapping[str, ParamValue], key: str) -> Vec3:
    v = vec(p, key)
    return (v[0], v[1], v[2])


#: The kinds of leader trajectory (fleet_core.kinds).
TRAJECTORY_KINDS: Kinds[TrajectoryKind] = Kinds("trajectory kind", [
    TrajectoryKind(
        "sinusoid", SinusoidTrajectory, "`components`: 3 lists of terms",
        "p0 component = sum of `{amplitude, frequency [rad/s], phase [rad], function: sin|cos}`",
        _parse_sinusoid, signal_decls("trajectory", "m or rad"),
        lambda tr: signal_kind_parameters("trajectory", tr.signal),
        lambda p: SinusoidTrajectory(signal_kind_from_parameters("trajectory", p)), aliases=("none",)),
    TrajectoryKind(
        "line", LineTrajectory, "`start`, `velocity`: 3 numbers each", "p0 = start + velocity t", _parse_line,
        (ParamDecl("trajectory.start", [0.0, 0.0, 0.0], "line: p0(0) = (x [m], y [m], psi [rad])"),
         ParamDecl("trajectory.velocity", [0.0, 0.0, 0.0], "line: p0_dot (x_dot [m/s], y_dot [m/s], psi_dot [rad/s])")),
        lambda tr: {"trajectory.kind": "line", "trajectory.start": list(tr.start),
                    "trajectory.velocity": list(tr.velocity)},
        lambda p: LineTrajectory(_vec3(p, "trajectory.start"), _vec3(p, "trajectory.velocity"))),
    TrajectoryKind(
        "circle", CircleTrajectory, "`center` (2 numbers), `radius` > 0, `rate` != 0, `phase` (default 0)",
        "x, y on the circle, psi = tangent heading (unwrapped)", _parse_circle,
        (ParamDecl("trajectory.center", [0.0, 0.0], "circle: center (x, y) [m]"),
         ParamDecl("trajectory.radius", 1.0, "circle: radius [m]", 1e-12, 1e12),
         ParamDecl("trajectory.rate", 0.1, "circle: angular rate [rad/s] (non-zero)", -1e6, 1e6),
         ParamDecl("trajectory.phase0", 0.0, "circle: phase at t = 0 [rad]")),
        lambda tr: {"trajectory.kind": "circle", "trajectory.center": list(tr.center), "trajectory.radius": tr.radius,
                    "trajectory.rate": tr.rate, "trajectory.phase0": tr.phase},
        lambda p: CircleTrajectory(_vec2(p, "trajectory.center"), number(p, "trajectory.radius"),
                                   number(p, "trajectory.rate"), number(p, "trajectory.phase0"))),
    TrajectoryKind(
        "waypoints", WaypointTrajectory, "`times` (increasing), `points` (one (x, y, psi) per time)",
        "piecewise linear; p0_dot is the slope of the segment starting at t (the right derivative) at corners, 0 "
        "before the first and after the last time", _parse_waypoints,
        (ParamDecl("trajectory.times", [0.0, 1.0], "waypoints: strictly increasing times [s]"),
         ParamDecl("trajectory.points", [0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "waypoints: (x, y, psi) per time, flattened")),
        lambda tr: {"trajectory.kind": "waypoints", "trajectory.times": list(tr.times),
                    "trajectory.points": [float(x) for pt in tr.points for x in pt]},
        _waypoints_from),
])

#: The leader node's trajectory parameters: ``trajectory.kind`` and every kind's own.
TRAJECTORY_PARAMS: tuple[ParamDecl, ...] = (
    ParamDecl("trajectory.kind", "sinusoid", f"{', '.join(TRAJECTORY_KINDS)}"),
    *(d for k in TRAJECTORY_KINDS.values() for d in k.params),
)


def trajectory_kind_of(trajectory: Trajectory) -> TrajectoryKind:
    """The table's entry of a trajectory object (by its class)."""
    for k in TRAJECTORY_KINDS.values():
        if type(trajectory) is k.cls:
            return k
    raise TrajectoryError(f"no trajectory kind for {type(trajectory).__name__}")


def trajectory_from_parameters(p: Mapping[str, ParamValue]) -> Trajectory:
    """The trajectory of the leader node's ``trajectory.*`` parameters, by ``trajectory.kind``."""
    name = p.get("trajectory.kind")
    by_name = {alias: k for k in TRAJECTORY_KINDS.values() for alias in (k.name, *k.aliases)}
    if not isinstance(name, str) or name not in by_name:
        raise ParameterError(f"trajectory.kind: {TRAJECTORY_KINDS.unknown(name)}")
    out: Trajectory = by_name[name].from_parameters(p)
    return out
