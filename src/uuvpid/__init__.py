"""uuvpid: a fast batched 6-DOF underwater-vehicle simulator and a Cross-Entropy-trained adaptive PID.

Reproduces and extends Kohler et al., "PID Tuning using Cross-Entropy Deep Learning: a Lyapunov
Stability Analysis". Conventions: earth NED, body FRD, SNAME order, SI units, batch-first arrays.

The code is layered (docs/architecture.md); each layer imports only the ones before it:

    constants, _jit           shared numbers and the one njit (no heavy imports)
    physics/                  vehicle, kinematics, dynamics, thrusters, scenarios, simulator
    control/                  controllers, gain map + Lyapunov analysis, policy, closed loop, registry
    artifacts, config         run-directory files; TOML configuration
    learning/                 optimisers (optim), training (train)
    study/                    evaluate, metrics, floor, seeds, plots, claims, report, pipeline
    interop/                  runtime (numpy only), export, envs (gymnasium), DRL baseline
    cli

Names are imported lazily (PEP 562), so ``import uuvpid`` costs nothing and
``import uuvpid.runtime`` stays numpy-only. The flat module names of earlier releases
(``uuvpid.kinematics``, ``uuvpid.train``, ``uuvpid.envs``, ...) stay importable: they are the
same module objects as their new homes (``uuvpid.physics.kinematics``, ...).
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
from types import ModuleType

__version__ = "0.1.0"

# flat name -> home in the layered layout (``control`` and ``study`` are packages of their own
# that re-export what the flat modules of the same name used to hold)
MODULES = {
    "vehicle": "physics.vehicle",
    "kinematics": "physics.kinematics",
    "dynamics": "physics.dynamics",
    "thrusters": "physics.thrusters",
    "scenarios": "physics.scenarios",
    "simulator": "physics.simulator",
    "controllers": "control.controllers",
    "lyapunov": "control.lyapunov",
    "policy": "control.policy",
    "closed_loop": "control.closed_loop",
    "registry": "control.registry",
    "simulate": "control.simulate",
    "optim": "learning.optim",
    "train": "learning.train",
    "evaluate": "study.evaluate",
    "metrics": "study.metrics",
    "seeds": "study.seeds",
    "pipeline": "study.pipeline",
    "plots": "study.plots",
    "claims": "study.claims",
    "report": "study.report",
    "floor": "study.floor",
    "runtime": "interop.runtime",
    "export": "interop.export",
    "envs": "interop.envs",
    "baseline": "interop.baseline",
}
_PACKAGES = {"physics", "control", "learning", "study", "interop", "config", "artifacts", "constants", "cli"}

_EXPORTS = {
    "BatchSimulator": "physics.simulator",
    "Trajectory": "physics.simulator",
    "simulate_open_loop": "physics.simulator",
    "linearize": "physics.linearize",
    "simulate_closed_loop": "control.simulate",
    "ClosedLoopResult": "control.simulate",
    "resolve_controller": "control.resolve",
    "Vehicle": "physics.vehicle",
    "builtin_vehicles": "physics.vehicle",
    "load_vehicle": "physics.vehicle",
    "load_config": "config",
    "reproduce": "study.pipeline",
}

__all__ = sorted(_EXPORTS) + ["dynamics", "kinematics", "lyapunov", "__version__"]


class _FlatNames(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Makes ``import uuvpid.kinematics`` (and ``uuvpid.envs.setpoint``...) give the module at
    its layered home, the same object, so old scripts and pickles keep working."""

    def find_spec(self, fullname, path=None, target=None):
        head, _, rest = fullname.partition(".")
        if head != __name__ or not rest or rest.partition(".")[0] not in MODULES:
            return None
        return importlib.machinery.ModuleSpec(fullname, self)

    def create_module(self, spec):
        first, _, rest = spec.name.partition(".")[2].partition(".")
        home = f"{__name__}.{MODULES[first]}" + (f".{rest}" if rest else "")
        module = importlib.import_module(home)
        self._home_spec = module.__spec__
        return module

    def exec_module(self, module: ModuleType) -> None:
        module.__spec__ = self._home_spec  # the import machinery set the alias's spec; undo it


if not any(isinstance(f, _FlatNames) for f in sys.meta_path):
    sys.meta_path.insert(0, _FlatNames())


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    if name in MODULES:
        return importlib.import_module(f".{MODULES[name]}", __name__)
    if name in _PACKAGES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'uuvpid' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | set(MODULES) | _PACKAGES)
