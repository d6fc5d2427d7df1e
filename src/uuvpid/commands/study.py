"""The commands that train, evaluate and report: ``train``, ``evaluate``, ``plot``, ``robustness``,
``reproduce``, ``seeds``, ``sweep``, ``baseline``."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from .. import rundir
from ..rundir import RunDir, TrainDir
from .support import (  # noqa: F401
    _COMMAND,
    ANIMATE_FPS,
    ANIMATE_FRAMES,
    ANIMATE_SIZE,
    UsageError,
    _check_flags,
    _check_out_dir,
    _check_out_file,
    _command_line,
    _config,
    _fresh_dir,
    _int_flag,
    _output_dir,
    _print_table,
    _progress,
    _remove_new,
    _say,
    _snapshot,
    _undo_on_error,
    _vehicle_overrides,
)

# ---------------------------------------------------------------------------------------------
# Subcommands


def _resume_config(args, out: Path):
    """The config of a resumed run: the run's own ``config.toml`` (or --config if given), with
    the epoch budget of the run unless --epochs changes it."""
    from dataclasses import replace

    from ..config import load_config

    td = TrainDir(out)
    if not td.checkpoint.is_file():
        raise UsageError(f"{out}: nothing to resume (no {rundir.CHECKPOINT})")
    saved = load_config(td.config, check_variants=False) if td.config.is_file() else None
    if saved is None and (args.epochs is None or args.config is None):
        raise UsageError(
            f"{out}: no {rundir.CONFIG}, so the run's configuration is unknown; pass the "
            "run's --config and --epochs"
        )
    cfg = _config(args, path=td.config if args.config is None else None)
    vc = cfg.for_variant(args.variant)
    if args.epochs is not None:
        epochs = args.epochs
    else:
        assert saved is not None  # checked above: without config.toml, --epochs is required
        epochs = saved.train.epochs
    return vc.replace(train=replace(vc.train, epochs=epochs))


def cmd_train(args) -> int:
    from ..learning.train import train

    _check_flags(args)
    if args.out:
        out = Path(args.out)
    else:
        c0 = _config(args)
        out = Path(f"runs/{c0.name}-{args.variant}-seed{c0.seed}")
    from ..locks import RunLock, check_unlocked

    check_unlocked(out)  # a training still writing there: refused first, naming it
    if args.resume:
        from ..fileio import check_in_dir

        check_in_dir(out, "--out", "run directory", write="the checkpoint and the log")
        cfg = _resume_config(args, out)
    else:
        cfg = _config(args)
        _check_out_dir(out, args.overwrite)
    created = [p for p in (out, *out.parents) if not p.exists()]
    before = _snapshot(out)
    with RunLock(out, _command_line()):  # one process per run directory (docs/file_safety.md §6)
        t0 = time.perf_counter()
        try:
            res = train(
                cfg,
                args.variant,
                out,
                resume=args.resume,
                overwrite=args.overwrite,
                progress=_progress(args),
                base=args.base,
            )
        except KeyboardInterrupt:
            if TrainDir(out).checkpoint.is_file():
                print(
                    f"uuvpid train: interrupted; continue with: uuvpid train --out {out} --variant "
                    f"{args.variant} --resume",
                    file=sys.stderr,
                )
            raise
        except ValueError as exc:
            if args.resume:
                if _snapshot(out) != before:  # it had started: the checkpoint is only ever replaced
                    raise UsageError(
                        f"{exc} ({out} keeps its last complete checkpoint: --resume continues from it)"
                    ) from None
                raise
            if _snapshot(out) != before or (created and out.exists()):  # a fresh run failed: remove it
                if before:  # --overwrite of an older run: its files were already replaced
                    for p in TrainDir(out).files():
                        p.unlink(missing_ok=True)
                _remove_new(out, before, created)
                raise UsageError(f"{exc} (the partial run in {out} was removed)") from None
            raise
    if res.log:
        last = res.log[-1]
        _say(
            args,
            f"trained {args.variant}: {len(res.log)} epochs, best cost {last['best_cost']:.4g}, "
            f"elite mean {last['elite_mean_cost']:.4g}; kept the {res.selected} "
            f"(validation cost {res.validation_cost:.4g}); {time.perf_counter() - t0:.1f} s",
        )
    _say(args, f"policy: {TrainDir(out).policy}")
    return 0


def _policies(specs: list[str], config=None) -> dict:
    """``--policy [NAME=]PATH`` options -> {name: controller}; a path is a policy file or a run
    directory (in a reproduce run: its ``train/<NAME>/``), never a controller name, or a saved
    DRL agent (``ppo=PATH/ppo_agent.zip``, named ``ppo``; needs the extra ``rl`` and ``config``)."""
    from ..control.resolve import resolve_controller

    pols = {}
    for spec in specs or []:
        name, _, path = spec.rpartition("=")
        if not Path(path).exists():  # a name such as 'naive' is not a policy
            raise UsageError(
                f"--policy: {path!r} not found (expected a policy.npz file, a run directory or an agent .zip)"
            )
        if path.endswith(".zip") and config is not None:
            from ..interop.baseline import ALGORITHMS, load_agent

            algo = name if name in ALGORITHMS else None
            pol = load_agent(path, config, algo=algo, name=name or None)
        else:
            pol = resolve_controller(path, variant=name or "lb", argument="--policy")
        pols[name or pol.name] = pol
    return pols


def cmd_evaluate(args) -> int:
    from ..config import CONTROLLERS
    from ..study.evaluate import evaluate

    _check_flags(args)
    cfg = _config(args)
    for c in args.controllers or []:
        if c not in CONTROLLERS:
            raise UsageError(f"unknown controller {c!r}; choose from {', '.join(CONTROLLERS)}")
    pols = _policies(args.policy, cfg)
    built = ("lqr", "mpc")  # built from the model by the evaluation (uuvpid.study.baselines)
    controllers = args.controllers or (
        [c for c in cfg.evaluate.controllers if c.startswith("naive") or c in pols or c in built]
        + [c for c in pols if c not in cfg.evaluate.controllers]
    )
    for c in controllers:
        need = "lb" if c == "lb_deterministic" else c
        if not c.startswith("naive") and need not in pols and c not in built:
            raise UsageError(f"controller {c!r} needs a trained policy: --policy {need}=PATH/policy.npz")
    for s in args.scenario or []:
        cfg.scenario(s)
    out = Path(args.out)
    with _output_dir(out, args.overwrite):
        res = evaluate(
            cfg, pols, out, controllers=controllers, scenarios=args.scenario, progress=_progress(args)
        )
        RunDir(out).write_config(cfg)
    _print_table(args, res.metrics)
    _say(args, f"metrics: {RunDir(out).metrics} ({res.wall_s:.1f} s)")
    return 0


def cmd_plot(args) -> int:
    from ..fileio import check_in_dir
    from ..study.plots import check_run, plot_run
    from ..study.report import write_report

    run, rd = Path(args.run_dir), RunDir(args.run_dir)
    if not run.exists():
        raise UsageError(f"RUN_DIR {run}: no such run directory (no {rundir.METRICS})")
    check_in_dir(run, "RUN_DIR", "run directory")
    if not rd.metrics.is_file():
        raise UsageError(f"{run} is not a run directory (no {rundir.METRICS})")
    check_in_dir(run, "RUN_DIR", "run directory", write="the figures and the report")
    from ..locks import check_unlocked

    check_unlocked(run)  # a run still being written (docs/file_safety.md §6)
    drawn = [p for p in (rd.report, rd.report_html) if os.path.lexists(p)]
    if rd.figures.is_dir():
        drawn += sorted(rd.figures.glob("*.png"))
    if drawn and not args.overwrite:
        raise UsageError(
            f"{drawn[0]} already exists (pass --overwrite to draw the figures and the report again)"
        )
    check_run(run)  # every file it reads, before a figure is written
    info = rd.read_run()
    try:
        paths = plot_run(run)
        report = write_report(run, info)
        from ..study.html_report import write_html_report

        write_html_report(run)
    except (KeyError, TypeError, IndexError, AttributeError) as exc:  # content of another layout
        raise UsageError(
            f"{run}: {rundir.METRICS} or {rundir.TIMESERIES} does not have the layout uuvpid "
            f"writes ({type(exc).__name__}: {exc})"
        ) from None
    _say(args, f"{len(paths)} figures in {rd.figures}; report: {report}")
    return 0


def cmd_robustness(args) -> int:
    from ..study.robustness import DEFAULT_EPISODES, DEFAULT_SCALES, DEFAULT_STEPS, robustness_of_run

    run = Path(args.run_dir)
    if not run.is_dir():
        raise UsageError(f"{run}: no such run directory")
    for need in (RunDir(run).config, RunDir(run).metrics):
        if not need.is_file():
            raise UsageError(f"{run} is not an evaluated run directory (no {need.name})")
    try:
        scales = (
            tuple(float(x) for x in args.scales.split(",") if x.strip()) if args.scales else DEFAULT_SCALES
        )
    except ValueError:
        raise UsageError(f"--scales: expected numbers separated by commas, got {args.scales!r}") from None
    for flag, v in (("--episodes", args.episodes), ("--steps", args.steps)):
        if v is not None and v < 1:
            raise UsageError(f"{flag}: expected an integer >= 1, got {v}")
    res = robustness_of_run(
        run,
        scales=scales,
        episodes=args.episodes or DEFAULT_EPISODES,
        steps=args.steps or DEFAULT_STEPS,
    )
    if not args.quiet:
        for f, d in res["factors"].items():
            print(f"  {f}")
            print(f"    {'controller':<20} " + " ".join(f"{'x' + format(x, 'g'):>10}" for x in d["scales"]))
            for c, e in d["controllers"].items():
                cells = [
                    ("diverged" if m is None else format(m, ".3g"))
                    + ("*" if dv > 0 and m is not None else "")
                    for m, dv in zip(e["mse"], e["diverged_pct"])
                ]
                print(f"    {c:<20} " + " ".join(f"{x:>10}" for x in cells))
        print("  MSE over the non-diverged episodes; * some episodes diverged")
        if res.get("skipped"):
            print(f"  skipped (not rebuilt from train/): {', '.join(res['skipped'])}")
    _say(
        args,
        f"robustness: {RunDir(run).robustness}, {RunDir(run).figure('robustness.png')} "
        f"({res['wall_s']:.1f} s)",
    )
    return 0


def cmd_reproduce(args) -> int:
    from ..config import load_config
    from ..study.pipeline import reproduce

    _check_flags(args)
    quick = {}
    if args.quick:  # the quick preset's budget on top of the chosen config, nothing else
        q = load_config("quick")
        quick = {
            "train": {"epochs": q.train.epochs, "validation_episodes": q.train.validation_episodes},
            "evaluate": {"episodes": q.evaluate.episodes, "steps": q.evaluate.steps},
        }
    cfg = _config(args, quick)
    if args.quick:
        cfg = _quick_variants(cfg, q)
        if args.config in (None, "paper"):
            cfg = cfg.replace(name="quick")
    out = Path(args.out or f"runs/{cfg.name}")
    extra = []
    if args.baseline:
        from ..interop.baseline import DRLBaseline

        # checks the extra 'rl' is there, before hours of training
        extra.append(DRLBaseline(args.baseline, args.baseline_steps))
    with _output_dir(out, args.overwrite, "run directory"):
        res = reproduce(
            cfg,
            out,
            overwrite=args.overwrite,
            progress=_progress(args),
            extra=extra,
            say=lambda m: _say(args, m),
        )
    _print_table(args, res["metrics"])
    _say(args, f"report: {res['report']}")
    return 0


def _quick_variants(cfg, quick):
    """--quick also caps the budgets that the config sets per variant."""
    from ..config import config_from_dict

    d = cfg.to_dict()
    for v in cfg.trained_variants():
        vt = cfg.for_variant(v).train
        if (vt.epochs, vt.validation_episodes) == (cfg.train.epochs, cfg.train.validation_episodes):
            continue  # already on the quick budget
        tv = d.setdefault("variants", {}).setdefault(v, {}).setdefault("train", {})
        tv["epochs"] = min(vt.epochs, quick.train.epochs)
        tv["validation_episodes"] = min(vt.validation_episodes, quick.train.validation_episodes)
    return config_from_dict(d)


def cmd_seeds(args) -> int:
    from ..study.seeds import seed_study

    _check_flags(args)
    cfg = _config(args)
    try:
        seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        raise UsageError(f"--seeds: expected comma-separated integers, got {args.seeds!r}") from None
    if len(seeds) < 2 or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise UsageError(f"--seeds: need at least two distinct seeds >= 0, got {args.seeds!r}")
    out = Path(args.out or f"runs/{cfg.name}-seeds")
    with _output_dir(out, args.overwrite):
        RunDir(out).write_config(cfg)
        _say(
            args,
            f"[seeds] {len(seeds)} training seeds x the LB variants of {cfg.name}; "
            f"evaluation on the episodes of seed {cfg.seed}",
        )
        res = seed_study(cfg, seeds, out, progress=_progress(args))
    if not args.quiet:
        for sc, per in res["summary"].items():
            print(f"  {sc}")
            for c, m in per.items():
                print(
                    f"    {c:<18} MSE {m['mse']['mean']:.4g} ± {m['mse']['std']:.2g}   state "
                    f"{m['state_stability_pct']['mean']:.1f} ± {m['state_stability_pct']['std']:.1f} %"
                )
    _say(args, f"{res['wall_s']:.0f} s; summary: {RunDir(out).seeds_report}")
    return 0


def cmd_sweep(args) -> int:
    """A sweep file's grid, one Ray task (or, serially, one call) per cell (docs/sweeps.md).

    Everything is checked before a cell runs. --out is a new directory or one this command
    wrote: a re-run there skips the finished cells. Exit code 1 when cells failed.
    """
    from ..study.sweep import CellStore, check_sweep_dir, format_cells, load_sweep, make_executor, run_sweep

    _int_flag(args, "cpus_per_cell", 1)
    _int_flag(args, "max_retries", 0, 100)
    from ..locks import check_unlocked

    sweep = load_sweep(args.sweep_file)
    out = Path(args.out)
    check_unlocked(out)  # another sweep driving this directory: refused first, naming it
    _check_out_dir(out, True)  # the root, a file, a read-only folder (a sweep directory is reused)
    check_sweep_dir(out)
    executor = make_executor(args.executor, address=args.address, cpus_per_cell=args.cpus_per_cell)
    status = {c.id: CellStore(out).status(c.id) for c in sweep.cells}
    n_done = sum(s == "done" for s in status.values())
    _say(
        args,
        f"[sweep] {sweep.name}: {len(sweep.cells)} cells ({n_done} done, "
        f"{len(sweep.cells) - n_done} to run), evaluated on {', '.join(sweep.scenarios)} "
        f"(evaluation seed {sweep.evaluation_seed})",
    )
    _say(args, format_cells(sweep, status))
    try:
        res = run_sweep(
            sweep,
            out,
            executor,
            max_retries=args.max_retries,
            progress=_progress(args),
            say=lambda m: _say(args, m),
        )
    except KeyboardInterrupt:
        print(
            f"uuvpid sweep: interrupted; the finished cells are kept in {out / 'cells'}: run the same "
            "command again to continue",
            file=sys.stderr,
        )
        raise
    _say(
        args,
        f"[sweep] {len(res.ran) - len(res.failed)} cell(s) run, {len(res.skipped)} already done, "
        f"{len(res.failed)} failed; {res.wall_s:.1f} s; results: {out / 'results.csv'}, "
        f"summary: {out / 'summary.md'}",
    )
    if res.failed:
        print(
            f"uuvpid sweep: {len(res.failed)} cell(s) failed (errors in {out / 'summary.md'}); run the "
            "same command again to retry them",
            file=sys.stderr,
        )
        return 1
    return 0


def cmd_baseline(args) -> int:
    from ..interop.baseline import require_sb3, train_baseline
    from ..study.evaluate import write_results

    _check_flags(args)
    if args.steps is None:
        from ..interop.baseline import DEFAULT_STEPS

        args.steps = DEFAULT_STEPS[args.algo]
    cfg = _config(args)
    out = Path(args.out)
    _check_out_dir(out, args.overwrite)
    require_sb3()  # the optional extra 'rl', before anything is written
    with _output_dir(out, args.overwrite):
        _say(
            args,
            f"[baseline] {args.algo.upper()} for {args.steps} environment steps on "
            f"{cfg.train.scenario}, then {cfg.evaluate.episodes} x {cfg.evaluate.steps}-step "
            "episodes per scenario",
        )
        res = train_baseline(args.algo, cfg, args.steps, RunDir(out).agent, action_map=args.action_map)
        write_results(out, res["metrics"], res["series"])
        RunDir(out).write_config(cfg)
    _print_table(args, res["metrics"])
    _say(
        args,
        f"trained in {res['train_wall_s']:.1f} s, evaluated in {res['eval_wall_s']:.1f} s; "
        f"metrics: {RunDir(out).metrics} (uuvpid plot {out} draws the figures)",
    )
    return 0
