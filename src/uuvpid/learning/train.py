"""Training of a gain-map controller: the paper's CEM on the LB policy, and the tuned variants.

One epoch (generation): the optimiser proposes N candidates; every candidate runs
``train.episodes_per_candidate`` (K) episodes of ``train.steps`` control steps, all candidates of
the population as one compiled batch; its cost is the mean over its K episodes of
J = sum_steps 1/6 sum_i e_i^2 (true state). The paper's set-up is K = 1, each candidate from its
own random initial state. With ``common_random_numbers`` every candidate runs the SAME K episodes,
so the ranking compares controllers rather than initial states (docs/tuning.md §3); with
``train.scenarios`` the K episodes cycle through a mix of scenarios. Optional terms
(`uuvpid.learning.objective`, docs/process_variation.md §3): an effort penalty on saturated
thrusters and the thrust rate (``train.effort_*``), and a risk measure over the K episodes instead
of their mean (``train.risk``: CVaR or the worst); a scenario with ``process_variation`` in the mix
trains over a distribution of plants.

What is trained (``policy.parameterization``): the paper's policy network (``network``, 2918
weights), the 19 gain-map parameters held constant (``constant``), or a network that corrects a
given constant solution (``residual``; all weights zero reproduces the constant exactly). The
optimiser is the paper's CEM or CMA-ES (``optimizer.name``), both behind one ask/tell protocol.

Which candidate is kept: with ``train.validation_every = N > 0``, the optimiser's mean is scored on
fixed validation episodes (their own random stream; never the evaluation episodes) before the
first epoch, every N epochs and after the last, and the best scored one is kept. With N = 0 (the
paper preset), the final CEM mean and the best candidate ever seen are compared on the validation
episodes, as before.

Random streams (from ``SeedSequence(seed)``): optimiser sampling, training episodes, validation
episodes; variants trained with the same seed see the same episodes. Each epoch's episodes come
from their own child stream (seed, epoch), so a resumed run continues bit for bit.

A run directory holds ``config.toml``, ``train_log.csv`` (one line appended per epoch),
``checkpoint.npz`` (written atomically every epoch, after the log line: optimiser state with its
generator, the best validated solution, the log's epoch count and last row, wall time, a key of
the configuration; its size does not grow with the epochs, docs/file_safety.md §7) and
``policy.npz``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from ..artifacts import load_policy, save_policy
from ..config import Config, PolicyConfig
from ..control.closed_loop import rollout
from ..control.controllers import ConstantGains, LBPolicy
from ..control.dofs import masked_kernel
from ..control.lyapunov import N_ACTION, NAIVE_EPS
from ..control.lyapunov import make_P as _make_P
from ..control.policy import N_WEIGHTS
from ..fileio import RunDirError, append_text, atomic_savez, atomic_write_text, load_npz
from ..physics.scenarios import Episodes, PlantSchedule, sample_episodes
from ..rundir import TrainDir
from .objective import effort_terms, needs_thrust, risk
from .optim import make_optimizer

__all__ = ["LOG_COLUMNS", "TrainResult", "load_policy", "make_P", "policy_config", "save_policy", "train"]

LOG_COLUMNS = ("epoch", "best_cost", "elite_mean_cost", "population_mean_cost", "validation_cost", "wall_s")


def _write_reference(out: Path, plant, model, vep: Episodes, config: Config) -> None:
    """``out/reference.json``: the naive PID's mean cost on the validation episodes."""
    from ..control.controllers import LyapunovPID

    r = rollout(
        plant,
        masked_kernel(LyapunovPID.naive().kernel(vep.eta0.shape[0]), model),
        vep,
        model=model,
        log=0,
        dt=config.sim.dt,
        substeps=config.sim.substeps,
    )
    c = np.where(np.isfinite(r.cost), r.cost, np.nan)
    ref = float(np.nanmean(c)) if np.isfinite(c).any() else None
    atomic_write_text(
        TrainDir(out).reference,
        json.dumps({"naive_validation_cost": ref, "episodes": int(c.size)}, allow_nan=False) + "\n",
    )


