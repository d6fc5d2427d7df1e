"""The paper's Lyapunov gain map and the stability analysis (docs/lyapunov.md, "Decisions" §9).

Gain map, recomputed every control step from the measured pose (paper eq. "sol"):

    M_eta = J^-T M J^-1,   S = sum_{i=phi,theta,psi} wrap(eta_i) dM_eta/deta_i
    M_i = P diag(Lambda_i) P^-1                      (naive PID: M_i given directly)
    kd = M_eta + M1,  ki = M2,  kp = kd + (2/alpha) ki + M3
    alpha = min(alpha4*, 1) exp(-eps)                ("corrected", default)
    alpha = max_ij |-kd / (-kd - 2 M_eta + S)| + eps ("paper": elementwise; violates c4 by design)

alpha4* = 1 / lmax(A^-1/2 B A^-1/2) with A = sym(kd)/2, B = A + M_eta - S/2 is the largest alpha for
which constraint 4 holds (docs/lyapunov.md §6); eps is clipped to [-30, 10] for numerical safety.

Lyapunov state x_L = [p, eta_tilde, z], eta_tilde = eta (angles wrapped), z = -I (the paper's
integral with the sign that makes V work, docs/lyapunov.md §3.2):

    V = 1/2 nu^T M nu + alpha nu^T M J^-1 eta_tilde + 1/2 eta_tilde^T sym(kp) eta_tilde
        + eta_tilde^T sym(ki) z + alpha/2 z^T sym(ki) z

and V_dot is its exact Lie derivative with the gains frozen over the step (docs/lyapunov.md §4), using the
plant's nu_dot. Constraint margins (rigorous check, docs/lyapunov.md §5): c1..c3 = lmin sym(M1..M3),
c4 = lmin sym(1/2 (1 - alpha) kd - alpha M_eta + alpha/2 S), c5 = alpha.

M is the controller's model (its own `Vehicle`); nu_dot comes from the true plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._jit import njit
from ..constants import (
    ALPHA_MODES,
    ALPHA_PAPER,
    CERT_EPS_MIN,
    CERT_LAMBDA_MIN,
    EPS_MAX,
    EPS_MIN,
    N_ACTION,
    NAIVE_EPS,
    P_KINDS,
    RIGOROUS_TOL,
)
from ..physics.kernels import jacobian as _jacobian
from ..physics.kernels import jacobian_inv as _jacobian_inv
from ..physics.kernels import jacobian_inv_derivatives as _jacobian_inv_derivatives
from ..physics.kernels import wrap_angle as _wrap
from ..physics.kinematics import as_batch
from ..physics.vehicle import load_vehicle
from .eig import _eigvalsh_max

__all__ = [
    "Gains",
    "N_GW",
    "constraint_margins",
    "gains_from_action",
    "lyapunov_derivative",
    "lyapunov_function",
    "make_P",
    "mass_matrix_ned",
    "mass_matrix_ned_derivatives",
    "naive_gains",
    "naive_matrices",
    "random_P",
    "certified_action",
    "certified_raw",
    "ALPHA_MODES",
    "CERT_LAMBDA_MIN",
    "CERT_EPS_MIN",
    "P_KINDS",
    "RIGOROUS_TOL",
]


# The certified parameterisation (docs/tuning.md §2): Lambda_i = CERT_LAMBDA_MIN + softplus(a),
# eps = CERT_EPS_MIN + softplus(a_eps), with an orthogonal P (or P = I). Then, at every step,
# c1..c3 >= CERT_LAMBDA_MIN, c4 >= (1 - exp(-CERT_EPS_MIN)) CERT_LAMBDA_MIN / 2 and c5 = alpha > 0.
CERT_FLOOR = np.array([CERT_LAMBDA_MIN] * (N_ACTION - 1) + [CERT_EPS_MIN])


def naive_matrices() -> np.ndarray:
    """The naive PID's M1 = M2 = M3 = (0.5 - 1e-5) I + 1e-5 ones(6, 6); returns (3, 6, 6)."""
    m = (0.5 - 1e-5) * np.eye(6) + 1e-5 * np.ones((6, 6))
    return np.stack([m, m, m])


