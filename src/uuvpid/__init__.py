"""uuvpid: a fast batched 6-DOF underwater-vehicle simulator and a Cross-Entropy-trained adaptive PID.

Reproduces and extends Kohler et al., "PID Tuning using Cross-Entropy Deep Learning: a Lyapunov
Stability Analysis". Conventions: earth NED, body FRD, SNAME order, SI units, batch-first arrays.

Names are imported lazily (PEP 562), so ``import uuvpid.runtime`` stays numpy-only.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "BatchSimulator": "simulator", "Trajectory": "simulator", "simulate_open_loop": "simulator",
    "simulate_closed_loop": "closed_loop", "Vehicle": "vehicle", "builtin_vehicles": "vehicle",
    "load_vehicle": "vehicle", "load_config": "config",
}
_SUBMODULES = {"dynamics", "kinematics", "lyapunov", "thrusters", "scenarios", "control", "policy",
               "closed_loop", "simulator", "vehicle", "config", "train", "evaluate", "metrics",
               "plots", "report", "runtime", "export", "optim", "cli", "baseline", "envs",
               "artifacts", "floor", "study", "seeds"}

__all__ = sorted(_EXPORTS) + ["dynamics", "kinematics", "lyapunov", "__version__"]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'uuvpid' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | _SUBMODULES)
