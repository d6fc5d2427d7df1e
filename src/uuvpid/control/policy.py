"""The LB-PID gain policy: a small MLP on one flat weight vector (paper §5,
docs/training_and_evaluation.md §1).

    x (18) = [p, eta, I] (raw SI; optionally scaled per component)
    h1 = sigmoid(W1 x + b1) (32),  h2 = sigmoid(W2 h1 + b2) (32)
    mu = W_mu h2 + b_mu (19),      sigma = softplus(W_sigma h2 + b_sigma) + 1e-6 (19)
    a = mu + sigma * xi,  xi ~ N(0, I)   (a = mu if deterministic; softplus(a) if positive_actions)

Flat order (2918 weights): W1 (32x18, row-major), b1, W2 (32x32), b2, W_mu (19x32), b_mu,
W_sigma (19x32), b_sigma. The action a = [Lambda1 (kd), Lambda2 (ki), Lambda3 (kp), eps].

The compiled network reads the weights in its own order (`kernel_weights`): each W transposed, so
that the weights one input feeds to all outputs are contiguous and the layer vectorises across
outputs; each output still sums b_i + W_i0 x_0 + W_i1 x_1 + ... in that order, so the rounding is
that of the plain row-major product, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from ..constants import LAYER_SHAPES as _SHAPES
from ..constants import N_HIDDEN, N_IN, N_OUT, N_WEIGHTS, SIGMA_MIN
from ..physics.kinematics import as_batch

__all__ = [
    "N_IN",
    "N_HIDDEN",
    "N_OUT",
    "N_WEIGHTS",
    "DEFAULT_INPUT_SCALE",
    "forward",
    "unflatten",
    "flatten",
    "kernel_weights",
    "sample_actions",
]


# `input_scaling`: p [kg m/s] ~ 1e3 saturates the sigmoid layer; divide it by ~the mass scale,
# and the integral [m s] by 10 s, so that every input is O(1) for the states we visit.
DEFAULT_INPUT_SCALE = np.array([1e-3] * 6 + [1.0] * 6 + [0.1] * 6)


def unflatten(w: np.ndarray) -> list[np.ndarray]:
    """Split a flat weight vector (2918,) into [W1, b1, W2, b2, W_mu, b_mu, W_sigma, b_sigma]."""
    w = np.asarray(w, dtype=float)
    if w.shape != (N_WEIGHTS,):
        raise ValueError(f"weights: expected shape ({N_WEIGHTS},), got {w.shape}")
    out, i = [], 0
    for s in _SHAPES:
        n = int(np.prod(s))
        out.append(w[i : i + n].reshape(s))
        i += n
    return out


def flatten(params: list[np.ndarray]) -> np.ndarray:
    """Inverse of `unflatten`."""
    if len(params) != len(_SHAPES) or any(np.shape(p) != s for p, s in zip(params, _SHAPES)):
        raise ValueError(
            f"params: expected [W1, b1, W2, b2, W_mu, b_mu, W_sigma, b_sigma] of shapes {_SHAPES}"
        )
    return np.concatenate([np.ravel(p) for p in params])


@njit(nrt=False, inline="always")
def _sigmoid(x):
    # 1 / (1 + e^-x) for x >= 0, e^x / (1 + e^x) below (no overflow), as a select, not a branch
    e = math.exp(-abs(x))
    return (1.0 if x >= 0.0 else e) / (1.0 + e)


@njit(nrt=False, inline="always")
def _softplus(x):
    return math.log1p(math.exp(-abs(x))) + max(x, 0.0)


def _kernel_order() -> np.ndarray:
    """Indices (2918,) into the flat order giving the kernel's order (module docstring)."""
    idx, i = [], 0
    for shape in _SHAPES:
        n = int(np.prod(shape))
        block = np.arange(i, i + n)
        idx.append(block.reshape(shape).T.ravel() if len(shape) == 2 else block)
        i += n
    return np.concatenate(idx)


_KERNEL_ORDER = _kernel_order()