def random_P(rng: np.random.Generator, max_cond: float = 1e3, max_draws: int = 10_000) -> np.ndarray:
    """The fixed positive invertible P (6, 6): U(0, 1) entries, redrawn while cond(P) > max_cond."""
    for _ in range(max_draws):
        P = rng.uniform(0.0, 1.0, (6, 6))
        if np.linalg.cond(P) <= max_cond:
            return P
    raise ValueError(
        f"P_max_cond = {max_cond:g}: no U(0, 1) matrix with a condition number that "
        f"small in {max_draws} draws (their median is ~40; use >= 100)"
    )


def make_P(kind: str = "uniform", seed: int = 0, max_cond: float = 1e3) -> np.ndarray:
    """The gain map's fixed P (6, 6).

    ``uniform`` (the paper's): U(0, 1) entries from ``default_rng(seed)``, redrawn while
    cond(P) > max_cond. ``orthogonal``: a random orthogonal matrix (QR of a Gaussian, signs fixed),
    for which P diag(Lambda) P^-1 is symmetric, so Lambda > 0 makes c1..c3 hold exactly.
    ``identity``: P = I (M_i = diag(Lambda_i)).
    """
    if kind not in P_KINDS:
        raise ValueError(f"P_kind must be one of {', '.join(P_KINDS)}, got {kind!r}")
    if kind == "identity":
        return np.eye(6)
    rng = np.random.default_rng(seed)
    if kind == "orthogonal":
        Q, Rq = np.linalg.qr(rng.standard_normal((6, 6)))
        return Q * np.sign(np.diag(Rq))
    return random_P(rng, max_cond)


def certified_action(raw) -> np.ndarray:
    """The certified map (..., 19) -> (..., 19): CERT_FLOOR + softplus(raw), elementwise."""
    return CERT_FLOOR + np.logaddexp(0.0, np.asarray(raw, dtype=float))


def certified_raw(action) -> np.ndarray:
    """Inverse of `certified_action`; parameters at or below the floor map to the floor + 1e-9."""
    d = np.maximum(np.asarray(action, dtype=float) - CERT_FLOOR, 1e-9)
    return d + np.log(-np.expm1(-d))  # log(exp(d) - 1), stable for small and large d


# ---------------------------------------------------------------------------------------------
# Small dense helpers (6x6, no allocation)


# The 6x6 products below form one row of the result at a time in six accumulators: six
# independent chains of adds, where one dot product after another would wait on each add. Each
# entry still sums k = 0, 1, ..., 5 in order from 0.0, so the rounding is that of a plain loop.


@njit(nrt=False)
def _mm(A, B, out):
    """out = A @ B for 6x6 A, B."""
    for i in range(6):
        s0 = s1 = s2 = s3 = s4 = s5 = 0.0
        for k in range(6):
            a = A[i, k]
            s0 += a * B[k, 0]
            s1 += a * B[k, 1]
            s2 += a * B[k, 2]
            s3 += a * B[k, 3]
            s4 += a * B[k, 4]
            s5 += a * B[k, 5]
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5] = s0, s1, s2, s3, s4, s5


@njit(nrt=False)
def _mtm(A, B, out):
    """out = A^T @ B for 6x6 A, B."""
    for i in range(6):
        s0 = s1 = s2 = s3 = s4 = s5 = 0.0
        for k in range(6):
            a = A[k, i]
            s0 += a * B[k, 0]
            s1 += a * B[k, 1]
            s2 += a * B[k, 2]
            s3 += a * B[k, 3]
            s4 += a * B[k, 4]
            s5 += a * B[k, 5]
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5] = s0, s1, s2, s3, s4, s5


@njit(nrt=False, inline="always")
def _quad(x, A, y):
    """x^T A y."""
    s = 0.0
    for i in range(A.shape[0]):
        r = 0.0
        for j in range(A.shape[1]):
            r += A[i, j] * y[j]
        s += x[i] * r
    return s


@njit(nrt=False, inline="always")
def _sym_quad(x, A, y):
    """x^T sym(A) y."""
    return 0.5 * (_quad(x, A, y) + _quad(y, A, x))


