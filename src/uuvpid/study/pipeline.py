"""The whole study as one library function: train what the config compares, evaluate, draw, report.

`reproduce` is what ``uuvpid reproduce`` runs; the command line only parses its arguments.

Run directory layout: ``config.toml``, ``train/<variant>/`` (one training run each; a residual's
base is trained before it), ``train/tuned/policy.npz`` (a copy of the certified tuned variant with
the lower validation cost, when the config compares ``tuned``; ``tuned.json`` says which),
``metrics.json``, ``timeseries.npz``, ``robustness.json``, ``figures/``, ``run.json`` and
``report.md``; with extra controllers (a DRL baseline), ``baseline/`` holds what they trained.

Extra controllers come in as objects (`ExtraController`) that train and return a controller, so
this module needs no upper layer: the command line builds the DRL one from
`uuvpid.interop.baseline` (docs/architecture.md §1).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol, runtime_checkable

from ..config import Config
from ..fileio import check_out_dir
from ..resolved import resolve
from ..rundir import RunDir

__all__ = ["ExtraController", "reproduce"]


@runtime_checkable
class ExtraController(Protocol):
    """A controller that a study trains by its own means, beside the configured variants.

    ``name`` is its name in ``metrics.json``; ``train(config, out_dir)`` trains it, writing what it
    keeps into ``out_dir``, and returns ``(controller, facts)``: a controller that
    `uuvpid.study.evaluate.evaluate` runs (compiled, ``kernel(batch)``, or stepped,
    ``act(observation)``) and a dict of facts for ``run.json`` (wall times, say). Whatever it
    needs (an optional dependency, say) it checks when it is built, before the study starts.
    An optional ``describe()`` gives the progress line.
    """

    name: str

    def train(self, config: Config, out_dir: Path) -> tuple[object, dict]:
        """Train; returns (controller, facts)."""


def _quiet(_msg: str) -> None:
    pass


def reproduce(
    config: Config,
    out: str | Path,
    *,
    overwrite: bool = False,
    progress: bool = False,
    extra: Sequence[ExtraController] = (),
    say: Callable[[str], None] = _quiet,
    robustness: bool = True,
) -> dict:
    """Run the study of ``config`` into the run directory ``out``.

    Parameters
    ----------
    config : Config
    out : path
        The run directory; it must be new or empty (or ``overwrite``).
    extra : sequence of ExtraController
        Controllers trained by their own means and evaluated beside the study's, on the same
        episodes (e.g. `uuvpid.interop.baseline.DRLBaseline`, ``uuvpid reproduce --baseline``);
        they train into ``out/baseline/`` after the study's own evaluation.
    say : callable
        Receives one line of progress per stage (``print`` on the command line).
    robustness : bool
        Map the study's controllers over scaled plants (`uuvpid.study.robustness`) into
        ``robustness.json`` and ``figures/robustness.png``.

    Returns
    -------
    dict
        The run facts written to ``run.json`` (wall times, the tuned variant; ``baseline``: the
        facts of the extra controller, ``baselines`` by name when there are several), with
        ``metrics`` (the evaluation's) and ``report`` (the path of ``report.md``); a
        `uuvpid.study.results.StudyResult`, which also has ``out``, ``evaluation`` and ``plot()``.
    """
    from ..learning.train import train
    from .evaluate import evaluate, merge_results, pick_tuned, write_results
    from .plots import plot_run
    from .report import write_report
    from .robustness import write_robustness

    t0 = time.perf_counter()
    if not isinstance(config, Config):
        raise ValueError(f"config: expected a uuvpid.config.Config, got {type(config).__name__}")
    extra = tuple(extra)
    for x in extra:  # checked before hours of training, not after
        if not isinstance(x, ExtraController) or not isinstance(x.name, str):
            raise ValueError(
                f"extra: expected objects with a name and train(config, out_dir), got {type(x).__name__}"
            )
    names = [x.name for x in extra]
    clash = sorted({n for n in names if names.count(n) > 1 or n in config.evaluate.controllers})
    if clash:
        raise ValueError(f"extra: controller name(s) {', '.join(clash)} used twice")
    out = Path(out)
    check_out_dir(out, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    # the run carries its vehicle files (out/vehicles/) and names them relative to itself: it
    # works from any directory and after it is moved (docs/training_and_evaluation.md §8)
    config = config.with_local_vehicles(out)
    rd = RunDir(out)
    rd.write_config(config)
    # the names resolved once: the vehicles parsed, each variant's config built (uuvpid.resolved)
    run = resolve(config)
    pols: dict = {}  # trained controllers by variant
    train_wall: dict = {}
    val_cost: dict = {}
    for v in run.trained_variants():
        vc = run.for_variant(v)
        say(
            f"[train] {v}: {vc.train.epochs} epochs x {vc.optimizer.name} population x "
            f"{vc.train.episodes_per_candidate} episode(s) x {vc.train.steps} steps"
        )
        base = pols.get(vc.policy.residual_base) if vc.policy.residual_base else None
        if vc.policy.residual_base and base is None:
            base = vc.policy.residual_base  # a policy path given in the config
        r = train(config, v, rd.train(v), overwrite=overwrite, progress=progress, base=base, resolved=run)
        pols[v], train_wall[v], val_cost[v] = r.policy, round(r.wall_s, 2), r.validation_cost
        say(f"        kept the {r.selected} (validation cost {r.validation_cost:.4g}), {r.wall_s:.1f} s")
    info: dict = {
        "config": config.name,
        "config_hash": config.hash(),
        "seed": config.seed,
        "train_wall_s": train_wall,
    }
    if "tuned" in config.evaluate.controllers:
        best = pick_tuned(pols, val_cost)
        if best is None:
            raise ValueError("controller 'tuned' needs a trained certified tuned variant")
        pols["tuned"] = pols[best]
        rd.write_tuned(
            best,
            rd.policy(best),
            {
                "validation_cost": {
                    v: val_cost[v] for v in val_cost if v in ("constant_certified", "residual_certified")
                }
            },
        )
        info["tuned_variant"] = best
        say(f"[tuned] {best} (the certified variant with the lower validation cost)")
    ev = config.evaluate
    say(
        f"[evaluate] {len(ev.controllers)} controllers x {len(ev.scenarios)} scenarios x "
        f"{ev.episodes} episodes x {ev.steps} steps" + (" + the thrust-limited floor" if ev.floor else "")
    )
    res = evaluate(config, pols, out, progress=progress, plant=run.plant, model=run.model)
    info["eval_wall_s"] = round(res.wall_s, 2)
    info["margins_wall_s"] = res.margins_wall_s  # part of eval_wall_s
    facts = {}
    for x in extra:
        describe = getattr(x, "describe", None)
        what = describe() if callable(describe) else x.name
        say(f"[baseline] {what}")
        ctrl, f = x.train(config, rd.baseline)
        # the study's episodes, without the floor (already there) and without refusing an agent
        # whose every episode diverged: that is its result
        b = evaluate(
            config,
            controllers={x.name: ctrl},
            progress=progress,
            floor=False,
            raise_if_all_diverged=False,
            plant=run.plant,
            model=run.model,
        )
        res = merge_results(res, b.metrics, b.timeseries)
        facts[x.name] = {**f, "eval_wall_s": round(b.wall_s, 2)}
    if extra:
        write_results(out, res.metrics, res.timeseries)
        if len(facts) == 1:
            info["baseline"] = next(iter(facts.values()))
        else:
            info["baselines"] = facts
    if robustness:
        from ..control.resolve import resolve_controller
        from .baselines import baseline_names
        from .robustness import DEFAULT_EPISODES, DEFAULT_STEPS, robustness_map

        # the study's controllers on scaled plants (docs/effort_and_margins.md §3), within the
        # evaluation's budget: at most 8 episodes of 600 steps per plant and controller; the
        # compiled ones only (the wrench-level LQR and MPC baselines have no kernel)
        wrench_level = set(baseline_names(ev.controllers))
        rob = robustness_map(
            config,
            {
                c: resolve_controller(c, policies=pols, deterministic=config.policy.deterministic)
                for c in ev.controllers
                if c not in wrench_level
            },
            episodes=min(DEFAULT_EPISODES, ev.episodes),
            steps=min(DEFAULT_STEPS, ev.steps),
            plant=run.plant,
            model=run.model,
        )
        write_robustness(out, rob)
        info["robustness_wall_s"] = rob["wall_s"]
        say(f"[robustness] {len(rob['factors'])} plant factors, {rob['wall_s']:.1f} s")
    t_plot = time.perf_counter()
    paths = plot_run(out, plant=run.plant)
    info["plot_wall_s"] = round(time.perf_counter() - t_plot, 2)
    info["total_wall_s"] = round(time.perf_counter() - t0, 2)
    rd.write_run(info)
    report = write_report(out, info, resolved=run)
    from .html_report import write_html_report

    write_html_report(out)  # report.html beside report.md (docs/training_and_evaluation.md §8)
    say(f"[report] {len(paths)} figures; total {info['total_wall_s']:.1f} s")
    from .results import StudyResult

    return StudyResult({**info, "metrics": res.metrics, "report": report}, out=out, evaluation=res)
