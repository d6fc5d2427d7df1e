"""Angle wrapping in numpy alone, for the modules (metrics, plots) that must not load numba.

The wrap maps to (-pi, pi] (docs/conventions.md §5); ``kinematics._wrap`` is its compiled twin.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["TWO_PI", "wrap"]

TWO_PI = 2.0 * math.pi


def wrap(angle: ArrayLike) -> np.ndarray:
    """Wrap angles to (-pi, pi]; any shape [rad]."""
    a = np.asarray(angle, dtype=float)
    return a - TWO_PI * np.ceil((a - math.pi) / TWO_PI)
