"""Generic black-box optimisers (no knowledge of vehicles)."""

from .base import Optimizer, make_optimizer
from .cem import CEM, CEMConfig, CEMResult
from .cmaes import CMAES, CMAESConfig, CMAESResult
from .result import OptimResult

__all__ = [
    "CEM",
    "CEMConfig",
    "CEMResult",
    "CMAES",
    "CMAESConfig",
    "CMAESResult",
    "OptimResult",
    "Optimizer",
    "make_optimizer",
]