def policy_config(config: Config, variant: str = "lb") -> PolicyConfig:
    """The policy options of a trained variant: the config's, with the variant's switches on."""
    return config.for_variant(variant).policy


def make_P(pc: PolicyConfig) -> np.ndarray:
    """The policy's fixed P from its config (`uuvpid.control.lyapunov.make_P`)."""
    return _make_P(pc.P_kind, pc.P_seed, pc.P_max_cond)


@dataclass
class TrainResult:
    """Outcome of a training run; ``plot()`` draws its training curve."""

    policy: LBPolicy | ConstantGains
    log: list[dict]  # one row per epoch, the columns LOG_COLUMNS (as train_log.csv)
    selected: str  # "mean", "best" or "mean@EPOCH"
    validation_cost: float
    wall_s: float
    out_dir: Path | None
    variant: str = "lb"

    def columns(self) -> dict[str, np.ndarray]:
        """The log as columns {name: (epochs,)} (NaN for an epoch that was not scored)."""
        num = lambda v: np.nan if v is None or v == "" else float(v)  # noqa: E731
        return {k: np.array([num(r.get(k)) for r in self.log], dtype=float) for k in LOG_COLUMNS}

    def plot(self, *, ax=None, title: str | None = None, episode_steps: int | None = None):
        """The training curve (`uuvpid.learning.train_plot.plot_training_curves`): best, elite-mean
        and population-mean cost per epoch, and the validation cost. Returns a
        `uuvpid.plotting.Plot` (``figure``, ``axes``, ``lines``)."""
        from ..plotting import Plot
        from .train_plot import plot_training_curves

        fig = plot_training_curves(
            {self.variant: self.columns()}, ax=ax, title=title, episode_steps=episode_steps
        )
        return Plot.of(fig)


@dataclass(frozen=True)
class Parameterization:
    """What the optimiser searches: D parameters and how they become a controller."""

    dim: int
    x0: np.ndarray | None  # start of the search (None: the optimiser's default)
    build: Callable[..., Any]  # (X (n, D) or (D,), name) -> controller with kernel()


LOG_PARAM_CLIP = (-30.0, 25.0)  # log-coordinates of the constant search: exp() stays finite


def softplus_inv(y) -> np.ndarray:
    """a with softplus(a) = y > 0, stable for tiny and huge y."""
    y = np.asarray(y, dtype=float)
    return y + np.log(-np.expm1(-y))


def constant_params(phi, pc: PolicyConfig) -> np.ndarray:
    """Raw gain-map parameters (..., 19) from the constant search's log-coordinates phi (..., 19).

    The search runs on phi = log(Lambda - floor) (and the same for eps): gains that span orders of
    magnitude (the tuned ones reach 1e4) are then a few units away, not 1e4 (docs/tuning.md §3).
    The raw parameter is what the controller's map (floor + softplus) turns into that Lambda.
    """
    y = np.exp(np.clip(np.asarray(phi, dtype=float), *LOG_PARAM_CLIP))
    if pc.certified or pc.positive_actions:
        return softplus_inv(y)
    return y  # the raw map: Lambda = exp(phi) directly


def naive_start(pc: PolicyConfig) -> np.ndarray:
    """Log-coordinates (19,) of the naive PID's Lambda = 0.5 (eps 1e-5, or 2e-3 when certified)."""
    from ..control.lyapunov import CERT_FLOOR

    a = np.array([0.5] * 18 + [2e-3 if pc.certified else NAIVE_EPS])
    return np.log(a - (CERT_FLOOR if pc.certified else 0.0))


def pd_start(pc: PolicyConfig, M: np.ndarray, omega: float, zeta: float = 1.0) -> np.ndarray:
    """Log-coordinates (19,) of a critically damped start: per DOF, with m_i = M_ii of the
    controller's model, kd = 2 zeta omega m_i and kp = omega^2 m_i at rest (kd = M_eta + M1,
    kp = kd + (2/alpha) ki + M3; ki small). The engineer's first guess, refined by the search."""
    from ..control.lyapunov import CERT_FLOOR

    m = np.diag(np.asarray(M, dtype=float))
    floor = CERT_FLOOR if pc.certified else np.zeros(19)
    lam1 = np.maximum(2 * zeta * omega * m - m, 1.0)
    lam3 = np.maximum(omega * omega * m - m - lam1, 1.0)
    a = np.concatenate([lam1, np.full(6, 1.0), lam3, [2e-3 if pc.certified else NAIVE_EPS]])
    return np.log(np.maximum(a - floor, 1e-12))


