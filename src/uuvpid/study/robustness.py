"""Robustness map: each controller on plants scaled away from its model (docs/effort_and_margins.md §3).

    res = robustness_map(config, {"naive": ctrl, "tuned": ctrl2})   # {factor: {...}}
    robustness_of_run("runs/tuned")                                  # robustness.json + figure

One factor at a time (`FACTORS`: mass, added mass, damping, rotor time constant) is multiplied by
each of the scales (`DEFAULT_SCALES`); the controller's model stays the config's, the plant is the
scaled one. Every plant and controller runs the same episodes (common random numbers): the
nominal scenario's initial states, no disturbance, so the map shows what the plant change alone
does. Per factor, scale and controller: the mean MSE over the non-diverged episodes and the
percentage of diverged episodes.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .. import rundir
from ..config import Config
from ..physics.scenarios import sample_episodes
from ..physics.vehicle import Vehicle, load_vehicle
from ..rundir import RunDir
from .metrics import squared_error

__all__ = [
    "DEFAULT_EPISODES",
    "DEFAULT_SCALES",
    "DEFAULT_STEPS",
    "FACTORS",
    "robustness_map",
    "robustness_of_run",
    "scaled_vehicle",
    "write_robustness",
]

FACTORS = ("mass", "added_mass", "damping", "rotor_time_constant")
# from half to five times the model: a payload or a flooded frame, a fairing, a thruster that
# lags (a worn or fouled propeller, a slower speed controller)
DEFAULT_SCALES = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0)
# 8 episodes of 30 s: the transient from the scenario's initial offsets and its settling, ~10 s of
# compiled rollouts for five controllers on two cores (the study's extra time)
DEFAULT_EPISODES = 8
DEFAULT_STEPS = 600


def scaled_vehicle(vehicle, factor: str, scale: float) -> Vehicle:
    """``vehicle`` with one physical factor multiplied by ``scale`` (> 0).

    ``mass``: the rigid-body mass and inertia, with the volume raised by (scale - 1) m / rho so
    that the net buoyancy W - B is unchanged (a ballasted payload); ``added_mass``: M_A;
    ``damping``: the linear and quadratic damping; ``rotor_time_constant``: every thruster's T_i.
    """
    v = load_vehicle(vehicle)
    s = float(scale)
    if not (np.isfinite(s) and s > 0):
        raise ValueError(f"scale: expected a positive factor, got {scale!r}")
    tag = f"{v.name}*{factor}{s:g}"
    if factor == "mass":
        return replace(
            v,
            name=tag,
            mass=v.mass * s,
            inertia=np.asarray(v.inertia) * s,
            volume=v.volume + (s - 1) * v.mass / v.density,
        )
    if factor == "added_mass":
        return replace(v, name=tag, M_a=np.asarray(v.M_a) * s)
    if factor == "damping":
        return replace(v, name=tag, D_lin=np.asarray(v.D_lin) * s, D_quad=np.asarray(v.D_quad) * s)
    if factor == "rotor_time_constant":
        th = tuple(replace(t, time_constant=t.time_constant * s) for t in v.thrusters)
        return replace(v, name=tag, thrusters=th)
    raise ValueError(f"factor: expected one of {', '.join(FACTORS)}, got {factor!r}")


def _check_scales(scales) -> tuple[float, ...]:
    sc = tuple(float(x) for x in scales)
    if not sc or not all(np.isfinite(x) and x > 0 for x in sc):
        raise ValueError(f"scales: expected positive factors, got {list(scales)}")
    return tuple(sorted(set(sc)))


def robustness_map(
    config: Config,
    controllers: dict,
    *,
    scales=DEFAULT_SCALES,
    factors=FACTORS,
    episodes: int = DEFAULT_EPISODES,
    steps: int = DEFAULT_STEPS,
    scenario: str | None = None,
    plant: Vehicle | None = None,
    model: Vehicle | None = None,
) -> dict:
    """MSE and divergence of each controller over plants scaled one factor at a time.

    Parameters
    ----------
    config : Config
        Its plant is scaled, its model is the controllers' model, its seed draws the episodes.
    controllers : dict
        ``{name: controller}``: compiled controllers (``kernel(batch)``) or step controllers
        (``act``, through `uuvpid.study.evaluate.step_rollout` and the config's gain map).
    scales : sequence of float
        Multipliers of each factor (1 = the config's plant).
    episodes, steps : int
        Per plant and controller.
    scenario : str, optional
        Whose initial states (default ``nominal`` when the config has it, else its first
        scenario); its disturbances are switched off.
    plant, model : Vehicle, optional
        The config's vehicles when already loaded (`uuvpid.resolved.ResolvedRun`).

    Returns
    -------
    dict
        ``{"factors": {factor: {"scales": [...], "controllers": {name: {"mse": [...],
        "diverged_pct": [...]}}}}, "episodes", "steps", "scenario", "wall_s"}``; an MSE is None
        where every episode diverged.
    """
    from ..control.closed_loop import rollout
    from ..physics.scenarios import Scenario
    from .evaluate import _default_pid, _is_step, step_rollout

    t0 = time.perf_counter()
    scales = _check_scales(scales)
    for f in factors:
        if f not in FACTORS:
            raise ValueError(f"factors: expected some of {', '.join(FACTORS)}, got {f!r}")
    if not controllers:
        raise ValueError("controllers: nothing to map")
    scen = config.evaluate.scenarios
    sname = scenario or ("nominal" if "nominal" in scen else scen[0])
    base = config.scenario(sname)
    # the scenario's initial-state ranges, without any disturbance
    quiet = Scenario(
        name=f"{sname} (no disturbance)",
        **{k: getattr(base, k) for k in ("init_position", "init_roll_pitch", "init_yaw")},
    )
    plant0 = config.vehicle.load_plant() if plant is None else plant
    model = config.vehicle.load_model() if model is None else model
    ep = sample_episodes(
        quiet,
        episodes,
        steps,
        plant0,
        np.random.default_rng(np.random.SeedSequence([config.seed, 3])),
        config.sim.dt,
    )

    # the plants of the map: the nominal one, then each factor's scales but 1
    cells = [(f, x) for f in factors for x in scales if x != 1.0]
    plants = [plant0] + [scaled_vehicle(plant0, f, x) for f, x in cells]

    def stats(eta: np.ndarray, bad: np.ndarray) -> tuple[float, float]:
        mse = squared_error(eta[~bad, 1:]).mean(axis=1) if (~bad).any() else np.array([])
        return (float(np.mean(mse)) if mse.size else float("nan")), float(100 * np.mean(bad))

    def run(plant, ctrl, episodes_):
        B = episodes_.batch
        if _is_step(ctrl):
            pid = getattr(ctrl, "pid", None) or _default_pid(config)
            return step_rollout(
                plant, ctrl, episodes_, pid=pid, model=model, dt=config.sim.dt, substeps=config.sim.substeps
            )
        return rollout(
            plant,
            ctrl.kernel(B),
            episodes_,
            model=model,
            log=1,
            dt=config.sim.dt,
            substeps=config.sim.substeps,
        )

    res: dict = {}  # (controller, plant index) -> (mse, diverged %)
    from ..physics import scenarios as _sc

    schedule = getattr(_sc, "PlantSchedule", None)  # the loop's per-episode plants, when it has them
    if schedule is not None:  # one rollout per controller over every plant's episodes
        loose: Any = ep  # Episodes.repeat and with_plants come with the PlantSchedule
        big = loose.repeat(len(plants)).with_plants([schedule(p) for p in plants for _ in range(episodes)])
        for c, ctrl in controllers.items():
            r = run(plant0, ctrl, big)
            eta, bad = r.logged("eta"), r.diverged
            for i in range(len(plants)):
                rows = slice(i * episodes, (i + 1) * episodes)
                res[c, i] = stats(eta[rows], bad[rows])
    else:  # one rollout per plant and controller
        for c, ctrl in controllers.items():
            for i, p in enumerate(plants):
                r = run(p, ctrl, ep)
                res[c, i] = stats(r.logged("eta"), r.diverged)
    out: dict = {}
    for f in factors:
        per: dict = {c: {"mse": [], "diverged_pct": []} for c in controllers}
        for x in scales:
            i = 0 if x == 1.0 else 1 + cells.index((f, x))
            for c in controllers:
                m, d = res[c, i]
                per[c]["mse"].append(m if np.isfinite(m) else None)
                per[c]["diverged_pct"].append(d)
        out[f] = {"scales": list(scales), "controllers": per}
    return {
        "factors": out,
        "episodes": int(episodes),
        "steps": int(steps),
        "scenario": sname,
        "plant": plant0.name,
        "model": model.name,
        "wall_s": round(time.perf_counter() - t0, 2),
    }


def _run_controllers(run: Path, config: Config) -> tuple[dict, list[str]]:
    """The controllers of a run directory's ``metrics.json`` that can be rebuilt from its files."""
    from ..control.resolve import resolve_controller
    from .metrics import controllers_of

    metrics = RunDir(run).read_metrics()
    names = controllers_of(next(iter(metrics.values())))
    pols = {p.parent.name: p for p in sorted(RunDir(run).train().glob(f"*/{rundir.POLICY}"))}
    ctrls, skipped = {}, []
    for c in names:
        try:
            ctrls[c] = resolve_controller(c, policies=pols, deterministic=config.policy.deterministic)
        except ValueError:
            skipped.append(c)  # a baseline agent, say: not in train/
    return ctrls, skipped


def robustness_of_run(
    run_dir: str | Path,
    *,
    scales=DEFAULT_SCALES,
    episodes: int = DEFAULT_EPISODES,
    steps: int = DEFAULT_STEPS,
    controllers: dict | None = None,
    config: Config | None = None,
) -> dict:
    """`robustness_map` of a run directory's controllers into ``robustness.json`` and
    ``figures/robustness.png``.

    The controllers are those of its ``metrics.json`` rebuilt from ``train/*/policy.npz`` (the
    ones that cannot be, a baseline agent, are listed under ``skipped``), or ``controllers``;
    the config is its ``config.toml`` unless given.
    """
    from ..config import load_config
    from ..fileio import atomic_savefig
    from .plots import plot_robustness

    run, rd = Path(run_dir), RunDir(run_dir)
    if config is None:
        if not rd.config.is_file():
            raise ValueError(f"{run}: no {rundir.CONFIG} (not a run directory)")
        config = load_config(rd.config)
    skipped: list[str] = []
    if controllers is None:
        if not rd.metrics.is_file():
            raise ValueError(f"{run}: no {rundir.METRICS} (not an evaluated run directory)")
        controllers, skipped = _run_controllers(run, config)
    res = robustness_map(config, controllers, scales=scales, episodes=episodes, steps=steps)
    if skipped:
        res["skipped"] = skipped
    write_robustness(run, res)
    rd.figures.mkdir(parents=True, exist_ok=True)
    atomic_savefig(plot_robustness(res), rd.figure("robustness.png"))
    return res


def write_robustness(run_dir: str | Path, result: dict) -> Path:
    """``run_dir/robustness.json`` (strict JSON: an MSE over no episode is null)."""
    return RunDir(run_dir).write_robustness(result)
