"""Linearisation of the plant at a point, for control design (docs/deployment.md §8).

    A, B = linearize(vehicle, eta, nu, input="wrench")       # x = [eta, nu] (12,), u = tau (6,)
    A, B = linearize(vehicle, eta, nu, input="thrusters")    # u = thruster forces f (n,), tau = B_thr f
    sys = linearize(vehicle, eta, nu, as_statespace=True)    # a python-control StateSpace (extra 'control')

x_dot = f(x, u) = [J(eta) nu; nu_dot(eta, nu, tau, v_c)] is `dynamics.state_derivative`
(docs/vehicle_model.md §8); A = df/dx, B = df/du at (x, u), which need not be an equilibrium.
The thruster input is the force each thruster produces: the rotor lag and the saturation of the
thruster chain (docs/vehicle_model.md §9) are not part of this model.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .dynamics import state_derivative
from .kinematics import check_pose, rotation
from .vehicle import VehicleLike, load_vehicle

__all__ = ["STATE_NAMES", "linearize"]

STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")
WRENCH_NAMES = ("X", "Y", "Z", "K", "M", "N")

# Central differences: truncation O(h^2 f''') against rounding O(eps f / h) is balanced at
# h ~ eps^(1/3) ~ 6e-6 times the variable's scale (1 m, 1 rad, 1 m/s: the plant's variables are
# O(1) in SI units), which leaves errors ~1e-10 relative on the smooth terms.
_H = float(np.finfo(float).eps ** (1 / 3))


def _vec(x: ArrayLike, n: int, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected {n} finite numbers, got shape {a.shape}")
    return a


def _nu_r(vehicle, x: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Relative velocity nu_r = nu - [R(eta)^T v_c; 0] of states x (k, 12) -> (k, 6)."""
    R = rotation(x[:, 3:6])
    out = x[:, 6:].copy()
    out[:, :3] -= np.einsum("kji,j->ki", R, current)
    return out


def linearize(
    vehicle: VehicleLike,
    eta: ArrayLike,
    nu: ArrayLike,
    input: str = "wrench",
    *,
    current: ArrayLike | None = None,
    as_statespace: bool = False,
) -> Any:
    """The plant's Jacobians (A, B) at a state, for a wrench or thruster-force input.

    Parameters
    ----------
    vehicle : Vehicle, a built-in name or a TOML path
    eta, nu : array_like, shape (6,)
        The point: NED pose (m, zyx Euler rad) and body velocity (FRD m/s, rad/s).
    input : {"wrench", "thrusters"}
        u = the body wrench tau (6,) [N, N m], or the thruster forces f (n,) [N] with tau = B_thr f.
    current : array_like, shape (3,), optional
        NED current v_c (m/s), constant; zero if omitted.
    as_statespace : bool
        Return a python-control ``StateSpace`` (C = I (12), D = 0) with named states and inputs
        instead of (A, B). Needs the optional extra ``control`` (python-control >= 0.10).

    Returns
    -------
    A : ndarray, shape (12, 12)
        d x_dot / d x with x = [eta, nu] (units of x_dot over units of x). The plant is affine in
        the input (M nu_dot = tau - ..., docs/vehicle_model.md §8), so A and B do not depend on
        the input at the point: there is no u argument.
    B : ndarray, shape (12, 6) or (12, n)
        d x_dot / d u (zero in the eta rows).
    """
    v = load_vehicle(vehicle)
    e = _vec(eta, 6, "eta")
    check_pose(e, "eta")  # T(eta) is singular at pitch +-90 deg
    n_in = {"wrench": 6, "thrusters": v.n_thrusters}.get(input)
    if n_in is None:
        raise ValueError(f"input must be 'wrench' or 'thrusters', got {input!r}")
    if n_in == 0:
        raise ValueError(f"vehicle {v.name!r} has no thrusters: use input='wrench'")
    tau0 = np.zeros(6)
    vc = np.zeros(3) if current is None else _vec(current, 3, "current")
    x0 = np.concatenate([e, _vec(nu, 6, "nu")])

    # A: all 24 perturbed states in one batched call of the compiled kernel
    h = _H * np.maximum(1.0, np.abs(x0))
    xs = np.concatenate([x0 + np.diag(h), x0 - np.diag(h)])  # (24, 12)
    eta_dot, nu_dot = state_derivative(v, xs[:, :6], xs[:, 6:], tau0, current=vc)
    f = np.concatenate([eta_dot, nu_dot], axis=1)
    A = ((f[:12] - f[12:]) / (2 * h[:, None])).T  # row k of the quotient: d f / d x_k
    # The quadratic damping D_q |nu_r| nu_r is C^1 but not C^2 where a component of nu_r is 0 (at
    # rest, say): there the difference quotient of q(y) = |y| y is off by D_q (h - |y|)^2 / h. Its
    # exact derivative 2 |y| dy/dx replaces it (docs/vehicle_model.md §5); nu_r is smooth in x.
    y0, yp, ym = _nu_r(v, x0[None], vc)[0], _nu_r(v, xs[:12], vc), _nu_r(v, xs[12:], vc)
    dy = (yp - ym) / (2 * h[:, None])  # (12 states, 6): d nu_r / dx
    dq_fd = (np.abs(yp) * yp - np.abs(ym) * ym) / (2 * h[:, None])
    dq = 2 * np.abs(y0)[None, :] * dy
    A[6:, :] += v.M_inv @ (v.D_quad[:, None] * (dq_fd - dq).T)

    # B: nu_dot = M^-1 (tau - ...) is affine in tau (docs/vehicle_model.md §8), so the central
    # difference is exact for any step; 1 N (N m) is far above rounding
    ht = np.ones(6)
    taus = np.concatenate([tau0 + np.diag(ht), tau0 - np.diag(ht)])
    eta_dot, nu_dot = state_derivative(v, np.tile(x0[:6], (12, 1)), x0[6:], taus, current=vc)
    fb = np.concatenate([eta_dot, nu_dot], axis=1)
    Bw = ((fb[:6] - fb[6:]) / (2 * ht[:, None])).T
    Bm = Bw if input == "wrench" else Bw @ v.allocation
    if not as_statespace:
        return A, Bm
    try:
        import control as ct
    except ImportError:
        raise ImportError("as_statespace needs python-control: pip install 'uuvpid[control]'") from None
    inputs = list(WRENCH_NAMES) if input == "wrench" else [f"f{i}" for i in range(n_in)]
    return ct.ss(
        A,
        Bm,
        np.eye(12),
        np.zeros((12, n_in)),
        states=list(STATE_NAMES),
        inputs=inputs,
        outputs=list(STATE_NAMES),
        name=f"{v.name}_linear",
    )
