"""A deep-RL baseline: the same PID and gain map, its 19 parameters chosen by SAC or PPO.

The agent (stable-baselines3, optional extra ``rl``) is trained on the gymnasium environment
`uuvpid.interop.envs.SetpointEnv` (gains mode: the action u in [-1, 1]^19 becomes the LB
PID's a = [Lambda1..3, eps] through the environment's ``action_map``; the reward minus the paper's
per-step cost), on the
training scenario of the config, N_ENVS[algo] copies stepped at once by the batched loop
(`uuvpid.interop.envs.sb3.make_sb3_vec_env`: PPO runs about 10000 environment steps per second on
one core), its episodes logged by SB3's ``VecMonitor`` to ``train.monitor.csv`` (and SB3's
losses and returns to ``tensorboard/`` when the ``tensorboard`` package is installed). It is then
evaluated by `uuvpid.study.evaluate.evaluate` itself: wrapped as a step controller
(`AgentController`), it runs on the same scenarios and episodes as the CEM-tuned PID (the
evaluation's random streams, so its numbers sit beside them in one table), with the same metrics.
`train_baseline` evaluates reference rows beside it: ``naive`` (the naive Lyapunov PID),
``zero_action`` (all 19 raw parameters 0, a PD with kp = kd = M_eta) and, with the ``log`` map,
``u0_log`` (the agent's u = 0 through the map: its starting point), so a table shows whether the
agent learnt beyond where it started.

The action map (``action_map``, `uuvpid.interop.action_maps.gain_parameters`):

- ``"log"`` (default): around the PID Lambda = 3, eps = 2, each group's common Lambda level
  3 exp(ln(10) mean_j u_kj) in [0.3, 30] (the six entries equal: M_k = level * I), and
  eps = 2 + 3 u_eps in [-1, 5]; PPO starts from log std PPO_LOG_STD_INIT = -1.5;
- ``"linear"`` (the earlier map): a = ACTION_BOUND * u, the box [-10, 10]^19 (PPO's log std 0).

What it learns (measured on the paper config, one core, PPO on 32 environments). With the
``linear`` map, neither PPO (up to 1e6 steps, initial log std 0 to -4, reward normalisation,
gSDE) nor SAC (1e5 steps) beats ``zero_action``: constant gains inside the box do (Lambda = 10,
eps = 4: 10-30 % below it), but per-step exploration noise of 0.05 (0.5 in the raw parameters)
already makes them worse than zero on average: alpha = exp(-eps) puts eps in an exponent, and
the random P of M_i = P diag(Lambda_i) P^-1 amplifies unequal Lambda noise, so the noisy
objective is best where eps < 0 and the gains are PD-like. The ``log`` map bounds eps and keeps
the Lambdas of a group equal, so noise moves gains by factors and P drops out: after 3e6 steps
(about 4-5 min) PPO is 6-10 % below its u = 0 point on the nominal scenario and 20-23 % below it
with actuator noise and current (two seeds; zero_action is 2-4 % above u = 0). What it learns
is a constant PID: seed 0 scores what its mean action held constant scores, and what the
hand-found constant Lambda = 10, eps = 4 scores (within 0.5 %), not a state-dependent schedule
beyond it. After 1e6 steps it has barely moved (about 1 %), and a variant with unequal Lambdas
(factors up to exp(0.4), log std -1 or -2) did not move in 3e5-1e6 steps.

SAC with the log map: after 1e5 steps (225 s) about 1 % below its u = 0 point; after 5e5 steps
(17 min on one core) 6 % below it on the nominal scenario and with sensor noise, 12 % with
actuator noise and current (seed 0).

    uuvpid baseline ppo --out runs/ppo   # the default 3e6 steps, about 5 min on one core

`DRLBaseline` is the same training as an extra controller of `uuvpid.study.pipeline.reproduce`
(``uuvpid reproduce --baseline sac``): the study layer gets an object that trains and returns a
controller, and never imports this module (docs/architecture.md §1).
"""

from __future__ import annotations

import importlib.util
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..config import Config
from ..control.controllers import ActionPID
from ..control.lyapunov import make_P
from ..control.policy import DEFAULT_INPUT_SCALE
from ..rundir import BASELINE_FACTS
from .action_maps import ACTION_BOUND, ACTION_MAPS, DEFAULT_ACTION_MAP, gain_parameters

