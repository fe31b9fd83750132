"""Plant of eq. (1): J(psi), M (Table 1), C(v), Gamma(v) (Table 2), plant_rhs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from fleet_core.errors import ShapeError
from fleet_core.vessel import (
    VesselModel,
    coriolis_matrix,
    damping_basis,
    earth_velocity,
    plant_rhs,
    rotation,
)

#: Table 1, written out by hand: (m11, m22, m23 = m32, m33) per follower.
TABLE1 = {0: (14.97, 14.95, 1.49, 4.8), 1: (9.99, 9.98, 3.95, 4.8), 2: (14.99, 15.05, 2.97, 5.94)}
#: Section V Coriolis coefficients (l1, l2, l3): c1 = l1 v2 + l2 r, c2 = l3 v1.
CORIOLIS = {0: (14.95, 1.49, 14.97), 1: (9.98, 3.95, 9.99), 2: (15.05, 2.97, 14.99)}

V = (0.3, -0.2, 0.1)
#: Table 2 at v = (0.3, -0.2, 0.1), evaluated by hand: (d11, d).
TABLE2_AT_V = {
    0: (2 - 0.5 * 0.3, 2 - 0.5 * (-0.2) - 0.1),        # 1.85, 2.0
    1: (-0.5 - 2 * 0.3, 0.5 - 2 * (-0.2) + 0.1),       # -1.1, 1.0
    2: (1 - 5 * 0.3, 1 - 5 * (-0.2) - 1.5 * 0.1),      # -0.5, 1.85
}


def _model(i):
    m11, m22, m23, m33 = TABLE1[i]
    d11 = {0: (2, -0.5), 1: (-0.5, -2), 2: (1, -5)}[i]
    d = {0: (2, -0.5, -1), 1: (0.5, -2, 1), 2: (1, -5, -1.5)}[i]
    return VesselModel.from_arrays(
        [[m11, 0, 0], [0, m22, m23], [0, m23, m33]], CORIOLIS[i], d11, d)


def test_rotation_orthogonal_det_one():
    for psi in np.linspace(-7.0, 7.0, 29):
        J = rotation(psi)
        assert_allclose(J @ J.T, np.eye(3), atol=1e-15)
        assert_allclose(np.linalg.det(J), 1.0, atol=1e-15)
        assert_allclose(J[:, 0], [math.cos(psi), math.sin(psi), 0.0], atol=0)
        assert J[2, 2] == 1.0
    assert_allclose(rotation(0.5 * math.pi) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-16)


@pytest.mark.parametrize("i", [0, 1, 2])
def test_coriolis_skew_symmetric_and_values(paper_scenario, i):
    model = paper_scenario.followers[i].model
    rng = np.random.default_rng(i)
    for v in rng.normal(0.0, 1.0, (20, 3)):
        C = coriolis_matrix(v, model)
        assert_array_equal(C, -C.T)
        assert abs(v @ C @ v) < 1e-12      # C does no work
    l1, l2, l3 = CORIOLIS[i]
    c1 = l1 * V[1] + l2 * V[2]
    c2 = l3 * V[0]
    assert_allclose(coriolis_matrix(V, model), [[0, 0, -c1], [0, 0, c2], [c1, -c2, 0]], rtol=1e-15)


@pytest.mark.parametrize("i", [0, 1, 2])
def test_inertia_table1(paper_scenario, i):
    m11, m22, m23, m33 = TABLE1[i]
    model = paper_scenario.followers[i].model
    assert_array_equal(model.M_array, [[m11, 0, 0], [0, m22, m23], [0, m23, m33]])
    assert model.coriolis == CORIOLIS[i]
    assert_allclose(np.array(model.Minv) @ model.M_array, np.eye(3), atol=1e-14)


@pytest.mark.parametrize("i", [0, 1, 2])
def test_damping_table2(paper_scenario, i):
    d11, d = TABLE2_AT_V[i]
    G = damping_basis(V, paper_scenario.followers[i].model)
    assert_allclose(G, [[d11, 0, 0], [0, d, d], [0, d, d]], rtol=1e-14, atol=1e-15)
    assert_allclose(damping_basis(V, _model(i)), G, rtol=0, atol=0)


def test_damping_follower2_spelled_out(paper_scenario):
    G = damping_basis((0.3, -0.2, 0.1), paper_scenario.followers[1].model)
    assert_allclose(G[0, 0], -0.5 - 2 * 0.3, rtol=1e-15)
    assert_allclose(G[1, 1], 0.5 - 2 * (-0.2) + 0.1, rtol=1e-15)
    assert G[1, 1] == G[1, 2] == G[2, 1] == G[2, 2]
    assert G[0, 1] == G[0, 2] == G[1, 0] == G[2, 0] == 0.0


def test_earth_velocity():
    eta = (1.0, 2.0, 0.7)
    v = (0.4, -0.3, 0.25)
    vbar = earth_velocity(eta, v)
    c, s = math.cos(0.7), math.sin(0.7)
    assert_allclose(vbar, [c * 0.4 + s * 0.3, s * 0.4 - c * 0.3, 0.25], rtol=1e-15)
    assert vbar[2] == v[2]


@pytest.mark.parametrize("i", [0, 1, 2])
def test_plant_rhs_by_hand(i):
    """v_dot = M^-1 (tau - C(v) v - theta Gamma(v) v) + J(psi)^T xi; eta_dot = J(psi) v."""
    model = _model(i)
    m11, m22, m23, m33 = TABLE1[i]
    l1, l2, l3 = CORIOLIS[i]
    x, y, psi, v1, v2, r = 0.5, -1.2, 0.9, 0.3, -0.2, 0.1
    tau = np.array([1.5, -0.7, 0.4])
    xi = np.array([0.2, -0.1, 0.03])
    theta = (-2.0, 0.5, -1.0)[i]
    d11, d = TABLE2_AT_V[i]
    c1, c2 = l1 * v2 + l2 * r, l3 * v1
    Cv = np.array([-c1 * r, c2 * r, c1 * v1 - c2 * v2])
    Gv = np.array([d11 * v1, d * (v2 + r), d * (v2 + r)])
    M = np.array([[m11, 0, 0], [0, m22, m23], [0, m23, m33]])
    c, s = math.cos(psi), math.sin(psi)
    JT_xi = np.array([c * xi[0] + s * xi[1], -s * xi[0] + c * xi[1], xi[2]])
    v_dot = np.linalg.solve(M, tau - Cv - theta * Gv) + JT_xi
    eta_dot = [c * v1 - s * v2, s * v1 + c * v2, r]
    out = plant_rhs(3.0, [x, y, psi, v1, v2, r], tau, model, theta, xi)
    assert out.shape == (6,)
    assert_allclose(out[:3], eta_dot, rtol=1e-15, atol=1e-16)
    assert_allclose(out[3:], v_dot, rtol=1e-12, atol=1e-14)
    # the printed form: M v_dot + C v + theta Gamma v = tau + M J^T xi
    assert_allclose(M @ out[3:] + Cv + theta * Gv, tau + M @ JT_xi, rtol=1e-12, atol=1e-13)
    # xi defaults to zero
    assert_allclose(plant_rhs(0.0, [x, y, psi, v1, v2, r], tau, model, theta)[3:],
                    np.linalg.solve(M, tau - Cv - theta * Gv), rtol=1e-12, atol=1e-14)


def test_shape_errors_name_the_argument():
    model = _model(0)
    good = [0.0] * 6
    with pytest.raises(ShapeError, match=r"state: expected shape \(6,\)"):
        plant_rhs(0.0, [0.0] * 5, [0, 0, 0], model, 1.0)
    with pytest.raises(ShapeError, match="state: entries must be finite"):
        plant_rhs(0.0, [0.0] * 5 + [math.nan], [0, 0, 0], model, 1.0)
    with pytest.raises(ShapeError, match=r"tau: expected shape \(3,\)"):
        plant_rhs(0.0, good, [0, 0], model, 1.0)
    with pytest.raises(ShapeError, match=r"xi: expected shape \(3,\)"):
        plant_rhs(0.0, good, [0, 0, 0], model, 1.0, xi=[[0, 0, 0]])
    with pytest.raises(ShapeError, match="theta: must be finite"):
        plant_rhs(0.0, good, [0, 0, 0], model, math.inf)
    with pytest.raises(ShapeError, match=r"v: expected shape \(3,\)"):
        coriolis_matrix([1.0, 2.0], model)
    with pytest.raises(ShapeError, match="v: expected 3 numbers"):
        damping_basis(["a", "b", "c"], model)
    with pytest.raises(ShapeError, match=r"eta: expected shape \(3,\)"):
        earth_velocity([1.0, 2.0], [0, 0, 0])
    with pytest.raises(ShapeError, match=r"M: expected shape \(3, 3\)"):
        VesselModel.from_arrays([[1, 0, 0], [0, 1, 0]], (1, 1, 1), (1, 1), (1, 1, 1))
    with pytest.raises(ShapeError, match="M: must be symmetric"):
        VesselModel.from_arrays([[1, 0, 0], [0, 1, 0.5], [0, 0.4, 1]], (1, 1, 1), (1, 1), (1, 1, 1))
    with pytest.raises(ShapeError, match="M: must be positive definite"):
        VesselModel.from_arrays([[1, 0, 0], [0, 1, 2], [0, 2, 1]], (1, 1, 1), (1, 1), (1, 1, 1))
    with pytest.raises(ShapeError, match=r"d11: expected shape \(2,\)"):
        VesselModel.from_arrays(np.eye(3), (1, 1, 1), (1, 1, 1), (1, 1, 1))
    with pytest.raises(ShapeError, match=r"coriolis: expected shape \(3,\)"):
        VesselModel.from_arrays(np.eye(3), (1, 1), (1, 1), (1, 1, 1))
    with pytest.raises(ShapeError, match=r"d: expected shape \(3,\)"):
        VesselModel.from_arrays(np.eye(3), (1, 1, 1), (1, 1), (1, 1))
    # ShapeError is a ValueError as well
    with pytest.raises(ValueError):
        plant_rhs(0.0, good, [0, 0], model, 1.0)
