"""Cross-Entropy training of the LB-PID policy: the whole population as one batch per epoch.

Each epoch every candidate w_j (2918 weights) runs one episode of ``train.steps`` control steps
from its own random initial state; its cost is J = sum_steps 1/6 sum_i e_i^2 (true state). The
CEM (`uuvpid.optim.cem`) keeps the 5 lowest.

Random streams (from ``SeedSequence(seed)``): CEM sampling, training episodes, validation
episodes; variants trained with the same seed see the same episodes (common random numbers).

At the end, the final CEM mean and the best candidate ever seen are both run on the same
``train.validation_episodes`` episodes, and the lower mean cost is kept as the policy: a single
lucky episode is not a reliable estimate of a candidate's quality.

A run directory holds ``config.toml``, ``train_log.csv``, ``checkpoint.npz`` (written atomically
every epoch: CEM state with its generator, the log, wall time, a key of the configuration) and
``policy.npz``. Each epoch's episodes come from their own child stream (seed, epoch), so a resumed
run continues bit for bit.
"""

from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from .closed_loop import rollout
from .config import Config, PolicyConfig
from .control import LBPolicy
from .lyapunov import random_P
from .optim.cem import CEM
from .policy import N_WEIGHTS
from .scenarios import sample_episodes
from .vehicle import load_vehicle

__all__ = ["LOG_COLUMNS", "TrainResult", "load_policy", "policy_config", "train"]

LOG_COLUMNS = ("epoch", "best_cost", "elite_mean_cost", "population_mean_cost", "wall_s")


class RunDirError(ValueError):
    """The run directory cannot be used (exists, or is not a resumable run)."""


def policy_config(config: Config, variant: str = "lb") -> PolicyConfig:
    """The policy options of a trained variant: the config's, with the variant's switches on."""
    return config.for_variant(variant).policy


def make_P(pc: PolicyConfig) -> np.ndarray:
    """The policy's fixed P from its seed: U(0, 1) entries with cond <= P_max_cond (the paper's),
    or, as an ablation, a random orthogonal matrix, for which P diag(Lambda) P^-1 is symmetric and
    so the paper's check (Lambda > 0) and the rigorous one (sym(M_i) > 0) coincide."""
    rng = np.random.default_rng(pc.P_seed)
    if pc.P_kind == "orthogonal":
        Q, Rq = np.linalg.qr(rng.standard_normal((6, 6)))
        return Q * np.sign(np.diag(Rq))
    return random_P(rng, pc.P_max_cond)


@dataclass
class TrainResult:
    """Outcome of a training run."""

    policy: LBPolicy
    log: list[dict]
    selected: str  # "mean" or "best"
    validation_cost: float
    wall_s: float
    out_dir: Path | None


def _lb(weights, P, pc: PolicyConfig, name: str) -> LBPolicy:
    return LBPolicy(weights=weights, P=P, alpha_mode=pc.alpha_mode, input_scaling=pc.input_scaling,
                    positive_actions=pc.positive_actions, deterministic=False, name=name)


def _write_log(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=LOG_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow(r)


def _read_log(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{"epoch": int(r["epoch"]), **{k: float(r[k]) for k in LOG_COLUMNS[1:]}}
                for r in csv.DictReader(f)]


def _resume_key(config: Config) -> str:
    """Hash of everything a resumed run must share with the original (the epoch budget may grow)."""
    return config.replace(train=replace(config.train, epochs=1)).hash()


def _episode_rng(ep_ss: np.random.SeedSequence, epoch: int) -> np.random.Generator:
    """The training episodes of one epoch: a child stream per epoch, so a resume needs no state."""
    return np.random.default_rng(np.random.SeedSequence(ep_ss.entropy,
                                                        spawn_key=ep_ss.spawn_key + (epoch,)))


def _save_checkpoint(path: Path, cem: CEM, key: str, wall: float, rows) -> None:
    state = cem.state_dict()
    state["resume_key"] = np.array(key)
    state["wall_s"] = np.array(wall)
    state["log_json"] = np.array(json.dumps(rows))
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **state)
    os.replace(tmp, path)


