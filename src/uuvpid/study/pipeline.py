"""The whole study as one library function: train what the config compares, evaluate, draw, report.

`reproduce` is what ``uuvpid reproduce`` runs; the command line only parses its arguments.

Run directory layout: ``config.toml``, ``train/<variant>/`` (one training run each; a residual's
base is trained before it), ``train/tuned/policy.npz`` (a copy of the certified tuned variant with
the lower validation cost, when the config compares ``tuned``; ``tuned.json`` says which),
``metrics.json``, ``timeseries.npz``, ``figures/``, ``run.json`` and ``report.md``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from ..fileio import atomic_write_bytes, atomic_write_text, check_out_dir
from ..config import Config

__all__ = ["reproduce"]


def _quiet(_msg: str) -> None:
    pass


def reproduce(config: Config, out: str | Path, *, overwrite: bool = False, progress: bool = False,
              baseline: str | None = None, baseline_steps: int = 20000,
              say: Callable[[str], None] = _quiet) -> dict:
    """Run the study of ``config`` into the run directory ``out``.

    Parameters
    ----------
    config : Config
    out : path
        The run directory; it must be new or empty (or ``overwrite``).
    baseline : {"sac", "ppo"}, optional
        Also train and evaluate a DRL baseline (extra ``rl``).
    say : callable
        Receives one line of progress per stage (``print`` on the command line).

    Returns
    -------
    dict
        The run facts written to ``run.json`` (wall times, the tuned variant), with ``metrics``
        (the evaluation's) and ``report`` (the path of ``report.md``).
    """
    from .evaluate import evaluate, merge_results, pick_tuned, write_results
    from .plots import plot_run
    from .report import write_report
    from ..learning.train import train

    t0 = time.perf_counter()
    if not isinstance(config, Config):
        raise ValueError(f"config: expected a uuvpid.config.Config, got {type(config).__name__}")
    if baseline is not None:  # checked before hours of training, not after
        from ..interop.baseline import ALGORITHMS, require_sb3

        if baseline not in ALGORITHMS:
            raise ValueError(f"baseline: expected one of {', '.join(ALGORITHMS)}, got {baseline!r}")
        if isinstance(baseline_steps, bool) or not isinstance(baseline_steps, int) or baseline_steps < 1:
            raise ValueError(f"baseline_steps: expected an integer >= 1, got {baseline_steps!r}")
        require_sb3()
    out = Path(out)
    check_out_dir(out, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "config.toml", config.to_toml())
    pols, train_wall, val_cost = {}, {}, {}
    for v in config.trained_variants():
        vc = config.for_variant(v)
        say(f"[train] {v}: {vc.train.epochs} epochs x {vc.optimizer.name} population x "
            f"{vc.train.episodes_per_candidate} episode(s) x {vc.train.steps} steps")
        base = pols.get(vc.policy.residual_base) if vc.policy.residual_base else None
        if vc.policy.residual_base and base is None:
            base = vc.policy.residual_base  # a policy path given in the config
        r = train(config, v, out / "train" / v, overwrite=overwrite, progress=progress, base=base)
        pols[v], train_wall[v], val_cost[v] = r.policy, round(r.wall_s, 2), r.validation_cost
        say(f"        kept the {r.selected} (validation cost {r.validation_cost:.4g}), {r.wall_s:.1f} s")
    info: dict = {"config": config.name, "config_hash": config.hash(), "seed": config.seed,
                  "train_wall_s": train_wall}
    if "tuned" in config.evaluate.controllers:
        best = pick_tuned(pols, val_cost)
        if best is None:
            raise ValueError("controller 'tuned' needs a trained certified tuned variant")
        pols["tuned"] = pols[best]
        tdir = out / "train" / "tuned"
        tdir.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(tdir / "policy.npz", (out / "train" / best / "policy.npz").read_bytes())
        atomic_write_text(tdir / "tuned.json", json.dumps(
            {"variant": best, "validation_cost": {v: val_cost[v] for v in val_cost if v in
                                                  ("constant_certified", "residual_certified")}},
            indent=2) + "\n")
        info["tuned_variant"] = best
        say(f"[tuned] {best} (the certified variant with the lower validation cost)")
    ev = config.evaluate
    say(f"[evaluate] {len(ev.controllers)} controllers x {len(ev.scenarios)} scenarios x "
        f"{ev.episodes} episodes x {ev.steps} steps" + (" + the thrust-limited floor" if ev.floor else ""))
    res = evaluate(config, pols, out, progress=progress)
    info["eval_wall_s"] = round(res.wall_s, 2)
    if baseline:
        from ..interop.baseline import train_baseline

        say(f"[baseline] {baseline.upper()} for {baseline_steps} environment steps")
        b = train_baseline(baseline, config, baseline_steps, out / "baseline")
        res = merge_results(res, b["metrics"], b["series"])
        write_results(out, res.metrics, res.timeseries)
        info["baseline"] = {k: b[k] for k in ("algorithm", "steps", "train_wall_s", "eval_wall_s")}
    t_plot = time.perf_counter()
    paths = plot_run(out)
    info["plot_wall_s"] = round(time.perf_counter() - t_plot, 2)
    info["total_wall_s"] = round(time.perf_counter() - t0, 2)
    atomic_write_text(out / "run.json", json.dumps(info, indent=2) + "\n")
    report = write_report(out, info)
    say(f"[report] {len(paths)} figures; total {info['total_wall_s']:.1f} s")
    return {**info, "metrics": res.metrics, "report": report}
