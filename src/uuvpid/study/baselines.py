"""The LQR and MPC baselines of a study: built from the config's model, their weights chosen on
validation episodes of their own random stream, never on the evaluation's (docs/baselines.md §2).

    ctrl, facts = make_baseline("lqr", config)     # a WrenchController and what was chosen

Validation: ``baselines.validation_episodes`` episodes of ``baselines.validation_steps`` steps in
each of the evaluation's scenarios, drawn from SeedSequence([seed, 2]) (the evaluation draws from
[seed, 1], training from SeedSequence(seed)'s children), all run as one batch. The LQR tries every
thrust weight r of ``baselines.r_grid`` with every pose-filter gain of ``baselines.filter_gains``
and keeps the pair with the lowest mean validation MSE. The MPC has the same stage cost and the
same filter: it takes the LQR's validated pair (its horizon is ``baselines.mpc_horizon``), so a
study runs the MPC on validation episodes not at all (it is the expensive one).
"""

from __future__ import annotations

import time

import numpy as np

from ..config import Config
from ..control.lqr import LQR
from ..control.wrench_protocol import WrenchSetup
from ..physics.scenarios import Episodes, PlantSchedule, sample_episodes
from .metrics import squared_error
from .wrench_eval import wrench_rollout

__all__ = ["BASELINES", "Filtered", "make_baseline", "validation_episodes"]

BASELINES = ("lqr", "mpc")
VALIDATION_STREAM = 2  # SeedSequence([seed, 2]): neither training's nor the evaluation's


class Filtered:
    """A wrench-level controller whose measured pose first goes through the pose filter
    (`uuvpid.control.linear_model.PoseFilter`, gain l; docs/baselines.md §3). The inner
    controller sees eta_hat in place of eta_m; everything else passes through."""

    def __init__(self, inner, gain: float):
        self.inner, self.gain = inner, float(gain)
        self.name, self.output = inner.name, inner.output

    def reset(self, setup: WrenchSetup) -> None:
        from ..control.linear_model import PoseFilter

        self.filter = PoseFilter(self.gain, setup.dt)
        self.inner.reset(setup)

    def act(self, eta_m: np.ndarray, nu_m: np.ndarray, eta_d: np.ndarray) -> np.ndarray:
        return self.inner.act(self.filter(eta_m, nu_m), nu_m, eta_d)

    def applied(self, thrust: np.ndarray) -> None:
        self.inner.applied(thrust)


def _concat(eps: list[Episodes], plant=None) -> Episodes:
    """One batch of the scenarios' episodes; with a process-variation scenario among them, the
    others run on ``plant`` itself (a schedule without an event: Episodes.concat needs all or none)."""
    if plant is not None and any(e.plants is not None for e in eps):
        eps = [e if e.plants is not None else e.with_plants([PlantSchedule(plant)] * e.batch) for e in eps]
    return Episodes.concat(eps)


def validation_episodes(config: Config, plant=None) -> Episodes:
    """The baselines' validation episodes: every evaluation scenario, one batch (module docstring);
    ``plant``: the config's, when already loaded."""
    bc = config.baselines
    plant = config.vehicle.load_plant() if plant is None else plant
    return _concat(
        [
            sample_episodes(
                config.scenario(s),
                bc.validation_episodes,
                bc.validation_steps,
                plant,
                np.random.default_rng(np.random.SeedSequence([config.seed, VALIDATION_STREAM]).spawn(1)[0]),
                config.sim.dt,
            )
            for s in config.evaluate.scenarios
        ],
        plant,
    )


def _validation_mse(config: Config, ctrl, ep: Episodes, plant, model) -> float:
    log, _, _ = wrench_rollout(plant, ctrl, ep, model=model, dt=config.sim.dt, substeps=config.sim.substeps)
    mse = np.mean(squared_error(log.logged("eta")[:, 1:]), axis=1)
    return float(np.mean(mse)) if np.all(np.isfinite(mse)) else float("inf")


def _lqr(r: float, gain: float, observer_gain: float, name: str = "lqr"):
    inner = LQR(r=r, observer_gain=observer_gain, name=name)
    return inner if gain >= 1.0 else Filtered(inner, gain)


def tune_lqr(config: Config, *, plant=None, model=None) -> tuple[object, dict]:
    """The LQR with the (r, filter gain) of lowest validation MSE; facts: the grid's costs.
    ``plant``, ``model``: the config's vehicles, when already loaded."""
    bc = config.baselines
    plant = config.vehicle.load_plant() if plant is None else plant
    model = config.vehicle.load_model() if model is None else model
    ep = validation_episodes(config, plant)
    t0 = time.perf_counter()
    costs = {}
    for r in bc.r_grid:
        for g in bc.filter_gains:
            costs[(r, g)] = _validation_mse(config, _lqr(r, g, bc.observer_gain), ep, plant, model)
    r, g = min(costs, key=lambda k: costs[k])
    facts = {
        "r": r,
        "filter_gain": g,
        "observer_gain": bc.observer_gain,
        "validation_mse": {f"r={k[0]:g},l={k[1]:g}": v for k, v in costs.items()},
        "validation_episodes": int(ep.batch),
        "validation_steps": int(ep.steps),
        "tune_wall_s": round(time.perf_counter() - t0, 2),
    }
    return _lqr(r, g, bc.observer_gain), facts


def make_baseline(
    name: str, config: Config, lqr_facts: dict | None = None, *, plant=None, model=None
) -> tuple[object, dict]:
    """The baseline ``name`` ("lqr" or "mpc") for ``config``, and the facts of its choice.

    ``lqr_facts``: the LQR's validated choice (`tune_lqr`'s facts), which the MPC takes; tuned
    here when not given. ``plant``, ``model``: the config's vehicles, when already loaded."""
    if name == "lqr":
        return tune_lqr(config, plant=plant, model=model)
    if name != "mpc":
        raise ValueError(f"baseline: expected one of {', '.join(BASELINES)}, got {name!r}")
    from ..control.mpc import LinearMPC

    if lqr_facts is None:
        lqr_facts = tune_lqr(config, plant=plant, model=model)[1]
    bc = config.baselines
    g = lqr_facts["filter_gain"]
    mpc = LinearMPC(
        r=lqr_facts["r"],
        horizon=bc.mpc_horizon,
        observer_gain=bc.observer_gain,
        filter_gain=g,
        substeps=config.sim.substeps,
    )
    facts = {"r": lqr_facts["r"], "filter_gain": g, "horizon": bc.mpc_horizon, "weights_from": "lqr"}
    return mpc, facts


def baseline_names(controllers) -> list[str]:
    """The baselines among controller names, in `BASELINES` order."""
    return [b for b in BASELINES if b in controllers]