__all__ = [
    "ACTION_MAPS",
    "ALGORITHMS",
    "DEFAULT_STEPS",
    "N_ENVS",
    "AgentController",
    "DRLBaseline",
    "load_agent",
    "ppo_rollout",
    "require_sb3",
    "train_agent",
    "train_baseline",
]

ALGORITHMS = ("sac", "ppo")
MONITOR_CSV = "train.monitor.csv"  # SB3 VecMonitor's episode log (reward, length, time), in out_dir
TENSORBOARD_DIR = "tensorboard"  # SB3's TensorBoard log in out_dir, when tensorboard is installed
# sub-environments of the training VecEnv (`make_sb3_vec_env`: one call of the batched loop steps
# all of them). PPO collects n_steps x 32 per rollout; SAC takes one gradient step per 8 env steps
N_ENVS = {"ppo": 32, "sac": 8}
# default training budgets (environment steps) at which each learns beyond its starting point
# with the log map (module docstring): PPO 3e6 (about 5 min on one core), SAC 5e5 (about 17 min)
DEFAULT_STEPS = {"ppo": 3_000_000, "sac": 500_000}
PPO_N_STEPS, PPO_BATCH = 256, 1024  # a full rollout: 256 x 32 = 8192 steps, 8 mini-batches
# PPO's initial log std with the "log" action map (exploration noise 0.22 in u: gains by factors
# of about exp(0.5), eps by 0.67); the "linear" map keeps SB3's default 0
PPO_LOG_STD_INIT = -1.5