@njit(nrt=False)
def _cholesky(A, L):
    """Lower Cholesky factor of the symmetric part of A into L; False if not positive definite."""
    n = A.shape[0]
    for j in range(n):
        s = 0.5 * (A[j, j] + A[j, j])
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = 0.5 * (A[i, j] + A[j, i])
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / L[j, j]
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(nrt=False)
def _lmin_sym(A, tmp, w):
    """Smallest eigenvalue of sym(A); tmp (6, 6) and w (4, 6) are scratch."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            tmp[i, j] = -0.5 * (A[i, j] + A[j, i])
    return -_eigvalsh_max(tmp, w)


# ---------------------------------------------------------------------------------------------
# The gain workspace gw (N_GW, 6, 6) of one vehicle (docs/architecture.md §4), shared by the gain
# map and Lyapunov kernels below, the control law (controllers._control) and the closed loop.
# Numba compiles module-level integers in as constants, so a named slot costs nothing.
GW_JINV = 0  # J^-1(eta) of the pose evaluated (_mass_ned, _V_many and the loop write it)
GW_M_ETA = 1  # M_eta = J^-T M J^-1, M the controller's model
GW_S = 2  # S = sum_a wrap(eta_a) dM_eta/deta_a, a = phi, theta, psi
GW_KD = 3  # kd = M_eta + M1
GW_KI = 4  # ki = M2
GW_KP = 5  # kp = kd + (2 / alpha) ki + M3
GW_M1 = 6  # M1, M2, M3: fixed, or P diag(Lambda_i) P^-1 of the action; the inputs of _gains
GW_M2 = 7
GW_M3 = 8
GW_TMP = 9  # scratch: M J^-1 (_mass_ned, _dM_many), the Cholesky factor L (_alpha), the
#             symmetrised copy for eigvalsh (_lmin_sym in _margins), dJ^-1/dt (_V_dot)
GW_X = 10  # scratch: dJ^-1/deta_a^T M J^-1 (_mass_ned, _dM_many), the pencil matrix C (_alpha),
#            the c4 matrix (_margins)
GW_J = 11  # J(eta) of the control law (the metrics use it as scratch once the command is formed)
GW_VEC = 12  # scratch rows: the eigensolver's work (rows 0-3)
GW_B = 13  # scratch: the pencil's second matrix B (_alpha)
N_GW = 14
# gw[GW_M_ETA:GW_M3 + 1] is one step's gains in this order: what _gains_many returns and
# _V_many, _margins_many take back. dJi (3, 6, 6), dJ^-1/deta_a, is a separate array.
_GAIN_FIELDS = ("M_eta", "S", "kd", "ki", "kp", "M1", "M2", "M3")


@njit(nrt=False)
def _mass_ned(M, eta, gw, dJi, with_S, jinv_ready):
    """M_eta and, if with_S, S at eta; writes GW_JINV (unless ``jinv_ready``: it holds J^-1(eta)
    already), GW_M_ETA, GW_TMP and (with_S) GW_S, GW_X."""
    Ji, Me, S, tmp, X = gw[GW_JINV], gw[GW_M_ETA], gw[GW_S], gw[GW_TMP], gw[GW_X]
    if not jinv_ready:
        _jacobian_inv(eta, Ji)
    _mm(M, Ji, tmp)
    _mtm(Ji, tmp, Me)
    if with_S:
        _jacobian_inv_derivatives(eta, dJi)
        S[:, :] = 0.0
        for a in range(3):
            _mtm(dJi[a], tmp, X)  # dJi^T M Ji; dM_eta = X + X^T (M symmetric)
            w = _wrap(eta[3 + a])
            for i in range(6):
                for j in range(6):
                    S[i, j] += w * (X[i, j] + X[j, i])


@njit(nrt=False)
def _alpha(gw, eps, mode):
    """alpha by the corrected or the paper formula.

    Reads GW_KD, GW_M_ETA, GW_S; the corrected formula overwrites GW_TMP, GW_X, GW_B and GW_VEC.
    """
    Me, S, kd, L, C = gw[GW_M_ETA], gw[GW_S], gw[GW_KD], gw[GW_TMP], gw[GW_X]
    if mode == ALPHA_PAPER:  # paper: elementwise ratio, max-abs, + eps
        a = 0.0
        for i in range(6):
            for j in range(6):
                den = -kd[i, j] - 2.0 * Me[i, j] + S[i, j]
                if den != 0.0:
                    a = max(a, abs(-kd[i, j] / den))
        a += eps
        if abs(a) < 1e-12:  # keep 2 / alpha finite; c5 = alpha still reports the failure
            a = 1e-12 if a >= 0.0 else -1e-12
        return a
    e = min(max(eps, EPS_MIN), EPS_MAX)
    Bm = gw[GW_B]
    for i in range(6):
        for j in range(6):
            Bm[i, j] = 0.25 * (kd[i, j] + kd[j, i]) + 0.5 * (Me[i, j] + Me[j, i]) - 0.25 * (S[i, j] + S[j, i])
    Am = C
    for i in range(6):
        for j in range(6):
            Am[i, j] = 0.25 * (kd[i, j] + kd[j, i])
    amax = 1.0
    if _cholesky(Am, L):
        # C = L^-1 Bm L^-T by two triangular solves; lmax(C) is the pencil's largest eigenvalue
        for j in range(6):  # Y = L^-1 Bm  (column j)
            for i in range(6):
                s = Bm[i, j]
                for k in range(i):
                    s -= L[i, k] * C[k, j]
                C[i, j] = s / L[i, i]
        for i in range(6):  # C <- C L^-T, row i: solve L x = C[i]^T
            for j in range(6):
                s = C[i, j]
                for k in range(j):
                    s -= L[j, k] * Bm[i, k]
                Bm[i, j] = s / L[j, j]
        for i in range(6):
            for j in range(6):
                C[i, j] = 0.5 * (Bm[i, j] + Bm[j, i])
        lmax = _eigvalsh_max(C, gw[GW_VEC, :4])
        if lmax != lmax:  # non-finite gains: alpha NaN, and so the command
            return np.nan
        if lmax > 1.0:
            amax = 1.0 / lmax
    return amax * math.exp(-e)


@njit(nrt=False)
def _fill_from_lambda(P, Pinv, lam, out):
    """out = P diag(lam) P^-1 (6x6; row by row in six accumulators, as `_mm`)."""
    for i in range(6):
        s0 = s1 = s2 = s3 = s4 = s5 = 0.0
        for k in range(6):
            a = P[i, k] * lam[k]
            s0 += a * Pinv[k, 0]
            s1 += a * Pinv[k, 1]
            s2 += a * Pinv[k, 2]
            s3 += a * Pinv[k, 3]
            s4 += a * Pinv[k, 4]
            s5 += a * Pinv[k, 5]
        out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5] = s0, s1, s2, s3, s4, s5


@njit(nrt=False)
def _gains(M, eta, gw, dJi, eps, mode, jinv_ready):
    """The gains at eta from GW_M1..GW_M3; returns alpha.

    Writes GW_JINV (unless ``jinv_ready``: the caller put J^-1(eta) there), GW_M_ETA, GW_S,
    GW_KD, GW_KI, GW_KP (the gains) and GW_TMP, GW_X, GW_B (scratch).
    """
    _mass_ned(M, eta, gw, dJi, True, jinv_ready)
    Me, kd, ki, kp = gw[GW_M_ETA], gw[GW_KD], gw[GW_KI], gw[GW_KP]
    M1, M2, M3 = gw[GW_M1], gw[GW_M2], gw[GW_M3]
    for i in range(6):
        for j in range(6):
            kd[i, j] = Me[i, j] + M1[i, j]
            ki[i, j] = M2[i, j]
    alpha = _alpha(gw, eps, mode)
    for i in range(6):
        for j in range(6):
            kp[i, j] = kd[i, j] + (2.0 / alpha) * ki[i, j] + M3[i, j]
    return alpha


@njit(nrt=False)
def _margins(gw, alpha, out):
    """The five constraint margins c1..c5 into out (5,).

    Reads GW_M1..GW_M3, GW_KD, GW_M_ETA, GW_S; overwrites GW_TMP, GW_X, GW_VEC.
    """
    Me, S, kd, tmp, X, w = gw[GW_M_ETA], gw[GW_S], gw[GW_KD], gw[GW_TMP], gw[GW_X], gw[GW_VEC]
    out[0] = _lmin_sym(gw[GW_M1], tmp, w)
    out[1] = _lmin_sym(gw[GW_M2], tmp, w)
    out[2] = _lmin_sym(gw[GW_M3], tmp, w)
    for i in range(6):
        for j in range(6):
            X[i, j] = 0.5 * (1.0 - alpha) * kd[i, j] - alpha * Me[i, j] + 0.5 * alpha * S[i, j]
    out[3] = _lmin_sym(X, tmp, w)
    out[4] = alpha


@njit(nrt=False, inline="always")
def _error_state(eta, out):
    """eta_tilde = eta - eta_d with eta_d = 0 and the angles wrapped."""
    for i in range(3):
        out[i] = eta[i]
        out[3 + i] = _wrap(eta[3 + i])


@njit(nrt=False)
def _V(M, eta, nu, z, gw, alpha, v6):
    """V(x_L; gains); reads GW_KP, GW_KI and GW_JINV (which must hold J^-1 of this eta)."""
    et, Mn = v6[0], v6[1]
    _error_state(eta, et)
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += M[i, j] * nu[j]
        Mn[i] = s
    kin = 0.0
    for i in range(6):
        kin += nu[i] * Mn[i]
    cross = _quad(Mn, gw[GW_JINV], et)  # nu^T M J^-1 eta_tilde
    # sym() drops out of x^T A x; the mixed term needs it: et^T sym(ki) z
    kp, ki = gw[GW_KP], gw[GW_KI]
    return (
        0.5 * kin
        + alpha * cross
        + 0.5 * _quad(et, kp, et)
        + _sym_quad(et, ki, z)
        + 0.5 * alpha * _quad(z, ki, z)
    )


@njit(nrt=False)
def _V_dot(M, eta, nu, nu_dot, z, gw, dJi, alpha, v6, J):
    """Frozen-gain Lie derivative of V (docs/lyapunov.md §4.1).

    Reads GW_JINV (J^-1 of this eta), GW_KP, GW_KI; overwrites GW_TMP. J (6, 6) is scratch.
    """
    et, Mn, Mnd, ed, Jd = v6[0], v6[1], v6[2], v6[3], gw[GW_TMP]
    _error_state(eta, et)
    _jacobian(eta, J)
    for i in range(6):
        s = 0.0
        sd = 0.0
        se = 0.0
        for j in range(6):
            s += M[i, j] * nu[j]
            sd += M[i, j] * nu_dot[j]
            se += J[i, j] * nu[j]
        Mn[i], Mnd[i], ed[i] = s, sd, se
    _jacobian_inv_derivatives(eta, dJi)
    for i in range(6):  # J^-1_dot = sum_a dJ^-1/deta_a eta_dot_a
        for j in range(6):
            Jd[i, j] = dJi[0, i, j] * ed[3] + dJi[1, i, j] * ed[4] + dJi[2, i, j] * ed[5]
    kp, ki, Ji = gw[GW_KP], gw[GW_KI], gw[GW_JINV]
    nMn = 0.0
    nMnd = 0.0
    for i in range(6):
        nMn += nu[i] * Mn[i]
        nMnd += nu[i] * Mnd[i]
    return (
        nMnd
        + alpha * _quad(Mnd, Ji, et)
        + alpha * _quad(Mn, Jd, et)
        + alpha * nMn
        + _sym_quad(ed, kp, et)
        + _sym_quad(ed, ki, z)
        + _quad(et, ki, et)
        + alpha * _sym_quad(et, ki, z)
    )


# ---------------------------------------------------------------------------------------------
# Public API


@dataclass(frozen=True)
class Gains:
    """PID gain matrices of the Lyapunov map at one or more poses.

    Attributes
    ----------
    kp, ki, kd : ndarray, shape (..., 6, 6)
    alpha : ndarray, shape (...)
    M_eta, S : ndarray, shape (..., 6, 6)
        NED inertia and the paper's S term at the pose.
    M1, M2, M3 : ndarray, shape (..., 6, 6)
    """

    kp: np.ndarray
    ki: np.ndarray
    kd: np.ndarray
    alpha: np.ndarray
    M_eta: np.ndarray
    S: np.ndarray
    M1: np.ndarray
    M2: np.ndarray
    M3: np.ndarray


@njit
def _gains_many(M, eta, Ms, eps, mode, out, alpha):
    """Gains (N, 8, 6, 6) in the order of _GAIN_FIELDS and alpha (N,) from M1..M3 (N, 3, 6, 6)."""
    gw = np.empty((N_GW, 6, 6))
    dJi = np.empty((3, 6, 6))
    for n in range(eta.shape[0]):
        gw[GW_M1 : GW_M3 + 1] = Ms[n]
        alpha[n] = _gains(M, eta[n], gw, dJi, eps[n], mode, False)
        out[n] = gw[GW_M_ETA : GW_M3 + 1]


def _gain_batch(vehicle, eta, Ms, eps, alpha_mode) -> Gains:
    if alpha_mode not in ALPHA_MODES:
        raise ValueError(f"alpha_mode must be one of {sorted(ALPHA_MODES)}, got {alpha_mode!r}")
    v = load_vehicle(vehicle)
    e, lead = as_batch(eta, 6, "eta")
    n = e.shape[0]
    # writable C copies (as `as_batch`): one compiled specialisation whatever the caller passes
    Ms = np.require(np.broadcast_to(Ms, lead + (3, 6, 6)).reshape(n, 3, 6, 6), float, ["C", "W"])
    eps = np.require(np.broadcast_to(eps, lead).reshape(n), float, ["C", "W"])
    out = np.empty((n, 8, 6, 6))
    alpha = np.empty(n)
    _gains_many(v.M, e, Ms, eps, ALPHA_MODES[alpha_mode], out, alpha)
    out = out.reshape(lead + (8, 6, 6))
    return Gains(alpha=alpha.reshape(lead), **{f: out[..., i, :, :] for i, f in enumerate(_GAIN_FIELDS)})


def naive_gains(vehicle, eta, alpha_mode: str = "corrected") -> Gains:
    """Gains of the naive (Lyapunov-based) PID at poses eta (..., 6): M_i = naive_matrices(), eps = 1e-5."""
    return _gain_batch(vehicle, eta, naive_matrices(), NAIVE_EPS, alpha_mode)


def gains_from_action(
    vehicle,
    eta,
    action,
    P,
    alpha_mode: str = "corrected",
    positive_actions: bool = False,
    certified: bool = False,
) -> Gains:
    """Gains from LB-PID actions a = [Lambda1, Lambda2, Lambda3, eps] (..., 19) at poses eta (..., 6).

    M_i = P diag(Lambda_i) P^-1 with P (6, 6); ``positive_actions`` applies softplus to a first,
    ``certified`` the certified map `certified_action`.
    """
    act, eta = np.asarray(action, dtype=float), np.asarray(eta, dtype=float)
    if act.ndim == 0 or act.shape[-1] != N_ACTION:
        raise ValueError(f"action: expected shape (..., {N_ACTION}), got {act.shape}")
    if eta.ndim == 0 or eta.shape[-1] != 6:
        raise ValueError(f"eta: expected shape (..., 6), got {eta.shape}")
    lead = np.broadcast_shapes(act.shape[:-1], eta.shape[:-1])
    a, _ = as_batch(np.broadcast_to(act, lead + (N_ACTION,)), N_ACTION, "action")
    P = np.asarray(P, dtype=float)
    if P.shape != (6, 6):
        raise ValueError(f"P: expected shape (6, 6), got {P.shape}")
    if certified:
        a = certified_action(a)
    elif positive_actions:
        a = np.logaddexp(0.0, a)
    Pinv = np.linalg.inv(P)
    lam = a[:, : N_ACTION - 1].reshape(-1, 3, 6)
    Ms = np.einsum("ik,nak,kj->naij", P, lam, Pinv)
    e = np.broadcast_to(eta, lead + (6,))
    return _gain_batch(vehicle, e, Ms.reshape(lead + (3, 6, 6)), a[:, N_ACTION - 1].reshape(lead), alpha_mode)


def mass_matrix_ned(vehicle, eta) -> np.ndarray:
    """M_eta(eta) = J^-T M J^-1: (..., 6) -> (..., 6, 6)."""
    return naive_gains(vehicle, eta).M_eta


@njit
def _dM_many(M, eta, out):
    gw = np.empty((N_GW, 6, 6))
    dJi = np.empty((3, 6, 6))
    MJi, X = gw[GW_TMP], gw[GW_X]
    for n in range(eta.shape[0]):
        _mass_ned(M, eta[n], gw, dJi, False, False)
        _mm(M, gw[GW_JINV], MJi)
        _jacobian_inv_derivatives(eta[n], dJi)
        for a in range(3):
            _mtm(dJi[a], MJi, X)
            out[n, 3 + a] = X + X.T


def mass_matrix_ned_derivatives(vehicle, eta) -> np.ndarray:
    """dM_eta/deta_i, analytic: (..., 6) -> (..., 6, 6, 6) indexed [..., i, :, :] (zero for x, y, z)."""
    v = load_vehicle(vehicle)
    e, lead = as_batch(eta, 6, "eta")
    out = np.zeros((e.shape[0], 6, 6, 6))
    _dM_many(v.M, e, out)
    return out.reshape(lead + (6, 6, 6))


def _gain_arrays(gains: Gains, n: int) -> tuple[np.ndarray, np.ndarray]:
    stack = np.stack([getattr(gains, f) for f in _GAIN_FIELDS], axis=-3)
    return (
        np.require(np.broadcast_to(stack, (n, 8, 6, 6)).reshape(n, 8, 6, 6), float, ["C", "W"]),
        np.require(np.broadcast_to(gains.alpha, (n,)).reshape(n), float, ["C", "W"]),
    )


@njit
def _V_many(M, eta, nu, z, nud, G, alpha, want_dot, out):
    gw = np.empty((N_GW, 6, 6))
    dJi = np.empty((3, 6, 6))
    v6 = np.empty((4, 6))
    J = np.empty((6, 6))
    for n in range(eta.shape[0]):
        gw[GW_M_ETA : GW_M3 + 1] = G[n]
        _jacobian_inv(eta[n], gw[GW_JINV])
        if want_dot:
            out[n] = _V_dot(M, eta[n], nu[n], nud[n], z[n], gw, dJi, alpha[n], v6, J)
        else:
            out[n] = _V(M, eta[n], nu[n], z[n], gw, alpha[n], v6)


def _V_common(vehicle, eta, nu, integral, gains, nu_dot=None):
    v = load_vehicle(vehicle)
    e, lead = as_batch(eta, 6, "eta")
    n = e.shape[0]
    nu_, _ = as_batch(np.broadcast_to(nu, lead + (6,)), 6, "nu")
    z, _ = as_batch(-np.broadcast_to(integral, lead + (6,)), 6, "integral")
    nud = (
        np.zeros_like(e) if nu_dot is None else as_batch(np.broadcast_to(nu_dot, lead + (6,)), 6, "nu_dot")[0]
    )
    G, alpha = _gain_arrays(gains, n)
    out = np.empty(n)
    _V_many(v.M, e, nu_, z, nud, G, alpha, nu_dot is not None, out)
    return out.reshape(lead)


def lyapunov_function(vehicle, eta, nu, integral, gains: Gains) -> np.ndarray:
    """V(x_L) with x_L = [p, eta_tilde, -integral].

    Parameters
    ----------
    vehicle : Vehicle or str
        The controller's model (its M).
    eta, nu : ndarray, shape (..., 6)
        Pose (m, rad) and body velocity (m/s, rad/s).
    integral : ndarray, shape (..., 6)
        The controller's integral I = int e dt of e = eta_d - eta (m s, rad s).
    gains : Gains
        Gains applied (broadcast against the batch).

    Returns
    -------
    ndarray, shape (...)
        V [J].
    """
    return _V_common(vehicle, eta, nu, integral, gains)


def lyapunov_derivative(vehicle, eta, nu, nu_dot, integral, gains: Gains) -> np.ndarray:
    """Frozen-gain V_dot (...) [W] given the plant's body acceleration nu_dot (..., 6)."""
    return _V_common(vehicle, eta, nu, integral, gains, nu_dot)


