"""A deep-RL baseline: the same PID and gain map, its 19 parameters chosen by SAC or PPO.

The agent (stable-baselines3, optional extra ``rl``) is trained on the gymnasium environment
`uuvpid.interop.envs.RexROV2SetpointEnv` (gains mode: the action is the LB PID's a = [Lambda1..3, eps],
the reward minus the paper's per-step cost), on the training scenario of the config. It is then
evaluated exactly like `uuvpid.study.evaluate`: the same scenarios, the same episodes (the evaluation's
random streams, so its numbers sit beside the CEM-tuned PID's in one table), the same metrics.

    uuvpid baseline sac --steps 20000 --out runs/sac
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..control.closed_loop import LoopStepper
from ..config import Config
from ..control.controllers import ActionPID
from ..study.metrics import episode_metrics, summarize
from ..control.policy import DEFAULT_INPUT_SCALE
from ..physics.scenarios import sample_episodes
from ..control.lyapunov import make_P
from ..physics.vehicle import load_vehicle

__all__ = ["ALGORITHMS", "evaluate_agent", "train_baseline"]

ALGORITHMS = ("sac", "ppo")


def require_sb3():
    try:
        import stable_baselines3 as sb3
    except ImportError:
        raise ValueError("the DRL baseline needs the optional extra 'rl': pip install torch==2.13.0 "
                         "'uuvpid[rl]' (the pinned CPU torch first, an unpinned one is a multi-GB "
                         "CUDA build)") from None
    return sb3


def evaluate_agent(agent, config: Config, name: str, *, scaled_observations: bool = False,
                   action_bound: float = 10.0) -> tuple[dict, dict]:
    """Evaluate a trained agent (``predict(obs (B, 18), deterministic=True)``) like `evaluate`.

    Returns ``({scenario: {name: metrics}}, {"scenario__name": time series})`` in the layout of
    `uuvpid.study.evaluate` (`uuvpid.study.evaluate.write_results` writes them; `uuvpid plot` reads them).
    """
    plant, model = load_vehicle(config.vehicle.plant), load_vehicle(config.vehicle.model)
    pc = config.policy
    ctrl = ActionPID(make_P(pc.P_kind, pc.P_seed, pc.P_max_cond), alpha_mode=pc.alpha_mode, positive_actions=pc.positive_actions)
    E, T = config.evaluate.episodes, config.evaluate.steps
    scenarios = config.evaluate.scenarios
    streams = np.random.SeedSequence([config.seed, 1]).spawn(len(scenarios))  # as evaluate()
    scale = DEFAULT_INPUT_SCALE if scaled_observations else np.ones(18)
    metrics, series = {}, {}
    for sname, ss in zip(scenarios, streams):
        ep = sample_episodes(config.scenario(sname), E, T, plant.n_thrusters,
                             np.random.default_rng(ss), config.sim.dt)
        loop = LoopStepper(plant, ctrl, E, model=model, dt=config.sim.dt, substeps=config.sim.substeps)
        obs = loop.reset(ep)
        eta = np.empty((E, T + 1, 6))
        eta[:, 0] = loop.eta
        logs = {k: np.empty((E, T)) for k in ("V", "V_dot", "V_next", "alpha")}
        lmin_PQ = np.empty((E, T, 2))
        margins, paper = np.empty((E, T, 5)), np.empty((E, T), bool)
        for k in range(T):
            a, _ = agent.predict((obs * scale).astype(np.float32), deterministic=True)
            info = loop.step(np.clip(a, -action_bound, action_bound), metrics=True)
            obs = loop.observe() if k + 1 < T else obs
            eta[:, k + 1] = loop.eta
            for key in logs:
                logs[key][:, k] = info[key]
            margins[:, k], paper[:, k] = info["margins"], info["paper_ok"]
            lmin_PQ[:, k] = info["lmin_PQ"]
        per = episode_metrics(eta, logs["V"], logs["V_dot"], paper, margins)
        metrics[sname] = {name: summarize(per, T)}
        fd = (logs["V_next"] - logs["V"]) / config.sim.dt
        metrics[sname][name].update({"P_posdef_pct": float(100 * np.mean(lmin_PQ[..., 0] > 0)),
                                     "Q_posdef_pct": float(100 * np.mean(lmin_PQ[..., 1] > 0)),
                                     "fd_sign_agreement_pct": float(100 * np.mean(np.sign(fd) == np.sign(logs["V_dot"])))})
        f32 = lambda x: np.asarray(x, dtype=np.float32)  # noqa: E731
        series[f"{sname}__{name}"] = {"eta": f32(eta), "V": f32(logs["V"]), "V_dot": f32(logs["V_dot"]),
                                      "V_next": f32(logs["V_next"]), "lmin_PQ": f32(lmin_PQ),
                                      "alpha": f32(logs["alpha"]), "margins": f32(margins),
                                      "paper_ok": paper, "rigorous_ok": np.all(margins > 0, axis=-1),
                                      "state_ok": (logs["V"] > 0) & (logs["V_dot"] < 0)}
    return metrics, series


def train_baseline(algo: str, config: Config, steps: int, out_dir: str | Path, *,
                   scaled_observations: bool = True) -> dict:
    """Train SAC or PPO for ``steps`` environment steps, save the agent in ``out_dir``, evaluate it.

    Returns ``{"metrics", "series", "train_wall_s", "eval_wall_s", ...}``. Observations are scaled
    to O(1) by default (raw momenta ~1e3 are hard on a neural-network agent); actions are the raw
    19 parameters.
    """
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algo!r}; choose from {', '.join(ALGORITHMS)}")
    if steps < 1:
        raise ValueError(f"--steps must be >= 1, got {steps}")
    sb3 = require_sb3()
    from .envs import RexROV2SetpointEnv

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pc = config.policy
    env = RexROV2SetpointEnv(scenario=config.scenario(config.train.scenario),
                             vehicle=config.vehicle.plant, model=config.vehicle.model,
                             episode_steps=config.train.steps, scaled_observations=scaled_observations,
                             positive_actions=pc.positive_actions, alpha_mode=pc.alpha_mode,
                             P_seed=pc.P_seed, P_kind=pc.P_kind)
    cls = {"sac": sb3.SAC, "ppo": sb3.PPO}[algo]
    kw = {"learning_starts": min(1000, max(1, steps // 10))} if algo == "sac" else {
        "n_steps": min(2048, max(64, steps // 4)), "batch_size": 64}
    agent = cls("MlpPolicy", env, seed=config.seed, verbose=0, device="cpu", **kw)
    t0 = time.perf_counter()
    agent.learn(total_timesteps=steps, progress_bar=False)
    train_wall = time.perf_counter() - t0
    agent.save(out / f"{algo}_agent.zip")
    name = f"drl_{algo}"
    t1 = time.perf_counter()
    metrics, series = evaluate_agent(agent, config, name, scaled_observations=scaled_observations,
                                     action_bound=float(env.action_space.high[0]))
    info = {"algorithm": algo, "steps": steps, "train_wall_s": round(train_wall, 2),
            "eval_wall_s": round(time.perf_counter() - t1, 2), "config_hash": config.hash(),
            "scaled_observations": scaled_observations}
    from ..fileio import atomic_write_text

    atomic_write_text(out / "baseline.json", json.dumps(info, indent=2) + "\n")
    return {"metrics": metrics, "series": series, **info}
