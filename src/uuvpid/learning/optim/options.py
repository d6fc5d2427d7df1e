"""Strict construction of an optimiser's option dataclass from a mapping (a TOML table)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

__all__ = ["options_from_mapping"]


def options_from_mapping(cls: Any, d: Mapping[str, Any], label: str) -> Any:
    """``cls(**d)`` for a frozen options dataclass, refusing what is not one of its fields.

    Raises ValueError naming the table (``label``) and every unknown key, so that a typo in a
    config file is reported instead of silently taking the default.
    """
    if not isinstance(d, Mapping):
        raise ValueError(f"{label}: expected a mapping of options, got {type(d).__name__}")
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(str(k) for k in d if k not in known)
    if unknown:
        raise ValueError(
            f"{label}: unknown key(s) {', '.join(map(repr, unknown))}; allowed keys are {', '.join(known)}"
        )
    return cls(**dict(d))