def _load_checkpoint(path: Path, config: Config):
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        key = str(d.pop("resume_key"))
        wall = float(d.pop("wall_s"))
        rows = json.loads(str(d.pop("log_json")))
    except (OSError, KeyError, ValueError) as exc:
        raise RunDirError(f"{path}: not a uuvpid training checkpoint ({exc})") from None
    if key != _resume_key(config):
        raise RunDirError(f"{path}: the checkpoint was made with a different configuration "
                          "(only train.epochs may change on --resume)")
    return CEM.from_state_dict(d, config.cem), wall, rows


def prepare_run_dir(out: Path, overwrite: bool = False, resume: bool = False) -> None:
    """Create ``out``; refuse an existing non-empty one unless overwrite/resume says otherwise."""
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out} exists and is not a directory")
    if out.exists() and any(out.iterdir()) and not (overwrite or resume):
        raise RunDirError(f"{out} already exists and is not empty (use --overwrite, or --resume)")
    if resume and not (out / "checkpoint.npz").is_file():
        raise RunDirError(f"{out}: nothing to resume (no checkpoint.npz)")
    if overwrite and not resume and out.exists():
        for name in ("checkpoint.npz", "train_log.csv", "policy.npz", "config.toml"):
            (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)


def train(config: Config, variant: str = "lb", out_dir: str | Path | None = None, *,
          resume: bool = False, overwrite: bool = False, progress: bool = False,
          stop_after: int | None = None) -> TrainResult:
    """Train one LB-PID variant with CEM.

    Parameters
    ----------
    config : Config
    variant : str
        A key of `uuvpid.config.VARIANTS`: ``lb`` (the paper's), ``lb_constrained`` (positive
        actions), ``lb_constrained_orth`` (positive actions, orthogonal P), ``lb_scaled`` (input
        scaling), ``lb_alpha_paper`` (the paper's alpha), ``lb_crn`` (common random numbers in
        training), ``lb_improved`` (all our improvements).
    out_dir : path, optional
        Run directory (checkpoint every epoch); None keeps everything in memory.
    resume : bool
        Continue the run in ``out_dir`` from its checkpoint (bit-for-bit as an uninterrupted run).
    stop_after : int, optional
        Stop after this many epochs in total (simulates an interruption; for tests).
    """
    config = config.for_variant(variant)
    pc = config.policy
    plant = load_vehicle(config.vehicle.plant)
    model = load_vehicle(config.vehicle.model)
    P = make_P(pc)
    cem_ss, ep_ss, val_ss = np.random.SeedSequence(config.seed).spawn(3)
    scenario = config.scenario(config.train.scenario)
    N = config.cem.popsize
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        prepare_run_dir(out, overwrite=overwrite, resume=resume)
    if resume:
        if out is None:
            raise RunDirError("resume needs the run directory (out_dir)")
        cem, wall0, rows = _load_checkpoint(out / "checkpoint.npz", config)
        if len(rows) > config.train.epochs:
            raise RunDirError(f"{out}: the checkpoint already has {len(rows)} epochs, more than "
                              f"train.epochs = {config.train.epochs}; resume with --epochs >= {len(rows)}")
        if cem.dim != N_WEIGHTS:
            raise RunDirError(f"{out}: checkpoint has dimension {cem.dim}, expected {N_WEIGHTS}")
    else:
        cem = CEM(N_WEIGHTS, config.cem, np.random.default_rng(cem_ss))
        wall0, rows = 0.0, []
    key = _resume_key(config)
    if out is not None:
        (out / "config.toml").write_text(config.to_toml())
        _write_log(out / "train_log.csv", rows)
    member = np.arange(N, dtype=np.int64)
    epochs = config.train.epochs if stop_after is None else min(stop_after, config.train.epochs)
    t0 = time.perf_counter() - wall0
    bar = tqdm(total=config.train.epochs, initial=len(rows), desc=f"train {variant}",
               disable=not progress, unit="epoch", leave=False)
    for epoch in range(len(rows) + 1, epochs + 1):
        X = cem.ask()
        if config.train.common_random_numbers:  # one draw, shared by every candidate
            ep = _stack_episodes(sample_episodes(scenario, 1, config.train.steps, plant.n_thrusters,
                                                 _episode_rng(ep_ss, epoch), config.sim.dt), N)
        else:
            ep = sample_episodes(scenario, N, config.train.steps, plant.n_thrusters,
                                 _episode_rng(ep_ss, epoch), config.sim.dt)
        res = rollout(plant, _lb(X, P, pc, variant).kernel(N, member), ep, model=model, log=0,
                      dt=config.sim.dt, substeps=config.sim.substeps)
        cost = np.where(np.isfinite(res.cost), res.cost, np.inf)
        cem.tell(X, cost)
        elite = np.sort(cost)[:config.cem.n_elites]
        rows.append({"epoch": epoch, "best_cost": float(cost.min()),
                     "elite_mean_cost": float(elite.mean()),
                     "population_mean_cost": float(np.mean(cost)),
                     "wall_s": round(time.perf_counter() - t0, 4)})
        if out is not None:
            with open(out / "train_log.csv", "a", newline="") as f:
                csv.DictWriter(f, fieldnames=LOG_COLUMNS).writerow(rows[-1])
            _save_checkpoint(out / "checkpoint.npz", cem, key, rows[-1]["wall_s"], rows)
        bar.update(1)
        bar.set_postfix(best=f"{rows[-1]['best_cost']:.3g}", elite=f"{rows[-1]['elite_mean_cost']:.3g}")
    bar.close()
    # choose between the final mean and the best-ever candidate on common validation episodes
    r = cem.result
    cands = np.stack([r.mean, r.best_x if r.best_x is not None else r.mean])
    nv = config.train.validation_episodes
    vep = sample_episodes(scenario, nv, config.train.steps, plant.n_thrusters,
                          np.random.default_rng(val_ss), config.sim.dt)
    vep2 = _stack_episodes(vep, 2)
    vres = rollout(plant, _lb(cands, P, pc, variant).kernel(2 * nv, np.repeat([0, 1], nv)), vep2,
                   model=model, log=0, dt=config.sim.dt, substeps=config.sim.substeps)
    vcost = np.nan_to_num(vres.cost.reshape(2, nv).mean(axis=1), nan=np.inf)
    pick = int(np.argmin(vcost))
    policy = _lb(cands[pick], P, pc, variant)
    wall = time.perf_counter() - t0
    if out is not None:
        save_policy(out / "policy.npz", policy, config, variant, ("mean", "best")[pick], float(vcost[pick]))
    return TrainResult(policy=policy, log=rows, selected=("mean", "best")[pick],
                       validation_cost=float(vcost[pick]), wall_s=wall, out_dir=out)


