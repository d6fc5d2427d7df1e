"""Control: the PID controllers, the Lyapunov gain map and analysis, the policy network, the
compiled closed loop and the controller registry (docs/lyapunov.md).

The controller classes are re-exported lazily, so ``from uuvpid.control import LyapunovPID``
works and ``import uuvpid.control.registry`` stays free of numba.
"""

from __future__ import annotations

import importlib

_CONTROLLERS = (
    "ActionPID",
    "ConstantGains",
    "FixedWrench",
    "LBPolicy",
    "LyapunovPID",
    "PD",
    "NaivePID",
    "ControllerKernel",
)

__all__ = list(_CONTROLLERS)


def __getattr__(name: str):
    if name in _CONTROLLERS:
        return getattr(importlib.import_module(".controllers", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
