"""Keep numba's on-disk cache in sync with the whole package source.

numba invalidates a cached kernel when the file that defines it changes, but not when a kernel
it calls (in another file) changes, so an edited ``dynamics.py`` could leave ``closed_loop.py``
running stale machine code. Every kernel module imports this first: it points numba's cache at
a directory named after a hash of the kernel modules' sources, so any edit to them compiles
every kernel afresh. A
``NUMBA_CACHE_DIR`` set by the user is respected.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import numba

_ROOT = Path(__file__).resolve().parent
# the modules that define or feed compiled kernels (editing plots or the CLI recompiles nothing)
_KERNEL_SOURCES = ("kinematics", "dynamics", "thrusters", "simulator", "lyapunov", "control",
                   "policy", "closed_loop", "vehicle", "_numba_cache")


def _source_hash() -> str:
    h = hashlib.sha256()
    for name in _KERNEL_SOURCES:
        h.update(name.encode())
        h.update((_ROOT / f"{name}.py").read_bytes())
    return h.hexdigest()[:16]


def _configure() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    base = _ROOT / "__pycache__"
    tag = f"numba-{_source_hash()}"
    target = base / tag
    try:
        target.mkdir(parents=True, exist_ok=True)
        for old in base.glob("numba-*"):  # caches of earlier sources are dead weight
            if old.name != tag:
                shutil.rmtree(old, ignore_errors=True)
    except OSError:  # a read-only install: a per-user cache instead
        target = Path.home() / ".cache" / "uuvpid" / tag
        target.mkdir(parents=True, exist_ok=True)
    numba.config.CACHE_DIR = str(target)


_configure()
