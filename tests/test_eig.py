"""The compiled small symmetric eigensolver (uuvpid.control.eig, docs/lyapunov.md §10) against
LAPACK (numpy's eigvalsh and LAPACK's driver called from compiled code), on matrices chosen to be
hard: random, graded over 16 decades, clustered and repeated eigenvalues, near-double extremes,
diagonal, zero and non-finite ones."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from numba import types
from numba.np.linalg import _LAPACK

from uuvpid.control.eig import _eigvalsh_max, eigvalsh

# LAPACK's symmetric eigenvalue driver (?syevd, through numba's helper), callable from compiled
# code: the reference the compiled solver is held to (the path the kernels took before it)
_XXXEVD = _LAPACK().numba_ez_xxxevd(types.float64)
_KIND_D, _JOBZ_N, _UPLO_L = ord("d"), ord("N"), ord("L")


@numba.njit(cache=False)
def _eigvalsh_lapack(A, w):
    """Eigenvalues of the exactly symmetric A (destroyed) into w; False for a non-finite A or a
    failed LAPACK call (then w is NaN)."""
    n = A.shape[0]
    if not np.all(np.isfinite(A)) or _XXXEVD(_KIND_D, _JOBZ_N, _UPLO_L, n, A.ctypes, n, w.ctypes) != 0:
        w[:] = np.nan
        return False
    return True


@numba.njit(cache=False)
def _lmax(A):
    work = np.empty((4, A.shape[0]))
    return _eigvalsh_max(A.copy(), work)


def _extreme(A, largest):
    """The largest eigenvalue, or the smallest as minus the largest of -A (as the kernels do)."""
    return _lmax(A) if largest else -_lmax(-A)


@numba.njit(cache=False)
def _lapack(A):
    w = np.empty(A.shape[0])
    ok = _eigvalsh_lapack(A.copy(), w)
    return w, ok


def _hard_matrices(rng, n, count):
    for t in range(count):
        kind = t % 6
        if kind == 0:  # random, random scale
            X = rng.normal(size=(n, n)) * np.exp(rng.normal(0, 3))
            A = X + X.T
        elif kind == 1:  # positive semi-definite, squared spread
            X = rng.normal(size=(n, n))
            A = X @ X.T
        elif kind == 2:  # repeated eigenvalues (rounded to 0.1)
            Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
            A = (Q * np.round(rng.normal(size=n), 1)) @ Q.T
        elif kind == 3:  # diagonal, graded over 16 decades
            A = np.diag(rng.normal(size=n) * 10.0 ** rng.integers(-8, 8, n))
        elif kind == 4:  # near-double largest and smallest eigenvalues
            Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
            lam = rng.normal(size=n)
            lam[-1], lam[0] = lam.max() * (1 + 1e-9), lam.min() * (1 + 1e-9)
            A = (Q * lam) @ Q.T
        else:  # graded similarity: entries spanning many decades
            d = 10.0 ** rng.uniform(-4, 4, n)
            X = rng.normal(size=(n, n))
            A = d[:, None] * (X + X.T) * d[None, :]
        yield 0.5 * (A + A.T)


@pytest.mark.parametrize("n", [1, 2, 3, 6, 12, 18])
def test_all_eigenvalues_match_numpy(n):
    rng = np.random.default_rng(n)
    for A in _hard_matrices(rng, n, 300):
        ref = np.linalg.eigvalsh(A)
        got = eigvalsh(A)
        scale = max(np.max(np.abs(ref)), np.finfo(float).tiny)
        assert np.max(np.abs(got - ref)) <= 20 * n * 2.0**-53 * scale, (A, got, ref)


@pytest.mark.parametrize("n", [1, 2, 6, 12, 18])
def test_extreme_eigenvalues_match_lapack(n):
    """The Newton path (what the closed loop runs) against LAPACK's driver from compiled code."""
    rng = np.random.default_rng(100 + n)
    for A in _hard_matrices(rng, n, 300):
        ref, ok = _lapack(A)
        assert ok
        np.testing.assert_array_equal(ref, np.linalg.eigvalsh(A))  # the reference is numpy's
        scale = max(np.max(np.abs(ref)), np.finfo(float).tiny)
        tol = 20 * n * 2.0**-53 * scale
        assert abs(_extreme(A, True) - ref[-1]) <= tol
        assert abs(_extreme(A, False) - ref[0]) <= tol


def test_extreme_of_well_separated_spectra_is_relatively_accurate():
    """The case of alpha: a positive definite 6x6 pencil matrix, lmax to 1e-14 relative."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(2000):
        X = rng.normal(size=(6, 6))
        A = X @ X.T + np.eye(6)
        ref = np.linalg.eigvalsh(A)[-1]
        worst = max(worst, abs(_extreme(A, True) / ref - 1))
    assert worst < 1e-14


def test_degenerate_and_non_finite_inputs():
    assert np.array_equal(eigvalsh(np.zeros((6, 6))), np.zeros(6))
    assert _extreme(np.zeros((6, 6)), True) == 0.0
    assert np.array_equal(eigvalsh(3.0 * np.eye(4)), np.full(4, 3.0))
    assert _extreme(3.0 * np.eye(4), True) == pytest.approx(3.0, rel=1e-15)  # a quadruple root
    assert eigvalsh(np.array([[2.0]]))[0] == 2.0
    for bad in (np.nan, np.inf):
        A = np.eye(6)
        A[3, 2] = A[2, 3] = bad
        assert np.all(np.isnan(eigvalsh(A)))
        assert np.isnan(_extreme(A, True)) and np.isnan(_extreme(A, False))
        assert not _lapack(A)[1]
    with pytest.raises(ValueError, match="a: expected shape"):
        eigvalsh(np.ones((2, 3)))


def test_batched_wrapper_keeps_the_leading_shape_and_does_not_touch_its_input():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(2, 3, 5, 5))
    A = X + np.swapaxes(X, -1, -2)
    keep = A.copy()
    w = eigvalsh(A)
    assert w.shape == (2, 3, 5)
    np.testing.assert_allclose(w, np.linalg.eigvalsh(A), atol=1e-13)
    assert np.array_equal(A, keep)