FILTER_GAIN_MIN = 1e-3  # the smallest pose-filter gain the tuner may choose (docs/pose_filter.md §4)


def filter_gain_of(z) -> np.ndarray:
    """The pose filter's gain l = exp(z) from the search's log-coordinate z, within
    [FILTER_GAIN_MIN, 1] (1: off)."""
    return np.exp(np.clip(np.asarray(z, dtype=float), math.log(FILTER_GAIN_MIN), 0.0))


def _with_filter(space: Parameterization, start_gain: float) -> Parameterization:
    """``space`` with one more coordinate, the log of the pose filter's gain, started at
    ``start_gain``: the gains and the filter are tuned together (docs/pose_filter.md §4)."""
    d = space.dim
    assert space.x0 is not None  # the constant and residual searches start from a point
    x0 = np.append(space.x0, math.log(min(max(start_gain, FILTER_GAIN_MIN), 1.0)))

    def build(X, name):
        X = np.asarray(X, dtype=float)
        g = filter_gain_of(X[..., d])
        return space.build(X[..., :d], name, float(g) if g.ndim == 0 else g)

    return Parameterization(d + 1, x0, build)


def parameterization(config: Config, base=None, model=None) -> Parameterization:
    """The search space of a variant's resolved config; ``base`` is a residual's constant,
    ``model`` the controller's model `Vehicle` (default: the config's).

    The pose filter (docs/pose_filter.md): the controller carries ``policy.filter_gain``, or a
    residual its base's gain; with ``policy.tune_filter`` the gain's log is one more coordinate.
    """
    pc = config.policy
    P = make_P(pc)
    common: dict[str, Any] = dict(
        P=P, alpha_mode=pc.alpha_mode, positive_actions=pc.positive_actions, certified=pc.certified
    )
    space = _space(config, pc, base, common, model)
    if pc.tune_filter and pc.parameterization == "network":
        # checked here, not in the config: a run's resolved config carries its variant's policy
        # table, and the network variants beside it must still load
        raise ValueError(
            "policy.tune_filter needs parameterization = 'constant' or 'residual' (the network's "
            "search starts from random weights, not from a filter gain)"
        )
    if pc.tune_filter:
        start = pc.filter_gain if base is None or pc.parameterization != "residual" else base.filter_gain
        return _with_filter(space, float(np.min(start)))
    return space


def _space(config: Config, pc: PolicyConfig, base, common: dict[str, Any], model) -> Parameterization:
    """The gains' search space; its ``build(X, name, filter_gain)`` takes the filter gain too."""
    P = common["P"]
    if pc.parameterization == "constant":
        x0 = (
            naive_start(pc)
            if pc.start_omega == 0
            else pd_start(pc, (model or config.vehicle.load_model()).M, pc.start_omega)
        )
        return Parameterization(
            N_ACTION,
            x0,
            lambda X, name, g=pc.filter_gain: ConstantGains(
                params=constant_params(X, pc), name=name, filter_gain=g, **common
            ),
        )
    if pc.parameterization == "residual":
        if not isinstance(base, ConstantGains):
            raise ValueError("a residual policy needs the constant solution it corrects (base=...)")
        if (base.certified, base.positive_actions, base.alpha_mode) != (
            pc.certified,
            pc.positive_actions,
            pc.alpha_mode,
        ) or not np.array_equal(base.P, P):
            raise ValueError(
                f"residual base {base.name!r}: its map (certified, positive actions, "
                "alpha mode or P) differs from the residual's"
            )
        off = np.asarray(base.params, dtype=float)
        # the network's output is a correction relative to the base's size: in the linear range of
        # the softplus, Lambda = Lambda0 + scale * mu, so mu ~ 0.1 means ~10 % of Lambda0
        scale = np.maximum(1.0, np.logaddexp(0.0, off))
        return Parameterization(
            N_WEIGHTS,
            np.zeros(N_WEIGHTS),
            lambda X, name, g=base.filter_gain: LBPolicy(
                weights=X,
                input_scaling=pc.input_scaling,
                deterministic=True,
                offset=off,
                offset_scale=scale,
                name=name,
                filter_gain=g,
                **common,
            ),
        )
    return Parameterization(
        N_WEIGHTS,
        None,
        lambda X, name, g=pc.filter_gain: LBPolicy(
            weights=X,
            input_scaling=pc.input_scaling,
            deterministic=False,
            name=name,
            filter_gain=g,
            **common,
        ),
    )