def kernel_weights(w) -> np.ndarray:
    """Flat weights (..., 2918) in the order the compiled network reads (module docstring):
    ``w[..., _KERNEL_ORDER]``, formed one layer at a time (a transposed copy of each matrix is
    several times faster than the gather)."""
    w = np.asarray(w, dtype=float)
    if w.shape[-1] != N_WEIGHTS:
        raise ValueError(f"weights: expected shape (..., {N_WEIGHTS}), got {w.shape}")
    lead = w.shape[:-1]
    flat = w.reshape(-1, N_WEIGHTS)
    out = np.empty_like(flat)
    i = 0
    for shape in _SHAPES:
        n = int(np.prod(shape))
        if len(shape) == 2:
            out[:, i : i + n].reshape(-1, shape[1], shape[0])[...] = (
                flat[:, i : i + n].reshape(-1, *shape).transpose(0, 2, 1)
            )
        else:
            out[:, i : i + n] = flat[:, i : i + n]
        i += n
    return out.reshape(lead + (N_WEIGHTS,))


@njit(nrt=False)
def _affine(w, x, y):
    """y = W x + b (n_out,) for x (n_in,), W^T (n_in, n_out) row-major at w[0:], then b (n_out,).

    Column by column: y += W[:, j] x_j over contiguous weights, a loop LLVM vectorises across
    the outputs; each y_i sums b_i + W_i0 x_0 + W_i1 x_1 + ... in this order (no reassociation).
    """
    # sizes from the arrays, offsets relative to w: integer constants in the call would compile
    # one specialisation per layer
    n_in, n_out = x.shape[0], y.shape[0]
    ob = n_in * n_out
    for i in range(n_out):
        y[i] = w[ob + i]
    for j in range(n_in):
        xj = x[j]
        r = j * n_out
        for i in range(n_out):
            y[i] += w[r + i] * xj


@njit(nrt=False)
def _forward(w, x, mu, sigma, h):
    """Policy heads mu, sigma (19,) for input x (18,) and flat weights w in the kernel's order
    (`kernel_weights`); h (2, 32) is scratch."""
    h1, h2 = h[0], h[1]
    _affine(w, x, h1)
    for i in range(N_HIDDEN):
        h1[i] = _sigmoid(h1[i])
    o = N_HIDDEN * N_IN + N_HIDDEN
    _affine(w[o:], h1, h2)
    for i in range(N_HIDDEN):
        h2[i] = _sigmoid(h2[i])
    o += N_HIDDEN * N_HIDDEN + N_HIDDEN
    _affine(w[o:], h2, mu)
    _affine(w[o + N_OUT * N_HIDDEN + N_OUT :], h2, sigma)
    for i in range(N_OUT):
        sigma[i] = _softplus(sigma[i]) + SIGMA_MIN


@njit
def _forward_many(w, x, mu, sigma):
    h = np.empty((2, N_HIDDEN))
    for n in range(x.shape[0]):
        _forward(w[n], x[n], mu[n], sigma[n], h)


def forward(weights, x) -> tuple[np.ndarray, np.ndarray]:
    """Policy heads.

    Parameters
    ----------
    weights : ndarray, shape (2918,) or (..., 2918)
        Flat weights (broadcast against the batch of ``x``).
    x : ndarray, shape (..., 18)
        Inputs [p, eta, I] (already scaled if input scaling is used).

    Returns
    -------
    mu, sigma : ndarray, shape (..., 19)
    """
    xb, lead = as_batch(x, N_IN, "x")
    w = np.asarray(weights, dtype=float)
    if w.shape[-1] != N_WEIGHTS:
        raise ValueError(f"weights: expected shape (..., {N_WEIGHTS}), got {w.shape}")
    wb = kernel_weights(np.broadcast_to(w, lead + (N_WEIGHTS,)).reshape(-1, N_WEIGHTS))
    mu = np.empty((xb.shape[0], N_OUT))
    sigma = np.empty_like(mu)
    _forward_many(wb, xb, mu, sigma)
    return mu.reshape(lead + (N_OUT,)), sigma.reshape(lead + (N_OUT,))


def sample_actions(
    weights, x, xi=None, deterministic: bool = False, positive_actions: bool = False
) -> np.ndarray:
    """Actions a = mu + sigma xi (..., 19) for inputs x (..., 18) and standard normals xi (..., 19)."""
    mu, sigma = forward(weights, x)
    a = mu if deterministic or xi is None else mu + sigma * np.asarray(xi, dtype=float)
    return np.logaddexp(0.0, a) if positive_actions else a
