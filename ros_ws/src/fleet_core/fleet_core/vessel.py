"""Surface vessel model of eq. (1), simulated in the body frame.

    eta_dot = J(psi) v
    M v_dot + C(v) v + D(v) v = tau + M J(psi)^T xi(t),     D(v) = theta Gamma(v)

Units (Fossen's convention for a 3-DOF surface vessel): eta = (x [m], y [m],
psi [rad]) Earth-fixed pose, v = (v1 [m/s], v2 [m/s], r [rad/s]) body velocity,
tau = (surge force [N], sway force [N], yaw moment [N m]), xi an Earth-frame
acceleration [m/s^2, m/s^2, rad/s^2]. The paper's numbers are given without
units; they are read in these.

The public functions take and return NumPy arrays and validate shapes. The
``*_kernel`` functions work on tuples of Python floats: the in-process
simulator and the ROS nodes call those same kernels, which is what makes the
distributed run bit-identical to the in-process one, and scalar float
arithmetic is several times faster than NumPy on 3-vectors.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._validate import Vec3, as_finite, as_matrix, as_vec3, as_vector
from .errors import DivergenceError, ShapeError
from .kinds import Field

#: A follower's plant fields that are no part of its model, declared once: the scenario's ``theta`` and
#: ``initial.eta`` / ``initial.v`` (fleet_core.scenario), the plant node's parameters of the same names
#: (fleet_core.params.PLANT_PARAMS); ``default``: what a plant node starts from without a parameter file.
THETA = Field("theta", "true damping scale theta, D(v) = theta Gamma(v) (unknown to the controller)", 0.0,
              ros_range=(-1e12, 1e12))
INITIAL_ETA = Field("eta", "eta(0) = (x [m], y [m], psi [rad])", 0.0, size=3)
INITIAL_V = Field("v", "v(0) body velocity (surge [m/s], sway [m/s], yaw rate [rad/s])", 0.0, size=3)

State6 = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class VesselModel:
    """What the controller knows of one vessel: M, C(v) and Gamma(v).

    Attributes:
        M: inertia matrix (Table 1), symmetric positive definite; entries in
            kg (surge/sway), kg m (sway-yaw coupling), kg m^2 (yaw).
        coriolis: (l1, l2, l3) of ``c1 = l1 v2 + l2 r``, ``c2 = l3 v1`` in
            C(v) (Section V); same units as the matching M entries.
        d11: (a0 [kg/s], a1 [kg/m]) of ``Gamma_11 = a0 + a1 v1`` (Table 2).
        d: (b0 [kg/s], b1 [kg/m], b2 [kg]) of
            ``Gamma_22 = Gamma_23 = Gamma_32 = Gamma_33 = b0 + b1 v2 + b2 r``.
    """

    M: tuple[Vec3, Vec3, Vec3]
    coriolis: Vec3
    d11: tuple[float, float]
    d: Vec3

    @staticmethod
    def from_arrays(M: object, coriolis: object, d11: object, d: object) -> "VesselModel":
        """Validate and build a model; ``M`` must be symmetric positive definite."""
        m = as_matrix(M, "M", 3, 3)
        if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(m).max()))):
            raise ShapeError("M: must be symmetric")
        if float(np.linalg.eigvalsh(m).min()) <= 0.0:
            raise ShapeError("M: must be positive definite")
        d11_arr = as_vector(d11, "d11", 2)
        return VesselModel(
            M=(as_vec3(m[0], "M[0]"), as_vec3(m[1], "M[1]"), as_vec3(m[2], "M[2]")),
            coriolis=as_vec3(coriolis, "coriolis"),
            d11=(float(d11_arr[0]), float(d11_arr[1])),
            d=as_vec3(d, "d"),
        )

    @property
    def M_array(self) -> NDArray[np.float64]:
        return np.array(self.M, dtype=np.float64)

    @property
    def Minv(self) -> tuple[Vec3, Vec3, Vec3]:
        """M^{-1}, computed once (the kernels take it precomputed)."""
        inv = np.linalg.inv(self.M_array)
        return (
            (float(inv[0, 0]), float(inv[0, 1]), float(inv[0, 2])),
            (float(inv[1, 0]), float(inv[1, 1]), float(inv[1, 2])),
            (float(inv[2, 0]), float(inv[2, 1]), float(inv[2, 2])),
        )


# --- NumPy-facing functions (eq. 1) -----------------------------------------


def rotation(psi: float) -> NDArray[np.float64]:
    """J(psi) of eq. (1): rotation from body to Earth frame about the z axis."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def coriolis_matrix(v: object, model: VesselModel) -> NDArray[np.float64]:
    """C(v) of eq. (1): skew-symmetric, ``c1 = l1 v2 + l2 r``, ``c2 = l3 v1``."""
    v1, v2, r = as_vec3(v, "v")
    l1, l2, l3 = model.coriolis
    c1 = l1 * v2 + l2 * r
    c2 = l3 * v1
    return np.array([[0.0, 0.0, -c1], [0.0, 0.0, c2], [c1, -c2, 0.0]])


