"""Eigenvalues of small symmetric matrices in compiled code, without LAPACK (docs/lyapunov.md §10).

The gain map needs the largest eigenvalue of a 6x6 symmetric matrix at every control step (alpha,
docs/lyapunov.md §6), and the evaluation the smallest eigenvalues of 6x6, 12x12 and 18x18 ones.
LAPACK answers each in about 2 us, almost all of it call overhead for so small a matrix (a
workspace query, an allocation and level-2 BLAS calls of a few flops each). The two classical
steps written out here take a fraction of that:

1. Householder reduction to a tridiagonal matrix T = Q^T A Q (n - 2 reflections
   H = I - 2 v v^T, each applied as A <- A - 2 (v w^T + w v^T) with w = p - (v^T p) v, p = A v);
2. the implicit QL iteration with Wilkinson shifts on T, deflating when an off-diagonal entry is
   negligible against its two diagonal neighbours.

Both are backward stable: each eigenvalue is that of A + E with ||E|| of order n u ||A||
(u = 2^-53), the accuracy of LAPACK's ?syevd; the two differ by rounding only
(tests/test_eig.py checks them against LAPACK, called from compiled code as the kernels'
reference, and against numpy, on random, graded, clustered and degenerate matrices).

Every kernel here writes into the arrays it is given and allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit

__all__ = ["MAX_QL_SWEEPS", "eigvalsh"]

MAX_QL_SWEEPS = 60  # QL iterations per eigenvalue before giving up (2 or 3 are typical)
_U = 2.0**-53  # unit roundoff of float64


@njit(nrt=False)
def _tridiagonalize(A, d, e, v, p):
    """Householder reduction of the symmetric A (n, n) (lower triangle read; A destroyed).

    The diagonal of T goes into d (n,), its sub-diagonal into e[:n-1] (e[n-1] = 0); v and p (n,)
    are scratch.
    """
    n = A.shape[0]
    for k in range(n - 2):
        # the reflection that maps x = A[k+1:, k] onto -sign(x_0) ||x|| e_1
        s = 0.0
        for i in range(k + 1, n):
            s += A[i, k] * A[i, k]
        norm = math.sqrt(s)
        d[k] = A[k, k]
        if norm == 0.0:  # already reduced in this column
            e[k] = 0.0
            continue
        x0 = A[k + 1, k]
        beta = -norm if x0 >= 0.0 else norm
        e[k] = beta
        # v = (x - beta e_1) / ||x - beta e_1||, ||x - beta e_1||^2 = 2 norm (norm + |x0|)
        scale = 1.0 / math.sqrt(2.0 * norm * (norm + abs(x0)))
        v[k + 1] = (x0 - beta) * scale
        for i in range(k + 2, n):
            v[i] = A[i, k] * scale
        # p = A22 v on the trailing block (symmetric: the lower triangle only)
        for i in range(k + 1, n):
            t = 0.0
            for j in range(k + 1, n):
                t += (A[i, j] if i >= j else A[j, i]) * v[j]
            p[i] = t
        K = 0.0
        for i in range(k + 1, n):
            K += v[i] * p[i]
        for i in range(k + 1, n):
            p[i] -= K * v[i]  # w = p - (v^T p) v
        for i in range(k + 1, n):
            for j in range(k + 1, i + 1):
                A[i, j] -= 2.0 * (v[i] * p[j] + p[i] * v[j])
    if n >= 2:
        d[n - 2] = A[n - 2, n - 2]
        e[n - 2] = A[n - 1, n - 2]
    d[n - 1] = A[n - 1, n - 1]
    e[n - 1] = 0.0


@njit(nrt=False)
def _ql_implicit(d, e):
    """Eigenvalues of the symmetric tridiagonal (d, e) into d (unsorted); e is destroyed.

    Returns False if an eigenvalue did not converge in MAX_QL_SWEEPS iterations.
    """
    n = d.shape[0]
    for l in range(n):  # noqa: E741  (the textbook's index)
        for _ in range(MAX_QL_SWEEPS + 1):
            m = l
            while m < n - 1:  # the first negligible off-diagonal entry from l on
                if abs(e[m]) <= _U * (abs(d[m]) + abs(d[m + 1])):
                    break
                m += 1
            if m == l:
                break
            # Wilkinson shift from the leading 2x2 block, then chase the bulge up from m
            g = (d[l + 1] - d[l]) / (2.0 * e[l])
            r = math.sqrt(g * g + 1.0)
            g = d[m] - d[l] + e[l] / (g + (r if g >= 0.0 else -r))
            s = 1.0
            c = 1.0
            p = 0.0
            i = m - 1
            underflow = False
            while i >= l:
                f = s * e[i]
                b = c * e[i]
                r = math.sqrt(f * f + g * g)
                e[i + 1] = r
                if r == 0.0:  # the rotation vanished: deflate and restart at l
                    d[i + 1] -= p
                    e[m] = 0.0
                    underflow = True
                    break
                rinv = 1.0 / r
                s = f * rinv
                c = g * rinv
                g = d[i + 1] - p
                r = (d[i] - g) * s + 2.0 * c * b
                p = s * r
                d[i + 1] = g + p
                g = c * r - b
                i -= 1
            if underflow:
                continue
            d[l] -= p
            e[l] = g
            e[m] = 0.0
        else:
            return False
    return True


@njit(nrt=False)
def _eigvalsh(A, w, work):
    """Eigenvalues, ascending, of the symmetric A (n, n) into w (n,); A is destroyed.

    Reads the lower triangle of A. ``work`` (3, n) is scratch. A matrix with a NaN or inf entry,
    or an iteration that does not converge, gives NaN eigenvalues and returns False.
    """
    n = A.shape[0]
    for i in range(n):
        for j in range(i + 1):
            if not math.isfinite(A[i, j]):
                for k in range(n):
                    w[k] = np.nan
                return False
    _tridiagonalize(A, w, work[0], work[1], work[2])
    if not _ql_implicit(w, work[0]):
        for k in range(n):
            w[k] = np.nan
        return False
    for i in range(1, n):  # insertion sort: n is small
        x = w[i]
        j = i - 1
        while j >= 0 and w[j] > x:
            w[j + 1] = w[j]
            j -= 1
        w[j + 1] = x
    return True


@njit(nrt=False)
def _tridiag_max(d, e):
    """The largest eigenvalue of the symmetric tridiagonal (d, e[:n-1]) by Newton's method on its
    characteristic polynomial, started above the spectrum.

    p(x) = det(x I - T) has only real roots, so Newton's iteration started above the largest root
    (a Gershgorin bound) decreases monotonically to it; p and p' come from the three-term
    recurrence p_k = (x - d_{k-1}) p_{k-1} - e_{k-2}^2 p_{k-2} on T scaled to unit norm (no
    overflow). The iteration stops when a step no longer decreases x, i.e. at rounding level.
    Returns NaN if it has not stopped after 4 MAX_QL_SWEEPS steps (a near-multiple largest
    eigenvalue converges linearly), for the caller's fallback.
    """
    n = d.shape[0]
    scale = 0.0  # a Gershgorin radius about 0: |lambda| <= scale
    for i in range(n):
        r = abs(d[i]) + (abs(e[i - 1]) if i > 0 else 0.0) + (abs(e[i]) if i < n - 1 else 0.0)
        scale = max(scale, r)
    if scale == 0.0:
        return 0.0
    inv = 1.0 / scale
    x = -math.inf
    for i in range(n):  # the Gershgorin bound of the scaled matrix, nudged outwards
        r = (abs(e[i - 1]) if i > 0 else 0.0) + (abs(e[i]) if i < n - 1 else 0.0)
        x = max(x, (d[i] + r) * inv)
    x += 8.0 * _U
    for _ in range(4 * MAX_QL_SWEEPS):
        p0, p1 = 1.0, x - d[0] * inv
        q0, q1 = 0.0, 1.0
        for k in range(1, n):
            dk = x - d[k] * inv
            ek = e[k - 1] * inv
            ek2 = ek * ek
            q0, q1 = q1, p1 + dk * q1 - ek2 * q0
            p0, p1 = p1, dk * p1 - ek2 * p0
        if p1 == 0.0 or q1 == 0.0:  # on the root (or a double root)
            return x * scale
        x_new = x - p1 / q1
        if x_new >= x:  # no longer decreasing: converged
            return x * scale
        x = x_new
    return np.nan


@njit(nrt=False)
def _eigvalsh_max(A, work):
    """The largest eigenvalue of the symmetric A (n, n) (lower triangle read; A destroyed);
    ``work`` (4, n) is scratch. Newton on the tridiagonal form, with the QL iteration as the
    fallback; NaN for a non-finite A. (The smallest eigenvalue of A is minus the largest of -A:
    negation is exact, so that costs no accuracy.)"""
    n = A.shape[0]
    for i in range(n):
        for j in range(i + 1):
            if not math.isfinite(A[i, j]):
                return np.nan
    d, e = work[0], work[1]
    _tridiagonalize(A, d, e, work[2], work[3])
    lam = _tridiag_max(d, e)
    if lam == lam:
        return lam
    if not _ql_implicit(d, e):
        return np.nan
    lam = d[0]
    for i in range(1, n):
        lam = max(lam, d[i])
    return lam


@njit
def _eigvalsh_many(A, w):
    work = np.empty((3, A.shape[1]))
    for b in range(A.shape[0]):
        _eigvalsh(A[b], w[b], work)


def eigvalsh(a) -> np.ndarray:
    """Eigenvalues, ascending, of symmetric matrices (..., n, n) (lower triangle read), (..., n).

    The compiled solver of the closed loop, for tests and users; agrees with
    ``np.linalg.eigvalsh`` to rounding (of order n u ||A||). Non-finite matrices give NaN.
    """
    A = np.array(a, dtype=float)  # a copy: the solver destroys its input
    if A.ndim < 2 or A.shape[-1] != A.shape[-2]:
        raise ValueError(f"a: expected shape (..., n, n), got {A.shape}")
    lead, n = A.shape[:-2], A.shape[-1]
    flat = np.ascontiguousarray(A.reshape(-1, n, n))
    w = np.empty((flat.shape[0], n))
    if n:
        _eigvalsh_many(flat, w)
    return w.reshape(lead + (n,))
