"""The progress snapshot every optimiser returns from its ``result`` property."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["OptimResult", "readonly_copy"]


@dataclass(frozen=True)
class OptimResult:
    """Snapshot of an optimiser's progress.

    Attributes
    ----------
    best_x : ndarray of shape (D,) or None
        Best solution told so far (read-only copy); ``None`` before any tell.
    best_cost : float
        Cost of ``best_x`` as told (``inf`` before any tell; non-finite costs count as ``inf``).
    mean : ndarray of shape (D,)
        Current mean of the search distribution (read-only copy).
    epoch : int
        Number of completed ``tell`` calls (generations).
    evaluations : int
        Total number of cost values told.
    sigma : float or None
        Current overall step size (CMA-ES); ``None`` for optimisers without one (CEM).
    """

    best_x: np.ndarray | None
    best_cost: float
    mean: np.ndarray
    epoch: int
    evaluations: int
    sigma: float | None = None


def readonly_copy(a: np.ndarray) -> np.ndarray:
    """A float copy of ``a`` that cannot be written to."""
    out = np.array(a, dtype=float, copy=True)
    out.setflags(write=False)
    return out