@njit
def _margins_many(G, alpha, out):
    """Margins (N, 5) of the gains G (N, 8, 6, 6) (order of _GAIN_FIELDS) and alpha (N,)."""
    gw = np.empty((N_GW, 6, 6))
    for n in range(G.shape[0]):
        gw[GW_M_ETA : GW_M3 + 1] = G[n]
        _margins(gw, alpha[n], out[n])


def constraint_margins(gains: Gains) -> np.ndarray:
    """The rigorous margins c1..c5 (..., 5): lmin sym(M1), sym(M2), sym(M3), the c4 matrix, alpha."""
    mats = [np.asarray(getattr(gains, f), dtype=float) for f in _GAIN_FIELDS]
    alpha = np.asarray(gains.alpha, dtype=float)
    lead = np.broadcast_shapes(alpha.shape, *(m.shape[:-2] for m in mats))
    n = math.prod(lead)
    G = np.ascontiguousarray(
        np.stack([np.broadcast_to(m, lead + (6, 6)) for m in mats], axis=-3).reshape(n, 8, 6, 6)
    )
    a = np.ascontiguousarray(np.broadcast_to(alpha, lead).reshape(n))
    # the compiled eigvalsh refuses NaN and inf: non-finite gains read NaN (c5 is still alpha)
    ok = np.all(np.isfinite(G), axis=(1, 2, 3)) & np.isfinite(a)
    sub = np.empty((int(ok.sum()), 5))
    _margins_many(G[ok], a[ok], sub)
    out = np.full((n, 5), np.nan)
    out[ok] = sub
    out[:, 4] = a
    return out.reshape(lead + (5,))
