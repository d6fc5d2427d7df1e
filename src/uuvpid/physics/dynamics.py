"""Rigid-body and hydrodynamic forces and the state derivative (Fossen 2011, ch. 6-8).

Plant (docs/vehicle_model.md §8), with nu_r = nu - nu_c, nu_c = [R^T v_c; 0] for a NED current v_c:

    eta_dot = J(eta) nu
    M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau

v_c is constant over a physics step, so nu_r_dot = nu_dot - nu_c_dot with
nu_c_dot = [-S(w) R^T v_c; 0] (w = [p, q, r]), and the added mass is treated implicitly:

    M nu_dot = tau - C_RB(nu) nu - C_A(nu_r) nu_r - D(nu_r) nu_r - g(eta) + M_A nu_c_dot,  M = M_RB + M_A.

Coriolis matrices use Fossen's velocity-dependent form for a symmetric A with [a1; a2] = A nu:
C = [[0, -S(a1)], [-S(a1), -S(a2)]] (eq. 3.46 / 6.43), which is skew-symmetric.
Damping D(nu_r) = D_l + diag(D_q * |nu_r|). Restoring forces g(eta): eq. 4.6.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .._jit import njit
from .kinematics import _jacobian, _rotation, _rotation_trig, _safe_cos, as_batch
from .vehicle import VehicleLike, load_vehicle

__all__ = ["coriolis_matrix", "damping_matrix", "restoring_forces", "state_derivative"]


@njit(nrt=False)
def _put_neg_skew(C, r0, c0, x, y, z):
    """C[r0:r0+3, c0:c0+3] = -S([x, y, z])."""
    C[r0 + 0, c0 + 1] = z
    C[r0 + 0, c0 + 2] = -y
    C[r0 + 1, c0 + 0] = -z
    C[r0 + 1, c0 + 2] = x
    C[r0 + 2, c0 + 0] = y
    C[r0 + 2, c0 + 1] = -x


@njit
def _coriolis(A, nu, C):
    """C(nu) for a symmetric 6x6 A into C (6, 6)."""
    a = A @ nu
    C[:, :] = 0.0
    _put_neg_skew(C, 0, 3, a[0], a[1], a[2])
    _put_neg_skew(C, 3, 0, a[0], a[1], a[2])
    _put_neg_skew(C, 3, 3, a[3], a[4], a[5])


@njit(nrt=False)
def _coriolis_times(A, nu, out):
    """out = C(nu) nu = [nu2 x a1; nu1 x a1 + nu2 x a2] with [a1; a2] = A nu (no matrix formed)."""
    a0 = a1 = a2 = a3 = a4 = a5 = 0.0
    for j in range(6):
        a0 += A[0, j] * nu[j]
        a1 += A[1, j] * nu[j]
        a2 += A[2, j] * nu[j]
        a3 += A[3, j] * nu[j]
        a4 += A[4, j] * nu[j]
        a5 += A[5, j] * nu[j]
    u, v, w, p, q, r = nu[0], nu[1], nu[2], nu[3], nu[4], nu[5]
    out[0] = q * a2 - r * a1
    out[1] = r * a0 - p * a2
    out[2] = p * a1 - q * a0
    out[3] = (v * a2 - w * a1) + (q * a5 - r * a4)
    out[4] = (w * a0 - u * a2) + (r * a3 - p * a5)
    out[5] = (u * a1 - v * a0) + (p * a4 - q * a3)


@njit(nrt=False)
def _damping(vk, nu_r, D):
    """D(nu_r) = D_l + diag(D_q |nu_r|) (6, 6) into D for the relative velocity nu_r (6,)."""
    for i in range(6):
        for j in range(6):
            D[i, j] = vk.D_lin[i, j]
        D[i, i] += vk.D_quad[i] * abs(nu_r[i])


@njit(nrt=False)
def _restoring(W, B, r_g, r_b, phi, theta, g):
    """Restoring forces g(eta) (Fossen 2011, eq. 4.6) into g (6,)."""
    ct = math.cos(theta)
    _restoring_trig(W, B, r_g, r_b, math.sin(theta), ct * math.sin(phi), ct * math.cos(phi), g)


@njit(nrt=False)
def _restoring_trig(W, B, r_g, r_b, st, ctsf, ctcf, g):
    """g(eta) from sin(theta), cos(theta) sin(phi), cos(theta) cos(phi) (R's last row gives them)."""
    WB = W - B
    gx, gy, gz = r_g[0] * W - r_b[0] * B, r_g[1] * W - r_b[1] * B, r_g[2] * W - r_b[2] * B
    g[0] = WB * st
    g[1] = -WB * ctsf
    g[2] = -WB * ctcf
    g[3] = -gy * ctcf + gz * ctsf
    g[4] = gz * st + gx * ctcf
    g[5] = -gx * ctsf - gy * st


@njit(nrt=False)
def _nu_dot(vk, eta, nu, tau, v_c, out, work, R):
    """Body acceleration nu_dot (6,) into out for true plant ``vk`` (a VehicleKernel).

    ``v_c`` (3,) is the NED current; ``work`` (4, 6) and ``R`` (3, 3) are scratch.
    """
    _rotation(eta[3], eta[4], eta[5], R)
    _nu_dot_R(vk, R, eta, nu, tau, v_c, out, work)


@njit(nrt=False, inline="always")
def _nu_dot_R(vk, R, eta, nu, tau, v_c, out, work):
    """As `_nu_dot`, with R(eta) (3, 3) already computed (inlined into `_nu_dot` and `_rhs`)."""
    nu_r = work[0]
    rhs = work[1]
    tmp = work[2]
    vcb = work[3]  # R^T v_c
    for i in range(3):
        vcb[i] = R[0, i] * v_c[0] + R[1, i] * v_c[1] + R[2, i] * v_c[2]
    for i in range(6):
        nu_r[i] = nu[i] - vcb[i] if i < 3 else nu[i]
    # rhs = tau - C_RB(nu) nu - C_A(nu_r) nu_r - D(nu_r) nu_r - g + M_A nu_c_dot
    _coriolis_times(vk.M_rb, nu, tmp)
    for i in range(6):
        rhs[i] = tau[i] - tmp[i]
    _coriolis_times(vk.M_a, nu_r, tmp)
    for i in range(6):
        d = (vk.D_quad[i] * abs(nu_r[i]) + vk.D_lin[i, i]) * nu_r[i]
        if vk.D_lin_full:  # off-diagonal linear damping only when the vehicle has it
            for j in range(6):
                if j != i:
                    d += vk.D_lin[i, j] * nu_r[j]
        rhs[i] -= tmp[i] + d
    # restoring forces g(eta), eq. 4.6, from R's last row: -s_th = R20, c_th s_phi = R21, c_th c_phi = R22
    _restoring_trig(vk.W, vk.B, vk.r_g, vk.r_b, -R[2, 0], R[2, 1], R[2, 2], tmp)
    for i in range(6):
        rhs[i] -= tmp[i]
    # + M_A nu_c_dot, nu_c_dot = [-w x (R^T v_c); 0]
    p, q, r = nu[3], nu[4], nu[5]
    c0 = -(q * vcb[2] - r * vcb[1])
    c1 = -(r * vcb[0] - p * vcb[2])
    c2 = -(p * vcb[1] - q * vcb[0])
    for i in range(6):
        rhs[i] += vk.M_a[i, 0] * c0 + vk.M_a[i, 1] * c1 + vk.M_a[i, 2] * c2
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += vk.M_inv[i, j] * rhs[j]
        out[i] = s


@njit(nrt=False, inline="always")
def _rhs(vk, eta, nu, tau, v_c, deta, dnu, work, R):
    """Both halves of the state derivative, sharing R: deta = J(eta) nu, dnu = nu_dot (inlined
    into the plant's RK4 step, `physics.simulator._rk4`)."""
    cf, sf = math.cos(eta[3]), math.sin(eta[3])
    ct, st = math.cos(eta[4]), math.sin(eta[4])
    _rotation_trig(cf, sf, ct, st, math.cos(eta[5]), math.sin(eta[5]), R)
    for i in range(3):
        deta[i] = R[i, 0] * nu[0] + R[i, 1] * nu[1] + R[i, 2] * nu[2]
    # Theta_dot = T(phi, theta) w  (Fossen eq. 2.28)
    ctg = _safe_cos(eta[4])
    p, q, r = nu[3], nu[4], nu[5]
    a = sf * q + cf * r
    deta[3] = p + a * st / ctg
    deta[4] = cf * q - sf * r
    deta[5] = a / ctg
    _nu_dot_R(vk, R, eta, nu, tau, v_c, dnu, work)


@njit(nrt=False)
def _eta_dot(eta, nu, out, J):
    """eta_dot = J(eta) nu into out (6,); J (6, 6) is scratch."""
    _jacobian(eta, J)
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += J[i, j] * nu[j]
        out[i] = s


# ---------------------------------------------------------------------------------------------
# Public, broadcasting wrappers


@njit
def _coriolis_many(A, nu, out):
    for n in range(nu.shape[0]):
        _coriolis(A, nu[n], out[n])


@njit
def _damping_many(vk, nu_r, out):
    for n in range(nu_r.shape[0]):
        _damping(vk, nu_r[n], out[n])


@njit
def _restoring_many(vk, eta, out):
    for n in range(eta.shape[0]):
        _restoring(vk.W, vk.B, vk.r_g, vk.r_b, eta[n, 3], eta[n, 4], out[n])


@njit
def _state_derivative_many(vk, eta, nu, tau, v_c, eta_dot, nu_dot):
    work = np.empty((4, 6))
    J = np.empty((6, 6))
    R = np.empty((3, 3))
    for n in range(eta.shape[0]):
        _eta_dot(eta[n], nu[n], eta_dot[n], J)
        _nu_dot(vk, eta[n], nu[n], tau[n], v_c[n], nu_dot[n], work, R)


def coriolis_matrix(M: ArrayLike, nu: ArrayLike) -> np.ndarray:
    """Coriolis-centripetal matrix C(nu) of a symmetric mass matrix.

    Parameters
    ----------
    M : ndarray, shape (6, 6)
        Symmetric mass matrix (M_RB, M_A or their sum) [kg, kg m, kg m^2].
    nu : ndarray, shape (..., 6)
        Body velocity [u, v, w, p, q, r] (m/s, rad/s).

    Returns
    -------
    ndarray, shape (..., 6, 6)
        C(nu) = [[0, -S(a1)], [-S(a1), -S(a2)]], [a1; a2] = M nu; skew-symmetric.
    """
    M = np.ascontiguousarray(M, dtype=float)
    if M.shape != (6, 6):
        raise ValueError(f"M: expected shape (6, 6), got {M.shape}")
    v, lead = as_batch(nu, 6, "nu")
    out = np.empty((v.shape[0], 6, 6))
    _coriolis_many(M, v, out)
    return out.reshape(lead + (6, 6))


def damping_matrix(vehicle: VehicleLike, nu_r: ArrayLike) -> np.ndarray:
    """D(nu_r) = D_l + diag(D_q |nu_r|): (..., 6) relative velocity -> (..., 6, 6)."""
    vk = load_vehicle(vehicle).kernel()
    v, lead = as_batch(nu_r, 6, "nu_r")
    out = np.empty((v.shape[0], 6, 6))
    _damping_many(vk, v, out)
    return out.reshape(lead + (6, 6))


def restoring_forces(vehicle: VehicleLike, eta: ArrayLike) -> np.ndarray:
    """Restoring forces and moments g(eta) (weight and buoyancy): (..., 6) -> (..., 6) [N, N m]."""
    vk = load_vehicle(vehicle).kernel()
    e, lead = as_batch(eta, 6, "eta")
    out = np.empty_like(e)
    _restoring_many(vk, e, out)
    return out.reshape(lead + (6,))


def state_derivative(
    vehicle: VehicleLike, eta: ArrayLike, nu: ArrayLike, tau: ArrayLike, current: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """State derivative of the plant.

    Parameters
    ----------
    vehicle : Vehicle
    eta : ndarray, shape (..., 6)
        NED position and zyx Euler angles (m, rad).
    nu : ndarray, shape (..., 6)
        Body velocity (m/s, rad/s).
    tau : ndarray, shape (..., 6)
        Body wrench applied to the vehicle (N, N m).
    current : ndarray, shape (..., 3), optional
        Irrotational NED current velocity v_c (m/s); zero if omitted.

    Returns
    -------
    eta_dot, nu_dot : ndarray, shape (..., 6)
    """
    vk = load_vehicle(vehicle).kernel()  # a Vehicle, a built-in name or a TOML path, like elsewhere
    e, lead = as_batch(eta, 6, "eta")
    shape = lead
    v, _ = as_batch(np.broadcast_to(nu, shape + (6,)), 6, "nu")
    t, _ = as_batch(np.broadcast_to(tau, shape + (6,)), 6, "tau")
    c = (
        np.zeros((e.shape[0], 3))
        if current is None
        else as_batch(np.broadcast_to(current, shape + (3,)), 3, "current")[0]
    )
    eta_dot, nu_dot = np.empty_like(e), np.empty_like(e)
    _state_derivative_many(vk, e, v, t, c, eta_dot, nu_dot)
    return eta_dot.reshape(shape + (6,)), nu_dot.reshape(shape + (6,))
