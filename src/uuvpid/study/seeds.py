"""Many training seeds: how much of a result is the method, and how much is one lucky run?

The paper reports one training run. `seed_study` trains every LB variant of the config once per
training seed and evaluates each on the SAME evaluation episodes (those of the config's seed), so
the spread across seeds is the spread of training alone. Controllers without training (``naive``,
``naive_alpha_paper``) are evaluated once.

The training and evaluation are a sweep over the seeds (`uuvpid.study.sweep`, docs/sweeps.md §8)
run in this process, in a temporary directory; ``tuned`` (picked per seed by validation cost), the
controllers without training and the files are the seed study's own.

Writes ``seeds.json`` (per seed, and across seeds: mean, std (ddof 1), min, max of every metric),
``figures/seeds_<scenario>.png``, ``seeds.md`` and ``seed<S>/<variant>/`` (each trained policy with
its config and training log).
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..artifacts import load_policy, save_policy
from ..config import Config
from ..fileio import atomic_savefig, atomic_write_bytes, atomic_write_text
from ..rundir import RunDir, TrainDir
from .evaluate import evaluate, pick_tuned
from .metrics import METRIC_KEYS, NON_CONTROLLER_KEYS
from .sweep import EXTRA_CONTROLLERS, CellStore, SerialExecutor, make_sweep, run_sweep
from .sweep_stats import metrics_by_seed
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
                out[s][c][k] = {
                    "mean": float(a.mean()),
                    "std": float(a.std(ddof=1)) if a.size > 1 else 0.0,
                    "min": float(a.min()),
                    "max": float(a.max()),
                    "n": int(a.size),
                }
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
        ax.scatter(
            np.full(len(vals), i) + np.linspace(-0.15, 0.15, len(vals)),
            vals,
            s=18,
            color=controller_color(n),
            alpha=0.8,
        )
        ax.scatter([i], [per[n]["mse"]["mean"]], marker="_", s=400, color="k")
    ax.set_yscale("log")
    ax.set_ylabel("MSE [m², rad²]  (dots: seeds, bar: mean)")
    for ax, key, label in (
        (axes[1], "state_stability_pct", "state stability [%]"),
        (axes[2], "param_stability_rigorous_pct", "parameter stability, rigorous [%]"),
    ):
        mean = [per[n][key]["mean"] for n in names]
        lo = [per[n][key]["mean"] - per[n][key]["min"] for n in names]
        hi = [per[n][key]["max"] - per[n][key]["mean"] for n in names]
        ax.bar(x, mean, color=[controller_color(n) for n in names], yerr=[lo, hi], capsize=4)
        ax.set_ylabel(label)
    for ax in axes:
        ax.set_xticks(x, [controller_label(n) for n in names], rotation=35, ha="right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    n = max(per[c]["mse"]["n"] for c in per)
    fig.suptitle(
        f"{scenario_title(scenario)}: {n} training seeds, common evaluation episodes (whiskers: min..max)"
    )
    atomic_savefig(fig, path, dpi=110)


def seed_study(config: Config, seeds, out_dir: str | Path, progress: bool = False) -> dict:
    """Train the config's LB variants once per seed, evaluate all on common episodes, summarise.

    The training and the evaluation of the trained variants are a sweep over the seeds, run in
    this process (docs/sweeps.md §8); ``tuned``, the controllers without training and the files
    are the seed study's own.
    """
    seeds = [int(s) for s in seeds]
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds: need at least two distinct seeds, got {seeds}")
    out = Path(out_dir)
    variants = config.trained_variants()
    fixed = [c for c in config.evaluate.controllers if c in ("naive", "naive_alpha_paper")]
    learned = [c for c in config.evaluate.controllers if c not in fixed]
    t0 = time.perf_counter()
    # they need no training: evaluated once, with the floor, rather than in every cell
    base = evaluate(config, {}, controllers=fixed, progress=progress).metrics
    if variants:
        extra = [c for c in learned if c in EXTRA_CONTROLLERS]  # lb_deterministic, in the lb cells
        sweep = make_sweep(config, {"seed": seeds}, controllers=extra)
        _check_evaluation(config, sweep)
        for c in sweep.cells:  # an existing run directory is refused before anything trains
            TrainDir(out / f"seed{c.seed}" / c.variant).prepare()
        with tempfile.TemporaryDirectory(prefix="uuvpid-seeds-") as tmp:
            run_sweep(sweep, tmp, SerialExecutor(), max_retries=0, progress=progress, write_results=False)
            learned_m = _from_cells(config, learned, sweep, CellStore(tmp), out)
    else:  # nothing to train: the fixed controllers once more, without the floor (as before)
        no_floor = config.replace(evaluate=replace(config.evaluate, floor=False))
        m = evaluate(no_floor, {}, controllers=learned, progress=progress).metrics
        learned_m = {str(s): m for s in seeds}
    per_seed = {}
    for s in seeds:
        m = learned_m[str(s)]
        per_seed[str(s)] = {sc: {**base[sc], **m[sc]} for sc in m}
    summary = summarize_seeds(per_seed)
    rd = RunDir(out)
    rd.figures.mkdir(parents=True, exist_ok=True)
    for sc in summary:
        _plot(summary, per_seed, sc, rd.figure(f"seeds_{sc}.png"))
    result = {
        "seeds": seeds,
        "evaluation_seed": config.seed,
        "config_hash": config.hash(),
        "wall_s": round(time.perf_counter() - t0, 2),
        "summary": summary,
        "per_seed": per_seed,
    }
    atomic_write_text(rd.seeds, json.dumps(result, indent=2) + "\n")
    _write_md(out, result)
    return result


def _check_evaluation(config: Config, sweep) -> None:
    """A cell evaluates with its variant's config; refuse a ``[variants.V]`` table that changes
    the evaluation, which the seed study runs with the config's own settings."""

    def key(c: Config) -> dict:
        return {
            "vehicle": c.vehicle,
            "sim": c.sim,
            "scenarios": c.scenarios,
            "evaluate.episodes": c.evaluate.episodes,
            "evaluate.steps": c.evaluate.steps,
            "policy.deterministic": c.policy.deterministic,
        }

    want = key(config)
    for c in sweep.cells:
        bad = [k for k, v in key(c.config).items() if v != want[k]]
        if bad:
            raise ValueError(
                f"[variants.{c.variant}] changes {', '.join(bad)}: a seed study evaluates "
                "every variant with the config's own settings"
            )


