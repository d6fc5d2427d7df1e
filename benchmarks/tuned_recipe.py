"""Which recipe should the tuned preset use? Each recipe trains the certified constant PID and
scores it on validation episodes, never the evaluation's (docs/results.md §10).

    python benchmarks/tuned_recipe.py --config tuned [--episodes 8] [--json out.json]
    python benchmarks/tuned_recipe.py --config bluerov2 --recipes previous filter filter_bls

A recipe is a set of config overrides on top of the preset (``RECIPES`` below): the preset as it
was before the pose filter (CVaR 0.5 of the episodes, effort weights 0.02, per-thruster clipping),
then one change at a time. The validation episodes are the config's evaluation scenarios drawn
from SeedSequence([seed, 2]) (the evaluation draws from [seed, 1]); every recipe meets the same
ones. Prints, per recipe, the MSE per scenario and its paired ratio (the geometric mean of the
per-episode ratios) to the first recipe, the tuned filter gain and the training time.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from _common import machine, write_json
from uuvpid.config import load_config
from uuvpid.control.closed_loop import rollout
from uuvpid.control.dofs import masked_kernel
from uuvpid.learning.train import train
from uuvpid.physics.scenarios import sample_episodes
from uuvpid.study.metrics import squared_error

VALIDATION_TAG = 2  # the evaluation's episodes use 1 (uuvpid.study.evaluate)

_PREVIOUS_OBJECTIVE = {"effort_saturation": 0.02, "effort_rate": 0.02, "risk": "cvar", "risk_level": 0.5}
_OBJECTIVE = {"effort_saturation": 0.005, "effort_rate": 0.005, "risk": "mean"}
_FILTER = {"tune_filter": True, "filter_gain": 0.05}

RECIPES = {  # name: (vehicle overrides, constant_certified's policy, its train)
    "previous": ({"allocation": "pinv_clip", "allocation_torque_weight": 1.0}, {}, _PREVIOUS_OBJECTIVE),
    "filter": ({"allocation": "pinv_clip", "allocation_torque_weight": 1.0}, _FILTER, _PREVIOUS_OBJECTIVE),
    "filter_bls": ({"allocation": "bounded_ls"}, _FILTER, _PREVIOUS_OBJECTIVE),
    "filter_mean": ({"allocation": "pinv_clip", "allocation_torque_weight": 1.0}, _FILTER, _OBJECTIVE),
    "filter_bls_mean": ({"allocation": "bounded_ls"}, _FILTER, _OBJECTIVE),
    "preset": ({}, {}, {}),  # the preset as shipped
}


def _config(preset: str, recipe: str):
    vehicle, policy, objective = RECIPES[recipe]
    base = load_config(preset)
    if "allocation" in vehicle and vehicle["allocation"] == "bounded_ls":
        vehicle = {**vehicle, "allocation_torque_weight": base.vehicle.allocation_torque_weight}
    over: dict = {"variants": {"constant_certified": {}}}
    if vehicle:
        over["vehicle"] = vehicle
    if policy or recipe == "previous":
        over["variants"]["constant_certified"]["policy"] = policy or {
            "tune_filter": False,
            "filter_gain": 1.0,
        }
    if objective:
        over["variants"]["constant_certified"]["train"] = objective
    return load_config(preset, over)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="tuned")
    ap.add_argument("--recipes", nargs="+", choices=sorted(RECIPES), default=list(RECIPES))
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args()
    base = load_config(a.config)
    scenarios = list(base.evaluate.scenarios)
    plant = base.vehicle.load_plant()
    ss = np.random.SeedSequence([base.seed, VALIDATION_TAG])
    eps = {
        s: sample_episodes(
            base.scenario(s), a.episodes, base.evaluate.steps, plant, np.random.default_rng(g), base.sim.dt
        )
        for s, g in zip(scenarios, ss.spawn(len(scenarios)))
    }
    print(f"{a.config}: the certified constant PID per recipe, {a.episodes} validation episodes per scenario")
    print(f"{'recipe':>16} {'l':>7} {'train s':>8} " + " ".join(f"{s:>30}" for s in scenarios))
    rows: dict = {}
    first: dict | None = None
    for name in a.recipes:
        cfg = _config(a.config, name)
        t = time.perf_counter()
        pol = train(cfg, "constant_certified").policy
        wall = time.perf_counter() - t
        model = cfg.vehicle.load_model()
        per = {}
        for s in scenarios:
            k = masked_kernel(pol.kernel(eps[s].batch), model)
            r = rollout(plant, k, eps[s], model=model, log=1, dt=cfg.sim.dt, substeps=cfg.sim.substeps)
            per[s] = np.mean(squared_error(r.eta[:, 1:], model.dof_mask), axis=-1)  # (episodes,)
        first = first or per
        cells = []
        row = {"filter_gain": float(np.asarray(pol.filter_gain)), "train_s": round(wall, 1)}
        for s in scenarios:
            mse = float(np.mean(per[s]))
            paired = float(np.exp(np.mean(np.log(per[s] / first[s]))))
            row[s] = {"mse": mse, "paired_to_first": paired}
            cells.append(f"{mse:.4e} ({paired:.3f})")
        rows[name] = row
        print(
            f"{name:>16} {row['filter_gain']:>7.3g} {wall:>8.0f} " + " ".join(f"{c:>30}" for c in cells),
            flush=True,
        )
    write_json(a.json, {"config": a.config, "episodes": a.episodes, "recipes": rows, "machine": machine()})


if __name__ == "__main__":
    main()
