"""Leader trajectories p0(t) with exact p0_dot(t), and the sinusoid signals behind them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fleet_core.errors import TrajectoryError
from fleet_core.leader import (
    CircleTrajectory,
    LineTrajectory,
    SinusoidTrajectory,
    WaypointTrajectory,
    paper_trajectory,
)
from fleet_core.signals import SinusoidSignal, SinusoidTerm, paper_disturbance

H = 1e-5


def central_difference(traj, t, h=H):
    return (np.array(traj.p0(t + h)) - np.array(traj.p0(t - h))) / (2 * h)


WAYPOINTS = WaypointTrajectory((1.0, 3.0, 4.0, 8.0),
                               ((0.0, 0.0, 0.0), (2.0, 1.0, 0.5), (2.0, 3.0, -0.5), (-2.0, 3.0, 0.0)))

TRAJECTORIES = {
    "paper": paper_trajectory(),
    "line": LineTrajectory((1.0, -2.0, 0.3), (0.5, 0.25, -0.1)),
    "circle": CircleTrajectory((1.0, 2.0), 3.0, 0.2, 0.4),
    "circle_cw": CircleTrajectory((0.0, 0.0), 1.5, -0.5),
    "waypoints": WAYPOINTS,
    "sum": SinusoidTrajectory(SinusoidSignal((
        (SinusoidTerm(1.0, 0.3, 0.1, "sin"), SinusoidTerm(-0.5, 1.1, 0.0, "cos")),
        (SinusoidTerm(2.0, 0.05, 1.0, "cos"),),
        (),
    ))),
}


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_p0_dot_is_central_difference_of_p0(name):
    traj = TRAJECTORIES[name]
    # away from the waypoint corners 1, 3, 4, 8
    for t in (0.37, 1.6, 2.5, 3.3, 5.0, 7.9, 12.5, 150.0):
        assert_allclose(traj.p0_dot(t), central_difference(traj, t), rtol=1e-7, atol=1e-9)


def test_paper_trajectory_by_hand():
    traj = paper_trajectory()
    for t in (0.0, 10.0, 100 * math.pi / 3):
        a = 0.02 * t
        assert_allclose(traj.p0(t), [math.sin(a + math.pi / 4), math.cos(a + math.pi / 6),
                                     0.5 * math.sin(a + math.pi / 8)], rtol=1e-15, atol=1e-16)
        assert_allclose(traj.p0_dot(t), [0.02 * math.cos(a + math.pi / 4), -0.02 * math.sin(a + math.pi / 6),
                                         0.01 * math.cos(a + math.pi / 8)], rtol=1e-14, atol=1e-17)
    # one leader period is 100 pi s
    assert_allclose(traj.p0(100 * math.pi), traj.p0(0.0), atol=1e-14)


def test_paper_trajectory_matches_scenario(paper_scenario):
    for t in (0.0, 3.21, 250.0):
        assert paper_scenario.leader.p0(t) == paper_trajectory().p0(t)
        assert paper_scenario.leader.p0_dot(t) == paper_trajectory().p0_dot(t)
        assert paper_scenario.followers[0].disturbance.value(t) == paper_disturbance().value(t)


def test_disturbance_derivative_and_memo():
    xi = paper_disturbance()
    for t in (0.5, 40.0, 300.0):
        fd = (np.array(xi.value(t + H)) - np.array(xi.value(t - H))) / (2 * H)
        assert_allclose(xi.derivative(t), fd, rtol=1e-6, atol=1e-12)
        # the memo gives the same value on repeated and interleaved calls
        first = xi.value(t)
        xi.value(t + 1.0)
        assert xi.value(t) == first == xi.value(t)
    assert_allclose(xi.value(0.0), [0.2 * math.sin(0.125 * math.pi), 0.1, 0.01], rtol=1e-15)
    assert SinusoidSignal.zero().value(3.0) == (0.0, 0.0, 0.0)
    assert SinusoidSignal.zero().derivative(3.0) == (0.0, 0.0, 0.0)


def test_circle_geometry():
    for traj in (TRAJECTORIES["circle"], TRAJECTORIES["circle_cw"]):
        cx, cy = traj.center
        for t in np.linspace(0.0, 40.0, 17):
            x, y, psi = traj.p0(t)
            vx, vy, r = traj.p0_dot(t)
            assert_allclose(math.hypot(x - cx, y - cy), traj.radius, rtol=1e-14)
            assert_allclose(math.hypot(vx, vy), traj.radius * abs(traj.rate), rtol=1e-14)
            assert r == traj.rate
            # heading is the direction of motion
            assert_allclose([math.cos(psi), math.sin(psi)],
                            np.array([vx, vy]) / math.hypot(vx, vy), atol=1e-14)
            # velocity is tangent: perpendicular to the radius
            assert abs((x - cx) * vx + (y - cy) * vy) < 1e-12
    c = CircleTrajectory((1.0, 2.0), 3.0, 0.2, 0.4)
    assert_allclose(c.p0(0.0), [1.0 + 3.0 * math.cos(0.4), 2.0 + 3.0 * math.sin(0.4), 0.4 + math.pi / 2])
    assert_allclose(TRAJECTORIES["circle_cw"].p0(0.0), [1.5, 0.0, -math.pi / 2])
    with pytest.raises(TrajectoryError, match="radius: must be > 0"):
        CircleTrajectory((0.0, 0.0), 0.0, 1.0)
    with pytest.raises(TrajectoryError, match="rate: must be non-zero"):
        CircleTrajectory((0.0, 0.0), 1.0, 0.0)


def test_line():
    line = TRAJECTORIES["line"]
    assert_allclose(line.p0(2.0), [2.0, -1.5, 0.1], rtol=1e-15)
    assert line.p0_dot(-5.0) == (0.5, 0.25, -0.1)


def test_waypoints_interpolation_and_corners():
    w = WAYPOINTS
    assert_allclose(w.p0(2.0), [1.0, 0.5, 0.25])
    assert_allclose(w.p0(3.5), [2.0, 2.0, 0.0])
    # corners: p0 is continuous, p0_dot is the slope of the outgoing segment
    for j, t in enumerate(w.times):
        assert_allclose(w.p0(t), w.points[j], atol=1e-15)
    assert_allclose(w.p0_dot(1.0), [1.0, 0.5, 0.25])          # segment [1, 3]
    assert_allclose(w.p0_dot(3.0), [0.0, 2.0, -1.0])          # segment [3, 4], not [1, 3]
    assert_allclose(w.p0_dot(4.0), [-1.0, 0.0, 0.125])        # segment [4, 8]
    for t in w.times[:-1]:
        right = (np.array(w.p0(t + H)) - np.array(w.p0(t))) / H
        assert_allclose(w.p0_dot(t), right, rtol=1e-8, atol=1e-9)
    # just before a corner: the incoming segment
    assert_allclose(w.p0_dot(math.nextafter(3.0, 0.0)), [1.0, 0.5, 0.25])


def test_waypoints_hold_before_and_after():
    w = WAYPOINTS
    for t in (-10.0, 0.0, math.nextafter(1.0, 0.0)):
        assert w.p0(t) == w.points[0]
        assert w.p0_dot(t) == (0.0, 0.0, 0.0)
    for t in (8.0, 8.5, 1e6):
        assert w.p0(t) == w.points[-1]
        assert w.p0_dot(t) == (0.0, 0.0, 0.0)
    with pytest.raises(TrajectoryError, match="need at least two times"):
        WaypointTrajectory((0.0,), ((0.0, 0.0, 0.0),))
    with pytest.raises(TrajectoryError, match="need at least two times and as many points"):
        WaypointTrajectory((0.0, 1.0), ((0.0, 0.0, 0.0),))
    with pytest.raises(TrajectoryError, match="times: must be strictly increasing"):
        WaypointTrajectory((0.0, 1.0, 1.0), ((0.0, 0.0, 0.0),) * 3)