def damping_basis(v: object, model: VesselModel) -> NDArray[np.float64]:
    """Gamma(v) of eq. (1) / Table 2, read literally (no absolute values)."""
    v1, v2, r = as_vec3(v, "v")
    d11 = model.d11[0] + model.d11[1] * v1
    d = model.d[0] + model.d[1] * v2 + model.d[2] * r
    return np.array([[d11, 0.0, 0.0], [0.0, d, d], [0.0, d, d]])


def earth_velocity(eta: object, v: object) -> NDArray[np.float64]:
    """vbar = J(psi) v (eq. 2), the Earth-frame velocity; vbar[2] = r."""
    eta_t = as_vec3(eta, "eta")
    return np.array(earth_velocity_kernel(eta_t[2], as_vec3(v, "v")))


def body_velocity(eta: NDArray[np.float64], vbar: NDArray[np.float64]) -> NDArray[np.float64]:
    """v = J(psi)^T vbar (eq. 2 solved for v), row by row over arrays of shape (..., 3).

    The body velocity of recorded samples whose v was not published: vbar was
    rounded once on its way from v, so this v agrees with the plant's to a few ulps.
    """
    eta_a = np.asarray(eta, dtype=np.float64)
    vbar_a = np.asarray(vbar, dtype=np.float64)
    if eta_a.shape != vbar_a.shape or eta_a.shape[-1:] != (3,):
        raise ValueError(f"eta and vbar: expected two arrays of the same shape (..., 3), got {eta_a.shape} "
                         f"and {vbar_a.shape}")
    c, s = np.cos(eta_a[..., 2]), np.sin(eta_a[..., 2])
    out = np.empty_like(vbar_a)
    out[..., 0] = c * vbar_a[..., 0] + s * vbar_a[..., 1]
    out[..., 1] = -s * vbar_a[..., 0] + c * vbar_a[..., 1]
    out[..., 2] = vbar_a[..., 2]
    return out


# --- kernels on Python floats ------------------------------------------------


def earth_velocity_kernel(
    psi: float, v: Vec3, *, cos: Callable[[float], float] = math.cos, sin: Callable[[float], float] = math.sin,
) -> Vec3:
    """vbar = J(psi) v (eq. 2) on floats (or, with elementwise cos/sin, on lanes: see :func:`rhs_kernel`)."""
    c = cos(psi)
    s = sin(psi)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


RhsKernel = Callable[[float, float, float, float, float, float, float, float, float, float], State6]


