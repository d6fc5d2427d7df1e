"""The study: evaluation, metrics, the thrust-limited floor, seed studies, figures, the claims
and the report, and :func:`reproduce`, the whole pipeline (docs/training_and_evaluation.md).
"""

from __future__ import annotations

import importlib

__all__ = ["reproduce"]


def __getattr__(name: str):
    if name == "reproduce":
        return importlib.import_module(".pipeline", __name__).reproduce
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
