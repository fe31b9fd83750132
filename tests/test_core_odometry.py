"""fleet_core.odometry: an outside plant's Odometry as eta (psi unwrapped), v and vbar, against hand-computed values."""

from __future__ import annotations

import math

import pytest

from fleet_core.errors import PlantError
from fleet_core.odometry import state_of_odometry, unwrap_yaw, yaw_of_quaternion


def test_yaw_of_pure_yaw_quaternions() -> None:
    # (0, 0, sin(psi/2), cos(psi/2)) is the rotation by psi about z
    assert yaw_of_quaternion(0.0, 0.0, 0.0, 1.0) == 0.0
    s = math.sqrt(0.5)
    assert yaw_of_quaternion(0.0, 0.0, s, s) == pytest.approx(math.pi / 2, abs=1e-15)  # 90 deg
    assert yaw_of_quaternion(0.0, 0.0, -s, s) == pytest.approx(-math.pi / 2, abs=1e-15)
    assert yaw_of_quaternion(0.0, 0.0, 1.0, 0.0) == pytest.approx(math.pi, abs=1e-15)  # 180 deg: +pi
    # 30 deg: sin 15 deg = 0.25881904510252074, cos 15 deg = 0.9659258262890683
    assert yaw_of_quaternion(0.0, 0.0, 0.25881904510252074, 0.9659258262890683) == pytest.approx(math.pi / 6,
                                                                                                   abs=1e-15)


def test_yaw_ignores_scale_and_roll_pitch() -> None:
    s = math.sqrt(0.5)
    # the same rotation, not normalised (length 2): the same yaw
    assert yaw_of_quaternion(0.0, 0.0, 2 * s, 2 * s) == pytest.approx(math.pi / 2, abs=1e-15)
    # a roll of 90 deg about x alone, (sin 45, 0, 0, cos 45): yaw 0
    assert yaw_of_quaternion(s, 0.0, 0.0, s) == pytest.approx(0.0, abs=1e-15)
    # roll 90 deg then yaw 90 deg (q = q_z(90) q_x(90) = (0.5, 0.5, 0.5, 0.5)): yaw 90 deg
    assert yaw_of_quaternion(0.5, 0.5, 0.5, 0.5) == pytest.approx(math.pi / 2, abs=1e-15)


def test_bad_quaternions_are_named() -> None:
    with pytest.raises(PlantError, match="zero quaternion"):
        yaw_of_quaternion(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(PlantError, match="not finite"):
        yaw_of_quaternion(0.0, 0.0, math.nan, 1.0)


def test_unwrap_follows_the_heading_through_pi() -> None:
    assert unwrap_yaw(None, 3.0) == 3.0
    # from 3.1 to a wrapped -3.1: the heading went on by 2 pi - 6.2 = 0.0831853..., not back by 6.2
    assert unwrap_yaw(3.1, -3.1) == pytest.approx(2 * math.pi - 3.1, abs=1e-15)
    # many turns: previous 4 pi + 0.1, sample 0.2 -> 4 pi + 0.2
    assert unwrap_yaw(4 * math.pi + 0.1, 0.2) == pytest.approx(4 * math.pi + 0.2, abs=1e-14)
    # turning the other way: from -3 pi + 0.05, a sample pi - 0.05 is 0.1 further down: -3 pi - 0.05
    assert unwrap_yaw(-3 * math.pi + 0.05, math.pi - 0.05) == pytest.approx(-3 * math.pi - 0.05, abs=1e-14)
    # a sequence turning at 1 rad per sample stays continuous
    psi = None
    for j in range(20):
        wrapped = math.atan2(math.sin(j * 1.0), math.cos(j * 1.0))
        psi = unwrap_yaw(psi, wrapped)
        assert psi == pytest.approx(j * 1.0, abs=1e-12)


def test_state_of_odometry_hand_computed() -> None:
    s = math.sqrt(0.5)
    # heading 90 deg, surge 2 m/s, sway 1 m/s, r 0.3: vbar = J(pi/2) v = (-1, 2, 0.3)
    eta, v, vbar = state_of_odometry((5.0, -1.0, 0.0), (0.0, 0.0, s, s), (2.0, 1.0, 0.3), None)
    assert eta == pytest.approx((5.0, -1.0, math.pi / 2), abs=1e-15)
    assert v == (2.0, 1.0, 0.3)
    assert vbar == pytest.approx((-1.0, 2.0, 0.3), abs=1e-15)
    # the previous psi was 2 pi + 1.5: eta's psi is 2 pi + pi/2, and vbar the same (J is 2 pi periodic)
    eta2, _, vbar2 = state_of_odometry((5.0, -1.0), (0.0, 0.0, s, s), (2.0, 1.0, 0.3), 2 * math.pi + 1.5)
    assert eta2[2] == pytest.approx(2 * math.pi + math.pi / 2, abs=1e-14)
    assert vbar2 == pytest.approx((-1.0, 2.0, 0.3), abs=1e-14)


def test_state_of_odometry_rejects_bad_samples() -> None:
    with pytest.raises(PlantError, match="not finite"):
        state_of_odometry((math.inf, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), None)
    with pytest.raises(PlantError, match="expected position"):
        state_of_odometry((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0), None)
