"""Kinematics: rotation R(Theta), Euler-rate matrix T(Theta), J(eta) and inverses, angle wrapping.

Conventions: earth NED, body FRD, zyx Euler angles Theta = [phi, theta, psi] (Fossen 2011, §2.2).

    R = Rz(psi) Ry(theta) Rx(phi)            (body -> NED), eq. 2.18
    T = [[1, s_phi t_th, c_phi t_th], [0, c_phi, -s_phi], [0, s_phi/c_th, c_phi/c_th]], eq. 2.28
    J(eta) = blockdiag(R, T),  J^-1 = blockdiag(R^T, T^-1),
    T^-1 = [[1, 0, -s_th], [0, c_phi, c_th s_phi], [0, -s_phi, c_th c_phi]]   (smooth everywhere)

The underscore functions are the compiled scalar kernels (one vehicle, output arrays passed in);
the public functions broadcast over leading dimensions by looping those same kernels.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .._jit import njit
from .angles import TWO_PI, wrap

__all__ = [
    "POSE_COS_MIN",
    "check_pose",
    "euler_rate_matrix",
    "euler_rate_matrix_inv",
    "jacobian",
    "jacobian_inv",
    "rotation",
    "wrap",
]

_TWO_PI = TWO_PI
_COS_MIN = 1e-9  # guards 1/cos(theta) at theta = +-90 deg, where T is singular


@njit(nrt=False, inline="always")
def _wrap(a):
    """Wrap an angle to (-pi, pi]."""
    return a - _TWO_PI * math.ceil((a - math.pi) / _TWO_PI)


@njit(nrt=False)
def _rotation(phi, theta, psi, R):
    """R(phi, theta, psi) body -> NED into R (3, 3)."""
    _rotation_trig(
        math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), math.cos(psi), math.sin(psi), R
    )


@njit(nrt=False)
def _rotation_trig(cf, sf, ct, st, cp, sp, R):
    """R from the cosines and sines of phi, theta, psi (shared with callers that need them too)."""
    R[0, 0] = cp * ct
    R[0, 1] = -sp * cf + cp * st * sf
    R[0, 2] = sp * sf + cp * cf * st
    R[1, 0] = sp * ct
    R[1, 1] = cp * cf + sf * st * sp
    R[1, 2] = -cp * sf + st * sp * cf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf


@njit(nrt=False, inline="always")
def _clamp_cos(c):
    """cos theta kept at least _COS_MIN away from 0 (T(eta) divides by it)."""
    if abs(c) < _COS_MIN:
        c = _COS_MIN if c >= 0.0 else -_COS_MIN
    return c


@njit(nrt=False, inline="always")
def _safe_cos(theta):
    return _clamp_cos(math.cos(theta))


@njit(nrt=False, inline="always")
def _euler_rate_trig(cf, sf, ct, st, T):
    """T(phi, theta) into T (3, 3) from cos/sin phi, cos theta (clamped away from 0), sin theta."""
    tt = st / ct
    T[0, 0] = 1.0
    T[0, 1] = sf * tt
    T[0, 2] = cf * tt
    T[1, 0] = 0.0
    T[1, 1] = cf
    T[1, 2] = -sf
    T[2, 0] = 0.0
    T[2, 1] = sf / ct
    T[2, 2] = cf / ct


@njit(nrt=False, inline="always")
def _euler_rate_inv_trig(cf, sf, ct, st, Ti):
    """T^-1(phi, theta) into Ti (3, 3) from cos/sin phi and cos/sin theta."""
    Ti[0, 0] = 1.0
    Ti[0, 1] = 0.0
    Ti[0, 2] = -st
    Ti[1, 0] = 0.0
    Ti[1, 1] = cf
    Ti[1, 2] = ct * sf
    Ti[2, 0] = 0.0
    Ti[2, 1] = -sf
    Ti[2, 2] = ct * cf


@njit(nrt=False)
def _euler_rate(phi, theta, T):
    """T(phi, theta) into T (3, 3): Theta_dot = T omega."""
    _euler_rate_trig(math.cos(phi), math.sin(phi), _safe_cos(theta), math.sin(theta), T)


@njit(nrt=False)
def _euler_rate_inv(phi, theta, Ti):
    """T^-1(phi, theta) into Ti (3, 3): omega = T^-1 Theta_dot."""
    _euler_rate_inv_trig(math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta), Ti)


@njit(nrt=False)
def _jacobian_trig(cf, sf, ct, st, cp, sp, J):
    """J = blockdiag(R, T) (6, 6) from the cosines and sines of phi, theta, psi."""
    J[:, :] = 0.0
    _rotation_trig(cf, sf, ct, st, cp, sp, J[:3, :3])
    _euler_rate_trig(cf, sf, _clamp_cos(ct), st, J[3:, 3:])


@njit(nrt=False)
def _jacobian_inv_trig(cf, sf, ct, st, cp, sp, Ji):
    """J^-1 = blockdiag(R^T, T^-1) (6, 6) from the cosines and sines of phi, theta, psi."""
    Ji[:, :] = 0.0
    _rotation_trig(cf, sf, ct, st, cp, sp, Ji[3:, 3:])  # scratch, overwritten below
    for i in range(3):
        for j in range(3):
            Ji[i, j] = Ji[3 + j, 3 + i]
    _euler_rate_inv_trig(cf, sf, ct, st, Ji[3:, 3:])


@njit(nrt=False)
def _jacobian(eta, J):
    """J(eta) = blockdiag(R, T) into J (6, 6)."""
    _jacobian_trig(
        math.cos(eta[3]), math.sin(eta[3]), math.cos(eta[4]), math.sin(eta[4]), math.cos(eta[5]),
        math.sin(eta[5]), J,
    )  # fmt: skip


@njit(nrt=False)
def _jacobian_inv(eta, Ji):
    """J^-1(eta) = blockdiag(R^T, T^-1) into Ji (6, 6)."""
    _jacobian_inv_trig(
        math.cos(eta[3]), math.sin(eta[3]), math.cos(eta[4]), math.sin(eta[4]), math.cos(eta[5]),
        math.sin(eta[5]), Ji,
    )  # fmt: skip


@njit(nrt=False)
def _jacobian_inv_derivatives(eta, dJi):
    """dJ^-1/d eta_i for i = phi, theta, psi into dJi (3, 6, 6) (zero for x, y, z).

    dR/dphi = R S(e1), dR/dtheta = R S(Rx(phi)^T e2), dR/dpsi = S(e3) R; the T^-1 blocks are
    differentiated entry by entry (docs/lyapunov.md §2.2).
    """
    phi, theta, psi = eta[3], eta[4], eta[5]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    dJi[:, :, :] = 0.0
    # d R / d angle from R = Rz Ry Rx, written transposed straight into the R^T block of J^-1
    # d/dphi
    dJi[0, 1, 0] = sp * sf + cp * st * cf
    dJi[0, 2, 0] = sp * cf - cp * sf * st
    dJi[0, 1, 1] = -cp * sf + cf * st * sp
    dJi[0, 2, 1] = -cp * cf - st * sp * sf
    dJi[0, 1, 2] = ct * cf
    dJi[0, 2, 2] = -ct * sf
    # d/dtheta
    dJi[1, 0, 0] = -cp * st
    dJi[1, 1, 0] = cp * ct * sf
    dJi[1, 2, 0] = cp * cf * ct
    dJi[1, 0, 1] = -sp * st
    dJi[1, 1, 1] = sf * ct * sp
    dJi[1, 2, 1] = ct * sp * cf
    dJi[1, 0, 2] = -ct
    dJi[1, 1, 2] = -st * sf
    dJi[1, 2, 2] = -st * cf
    # d/dpsi
    dJi[2, 0, 0] = -sp * ct
    dJi[2, 1, 0] = -cp * cf - sp * st * sf
    dJi[2, 2, 0] = cp * sf - sp * cf * st
    dJi[2, 0, 1] = cp * ct
    dJi[2, 1, 1] = -sp * cf + sf * st * cp
    dJi[2, 2, 1] = sp * sf + st * cp * cf
    # d T^-1 / dphi
    dJi[0, 4, 4] = -sf
    dJi[0, 4, 5] = ct * cf
    dJi[0, 5, 4] = -cf
    dJi[0, 5, 5] = -ct * sf
    # d T^-1 / dtheta
    dJi[1, 3, 5] = -ct
    dJi[1, 4, 5] = -st * sf
    dJi[1, 5, 5] = -st * cf


# ---------------------------------------------------------------------------------------------
# Public, broadcasting wrappers


@njit
def _rotation_many(a, out):
    for n in range(a.shape[0]):
        _rotation(a[n, 0], a[n, 1], a[n, 2], out[n])


@njit
def _euler_rate_many(a, out, inverse):
    for n in range(a.shape[0]):
        if inverse:
            _euler_rate_inv(a[n, 0], a[n, 1], out[n])
        else:
            _euler_rate(a[n, 0], a[n, 1], out[n])


@njit
def _jacobian_many(eta, out, inverse):
    for n in range(eta.shape[0]):
        if inverse:
            _jacobian_inv(eta[n], out[n])
        else:
            _jacobian(eta[n], out[n])


def _brief(x: object, n: int = 60) -> str:
    r = repr(x)
    return r if len(r) <= n else r[: n - 3] + "..."


def broadcast(x: ArrayLike, shape: tuple[int, ...], name: str) -> np.ndarray:
    """``np.broadcast_to(x, shape)`` whose error names the argument."""
    try:
        return np.broadcast_to(np.asarray(x, dtype=float), shape)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(
            f"{name}: expected numbers broadcastable to shape {shape}, got {_brief(x)}"
        ) from None


def as_batch(x: ArrayLike, last: int, name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """Check ``x[..., last]``, reject NaN, return it as contiguous float64 (N, last) and the lead shape."""
    if isinstance(x, (str, bytes)):
        raise ValueError(f"{name}: expected numbers of shape (..., {last}), got {_brief(x)}")
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name}: expected numbers of shape (..., {last}), got {_brief(x)}") from None
    if a.ndim == 0 or a.shape[-1] != last:
        raise ValueError(f"{name}: expected shape (..., {last}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    # C-ordered and writable: a read-only view (np.broadcast_to) would compile another
    # specialisation of every kernel it reaches; a writable C array passes as it is
    return np.require(a.reshape(-1, last), float, ["C", "W"]), a.shape[:-1]


POSE_COS_MIN = 1e-3  # |cos(pitch)| below this (within ~0.057 deg of +-90 deg) is refused as a pose


def check_pose(eta: ArrayLike, name: str = "eta0") -> tuple[np.ndarray, tuple[int, ...]]:
    """The pose guard: ``eta`` (..., 6) finite, pitch not within ~0.06 deg of +-90 deg.

    At pitch = +-90 deg the zyx Euler angles are singular (T(Theta) has 1/cos(theta)), so a
    simulation cannot start there. Returns ``as_batch(eta, 6, name)``; raises one ValueError
    naming ``name`` otherwise.
    """
    if isinstance(eta, (str, bytes)):
        raise ValueError(f"{name}: expected 6 numbers (x, y, z, phi, theta, psi), got {_brief(eta)}")
    try:
        e, lead = as_batch(eta, 6, name)
    except (TypeError, OverflowError):
        raise ValueError(f"{name}: expected numbers of shape (..., 6), got {_brief(eta)}") from None
    if np.any(np.abs(np.cos(e[:, 4])) < POSE_COS_MIN):
        raise ValueError(f"{name}: pitch within 0.06 deg of +-90 deg, where the Euler angles are singular")
    return e, lead


def rotation(angles: ArrayLike) -> np.ndarray:
    """Rotation matrix body -> NED: (..., 3) Euler angles [phi, theta, psi] (rad) -> (..., 3, 3)."""
    a, lead = as_batch(angles, 3, "angles")
    out = np.empty((a.shape[0], 3, 3))
    _rotation_many(a, out)
    return out.reshape(lead + (3, 3))


def euler_rate_matrix(angles: ArrayLike) -> np.ndarray:
    """T(phi, theta) with Theta_dot = T omega: (..., 3) -> (..., 3, 3). Singular at theta = +-pi/2."""
    a, lead = as_batch(angles, 3, "angles")
    out = np.empty((a.shape[0], 3, 3))
    _euler_rate_many(a, out, False)
    return out.reshape(lead + (3, 3))


def euler_rate_matrix_inv(angles: ArrayLike) -> np.ndarray:
    """T^-1(phi, theta): (..., 3) -> (..., 3, 3)."""
    a, lead = as_batch(angles, 3, "angles")
    out = np.empty((a.shape[0], 3, 3))
    _euler_rate_many(a, out, True)
    return out.reshape(lead + (3, 3))


def jacobian(eta: ArrayLike) -> np.ndarray:
    """J(eta) = blockdiag(R, T) with eta_dot = J nu: (..., 6) -> (..., 6, 6)."""
    e, lead = as_batch(eta, 6, "eta")
    out = np.empty((e.shape[0], 6, 6))
    _jacobian_many(e, out, False)
    return out.reshape(lead + (6, 6))


def jacobian_inv(eta: ArrayLike) -> np.ndarray:
    """J^-1(eta) = blockdiag(R^T, T^-1): (..., 6) -> (..., 6, 6)."""
    e, lead = as_batch(eta, 6, "eta")
    out = np.empty((e.shape[0], 6, 6))
    _jacobian_many(e, out, True)
    return out.reshape(lead + (6, 6))