def _stack_episodes(ep, reps: int):
    from .scenarios import Episodes

    return Episodes(**{k: np.concatenate([getattr(ep, k)] * reps) for k in
                       ("eta0", "nu0", "sensor", "sensor_nu", "actuator", "current", "action_noise")})


def save_policy(path: Path, policy: LBPolicy, config: Config, variant: str, selected: str,
                validation_cost: float) -> None:
    """Write a trained policy (weights, P, settings, config hash) to an .npz file."""
    np.savez(path, weights=np.asarray(policy.weights), P=policy.P, variant=np.array(variant),
             alpha_mode=np.array(policy.alpha_mode), input_scaling=np.array(policy.input_scaling),
             positive_actions=np.array(policy.positive_actions), selected=np.array(selected),
             validation_cost=np.array(validation_cost), config_hash=np.array(config.hash()),
             plant=np.array(config.vehicle.plant), model=np.array(config.vehicle.model))


def load_policy(path: str | Path, deterministic: bool = False, variant: str = "lb") -> LBPolicy:
    """Read a policy written by `train`: a ``policy.npz``, a train run directory, or a reproduce
    run directory (its ``train/<variant>/policy.npz``)."""
    from .export import find_policy

    p = Path(path)
    if not p.exists():
        raise ValueError(f"policy file {p} not found")
    p = find_policy(p, variant)
    try:
        with np.load(p, allow_pickle=False) as z:
            return LBPolicy(weights=z["weights"], P=z["P"], alpha_mode=str(z["alpha_mode"]),
                            input_scaling=bool(z["input_scaling"]),
                            positive_actions=bool(z["positive_actions"]),
                            deterministic=deterministic, name=str(z["variant"]))
    except (KeyError, OSError, ValueError, EOFError) as exc:
        what = f"missing field {exc}" if isinstance(exc, KeyError) else "unreadable as a policy .npz"
        raise ValueError(f"{p}: not a uuvpid policy file ({what})") from None
