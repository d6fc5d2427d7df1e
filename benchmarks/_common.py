"""Shared helpers of the benchmark scripts: timing and JSON output."""

from __future__ import annotations

import json
import platform
import sys
import time
from pathlib import Path


def best_of(fn, repeats: int = 3) -> float:
    """Smallest wall time of ``repeats`` calls [s] (the least disturbed by other load)."""
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def machine() -> dict:
    """What ran the benchmark."""
    import numba
    import numpy

    return {
        "python": sys.version.split()[0],
        "numpy": numpy.__version__,
        "numba": numba.__version__,
        "threads": numba.get_num_threads(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
    }


def write_json(path: str | None, data: dict) -> None:
    """Write ``data`` to ``path`` (directories created) if a path is given."""
    if path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(data, indent=2) + "\n")
        print(f"wrote {p}")
