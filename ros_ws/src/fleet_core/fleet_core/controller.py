"""Cooperative adaptive tracking controller of one follower, eqs. (20)-(26).

The controller sees quantized values only (INTERPRETATION section 4): its own
``q(eta_i)``, ``q(vbar_i)``; ``q(eta_k)``, ``q(vbar_k)``, ``alpha_k`` and
``alpha_dot_k`` of each in-neighbour k; ``p0``, ``p0_dot`` when ``b_i > 0``.
Its only state is ``thetahat_i``. One control instant is three pure steps:

1. :meth:`FollowerLaw.tracking_errors`: e1 (22) and its derivative;
2. :meth:`FollowerLaw.virtual_control`: alpha (24) and alpha_dot (26),
   given the in-neighbours' alpha (one pass in topological order on an
   acyclic graph, or one sweep of the neighbour iteration otherwise);
3. :meth:`FollowerLaw.control`: e2 (23), tau (20), kappa (25), thetahat_dot (21).

The methods are kernels on tuples of Python floats: the in-process
simulator and the controller node call exactly these, so both compute the
same bits. :func:`control_law` is the NumPy-facing wrapper of the whole
instant for a single follower.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ._validate import Vec3, as_finite, as_vec3
from .errors import ShapeError
from .flat import ParamDecl
from .kinds import Field
from .vessel import VesselModel

#: Controller variants: the printed law, and the frame-consistent reading of
#: the Lyapunov steps (9)-(12) (INTERPRETATION section 4, last paragraph).
VARIANTS = ("paper", "frame_consistent")
#: The controller node's ``variant`` (the scenario's ``controller.variant``); the first variant is the default.
VARIANT_PARAM = ParamDecl("variant", VARIANTS[0], f"control law variant: {', '.join(VARIANTS)}")

ZERO3: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Gains:
    """Design parameters of one follower (Section V).

    Attributes:
        C1, C2: diagonals of C_i1, C_i2 (> 0) [1/s].
        d_K, d_1: Young's-inequality constants of (5) and (10) (> 0).
        varsigma: leakage design constant, ``c_theta = gamma varsigma`` (> 0).
        gamma: adaptation gain (> 0).
    """

    C1: Vec3
    C2: Vec3
    d_K: float
    d_1: float
    varsigma: float
    gamma: float

    def __post_init__(self) -> None:
        # (the boundary checks of GAIN_FIELDS, for Gains built in code)
        for name in ("C1", "C2"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(c) and c > 0 for c in value):
                raise ShapeError(f"{name}: expected three positive diagonal entries, got {value}")
        for name in ("d_K", "d_1", "varsigma", "gamma"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ShapeError(f"{name}: must be > 0, got {value}")


def _positive(name: str, description: str, default: float, size: int = 0, unit: str = "") -> Field:
    """A gain: > 0 (a node's descriptor enforces [1e-12, 1e12])."""
    return Field(name, description, default, low=0.0, low_open=True, size=size, unit=unit, ros_range=(1e-12, 1e12))


#: The fields of :class:`Gains`, declared once: the scenario's ``gains:`` (fleet_core.scenario_sections), the
#: controller's flat parameters ``gains.*`` (fleet_core.params) and their ParamSpecs (:data:`GAIN_PARAMS`).
#: ``default`` is what a controller node starts from without a parameter file.
GAIN_FIELDS: tuple[Field, ...] = (
    _positive("C1", "diagonal of C_i1 (> 0)", 1.0, size=3, unit="1/s"),
    _positive("C2", "diagonal of C_i2 (> 0)", 1.0, size=3, unit="1/s"),
    _positive("d_K", "d_K of (5) (> 0)", 0.05),
    _positive("d_1", "d_1 of (10) (> 0)", 0.05),
    _positive("varsigma", "varsigma_i, c_theta = gamma varsigma (> 0)", 1.0),
    _positive("gamma", "adaptation gain gamma_i (> 0)", 0.1),
)

#: The controller node's gain parameters (``gains.<field>``).
GAIN_PARAMS: tuple[ParamDecl, ...] = tuple(ParamDecl.of_field(f"gains.{f.name}", f) for f in GAIN_FIELDS)

#: The scenario's ``initial.thetahat`` and the controller node's parameter of that name, declared once.
INITIAL_THETAHAT = Field("thetahat", "thetahat_i(0)", 0.0)


class ControlOutput(NamedTuple):
    """Result of (20)-(25) at one instant.

    A NamedTuple rather than a frozen dataclass: it is built once per
    follower and step on the hot path, and a frozen dataclass costs about
    0.8 us to build against 0.1 us (the values are the same either way).
    """

    tau: Vec3
    e2: Vec3
    kappa: float
    thetahat_dot: float


class FollowerLaw:
    """Constants of follower i's law, fixed by its model, gains and graph row.

    Args:
        model: M, C(v), Gamma(v) of the follower (known to the controller).
        gains: design parameters.
        b: leader weight b_i.
        in_weights: a_ik of the in-neighbours, in the order the neighbour
            values will be passed to the kernels (k ascending by convention).
        out_weight_squares: sum_k a_ki^2 (over followers receiving from i).
        N: number of followers (enters Cbar1 through N/4).
        variant: ``"paper"`` (default) or ``"frame_consistent"``.
    """

    def __init__(
        self, model: VesselModel, gains: Gains, *, b: float, in_weights: Sequence[float],
        out_weight_squares: float, N: int, variant: str = VARIANTS[0],
    ) -> None:
        if variant not in VARIANTS:
            raise ShapeError(f"variant: unknown {variant!r}, expected one of {VARIANTS}")
        self.model = model
        self.gains = gains
        self.b = float(b)
        self.in_weights = tuple(float(a) for a in in_weights)
        self.h = self.b + sum(self.in_weights)
        if not self.h > 0:
            raise ShapeError("h_i = b_i + sum_k a_ik must be > 0: the follower receives nothing")
        self.variant = variant
        self.frame_consistent = variant == "frame_consistent"
        # Cbar1 = C1 + (N/4 + b^2/(4 d_K)) I3 (6); Cbar2 = C2 + sum_k a_ki^2 I3 (11)
        extra1 = N / 4.0 + self.b * self.b / (4.0 * gains.d_K)
        self.cbar1: Vec3 = (gains.C1[0] + extra1, gains.C1[1] + extra1, gains.C1[2] + extra1)
        extra2 = float(out_weight_squares)
        self.cbar2: Vec3 = (gains.C2[0] + extra2, gains.C2[1] + extra2, gains.C2[2] + extra2)
        self.minv = model.Minv
        # Everything control() reads, unpacked once (the hot path then does no
        # attribute look-ups); the values are the ones above, bit for bit.
        self._consts = (
            model.M, self.minv, self.cbar2, self.h, 1.0 / (4.0 * gains.d_1),
            model.coriolis, model.d11, model.d, gains.varsigma, gains.gamma,
            self.frame_consistent,
        )
        # control() is plain arithmetic on its inputs but for these two: with
        # elementwise versions and NumPy lanes of many followers' constants
        # (fleet_core.lanes.FleetLaw) it computes them all at once, same bits
        self._trig: tuple[Callable[[float], float], Callable[[float], float]] = (math.cos, math.sin)

    # --- step 1: (22) ----------------------------------------------------------

    def tracking_errors(
        self, qe: Vec3, qv: Vec3, neighbours_q: Sequence[tuple[Vec3, Vec3]],
        p0: Vec3, p0_dot: Vec3,
    ) -> tuple[Vec3, Vec3]:
        """e1 = b(qe - p0) + sum_k a_ik (qe - qe_k) (22), and its derivative with qv.

        ``neighbours_q`` holds ``(q(eta_k), q(vbar_k))`` in the order of
        ``in_weights``; p0 and p0_dot are ignored when b = 0.
        """
        b = self.b
        # scalars rather than lists (hot path); x += y is x = x + y, the same bits
        if b != 0.0:
            e0, e1_, e2 = b * (qe[0] - p0[0]), b * (qe[1] - p0[1]), b * (qe[2] - p0[2])
            d0, d1, d2 = b * (qv[0] - p0_dot[0]), b * (qv[1] - p0_dot[1]), b * (qv[2] - p0_dot[2])
        else:
            e0 = e1_ = e2 = d0 = d1 = d2 = 0.0
        for a, (qe_k, qv_k) in zip(self.in_weights, neighbours_q):
            e0 += a * (qe[0] - qe_k[0])
            e1_ += a * (qe[1] - qe_k[1])
            e2 += a * (qe[2] - qe_k[2])
            d0 += a * (qv[0] - qv_k[0])
            d1 += a * (qv[1] - qv_k[1])
            d2 += a * (qv[2] - qv_k[2])
        return (e0, e1_, e2), (d0, d1, d2)

    # --- step 2: (24), (26) ----------------------------------------------------

    def virtual_control(
        self, e1: Vec3, e1_dot: Vec3, neighbours_alpha: Sequence[tuple[Vec3, Vec3]],
    ) -> tuple[Vec3, Vec3]:
        """alpha = -(1/h)(Cbar1 e1 - sum_k a_ik alpha_k) (24); alpha_dot likewise (26).

        ``neighbours_alpha`` holds ``(alpha_k, alpha_dot_k)`` in the order of
        ``in_weights``. alpha is linear in eta and p0, so this recursion on
        e1_dot is (26) exactly.
        """
        c0, c1, c2 = self.cbar1
        s0, s1, s2 = c0 * e1[0], c1 * e1[1], c2 * e1[2]
        t0, t1, t2 = c0 * e1_dot[0], c1 * e1_dot[1], c2 * e1_dot[2]
        for a, (al_k, ald_k) in zip(self.in_weights, neighbours_alpha):
            s0 -= a * al_k[0]
            s1 -= a * al_k[1]
            s2 -= a * al_k[2]
            t0 -= a * ald_k[0]
            t1 -= a * ald_k[1]
            t2 -= a * ald_k[2]
        g = -1.0 / self.h
        return (g * s0, g * s1, g * s2), (g * t0, g * t1, g * t2)

    # --- step 3: (20), (21), (23), (25) ----------------------------------------

    def control(
        self, qe: Vec3, qv: Vec3, e1: Vec3, alpha: Vec3, alpha_dot: Vec3, thetahat: float,
    ) -> ControlOutput:
        """tau of (20) and the adaptive law (21), (25), from quantized values.

        With ``Jq = J(q(psi))``, ``w = q(r)``, ``vb = Jq^T q(vbar)``::

            e2    = q(vbar) - alpha                                          (23)
            sigma = -M Jq^T Cbar2 e2 - h M Jq^T e1 - M e2/(4 d_1) + M Jq^T alpha_dot
            tau   = sigma + w M S^T vb + C(vb) vb + thetahat Gamma(vb) vb    (20)
            kappa = e2^T M^-1 Gamma(vb) vb + varsigma thetahat               (25)
            thetahat_dot = -gamma kappa                                      (21)

        (``c_theta thetahat / gamma = varsigma thetahat`` since c_theta =
        gamma varsigma.) The frame-consistent variant uses ``M Jq^T e2/(4 d_1)``
        in sigma and ``(Jq^T e2)^T M^-1 Gamma vb`` in kappa.
        """
        M, minv, cb, h, k4, (l1, l2, l3), (a0, a1), (b0, b1, b2), varsigma, gamma, fc = self._consts
        cos, sin = self._trig
        qv0, qv1, qv2 = qv
        e10, e11, e12 = e1
        c = cos(qe[2])
        s = sin(qe[2])
        e20 = qv0 - alpha[0]
        e21 = qv1 - alpha[1]
        e22 = qv2 - alpha[2]
        # quantized body velocity vb = Jq^T qv, w = q(r)
        vb0 = c * qv0 + s * qv1
        vb1 = -s * qv0 + c * qv1
        vb2 = qv2
        w = qv2
        # u = -Cbar2 e2 - h e1 + alpha_dot (Earth frame), then Jq^T u
        u0 = -cb[0] * e20 - h * e10 + alpha_dot[0]
        u1 = -cb[1] * e21 - h * e11 + alpha_dot[1]
        u2 = -cb[2] * e22 - h * e12 + alpha_dot[2]
        if fc:
            u0 -= k4 * e20
            u1 -= k4 * e21
            u2 -= k4 * e22
        y0 = c * u0 + s * u1
        y1 = -s * u0 + c * u1
        y2 = u2
        if not fc:
            # printed (20): -M e2 / (4 d_1) without Jq^T
            y0 -= k4 * e20
            y1 -= k4 * e21
            y2 -= k4 * e22
        # add w S^T vb = w (vb1, -vb0, 0): M (y + w S^T vb) = sigma + w M S^T vb
        y0 += w * vb1
        y1 -= w * vb0
        # C(vb) vb, Gamma(vb) vb
        c1 = l1 * vb1 + l2 * vb2
        c2 = l3 * vb0
        cv0 = -c1 * vb2
        cv1 = c2 * vb2
        cv2 = c1 * vb0 - c2 * vb1
        d11 = a0 + a1 * vb0
        dd = b0 + b1 * vb1 + b2 * vb2
        gv0 = d11 * vb0
        gv1 = dd * (vb1 + vb2)
        gv2 = gv1
        m0, m1, m2 = M
        tau = (
            m0[0] * y0 + m0[1] * y1 + m0[2] * y2 + cv0 + thetahat * gv0,
            m1[0] * y0 + m1[1] * y1 + m1[2] * y2 + cv1 + thetahat * gv1,
            m2[0] * y0 + m2[1] * y1 + m2[2] * y2 + cv2 + thetahat * gv2,
        )
        # kappa (25)
        n0, n1, n2 = minv
        z0 = n0[0] * gv0 + n0[1] * gv1 + n0[2] * gv2
        z1 = n1[0] * gv0 + n1[1] * gv1 + n1[2] * gv2
        z2 = n2[0] * gv0 + n2[1] * gv1 + n2[2] * gv2
        if fc:
            f0 = c * e20 + s * e21
            f1 = -s * e20 + c * e21
            kappa = f0 * z0 + f1 * z1 + e22 * z2 + varsigma * thetahat
        else:
            kappa = e20 * z0 + e21 * z1 + e22 * z2 + varsigma * thetahat
        return ControlOutput(tau=tau, e2=(e20, e21, e22), kappa=kappa, thetahat_dot=-gamma * kappa)


@dataclass(frozen=True)
class ControlInstant:
    """All outputs of one follower's controller at one instant (NumPy arrays)."""

    tau: NDArray[np.float64]
    alpha: NDArray[np.float64]
    alpha_dot: NDArray[np.float64]
    e1: NDArray[np.float64]
    e2: NDArray[np.float64]
    thetahat_dot: float


def control_law(
    law: FollowerLaw, *, qe: object, qv: object, thetahat: float,
    neighbours: Sequence[tuple[object, object, object, object]] = (),
    p0: object = ZERO3, p0_dot: object = ZERO3,
) -> ControlInstant:
    """Eqs. (20)-(26) of one follower at one instant, NumPy in and out.

    ``neighbours`` holds ``(q(eta_k), q(vbar_k), alpha_k, alpha_dot_k)`` for
    each in-neighbour, in the order of ``law.in_weights``.
    """
    if len(neighbours) != len(law.in_weights):
        raise ShapeError(
            f"neighbours: expected {len(law.in_weights)} in-neighbour tuples, got {len(neighbours)}")
    nq = [(as_vec3(n[0], f"neighbours[{j}].q_eta"), as_vec3(n[1], f"neighbours[{j}].q_vbar"))
          for j, n in enumerate(neighbours)]
    na = [(as_vec3(n[2], f"neighbours[{j}].alpha"), as_vec3(n[3], f"neighbours[{j}].alpha_dot"))
          for j, n in enumerate(neighbours)]
    qe_t, qv_t = as_vec3(qe, "qe"), as_vec3(qv, "qv")
    e1, e1_dot = law.tracking_errors(qe_t, qv_t, nq, as_vec3(p0, "p0"), as_vec3(p0_dot, "p0_dot"))
    alpha, alpha_dot = law.virtual_control(e1, e1_dot, na)
    out = law.control(qe_t, qv_t, e1, alpha, alpha_dot, as_finite(thetahat, "thetahat"))
    return ControlInstant(
        tau=np.array(out.tau), alpha=np.array(alpha), alpha_dot=np.array(alpha_dot),
        e1=np.array(e1), e2=np.array(out.e2), thetahat_dot=out.thetahat_dot,
    )