def _from_cells(config: Config, learned: list, sweep, store: CellStore, out: Path) -> dict:
    """{seed: {scenario: {controller: metrics}}} of the learned controllers, as one `evaluate` of
    them per seed gave them; writes each cell's run directory ``seed<S>/<variant>/``."""
    failed = [c for c in sweep.cells if store.status(c.id) != "done"]
    if failed:
        c = failed[0]
        rec = store.read(c.id) or {}
        err = rec.get("error", "not run")
        if err.startswith("ValueError: "):  # a bad input, as train or evaluate raised it
            raise ValueError(f"seed {c.seed}, {c.variant}: {err.removeprefix('ValueError: ')}")
        raise RuntimeError(f"seed {c.seed}, {c.variant}: {err}\n{rec.get('traceback', '')}")
    by_seed = metrics_by_seed(sweep, store)
    out_m: dict = {}
    for s in dict.fromkeys(c.seed for c in sweep.cells):
        own = {c.variant: c for c in sweep.cells if c.seed == s}
        vcost: dict = {}
        for v, c in own.items():
            cell_rec = store.read(c.id)
            if cell_rec is None:  # every cell finished (checked above), so its record is on disk
                raise RuntimeError(f"seed {s}, {v}: the finished cell {c.id} has no record")
            info = cell_rec["info"]
            vcost[v] = info["validation_cost"][v]
            _write_run_dir(config.replace(seed=s), v, store.root / c.id, info, out / f"seed{s}" / v)
        m = {sc: {n: _as_evaluated(x) for n, x in per.items()} for sc, per in by_seed[str(s)].items()}
        if "tuned" in learned:
            tuned = pick_tuned(own, vcost)
            if tuned is None:
                raise ValueError("controller 'tuned' needs a trained certified tuned variant")
            for per in m.values():  # the same policy under another name: the same numbers
                per["tuned"] = {**per[tuned], "variant": tuned}
        out_m[str(s)] = {sc: {n: per[n] for n in learned} for sc, per in m.items()}
    return out_m


def _as_evaluated(m: dict) -> dict:
    """A controller's metrics from a cell's metrics.json as `evaluate` returns them without the
    naive PID beside it: without ``paired_vs_naive``, and NaN for the nulls of strict JSON (all
    but those of ``mse_per_episode``, which mark diverged episodes)."""

    def nan(x):
        return math.nan if x is None else x

    return {
        k: v if k == "mse_per_episode" else [nan(x) for x in v] if isinstance(v, list) else nan(v)
        for k, v in m.items()
        if k != "paired_vs_naive"
    }


def _write_run_dir(config: Config, variant: str, cell: Path, info: dict, d: Path) -> None:
    """The files `train` writes in a run directory, from a cell's: the config and the policy's
    config hash are the seed study's (a cell's config names its own evaluation). There is no
    checkpoint.npz: a cell trains in memory."""
    cfg = config.for_variant(variant).replace(variants={})
    td, cd = TrainDir(d), TrainDir(cell)
    atomic_write_text(td.config, cfg.to_toml())
    atomic_write_bytes(td.log, cd.log.read_bytes())
    save_policy(
        td.policy,
        load_policy(cd.policy, variant=variant),
        cfg,
        variant,
        info["selected"][variant],
        info["validation_cost"][variant],
    )


# the columns of seeds.md: metric key and number format
_MD_COLUMNS = (
    ("mse", ".3g"),
    ("state_stability_pct", ".1f"),
    ("param_stability_paper_pct", ".1f"),
    ("param_stability_rigorous_pct", ".1f"),
)
_MD_HEADER = ["controller", "MSE", "state stability [%]", "parameter stability, paper [%]", "rigorous [%]"]


def _spread(stats: dict, spec: str) -> str:
    """One cell: mean ± std [min, max] across seeds."""
    return fmt_spread(stats["mean"], stats["std"], stats["min"], stats["max"], spec)


def _write_md(out: Path, result: dict) -> None:
    from ..control.registry import order as _order

    L = [
        f"# Training-seed study: {len(result['seeds'])} seeds ({', '.join(map(str, result['seeds']))})",
        "",
        "Every LB variant trained once per seed; all evaluated on the same episodes (evaluation "
        f"seed {result['evaluation_seed']}). Cells: mean ± std across seeds [min, max]. "
        f"Wall time {result['wall_s']:.0f} s.",
        "",
    ]
    for sc, per in result["summary"].items():
        rows = [
            [f"`{c}`", *(_spread(per[c][k], f) for k, f in _MD_COLUMNS)]
            for c in _order([c for c in per if c not in NON_CONTROLLER_KEYS])
        ]
        L += [f"## `{sc}`", "", markdown_table(_MD_HEADER, rows), "", f"![{sc}](figures/seeds_{sc}.png)", ""]
    from .variation_claim import render_variation_claim, variation_claim

    L += render_variation_claim(variation_claim(result.get("per_seed", {})))
    atomic_write_text(RunDir(out).seeds_report, "\n".join(L) + "\n")
