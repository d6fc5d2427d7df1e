"""Many training seeds: how much of a result is the method, and how much is one lucky run?

The paper reports one training run. `seed_study` trains every LB variant of the config once per
training seed and evaluates each on the SAME evaluation episodes (those of the config's seed), so
the spread across seeds is the spread of training alone. Controllers without training (``naive``,
``naive_alpha_paper``) are evaluated once.

Writes ``seeds.json`` (per seed, and across seeds: mean, std (ddof 1), min, max of every metric),
``figures/seeds_<scenario>.png`` and ``seeds.md``.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config
from ..fileio import atomic_write_text
from ..learning.train import train
from .evaluate import evaluate, pick_tuned
from .metrics import METRIC_KEYS, NON_CONTROLLER_KEYS
from .tables import fmt_spread, markdown_table

__all__ = ["seed_study", "summarize_seeds"]


def summarize_seeds(per_seed: dict) -> dict:
    """Across-seed statistics of ``{seed: {scenario: {controller: metrics}}}``.

    Returns ``{scenario: {controller: {key: {"mean", "std", "min", "max", "n"}}}}`` for the keys
    of docs/training_and_evaluation.md §7 (the episode means of each seed's evaluation).
    """
    out: dict = {}
    for metrics in per_seed.values():
        for s, per in metrics.items():
            for c, m in per.items():
                if c in NON_CONTROLLER_KEYS:
                    continue
                for k in METRIC_KEYS:
                    out.setdefault(s, {}).setdefault(c, {}).setdefault(k, []).append(m[k])
    for s in out:
        for c in out[s]:
            for k, v in out[s][c].items():
                a = np.asarray(v, dtype=float)
                out[s][c][k] = {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if a.size > 1 else 0.0,
                                "min": float(a.min()), "max": float(a.max()), "n": int(a.size)}
    return out


def _plot(summary: dict, per_seed: dict, scenario: str, path: Path) -> None:
    """MSE of every seed (dots, log scale: a diverged seed does not hide the rest) and bars of the
    stability percentages (mean, whiskers min..max)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..control.registry import order as _order
    from .plots import controller_color, controller_label, scenario_title

    per = summary[scenario]
    names = _order(list(per))
    x = np.arange(len(names))
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 3)
    ax = axes[0]
    for i, n in enumerate(names):
        vals = [m[scenario][n]["mse"] for m in per_seed.values()]
        ax.scatter(np.full(len(vals), i) + np.linspace(-0.15, 0.15, len(vals)), vals, s=18,
                   color=controller_color(n), alpha=0.8)
        ax.scatter([i], [per[n]["mse"]["mean"]], marker="_", s=400, color="k")
    ax.set_yscale("log")
    ax.set_ylabel("MSE [m², rad²]  (dots: seeds, bar: mean)")
    for ax, key, label in ((axes[1], "state_stability_pct", "state stability [%]"),
                           (axes[2], "param_stability_rigorous_pct", "parameter stability, rigorous [%]")):
        mean = [per[n][key]["mean"] for n in names]
        lo = [per[n][key]["mean"] - per[n][key]["min"] for n in names]
        hi = [per[n][key]["max"] - per[n][key]["mean"] for n in names]
        ax.bar(x, mean, color=[controller_color(n) for n in names], yerr=[lo, hi], capsize=4)
        ax.set_ylabel(label)
    for ax in axes:
        ax.set_xticks(x, [controller_label(n) for n in names], rotation=35, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    n = max(per[c]["mse"]["n"] for c in per)
    fig.suptitle(f"{scenario_title(scenario)}: {n} training seeds, common evaluation episodes "
                 "(whiskers: min..max)")
    fig.savefig(path, dpi=110)


def seed_study(config: Config, seeds, out_dir: str | Path, progress: bool = False) -> dict:
    """Train the config's LB variants once per seed, evaluate all on common episodes, summarise."""
    seeds = [int(s) for s in seeds]
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: need at least two distinct seeds, got {seeds}")
    out = Path(out_dir)
    variants = config.trained_variants()
    fixed = [c for c in config.evaluate.controllers if c in ("naive", "naive_alpha_paper")]
    learned = [c for c in config.evaluate.controllers if c not in fixed]
    t0 = time.perf_counter()
    base = evaluate(config, {}, controllers=fixed, progress=progress).metrics
    per_seed = {}
    no_floor = config.replace(evaluate=replace(config.evaluate, floor=False))  # once, in `base`
    for s in seeds:
        pols: dict[str, Any] = {}
        vcost: dict[str, float] = {}
        for v in variants:
            base_name = config.for_variant(v).policy.residual_base
            r = train(config.replace(seed=s), v, out / f"seed{s}" / v, progress=progress,
                      base=pols.get(base_name, base_name or None))
            pols[v], vcost[v] = r.policy, r.validation_cost
        if "tuned" in learned:
            tuned = pick_tuned(pols, vcost)
            if tuned is None:
                raise ValueError("controller 'tuned' needs a trained certified tuned variant")
            pols["tuned"] = pols[tuned]
        m = evaluate(no_floor, pols, controllers=learned, progress=progress).metrics
        per_seed[str(s)] = {sc: {**base[sc], **m[sc]} for sc in m}
    summary = summarize_seeds(per_seed)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    for sc in summary:
        _plot(summary, per_seed, sc, out / "figures" / f"seeds_{sc}.png")
    result = {"seeds": seeds, "evaluation_seed": config.seed, "config_hash": config.hash(),
              "wall_s": round(time.perf_counter() - t0, 2), "summary": summary, "per_seed": per_seed}
    atomic_write_text(out / "seeds.json", json.dumps(result, indent=2) + "\n")
    _write_md(out, result)
    return result


# the columns of seeds.md: metric key and number format
_MD_COLUMNS = (("mse", ".3g"), ("state_stability_pct", ".1f"), ("param_stability_paper_pct", ".1f"),
               ("param_stability_rigorous_pct", ".1f"))
_MD_HEADER = ["controller", "MSE", "state stability [%]", "parameter stability, paper [%]", "rigorous [%]"]


def _spread(stats: dict, spec: str) -> str:
    """One cell: mean ± std [min, max] across seeds."""
    return fmt_spread(stats["mean"], stats["std"], stats["min"], stats["max"], spec)


def _write_md(out: Path, result: dict) -> None:
    from ..control.registry import order as _order

    L = [f"# Training-seed study: {len(result['seeds'])} seeds ({', '.join(map(str, result['seeds']))})",
         "", "Every LB variant trained once per seed; all evaluated on the same episodes (evaluation "
         f"seed {result['evaluation_seed']}). Cells: mean ± std across seeds [min, max]. "
         f"Wall time {result['wall_s']:.0f} s.", ""]
    for sc, per in result["summary"].items():
        rows = [[f"`{c}`", *(_spread(per[c][k], f) for k, f in _MD_COLUMNS)]
                for c in _order([c for c in per if c not in NON_CONTROLLER_KEYS])]
        L += [f"## `{sc}`", "", markdown_table(_MD_HEADER, rows), "",
              f"![{sc}](figures/seeds_{sc}.png)", ""]
    atomic_write_text(out / "seeds.md", "\n".join(L) + "\n")