def rhs_kernel(
    model: VesselModel, minv: tuple[Vec3, Vec3, Vec3], theta: float, *,
    cos: Callable[[float], float] = math.cos, sin: Callable[[float], float] = math.sin,
) -> RhsKernel:
    """The right-hand side of eq. (1) for one vessel, its constants bound once.

    ``f(psi, v1, v2, r, tau0, tau1, tau2, xi0, xi1, xi2)`` returns the time
    derivative of (eta, v) with xi(t) already evaluated::

        v_dot = M^{-1} (tau - C(v) v - theta Gamma(v) v) + J(psi)^T xi

    (the disturbance term ``M J^T xi`` of (1) premultiplied by M^{-1}). The
    position (x, y) does not enter. Scalars in, a tuple out, the model's
    numbers read from the closure: this is the innermost loop of every run
    (four calls per control period with RK4).

    The body is plain arithmetic on its arguments, so with NumPy arrays of one
    value per vessel (model numbers, theta, state, tau) and an elementwise
    ``cos``/``sin`` it computes every vessel's derivative at once, lane by lane
    the same IEEE operations in the same order, hence the same bits
    (fleet_core.simulator uses this for large fleets).
    """
    l1, l2, l3 = model.coriolis
    a0, a1 = model.d11
    b0, b1, b2 = model.d
    (n00, n01, n02), (n10, n11, n12), (n20, n21, n22) = minv

    def f(psi: float, v1: float, v2: float, r: float, tau0: float, tau1: float, tau2: float,
          xi0: float, xi1: float, xi2: float) -> State6:
        c = cos(psi)
        s = sin(psi)
        c1 = l1 * v2 + l2 * r
        c2 = l3 * v1
        d11 = a0 + a1 * v1
        d = b0 + b1 * v2 + b2 * r
        vv = v2 + r
        # f = tau - C(v) v - theta Gamma(v) v
        f0 = tau0 + c1 * r - theta * d11 * v1
        f1 = tau1 - c2 * r - theta * d * vv
        f2 = tau2 - (c1 * v1 - c2 * v2) - theta * d * vv
        return (
            c * v1 - s * v2,
            s * v1 + c * v2,
            r,
            n00 * f0 + n01 * f1 + n02 * f2 + (c * xi0 + s * xi1),
            n10 * f0 + n11 * f1 + n12 * f2 + (-s * xi0 + c * xi1),
            n20 * f0 + n21 * f1 + n22 * f2 + xi2,
        )

    return f


def plant_rhs_kernel(
    state: State6, tau: Vec3, xi: Vec3, model: VesselModel,
    minv: tuple[Vec3, Vec3, Vec3], theta: float,
) -> State6:
    """Time derivative of (eta, v) under eq. (1), with xi(t) already evaluated (:func:`rhs_kernel`)."""
    return rhs_kernel(model, minv, theta)(
        state[2], state[3], state[4], state[5], tau[0], tau[1], tau[2], xi[0], xi[1], xi[2])


def plant_rhs(
    t: float, state: object, tau: object, model: VesselModel, theta: float,
    xi: object = (0.0, 0.0, 0.0),
) -> NDArray[np.float64]:
    """d/dt (eta, v) of eq. (1) at time ``t`` for a given xi(t) value."""
    st = as_vector(state, "state", 6)
    del t  # the dynamics are time-invariant once xi(t) is given
    out = plant_rhs_kernel(
        tuple(float(x) for x in st),  # type: ignore[arg-type]
        as_vec3(tau, "tau"), as_vec3(xi, "xi"), model, model.Minv, as_finite(theta, "theta"),
    )
    return np.array(out)


def require_finite_state(state: State6, who: str, k: int, t: float) -> None:
    """Raise DivergenceError if the plant state after step k is not finite.

    One sum and one check per step: a non-finite entry (or an overflow of the
    sum, which only very large entries cause) makes it non-finite.
    """
    if not math.isfinite(state[0] + state[1] + state[2] + state[3] + state[4] + state[5]):
        raise DivergenceError(
            f"{who}: the state left the floats after step {k} (t = {t:g} s): the closed loop diverged "
            f"(eta, v = {tuple(state)})")