def _optimizer_config(config: Config):
    return config.cem if config.optimizer.name == "cem" else config.cmaes


def _write_log(path: Path, rows: list[dict]) -> None:
    """The whole log, atomically (at the start, on a resume and at the end of a run)."""
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=LOG_COLUMNS)
    w.writeheader()
    for r in rows:
        w.writerow(r)
    atomic_write_text(path, buf.getvalue())


def _append_log(path: Path, row: dict) -> None:
    """One epoch's line appended to the log: per-epoch I/O independent of the epoch count."""
    buf = io.StringIO(newline="")
    csv.DictWriter(buf, fieldnames=LOG_COLUMNS).writerow(row)
    append_text(path, buf.getvalue())


def _log_value(key: str, text: str):
    if key == "epoch":
        return int(text)
    return None if text == "" else float(text)


def _read_log(path: Path, n: int) -> list[dict]:
    """The first ``n`` rows of a run's log; a last line cut short (a run killed during an append)
    and rows after the n-th (appended before the checkpoint that did not follow) are dropped."""
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise RunDirError(f"{path}: missing (the checkpoint's log; the run cannot be resumed)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise RunDirError(f"{path}: not a readable training log ({type(exc).__name__})") from None
    lines = text.split("\n")[:-1]  # the text after the last line end is incomplete (or empty)
    reader = csv.reader(lines)
    try:
        head = next(reader, None)
        if head != list(LOG_COLUMNS):
            raise ValueError(f"its header is not {','.join(LOG_COLUMNS)}")
        rows: list[dict] = []
        for cells in reader:
            if len(rows) == n:
                break
            if len(cells) != len(LOG_COLUMNS):
                raise ValueError(f"line {len(rows) + 2} has {len(cells)} cells")
            rows.append({k: _log_value(k, c) for k, c in zip(LOG_COLUMNS, cells)})
    except (ValueError, csv.Error) as exc:
        raise RunDirError(f"{path}: damaged training log ({exc})") from None
    if len(rows) < n:
        raise RunDirError(
            f"{path}: has {len(rows)} complete epochs, the checkpoint {n}; the run cannot be resumed"
        )
    return rows


def _resume_key(config: Config) -> str:
    """Hash of everything a resumed run must share with the original (the epoch budget may grow)."""
    return config.replace(train=replace(config.train, epochs=1)).hash()


def _episode_rng(ep_ss: np.random.SeedSequence, epoch: int) -> np.random.Generator:
    """The training episodes of one epoch: a child stream per epoch, so a resume needs no state."""
    return np.random.default_rng(np.random.SeedSequence(ep_ss.entropy, spawn_key=ep_ss.spawn_key + (epoch,)))


def _stack_episodes(ep: Episodes, reps: int) -> Episodes:
    """``reps`` copies of the episodes one after another (batch reps * B; plants carried)."""
    return ep.repeat(reps)


def draw_episodes(
    config: Config, n: int, rng: np.random.Generator, n_thrusters, per_candidate: int | None = None
) -> Episodes:
    """``n`` training-distribution episodes from the scenario mix.

    ``n_thrusters``: the plant `Vehicle` (its thruster limits scale the actuator noise), or a
    count (`uuvpid.physics.scenarios.sample_episodes`).

    Episode j is from scenario ``mix[(j % per_candidate) % len(mix)]``: with ``per_candidate = K``
    (rows j K .. j K + K - 1 belong to one candidate) every candidate gets the same mix of
    scenarios; without it, ``mix[j % len(mix)]``.
    """
    mix = config.train.scenario_mix
    if len(mix) == 1:
        return sample_episodes(
            config.scenario(mix[0]), n, config.train.steps, n_thrusters, rng, config.sim.dt
        )
    which = [(j % per_candidate if per_candidate else j) % len(mix) for j in range(n)]
    parts = []
    for s, g in enumerate(rng.spawn(len(mix))):
        count = which.count(s)
        parts.append(
            sample_episodes(config.scenario(mix[s]), count, config.train.steps, n_thrusters, g, config.sim.dt)
            if count
            else None
        )
    seen = [0] * len(mix)
    order = []
    for s in which:
        order.append((s, seen[s]))
        seen[s] += 1
    # the scenarios' parts interleaved (every field, plants included, by `Episodes.take`)
    present = [p for p in parts if p is not None]
    if any(p.plants is not None for p in present):  # a process-variation scenario in the mix:
        # the others' episodes run on the plant itself (a schedule without an event)
        present = [
            p if p.plants is not None else p.with_plants([PlantSchedule(n_thrusters)] * p.batch)
            for p in present
        ]
    offset = np.cumsum([0] + [p.batch for p in present])
    where = {s: j for j, s in enumerate(s for s in range(len(mix)) if parts[s] is not None)}
    rows = [int(offset[where[s]]) + i for s, i in order]
    return Episodes.concat(present).take(rows)


# optimiser state that grows by one value per epoch and equals a column of the log: kept in the log
# only, so that the checkpoint's size does not grow with the epoch count (docs/file_safety.md §7)
_HISTORY_IN_LOG = {"history_min_cost": "best_cost", "history_elite_mean_cost": "elite_mean_cost"}


def _save_checkpoint(path: Path, opt, key: str, wall: float, rows, best) -> None:
    """The checkpoint, atomically; its size is independent of the epoch count: the log's rows
    stay in ``train_log.csv`` (appended first), the checkpoint holds their count and the last."""
    state = dict(opt.state_dict())
    for k in _HISTORY_IN_LOG:
        state.pop(k, None)
    state["resume_key"] = np.array(key)
    state["wall_s"] = np.array(wall)
    state["log_epochs"] = np.array(len(rows))
    state["log_last_json"] = np.array(json.dumps(rows[-1] if rows else None))
    state["val_best_cost"] = np.array(best[0])
    state["val_best_x"] = np.asarray(best[1] if best[1] is not None else np.zeros(0), dtype=float)
    state["val_best_epoch"] = np.array(best[2])
    atomic_savez(path, **state)


def _load_checkpoint(path: Path, config: Config, opt):
    d = load_npz(path, "uuvpid training checkpoint")
    try:
        key = str(d.pop("resume_key"))
        wall = float(d.pop("wall_s"))
        if "log_json" in d:  # a checkpoint that carried its whole log (before the log was appended)
            rows = json.loads(str(d.pop("log_json")))
        else:
            n = int(d.pop("log_epochs"))
            last = json.loads(str(d.pop("log_last_json")))
            if n < 0:
                raise ValueError(f"log_epochs = {n}")
            rows = _read_log(TrainDir(path.parent).log, n)
            if rows:  # a stopped run scored its last mean into the log's last row, not the checkpoint's
                same = isinstance(last, dict) and all(
                    rows[-1][k] == last.get(k) for k in LOG_COLUMNS if k != "validation_cost"
                )
                if not same:
                    raise RunDirError(
                        f"{TrainDir(path.parent).log}: epoch {n} differs from the checkpoint's "
                        "(the log was edited); the run cannot be resumed"
                    )
                rows[-1] = {k: last[k] for k in LOG_COLUMNS}
            for k, col in _HISTORY_IN_LOG.items():
                if k in opt.state_dict():
                    d[k] = np.array([r[col] for r in rows], dtype=float)
        best = (
            float(d.pop("val_best_cost")),
            np.asarray(d.pop("val_best_x"), dtype=float),
            int(d.pop("val_best_epoch")),
        )
        if not math.isfinite(wall) or wall < 0:
            raise ValueError(f"wall_s = {wall}")
        if not isinstance(rows, list) or not all(
            isinstance(r, dict) and set(LOG_COLUMNS) <= set(r) for r in rows
        ):
            raise ValueError("log_json is not a list of log rows")
        if [r["epoch"] for r in rows] != list(range(1, len(rows) + 1)):
            raise ValueError("the log's epochs are not 1, 2, ...")
        if best[1].ndim != 1 or best[1].size not in (0, opt.dim):
            raise ValueError(f"val_best_x has shape {best[1].shape}")
    except (KeyError, ValueError, TypeError, IndexError, RecursionError) as exc:
        raise RunDirError(f"{path}: not a uuvpid training checkpoint ({exc})") from None
    if key != _resume_key(config):
        raise RunDirError(
            f"{path}: the checkpoint was made with a different configuration "
            "(only train.epochs may change on --resume)"
        )
    try:
        opt.load_state_dict(d)
    except (KeyError, ValueError, TypeError, IndexError, AttributeError) as exc:
        raise RunDirError(f"{path}: cannot restore the optimiser ({type(exc).__name__}: {exc})") from None
    return wall, rows, (best[0], best[1] if best[1].size else None, best[2])


def train(
    config: Config,
    variant: str = "lb",
    out_dir: str | Path | None = None,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = False,
    stop_after: int | None = None,
    base=None,
    resolved=None,
) -> TrainResult:
    """Train one variant.

    Parameters
    ----------
    config : Config
    variant : str
        A key of `uuvpid.config.VARIANTS`: the paper's ``lb`` and its ablations (``lb_constrained``,
        ``lb_constrained_orth``, ``lb_scaled``, ``lb_alpha_paper``, ``lb_crn``, ``lb_improved``,
        ``lb_certified``), or the tuned ``constant``, ``constant_certified`` and
        ``residual_certified``.
    out_dir : path, optional
        Run directory (checkpoint every epoch); None keeps everything in memory.
    resume : bool
        Continue the run in ``out_dir`` from its checkpoint (bit-for-bit as an uninterrupted run).
    stop_after : int, optional
        Stop after this many epochs in total (simulates an interruption; for tests).
    base : ConstantGains or path, optional
        A residual variant's constant solution (a trained ``constant_certified``, or its policy
        file / run directory).
    resolved : uuvpid.resolved.ResolvedRun, optional
        The run's names resolved once (its vehicles and the variant's config); default: resolved
        from ``config`` here.
    """
    if not isinstance(config, Config):
        raise ValueError(f"config: expected a uuvpid.config.Config, got {type(config).__name__}")
    if stop_after is not None and (
        isinstance(stop_after, bool) or not isinstance(stop_after, int) or stop_after < 0
    ):
        raise ValueError(f"stop_after: expected an integer >= 0, got {stop_after!r}")
    if resume and out_dir is None:
        raise RunDirError("resume needs the run directory (out_dir)")
    if resolved is not None:
        config, plant, model = resolved.for_variant(variant), resolved.plant, resolved.model
    else:
        config = config.for_variant(variant)
        plant, model = config.vehicle.load_plant(), config.vehicle.load_model()
    config = config.replace(variants={})  # folded in already (a resolved config may carry them)
    pc = config.policy
    if pc.parameterization == "residual" and base is None:
        raise ValueError(
            f"variant {variant!r} corrects a constant solution: give it with --base "
            f"RUN_DIR (Python: base=...), a trained {pc.residual_base!r} or its run directory"
        )
    if base is not None and not isinstance(base, ConstantGains):
        base = load_policy(base, variant=pc.residual_base or "constant_certified")
        if not isinstance(base, ConstantGains):
            raise ValueError("base: expected a constant-gain policy")
    space = parameterization(config, base, model)
    opt_ss, ep_ss, val_ss = np.random.SeedSequence(config.seed).spawn(3)
    tr = config.train
    K = tr.episodes_per_candidate
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        TrainDir(out).prepare(overwrite=overwrite, resume=resume)
    opt = make_optimizer(
        config.optimizer.name,
        space.dim,
        _optimizer_config(config),
        np.random.default_rng(opt_ss),
        None if config.optimizer.name == "cem" else space.x0,
    )
    N = opt.popsize
    # the log's "elite mean": CEM's elites, or CMA-ES's parents (the better half)
    n_elites = config.cem.n_elites if config.optimizer.name == "cem" else max(1, N // 2)
    best = (math.inf, None, -1)  # (validation cost, parameters, epoch) of the best scored mean
    if resume:
        if out is None:
            raise RunDirError("resume needs the run directory (out_dir)")
        wall0, rows, best = _load_checkpoint(TrainDir(out).checkpoint, config, opt)
        if len(rows) > tr.epochs:
            raise RunDirError(
                f"{out}: the checkpoint already has {len(rows)} epochs, more than "
                f"train.epochs = {tr.epochs}; resume with --epochs >= {len(rows)}"
            )
        if opt.dim != space.dim:
            raise RunDirError(f"{out}: checkpoint has dimension {opt.dim}, expected {space.dim}")
    else:
        wall0, rows = 0.0, []
    key = _resume_key(config)
    if out is not None:
        atomic_write_text(TrainDir(out).config, config.to_toml(base=out))  # vehicle paths relative
        _write_log(TrainDir(out).log, rows)

    nv = tr.validation_episodes
    vep = draw_episodes(config, nv, np.random.default_rng(val_ss), plant)
    if out is not None and not resume:  # the naive PID on the same episodes: the training figure's
        _write_reference(out, plant, model, vep, config)  # reference (uuvpid.study.plots)
    effort = needs_thrust(tr)

    def episode_costs(kernel, ep: Episodes) -> np.ndarray:
        """J of every episode (learning.objective): tracking, plus effort if weighted."""
        r = rollout(
            plant,
            kernel,
            ep,
            model=model,
            log=1 if effort else 0,
            dt=config.sim.dt,
            substeps=config.sim.substeps,
        )
        if not effort:
            return r.cost
        sat, rate = effort_terms(
            r.logged("thrust"), model.max_thrust, model.max_thrust_reverse, config.sim.dt, tr.effort_after
        )
        return r.cost + tr.effort_saturation * sat + tr.effort_rate * rate

    def validate(X: np.ndarray) -> np.ndarray:
        """Validation cost of each parameter vector (rows of X, the training's risk measure);
        failures are inf."""
        X = np.atleast_2d(X)
        n = X.shape[0]
        c = episode_costs(
            masked_kernel(space.build(X, variant).kernel(n * nv, np.repeat(np.arange(n), nv)), model),
            _stack_episodes(vep, n),
        )
        if tr.risk == "mean":  # the paper's: as it always was
            return np.nan_to_num(c.reshape(n, nv).mean(axis=1), nan=np.inf)
        return risk(c.reshape(n, nv), tr.risk, tr.risk_level)

    def score(epoch: int, bestv):
        v = float(validate(opt.mean)[0])
        return (v, np.array(opt.mean), epoch) if v < bestv[0] else bestv, v

    every = tr.validation_every
    if every and not rows:  # score the starting point: the kept solution is never worse than it
        best, _ = score(0, best)
    member = np.repeat(np.arange(N, dtype=np.int64), K)
    epochs = tr.epochs if stop_after is None else min(stop_after, tr.epochs)
    t0 = time.perf_counter() - wall0
    bar = tqdm(
        total=tr.epochs,
        initial=len(rows),
        desc=f"train {variant}",
        disable=not progress,
        unit="epoch",
        leave=False,
    )

    def episodes(epoch: int) -> Episodes:
        rng = _episode_rng(ep_ss, 0 if tr.fixed_episodes else epoch)
        if tr.common_random_numbers:  # one draw of K episodes, shared by every candidate
            # N copies of the K episodes one after another: candidate n (member = row // K) runs
            # rows n K .. n K + K - 1, i.e. exactly the K episodes, in the same order as every other
            return _stack_episodes(draw_episodes(config, K, rng, plant), N)
        return draw_episodes(config, N * K, rng, plant, per_candidate=K)

    # The next epoch's episodes are drawn in a thread while the optimiser asks for the next
    # candidates: both cores run the kernels during a rollout, one core the optimiser between
    # rollouts. Each epoch has its own stream, so the order of the draws changes no bit.
    drawer = ThreadPoolExecutor(1, thread_name_prefix="uuvpid-episodes")
    first = len(rows) + 1
    next_episodes = drawer.submit(episodes, first) if first <= epochs else None
    try:
        for epoch in range(first, epochs + 1):
            if opt.stop():
                break
            X = opt.ask()
            kernel = masked_kernel(space.build(X, variant).kernel(N * K, member), model)
            assert next_episodes is not None
            ep = next_episodes.result()
            c = episode_costs(kernel, ep)
            c = np.where(np.isfinite(c), c, np.inf)
            cost = c if K == 1 else risk(c.reshape(N, K), tr.risk, tr.risk_level)
            if not np.any(np.isfinite(cost)):  # nothing to rank: the set-up, not the search, is broken
                raise ValueError(
                    f"training {variant}: every candidate of epoch {epoch} failed (cost inf "
                    "or NaN): the closed loop diverges for all of them; check [sim], the "
                    "scenarios and the vehicles"
                )
            opt.tell(X, cost)
            # the draw overlaps the next ask, whose bulk (its normals) runs without the GIL
            next_episodes = drawer.submit(episodes, epoch + 1) if epoch < epochs else None
            elite = np.sort(cost)[:n_elites]
            vcost = None  # an empty cell: not scored at this epoch
            if every and (epoch % every == 0 or epoch == tr.epochs):  # an interruption scores nothing extra
                best, vcost = score(epoch, best)
            rows.append(
                {
                    "epoch": epoch,
                    "best_cost": float(cost.min()),
                    "elite_mean_cost": float(elite.mean()),
                    "population_mean_cost": float(np.mean(cost)),
                    "validation_cost": vcost,
                    "wall_s": round(time.perf_counter() - t0, 4),
                }
            )
            if out is not None:  # the log first: a checkpoint never has more epochs than the log
                _append_log(TrainDir(out).log, rows[-1])
                _save_checkpoint(TrainDir(out).checkpoint, opt, key, rows[-1]["wall_s"], rows, best)
            bar.update(1)
            bar.set_postfix(best=f"{rows[-1]['best_cost']:.3g}", elite=f"{rows[-1]['elite_mean_cost']:.3g}")
    finally:
        drawer.shutdown(wait=True, cancel_futures=True)
    bar.close()
    if every:
        if rows and rows[-1]["validation_cost"] is None:  # stopped early: score the last mean
            best, rows[-1]["validation_cost"] = score(len(rows), best)
        if not math.isfinite(best[0]):
            raise ValueError(f"training {variant}: every validated solution failed (cost inf or NaN)")
        x, vbest, selected = np.asarray(best[1]), best[0], f"mean@{best[2]}"
    else:  # the paper preset: the final mean or the best candidate ever seen
        r = opt.result
        cands = np.stack([r.mean, r.best_x if r.best_x is not None else r.mean])
        vcost = validate(cands)
        pick = int(np.argmin(vcost))
        x, vbest, selected = cands[pick], float(vcost[pick]), ("mean", "best")[pick]
        if not math.isfinite(vbest):
            raise ValueError(
                f"training {variant}: both the final mean and the best candidate "
                "failed on the validation episodes (cost inf or NaN)"
            )
    policy = space.build(x, variant)
    wall = time.perf_counter() - t0
    if out is not None:
        _write_log(TrainDir(out).log, rows)
        save_policy(TrainDir(out).policy, policy, config, variant, selected, vbest, model=model)
    return TrainResult(
        policy=policy,
        log=rows,
        selected=selected,
        validation_cost=vbest,
        wall_s=wall,
        out_dir=out,
        variant=variant,
    )
