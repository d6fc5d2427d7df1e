"""Does the pose filter help, with a clean and with a noisy velocity? (docs/baselines.md §3)

Runs a wrench-level controller (the LQR, or the MPC), or a trained PID of a run directory
(``--controller pid --policy RUN_DIR``: its gains, with each filter gain in place of its own),
with each pose-filter gain on the ``sensor_noise`` and ``sensor_noise_velocity`` scenarios of a
preset, on validation episodes (SeedSequence([seed, 2]), not the evaluation's), and prints the
MSE per gain and scenario.

    python benchmarks/pose_filter.py --config bluerov2 --controller lqr --gains 1 0.05 0.02
    python benchmarks/pose_filter.py --config bluerov2 --controller pid --policy runs/b \
        --variant constant_certified --gains 1 0.05
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from uuvpid.artifacts import load_policy
from uuvpid.config import load_config
from uuvpid.control.closed_loop import rollout
from uuvpid.control.dofs import masked_kernel
from uuvpid.control.lqr import LQR
from uuvpid.control.mpc import LinearMPC
from uuvpid.physics.scenarios import sample_episodes
from uuvpid.study.baselines import VALIDATION_STREAM, Filtered
from uuvpid.study.metrics import squared_error
from uuvpid.study.wrench_eval import wrench_rollout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="bluerov2")
    ap.add_argument("--controller", choices=("lqr", "mpc", "pid"), default="lqr")
    ap.add_argument("--policy", help="pid: a run directory or policy file")
    ap.add_argument("--variant", default="constant_certified", help="pid: the variant in a study's run")
    ap.add_argument("--gains", type=float, nargs="+", default=[1.0, 0.05, 0.02])
    ap.add_argument("--scenarios", nargs="+", default=["sensor_noise", "sensor_noise_velocity"])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--r", type=float, default=1e-3)
    a = ap.parse_args()
    if a.controller == "pid" and not a.policy:
        ap.error("--controller pid needs --policy RUN_DIR")
    cfg = load_config(a.config)
    plant, model = cfg.vehicle.load_plant(), cfg.vehicle.load_model()
    pid = load_policy(a.policy, variant=a.variant) if a.controller == "pid" else None
    if pid is not None:
        print(f"{a.policy}: its own filter gain {float(np.asarray(pid.filter_gain)):.4g}")
    what = f"{a.controller} r={a.r:g}" if pid is None else f"pid {a.variant}"
    print(f"{a.config} {what}: MSE on {a.episodes} x {a.steps} validation episodes")
    print(f"{'filter gain':>12} " + " ".join(f"{s:>22}" for s in a.scenarios))
    eps = {
        s: sample_episodes(
            cfg.scenario(s),
            a.episodes,
            a.steps,
            plant,
            np.random.default_rng(np.random.SeedSequence([cfg.seed, VALIDATION_STREAM]).spawn(1)[0]),
            cfg.sim.dt,
        )
        for s in a.scenarios
    }
    for g in a.gains:
        row = []
        for s in a.scenarios:
            if pid is not None:
                n = eps[s].batch
                k = masked_kernel(replace(pid, filter_gain=g).kernel(n), model)
                r = rollout(plant, k, eps[s], model=model, log=1, dt=cfg.sim.dt, substeps=cfg.sim.substeps)
                row.append(float(np.mean(squared_error(r.eta[:, 1:]))))
                continue
            if a.controller == "lqr":
                c = LQR(r=a.r)
                ctrl = c if g >= 1 else Filtered(c, g)
            else:
                ctrl = LinearMPC(r=a.r, filter_gain=g, substeps=cfg.sim.substeps)
            log, _, _ = wrench_rollout(
                plant, ctrl, eps[s], model=model, dt=cfg.sim.dt, substeps=cfg.sim.substeps
            )
            row.append(float(np.mean(squared_error(log.logged("eta")[:, 1:]))))
        print(f"{g:>12g} " + " ".join(f"{x:>22.4e}" for x in row), flush=True)


if __name__ == "__main__":
    main()