def ppo_rollout(steps: int, n_envs: int) -> dict:
    """PPO's ``n_steps`` and ``batch_size`` for a budget of ``steps`` on ``n_envs`` environments.

    A rollout of PPO_N_STEPS x n_envs (fewer steps per environment for a small budget, at least
    8, so a smoke run does not collect far more than it asked for), cut into mini-batches of
    PPO_BATCH that divide it exactly (no truncated last mini-batch, which SB3 warns about).
    """
    n_steps = min(PPO_N_STEPS, max(8, steps // n_envs))
    rollout = n_steps * n_envs
    if rollout >= PPO_BATCH:
        n_steps -= n_steps % max(1, PPO_BATCH // n_envs)  # rollout a multiple of PPO_BATCH
        rollout = n_steps * n_envs
    return {"n_steps": n_steps, "batch_size": min(PPO_BATCH, rollout)}


def require_sb3():
    try:
        import stable_baselines3 as sb3
    except ImportError:
        raise ValueError(
            "the DRL baseline needs the optional extra 'rl': first the CPU build of "
            "torch, pip install torch --index-url https://download.pytorch.org/whl/cpu "
            "(a plain pip install torch is a multi-GB CUDA build), then pip install "
            "'uuvpid[rl]'"
        ) from None
    return sb3


class AgentController:
    """A trained agent as a step controller of `uuvpid.study.evaluate` (its `StepController`).

    Parameters
    ----------
    agent : object
        ``predict(obs (B, 18) float32, deterministic=True) -> (action (B, 19), state)``, as a
        stable-baselines3 model has.
    scale : ndarray, shape (18,)
        Multiplies the observation before the agent sees it (the scaling it was trained with;
        ones for raw observations).
    action_bound : float
        The agent's actions are clipped to [-bound, bound] (its action space).
    action_scale : float
        The clipped action times this is the PID's parameter vector (ACTION_BOUND for an agent
        trained on the environment's normalised actions; 1 for raw ones). Ignored with
        ``action_map``.
    action_map : callable, optional
        Instead of the scale: the clipped actions (B, 19) -> the PID's parameters (B, 19), e.g.
        ``lambda u: gain_parameters(u, "log")`` (`uuvpid.interop.action_maps.gain_parameters`)
        for an agent trained with the environment's ``action_map="log"``.
    pid : ActionPID, optional
        The gain map the actions drive (default: the evaluation config's policy settings).
    name : str
        The controller name in metrics.json.
    """

    def __init__(
        self,
        agent,
        scale,
        action_bound: float,
        *,
        pid: ActionPID | None = None,
        name: str = "drl",
        action_scale: float = 1.0,
        action_map: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        scale = np.asarray(scale, dtype=float)
        if scale.shape != (18,) or not np.all(np.isfinite(scale)):
            raise ValueError(f"scale: expected 18 finite numbers, got shape {scale.shape}")
        if not (np.isfinite(action_bound) and action_bound > 0):
            raise ValueError(f"action_bound: expected a finite number > 0, got {action_bound!r}")
        if not (np.isfinite(action_scale) and action_scale > 0):
            raise ValueError(f"action_scale: expected a finite number > 0, got {action_scale!r}")
        if action_map is not None and not callable(action_map):
            raise ValueError(f"action_map: expected a function of the actions, got {action_map!r}")
        self.action_map = action_map
        self.agent, self.scale, self.action_bound = agent, scale, float(action_bound)
        self.pid, self.name, self.action_scale = pid, name, float(action_scale)

    def act(self, observation: np.ndarray) -> np.ndarray:
        """The PID parameters (B, 19) of the agent's deterministic action for the observations x
        (B, 18): clipped to the action box, times ``action_scale`` (or through ``action_map``)."""
        a, _ = self.agent.predict(
            (np.asarray(observation) * self.scale).astype(np.float32), deterministic=True
        )
        a = np.clip(np.asarray(a, dtype=float), -self.action_bound, self.action_bound)
        if self.action_map is not None:
            out = np.asarray(self.action_map(a), dtype=float)
            if out.shape != a.shape:
                raise ValueError(f"action_map: returned shape {out.shape} for actions {a.shape}")
            return out
        return a * self.action_scale if self.action_scale != 1.0 else a


class _ZeroAgent:
    """An agent whose action is always 0 (the reference row ``zero_action``)."""

    def predict(self, obs, deterministic: bool = True):
        return np.zeros((np.shape(obs)[0], 19), np.float32), None


def _action_map(action_map: str) -> Callable[[np.ndarray], np.ndarray]:
    """The environment's map of normalised actions to raw parameters (`gain_parameters`)."""
    return lambda u: gain_parameters(u, action_map, ACTION_BOUND)


def _controller(agent, config: Config, scaled: bool, action_map: str, name: str) -> AgentController:
    """The agent as the step controller it was trained as: observation scaling and action map."""
    return AgentController(
        agent,
        DEFAULT_INPUT_SCALE if scaled else np.ones(18),
        1.0,
        pid=_pid(config),
        name=name,
        action_map=_action_map(action_map),
    )


def _pid(config: Config) -> ActionPID:
    """The gain map of the environment the agent was trained on: the config's policy settings."""
    pc = config.policy
    return ActionPID(
        make_P(pc.P_kind, pc.P_seed, pc.P_max_cond),
        alpha_mode=pc.alpha_mode,
        positive_actions=pc.positive_actions,
    )


def _check(algo: str, steps, action_map: str = DEFAULT_ACTION_MAP) -> None:
    if action_map not in ACTION_MAPS:
        raise ValueError(f"unknown action map {action_map!r}; choose from {', '.join(ACTION_MAPS)}")
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose from {', '.join(ALGORITHMS)}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"--steps must be >= 1, got {steps}")


def train_agent(
    algo: str,
    config: Config,
    steps: int,
    out_dir: str | Path,
    *,
    scaled_observations: bool = True,
    action_map: str = DEFAULT_ACTION_MAP,
) -> tuple[AgentController, dict]:
    """Train SAC or PPO for ``steps`` environment steps and save it as ``out_dir/<algo>_agent.zip``.

    Returns the agent as an `AgentController` named ``drl_<algo>`` and the facts of the run
    (``algorithm``, ``steps``, ``env_steps``, ``n_envs``, ``train_wall_s``, ``config_hash``,
    ``scaled_observations``, ``monitor_csv``). Observations are scaled to O(1) by default (raw
    momenta ~1e3 are hard on a neural-network agent); actions are normalised,
    [-1, 1]^19 -> [-ACTION_BOUND, ACTION_BOUND]^19 (``action_map="linear"``), or through the
    environment's bounded ``"log"`` map (default) around the PID Lambda = 3, eps = 2
    (`uuvpid.interop.action_maps.gain_parameters`; recorded as ``action_map``; PPO then starts
    from log std PPO_LOG_STD_INIT). The agent trains on ``N_ENVS[algo]``
    sub-environments of the batched loop (`make_sb3_vec_env`), seeded config.seed + i, PPO with
    the rollout of `ppo_rollout`; ``env_steps`` is what SB3 ran (PPO finishes its last rollout,
    so up to one rollout more than ``steps``). The training episodes are logged to
    ``out_dir/train.monitor.csv`` (SB3 ``VecMonitor``, the format of ``Monitor``), and to
    ``out_dir/tensorboard/`` when the ``tensorboard`` package is installed (``tensorboard`` in the
    facts: that directory, or None).
    """
    _check(algo, steps, action_map)
    sb3 = require_sb3()
    from stable_baselines3.common.vec_env import VecMonitor

    from .envs.sb3 import make_sb3_vec_env

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pc = config.policy
    n_envs = N_ENVS[algo]
    env = make_sb3_vec_env(
        n_envs,
        scenario=config.scenario(config.train.scenario),
        vehicle=config.vehicle.plant,
        model=config.vehicle.model,
        episode_steps=config.train.steps,
        scaled_observations=scaled_observations,
        positive_actions=pc.positive_actions,
        alpha_mode=pc.alpha_mode,
        P_seed=pc.P_seed,
        P_kind=pc.P_kind,
        action_bound=ACTION_BOUND,
        normalized_actions=True,
        action_map=action_map,
    )
    monitored = VecMonitor(env, filename=str(out / MONITOR_CSV))  # SB3 seeds it: config.seed + i
    cls = {"sac": sb3.SAC, "ppo": sb3.PPO}[algo]
    kw: dict = (
        {"learning_starts": min(1000, max(1, steps // 10))} if algo == "sac" else ppo_rollout(steps, n_envs)
    )
    log_std_init = PPO_LOG_STD_INIT if algo == "ppo" and action_map == "log" else None
    if log_std_init is not None:
        kw["policy_kwargs"] = {"log_std_init": log_std_init}
    tb = TENSORBOARD_DIR if importlib.util.find_spec("tensorboard") is not None else None
    if tb is not None:  # SB3's losses and episode returns, when TensorBoard is installed
        kw["tensorboard_log"] = str(out / tb)
    agent = cls("MlpPolicy", monitored, seed=config.seed, verbose=0, device="cpu", **kw)
    t0 = time.perf_counter()
    agent.learn(total_timesteps=steps, progress_bar=False)
    train_wall = time.perf_counter() - t0
    from ..fileio import atomic_output

    with atomic_output(out / f"{algo}_agent.zip") as tmp:  # the one writer (docs/file_safety.md §1)
        agent.save(tmp)
    monitored.close()
    ctrl = _controller(agent, config, scaled_observations, action_map, f"drl_{algo}")
    info = {
        "algorithm": algo,
        "steps": int(steps),
        "env_steps": int(agent.num_timesteps),
        "tensorboard": tb,
        "n_envs": n_envs,
        "train_wall_s": round(train_wall, 2),
        "config_hash": config.hash(),
        "scaled_observations": scaled_observations,
        "normalized_actions": True,
        "action_map": action_map,
        "log_std_init": log_std_init,  # None: SB3's default
        "monitor_csv": MONITOR_CSV,
    }
    # beside the agent at once: an interrupted evaluation must not leave an agent whose action
    # map a later `load_agent` would have to guess (the callers rewrite it with their figures)
    _write_facts(out, info)
    return ctrl, info


def load_agent(path: str | Path, config: Config, *, algo: str | None = None, name: str | None = None):
    """A saved agent (``<algo>_agent.zip`` of `train_agent`) as the step controller it was.

    The algorithm is ``algo``, else the run's ``baseline.json`` beside the file, else the file
    name's prefix (``ppo_agent.zip``); the observation scaling is the one ``baseline.json``
    records (scaled when there is none, the default of `train_agent`), and so its action map
    (``linear`` when it records none). The gain map is the
    config's policy settings, as in training. ``name`` defaults to ``drl_<algo>``.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such agent file (expected <algo>_agent.zip from uuvpid baseline)")
    facts_file = path.parent / BASELINE_FACTS
    facts: dict = {}
    if facts_file.is_file():
        from ..fileio import load_json

        facts = load_json(facts_file, "baseline facts file")
    algo = algo or facts.get("algorithm") or path.name.split("_", 1)[0].lower()
    if algo not in ALGORITHMS:
        raise ValueError(
            f"{path}: which algorithm saved this agent? Say it as ppo=PATH or sac=PATH "
            f"({', '.join(ALGORITHMS)})"
        )
    sb3 = require_sb3()
    cls = {"sac": sb3.SAC, "ppo": sb3.PPO}[algo]
    try:
        agent = cls.load(str(path), device="cpu")
    except Exception as exc:  # a damaged or foreign zip: one message naming the file
        raise ValueError(f"{path}: not a stable-baselines3 {algo.upper()} agent ({exc})") from None
    scaled = bool(facts.get("scaled_observations", True))
    action_map = facts.get("action_map", "linear")
    if action_map not in ACTION_MAPS:
        raise ValueError(f"{facts_file}: unknown action_map {action_map!r}")
    return _controller(agent, config, scaled, action_map, name or f"drl_{algo}")


def _write_facts(out: Path, info: dict) -> None:
    from ..fileio import atomic_write_text

    atomic_write_text(out / BASELINE_FACTS, json.dumps(info, indent=2) + "\n")


def train_baseline(
    algo: str,
    config: Config,
    steps: int,
    out_dir: str | Path,
    *,
    scaled_observations: bool = True,
    action_map: str = DEFAULT_ACTION_MAP,
) -> dict:
    """Train SAC or PPO (`train_agent`), save the agent in ``out_dir``, evaluate it (`evaluate`).

    Returns ``{"metrics", "series", "algorithm", "steps", "train_wall_s", "eval_wall_s", ...}``:
    the metrics ``{scenario: {"naive": ..., "zero_action": ..., "drl_<algo>": ...}}`` (the
    reference rows of the module docstring; with a map other than ``linear`` also ``u0_<map>``,
    the agent's action 0 through that map, its starting point) and time series
    ``{"scenario__drl_<algo>": ...}`` in the layout of `uuvpid.study.evaluate` (no floor;
    `write_results` writes them).
    """
    from ..study.evaluate import evaluate

    ctrl, info = train_agent(
        algo, config, steps, out_dir, scaled_observations=scaled_observations, action_map=action_map
    )
    zero = AgentController(_ZeroAgent(), np.ones(18), 1.0, pid=_pid(config), name="zero_action")
    rows: dict = {"naive": None, zero.name: zero}
    if action_map != "linear":
        u0 = _controller(_ZeroAgent(), config, False, action_map, f"u0_{action_map}")
        rows[u0.name] = u0
    rows[ctrl.name] = ctrl
    res = evaluate(config, controllers=rows, floor=False, raise_if_all_diverged=False)
    info["eval_wall_s"] = round(res.wall_s, 2)
    _write_facts(Path(out_dir), info)
    return {"metrics": res.metrics, "series": res.timeseries, **info}


class DRLBaseline:
    """A DRL baseline as an extra controller of `uuvpid.study.pipeline.reproduce`.

    Checks the algorithm, the step budget and the optional extra ``rl`` when built (so a study
    fails before its training, not after); `train` trains the agent into ``out_dir`` and returns
    it as a step controller with the facts of the run.
    """

    def __init__(
        self,
        algo: str,
        steps: int | None = None,
        *,
        scaled_observations: bool = True,
        action_map: str = DEFAULT_ACTION_MAP,
    ):
        if steps is None and algo in DEFAULT_STEPS:
            steps = DEFAULT_STEPS[algo]
        _check(algo, steps, action_map)
        require_sb3()
        assert steps is not None  # _check refused anything else
        self.algo, self.steps, self.scaled_observations = algo, int(steps), scaled_observations
        self.action_map = action_map
        self.name = f"drl_{algo}"

    def describe(self) -> str:
        """One line of progress for the study."""
        return f"{self.algo.upper()} for {self.steps} environment steps"

    def train(self, config: Config, out_dir: str | Path) -> tuple[AgentController, dict]:
        """Train the agent (`train_agent`) into ``out_dir``; returns (controller, run facts)."""
        ctrl, info = train_agent(
            self.algo,
            config,
            self.steps,
            out_dir,
            scaled_observations=self.scaled_observations,
            action_map=self.action_map,
        )
        return ctrl, info
