"""Controller algebra, eqs. (20)-(26) (INTERPRETATION section 4)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fleet_core.controller import FollowerLaw, Gains, control_law
from fleet_core.errors import ShapeError
from fleet_core.graph import CommunicationGraph, alpha_exact
from fleet_core.simulator import neighbour_alpha
from fleet_core.vessel import VesselModel, damping_basis, plant_rhs, rotation

S = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def _laws(scenario, variant):
    g = scenario.graph
    return [
        FollowerLaw(f.model, f.gains, b=float(g.b[i]), in_weights=[a for _, a in g.in_neighbours(i)],
                    out_weight_squares=g.out_weight_squares(i), N=scenario.N, variant=variant)
        for i, f in enumerate(scenario.followers)
    ]


@pytest.mark.parametrize("variant", ["paper", "frame_consistent"])
def test_closed_loop_realises_the_intended_e2_dynamics(paper_scenario, variant):
    """Identity quantizers, thetahat = theta, xi = 0: the plant under (20) gives

        e2_dot = -Cbar2 e2 - h e1 - J(psi) e2 / (4 d_1)   (paper, as printed)
        e2_dot = -Cbar2 e2 - h e1 - e2 / (4 d_1)          (frame-consistent)

    with e2_dot = vbar_dot - alpha_dot, vbar_dot = J v_dot + r J S v from the
    plant, and alpha_dot the exact derivative of alpha = -(H kron I)^-1 Cbar1 e1.
    """
    sc = paper_scenario
    N = sc.N
    H = np.array([[1.0, 0, 0], [-1.0, 1.0, 0], [0, 0, 1.0]])       # by hand, Section V
    b = np.array([1.0, 0.0, 1.0])
    h = np.array([1.0, 1.0, 1.0])
    out_sq = np.array([1.0, 0.0, 0.0])                             # a_21 = 1: follower 1 sends to 2
    C1 = np.array([[10, 8, 9], [7, 7, 6], [7, 9, 11]], dtype=float)
    C2 = np.array([[3, 1, 7], [3, 2, 7], [5, 6, 6]], dtype=float)
    cbar1 = C1 + (N / 4 + b[:, None] ** 2 / (4 * 0.05))
    cbar2 = C2 + out_sq[:, None]
    d_1 = 0.05
    laws = _laws(sc, variant)
    for i in range(N):
        assert_allclose(laws[i].cbar1, cbar1[i], rtol=1e-15)
        assert_allclose(laws[i].cbar2, cbar2[i], rtol=1e-15)
        assert laws[i].h == h[i]
    neighbours = [[k for k, _ in sc.graph.in_neighbours(i)] for i in range(N)]
    order = sc.graph.topological_order()
    rng = np.random.default_rng(20)
    for trial in range(6):
        t = float(rng.uniform(0, 300))
        p0, p0_dot = np.array(sc.leader.p0(t)), np.array(sc.leader.p0_dot(t))
        eta = rng.uniform(-2, 2, (N, 3))
        v = rng.uniform(-1, 1, (N, 3))
        vbar = np.array([rotation(eta[i, 2]) @ v[i] for i in range(N)])
        # controller kernels with identity quantizers: q(eta) = eta, q(vbar) = vbar
        errs = [laws[i].tracking_errors(tuple(eta[i]), tuple(vbar[i]),
                                        [(tuple(eta[k]), tuple(vbar[k])) for k in neighbours[i]],
                                        tuple(p0), tuple(p0_dot)) for i in range(N)]
        e1k = [e[0] for e in errs]
        alphas = neighbour_alpha(laws, neighbours, order, sc.graph.jacobi_sweeps(),
                                 e1k, [e[1] for e in errs])
        # independent: e1 = (H kron I) eta - b p0 (22); e1_dot from eta_dot = vbar
        e1 = H @ eta - b[:, None] * p0
        e1_dot = H @ vbar - b[:, None] * p0_dot
        alpha = np.linalg.solve(H, -(cbar1 * e1))
        alpha_dot = np.linalg.solve(H, -(cbar1 * e1_dot))
        assert_allclose(np.array(e1k), e1, atol=1e-13)
        assert_allclose(np.array([a[0] for a in alphas]), alpha, atol=1e-12)
        assert_allclose(np.array([a[1] for a in alphas]), alpha_dot, atol=1e-12)
        # alpha_dot of follower 2 really carries follower 1's motion
        assert abs(alpha_dot[1] - (-(cbar1[1] * e1_dot[1]))).max() > 1e-3
        for i in range(N):
            f = sc.followers[i]
            out = laws[i].control(tuple(eta[i]), tuple(vbar[i]), e1k[i], alphas[i][0], alphas[i][1],
                                  f.theta)
            state = np.concatenate([eta[i], v[i]])
            rhs = plant_rhs(t, state, out.tau, f.model, f.theta, (0.0, 0.0, 0.0))
            J = rotation(eta[i, 2])
            vbar_dot = J @ rhs[3:] + v[i, 2] * J @ S @ v[i]
            e2 = vbar[i] - alpha[i]
            assert_allclose(out.e2, e2, atol=1e-12)
            e2_dot = vbar_dot - alpha_dot[i]
            damp = (J @ e2 if variant == "paper" else e2) / (4 * d_1)
            expected = -cbar2[i] * e2 - h[i] * e1[i] - damp
            assert_allclose(e2_dot, expected, rtol=0, atol=1e-9)
            assert np.abs(expected).max() > 1.0   # not a trivially small check


def test_alpha_dot_is_the_time_derivative_of_alpha(paper_scenario):
    """The recursion (26) on e1_dot equals d/dt of (24) along eta_dot = vbar."""
    sc = paper_scenario
    laws = _laws(sc, "paper")
    N = sc.N
    neighbours = [[k for k, _ in sc.graph.in_neighbours(i)] for i in range(N)]
    order = sc.graph.topological_order()
    rng = np.random.default_rng(21)
    eta0 = rng.uniform(-1, 1, (N, 3))
    vbar = rng.uniform(-1, 1, (N, 3))
    t0 = 12.3

    def alphas(s):
        eta = eta0 + s * vbar
        t = t0 + s
        p0, p0d = sc.leader.p0(t), sc.leader.p0_dot(t)
        errs = [laws[i].tracking_errors(tuple(eta[i]), tuple(vbar[i]),
                                        [(tuple(eta[k]), tuple(vbar[k])) for k in neighbours[i]], p0, p0d)
                for i in range(N)]
        return neighbour_alpha(laws, neighbours, order, 0, [e[0] for e in errs], [e[1] for e in errs])

    hstep = 1e-5
    fd = (np.array([a[0] for a in alphas(hstep)]) - np.array([a[0] for a in alphas(-hstep)])) / (2 * hstep)
    assert_allclose(np.array([a[1] for a in alphas(0.0)]), fd, atol=1e-7)


def test_tiny_case_e1_alpha_by_hand():
    """Two followers, leader -> 1 (b_1 = 2) -> 2 (a_21 = 0.5), N = 2, d_K = 0.25.

    Cbar1_1 = C1 + N/4 + b^2/(4 d_K) = (1, 2, 3) + 0.5 + 4 = (5.5, 6.5, 7.5);
    Cbar1_2 = (2, 2, 2) + 0.5 = 2.5.
    e1_1 = 2 ((1, 2, 0.5) - (0.5, 1, 0)) = (1, 2, 1),
    alpha_1 = -(1/2)(5.5, 13, 7.5) = (-2.75, -6.5, -3.75);
    e1_2 = 0.5 ((3, 2, 1) - (1, 2, 0.5)) = (1, 0, 0.25),
    alpha_2 = -(1/0.5)((2.5, 0, 0.625) - 0.5 alpha_1) = (-7.75, -6.5, -5).
    """
    model = VesselModel.from_arrays(np.diag([2.0, 3.0, 1.0]), (1, 1, 1), (1, 0), (1, 0, 0))
    g1 = Gains(C1=(1, 2, 3), C2=(1, 1, 1), d_K=0.25, d_1=0.05, varsigma=1.0, gamma=0.5)
    g2 = Gains(C1=(2, 2, 2), C2=(1, 1, 1), d_K=0.25, d_1=0.05, varsigma=1.0, gamma=0.5)
    law1 = FollowerLaw(model, g1, b=2.0, in_weights=[], out_weight_squares=0.25, N=2)
    law2 = FollowerLaw(model, g2, b=0.0, in_weights=[0.5], out_weight_squares=0.0, N=2)
    assert law1.cbar1 == (5.5, 6.5, 7.5) and law2.cbar1 == (2.5, 2.5, 2.5)
    assert law1.cbar2 == (1.25, 1.25, 1.25) and law1.h == 2.0 and law2.h == 0.5
    qe1, qv1 = (1.0, 2.0, 0.5), (0.1, 0.2, 0.3)
    qe2, qv2 = (3.0, 2.0, 1.0), (0.4, -0.2, 0.0)
    p0, p0_dot = (0.5, 1.0, 0.0), (0.1, 0.0, -0.1)
    r1 = control_law(law1, qe=qe1, qv=qv1, thetahat=0.3, p0=p0, p0_dot=p0_dot)
    assert_allclose(r1.e1, [1.0, 2.0, 1.0], rtol=1e-15)
    assert_allclose(r1.alpha, [-2.75, -6.5, -3.75], rtol=1e-15)
    # e1_dot_1 = 2 (qv1 - p0_dot) = (0, 0.4, 0.8); alpha_dot_1 = -(1/2) Cbar1 e1_dot
    assert_allclose(r1.alpha_dot, [0.0, -1.3, -3.0], rtol=1e-14, atol=1e-15)
    assert_allclose(r1.e2, np.array(qv1) - r1.alpha, rtol=1e-15)
    r2 = control_law(law2, qe=qe2, qv=qv2, thetahat=0.3,
                     neighbours=[(qe1, qv1, r1.alpha, r1.alpha_dot)], p0=(99, 99, 99), p0_dot=(99, 99, 99))
    assert_allclose(r2.e1, [1.0, 0.0, 0.25], rtol=1e-15)
    assert_allclose(r2.alpha, [-7.75, -6.5, -5.0], rtol=1e-15)
    # e1_dot_2 = 0.5 (qv2 - qv1) = (0.15, -0.2, -0.15);
    # alpha_dot_2 = -2 ((0.375, -0.5, -0.375) - (0, -0.65, -1.5)) = (-0.75, -0.3, -2.25)
    assert_allclose(r2.alpha_dot, [-0.75, -0.3, -2.25], rtol=1e-14)
    with pytest.raises(ShapeError, match="neighbours: expected 1 in-neighbour tuples, got 0"):
        control_law(law2, qe=qe2, qv=qv2, thetahat=0.3)
    with pytest.raises(ShapeError, match="qe: expected shape"):
        control_law(law1, qe=(1, 2), qv=qv1, thetahat=0.3)
    with pytest.raises(ShapeError, match="thetahat: must be finite"):
        control_law(law1, qe=qe1, qv=qv1, thetahat=math.nan)


def _reference_control(model, law, qe, qv, e1, alpha, alpha_dot, thetahat, variant):
    """(20), (21), (23), (25) written with NumPy matrices, from quantized values."""
    M = model.M_array
    Minv = np.linalg.inv(M)
    Jq = rotation(qe[2])
    w = qv[2]
    vb = Jq.T @ qv
    e2 = qv - alpha
    cbar2 = np.diag(law.cbar2)
    d_1 = law.gains.d_1
    if variant == "paper":
        sigma = -M @ Jq.T @ cbar2 @ e2 - law.h * M @ Jq.T @ e1 - M @ e2 / (4 * d_1) + M @ Jq.T @ alpha_dot
    else:
        sigma = -M @ Jq.T @ cbar2 @ e2 - law.h * M @ Jq.T @ e1 - M @ Jq.T @ e2 / (4 * d_1) + M @ Jq.T @ alpha_dot
    l1, l2, l3 = model.coriolis
    c1, c2 = l1 * vb[1] + l2 * vb[2], l3 * vb[0]
    C = np.array([[0, 0, -c1], [0, 0, c2], [c1, -c2, 0]])
    G = damping_basis(vb, model)
    tau = sigma + w * M @ S.T @ vb + C @ vb + thetahat * G @ vb
    left = e2 if variant == "paper" else Jq.T @ e2
    kappa = left @ Minv @ G @ vb + law.gains.varsigma * thetahat
    return tau, e2, kappa, -law.gains.gamma * kappa


@pytest.mark.parametrize("variant", ["paper", "frame_consistent"])
def test_control_matches_matrix_form(paper_scenario, variant):
    laws = _laws(paper_scenario, variant)
    rng = np.random.default_rng(22)
    for trial in range(10):
        i = trial % 3
        f = paper_scenario.followers[i]
        qe, qv, e1, alpha, alpha_dot = (rng.uniform(-2, 2, 3) for _ in range(5))
        th = float(rng.uniform(-2, 2))
        out = laws[i].control(tuple(qe), tuple(qv), tuple(e1), tuple(alpha), tuple(alpha_dot), th)
        tau, e2, kappa, thd = _reference_control(f.model, laws[i], qe, qv, e1, alpha, alpha_dot, th, variant)
        assert_allclose(out.tau, tau, rtol=1e-12, atol=1e-11)
        assert_allclose(out.e2, e2, rtol=1e-15)
        assert_allclose(out.kappa, kappa, rtol=1e-12, atol=1e-13)
        assert_allclose(out.thetahat_dot, thd, rtol=1e-12, atol=1e-13)


def test_thetahat_dot_sign_and_leakage(paper_scenario):
    """kappa = e2^T M^-1 Gamma(vb) vb + varsigma thetahat (25); thetahat_dot = -gamma kappa (21)."""
    law = _laws(paper_scenario, "paper")[0]          # varsigma 1.5, gamma 0.3
    model = paper_scenario.followers[0].model
    qe, qv = (0.2, -0.4, 0.6), (0.3, -0.2, 0.1)
    # e2 = 0 (alpha = qv): pure leakage, thetahat_dot = -gamma varsigma thetahat
    for th in (-1.9, 0.0, 2.5):
        out = law.control(qe, qv, (0.1, 0.2, 0.3), qv, (0, 0, 0), th)
        assert out.e2 == (0.0, 0.0, 0.0)
        assert_allclose(out.kappa, 1.5 * th, rtol=1e-15, atol=0)
        assert_allclose(out.thetahat_dot, -0.3 * 1.5 * th, rtol=1e-15, atol=0)
    # thetahat = 0: kappa = e2^T M^-1 Gamma(vb) vb, sign follows e2
    alpha = (0.0, 0.0, 0.0)
    vb = rotation(0.6).T @ np.array(qv)
    z = np.linalg.solve(model.M_array, damping_basis(vb, model) @ vb)
    out = law.control(qe, qv, (0, 0, 0), alpha, (0, 0, 0), 0.0)
    assert_allclose(out.kappa, np.array(qv) @ z, rtol=1e-13)
    assert_allclose(out.thetahat_dot, -0.3 * (np.array(qv) @ z), rtol=1e-13)
    neg = law.control(qe, qv, (0, 0, 0), tuple(2 * np.array(qv)), (0, 0, 0), 0.0)   # e2 = -qv
    assert_allclose(neg.kappa, -out.kappa, rtol=1e-13)
    assert out.kappa != 0.0


def test_law_validation(paper_scenario):
    f = paper_scenario.followers[0]
    with pytest.raises(ShapeError, match="variant: unknown 'fancy'"):
        FollowerLaw(f.model, f.gains, b=1.0, in_weights=[], out_weight_squares=0.0, N=1, variant="fancy")
    with pytest.raises(ShapeError, match="h_i = b_i"):
        FollowerLaw(f.model, f.gains, b=0.0, in_weights=[], out_weight_squares=0.0, N=1)
    with pytest.raises(ShapeError, match="C1: expected three positive"):
        Gains(C1=(1, 0, 1), C2=(1, 1, 1), d_K=0.05, d_1=0.05, varsigma=1.0, gamma=1.0)
    with pytest.raises(ShapeError, match="C2: expected three positive"):
        Gains(C1=(1, 1, 1), C2=(1, 1), d_K=0.05, d_1=0.05, varsigma=1.0, gamma=1.0)
    with pytest.raises(ShapeError, match="gamma: must be > 0"):
        Gains(C1=(1, 1, 1), C2=(1, 1, 1), d_K=0.05, d_1=0.05, varsigma=1.0, gamma=-1.0)
    with pytest.raises(ShapeError, match="d_K: must be > 0"):
        Gains(C1=(1, 1, 1), C2=(1, 1, 1), d_K=0.0, d_1=0.05, varsigma=1.0, gamma=1.0)


def test_cycle_graph_laws_agree_with_exact_alpha():
    """The three-step kernels on a cyclic graph: Jacobi sweeps give eq. (6)'s alpha."""
    A = np.zeros((3, 3))
    A[1, 0] = A[2, 1] = A[0, 2] = 1.0
    g = CommunicationGraph(A, np.array([1.0, 0.0, 0.0]))
    model = VesselModel.from_arrays(np.eye(3), (1, 1, 1), (1, 0), (1, 0, 0))
    gains = Gains(C1=(1, 2, 3), C2=(1, 1, 1), d_K=0.05, d_1=0.05, varsigma=1.0, gamma=0.5)
    laws = [FollowerLaw(model, gains, b=float(g.b[i]), in_weights=[a for _, a in g.in_neighbours(i)],
                        out_weight_squares=g.out_weight_squares(i), N=3) for i in range(3)]
    e1 = [(0.1, -0.2, 0.3), (0.5, 0.0, -0.1), (-0.3, 0.2, 0.2)]
    out = neighbour_alpha(laws, [[2], [0], [1]], None, g.jacobi_sweeps(), e1, e1)
    exact = alpha_exact(g, [np.array(laws[i].cbar1) * np.array(e1[i]) for i in range(3)])
    assert_allclose(np.array([a[0] for a in out]), exact, atol=1e-12)
