"""Generic black-box optimisers (no knowledge of vehicles)."""

from .cem import CEM, CEMConfig, CEMResult

__all__ = ["CEM", "CEMConfig", "CEMResult"]
