"""The "Set-up" section of the report (`uuvpid.study.report.write_report`): the configuration,
the vehicles, the scenarios, training and evaluation budgets, wall times, and a baseline's facts.
"""

from __future__ import annotations

from pathlib import Path

from .. import rundir
from ..rundir import RunDir
from .metrics import RIGOROUS_TOL
from .plots import read_train_logs
from .tables import markdown_table

_OPT_NAMES = {"cem": "CEM", "cmaes": "CMA-ES"}


# ---------------------------------------------------------------------------------------------
# Set-up


def _load_run_config(run: Path):
    from ..config import load_config

    rd = RunDir(run)
    for p in [rd.config, *rd.train_configs()]:
        if p.is_file():
            try:
                return load_config(p), p.relative_to(run)
            except ValueError:
                continue
    return None, None


def report_run(cfg, resolved=None):
    """The run's names resolved once for its report (`uuvpid.resolved.ResolvedRun`): ``resolved``
    (the study's), else ``cfg`` resolved; None without a config or when a vehicle does not load."""
    if resolved is not None or cfg is None:
        return resolved
    from ..resolved import resolve

    try:
        return resolve(cfg)
    except ValueError:
        return None


def run_vehicles(cfg, resolved=None) -> tuple:
    """(plant, model) of `report_run` ((None, None) without one)."""
    run = report_run(cfg, resolved)
    return (None, None) if run is None else (run.plant, run.model)


def _actuator_text(sc, plant) -> str:
    """The actuator noise of a scenario in newtons on ``plant`` (a `Vehicle` or its name; "?" if
    it does not load)."""
    if not sc.has_actuator_noise:
        return "0"
    if plant is None:
        return "?"
    try:
        from ..physics.vehicle import load_vehicle

        sig = sc.actuator_sigmas(load_vehicle(plant))
    except ValueError:
        return "?"
    return f"{sig.min():.3g}" if sig.min() == sig.max() else f"{sig.min():.3g}-{sig.max():.3g}"


def _actuator_note(cfg, names) -> list[str]:
    """One sentence on how the actuator noise scales, if a scenario has relative noise."""
    fr = sorted(
        {
            cfg.scenario(s).actuator_sigma_fraction
            for s in names
            if s in cfg.scenarios and cfg.scenario(s).actuator_sigma_fraction
        }
    )
    if not fr:
        return []
    pct = ", ".join(f"{100 * f:g} %" for f in fr)
    return [
        f"Actuator noise is relative to each thruster's forward limit ({pct} of max thrust on "
        f"`{cfg.vehicle.plant}`; docs/training_and_evaluation.md §5).",
        "",
    ]


def _mismatch(cfg, vehicles: tuple | None = None) -> list[str]:
    """A bullet on the model-mismatch case (plant and controller model differ), [] otherwise;
    ``vehicles``: (plant, model) when already loaded (`run_vehicles`)."""
    if cfg.vehicle.model == cfg.vehicle.plant:
        return []
    p, m = run_vehicles(cfg) if vehicles is None else vehicles
    if p is None or m is None:
        return []
    drag = lambda v: v.D_lin[0, 0] * 0.5 + v.D_quad[0] * 0.25  # noqa: E731  surge drag at 0.5 m/s
    return [
        f"- **Model mismatch**: the controller's M (gain map, momentum input) and g "
        f"(feed-forward) are those of `{m.name}`, the plant is `{p.name}`: mass {m.mass:g} vs "
        f"{p.mass:g} kg, net buoyancy {m.buoyancy - m.weight:+.3g} vs {p.buoyancy - p.weight:+.3g} N, "
        f"surge drag at 0.5 m/s {drag(m):.3g} vs {drag(p):.3g} N. Every scenario below is run "
        "under this mismatch."
    ]


def _scenario_row(name: str, sc, plant="rexrov2") -> list[str]:
    cur = "none"
    if sc.has_current:
        s = sc.current_speed
        ang = sc.current_horizontal_angle
        ang_txt = (
            f"horizontal angle U({ang.init_range[0]:.3g}, {ang.init_range[1]:.3g}) rad per episode"
            if ang.init_range
            else f"horizontal angle {ang.mean:g} rad"
        )
        cur = (
            f"speed Gauss-Markov mean {s.mean:g} m/s, mu {s.mu:g} 1/s, sigma {s.sigma:g} m/s/√s, "
            f"clipped to [{s.lo:g}, {s.hi:g}] m/s; {ang_txt}"
        )
    return [
        f"`{name}`",
        f"{sc.sensor_sigma_position:g}",
        f"{sc.sensor_sigma_orientation:g}",
        _actuator_text(sc, plant),
        cur,
    ]


def _fmt_wall(v) -> str:
    if isinstance(v, dict):
        return ", ".join(f"{k} {_fmt_wall(x)}" for k, x in v.items())
    if isinstance(v, (int, float)):
        return f"{v:.1f} s"
    return str(v)


_BASELINE_INTRO = (
    "A deep-RL baseline ({algo}, stable-baselines3) for the gain map of Kohler, Clement, Chaffre and "
    "Le Chenadec, *PID Tuning using Cross-Entropy Deep Learning: a Lyapunov Stability Analysis*: "
    "the agent chooses the 19 parameters of the Lyapunov-based PID at every step, on the fast "
    "batched simulator of uuvpid. "
)


def _baseline_facts(run: Path) -> dict:
    """The facts of a baseline-only run (`uuvpid baseline`: ``agent/baseline.json`` and no
    ``train/``), else {}."""
    rd = RunDir(run)
    return {} if rd.train().is_dir() else rd.read_baseline_facts()


def _baseline_training(facts: dict, tr) -> list[str]:
    """The training bullet of a baseline-only run: what ran, and that no CEM training did."""
    algo = str(facts.get("algorithm", "?")).upper()
    steps = facts.get("steps")
    wall = facts.get("train_wall_s")
    return [
        f"- **Training (DRL baseline only)**: {algo} for "
        f"{f'{steps:,}' if isinstance(steps, int) else '?'} environment steps (one control step "
        f"each) on `{tr.scenario}` episodes of {tr.steps} steps"
        + (f", {wall:g} s" if isinstance(wall, (int, float)) else "")
        + "; observations "
        + ("scaled" if facts.get("scaled_observations", True) else "raw SI")
        + ", actions normalised to [-1, 1]^19 (`agent/baseline.json`; the training episodes are in "
        "`agent/train.monitor.csv`). No CEM training ran in this run: `zero_action` (the gain "
        "map of an all-zero action) and the naive PID are its reference rows."
    ]


def _setup(run: Path, metrics: dict, info: dict, resolved=None) -> list[str]:
    """The section's lines; ``resolved``: the run's `report_run` when already built."""
    cfg, src = _load_run_config(run)
    resolved = report_run(cfg, resolved)
    vehicles = None if resolved is None else (resolved.plant, resolved.model)
    baseline = _baseline_facts(run)
    L = ["## Set-up", ""]
    if cfg is None:
        L += ["No `config.toml` in the run directory: the set-up below comes from `metrics.json` only.", ""]
    else:
        if src != Path(rundir.CONFIG):
            L += [f"(Configuration read from `{src}`; the run directory has no top-level `config.toml`.)", ""]
        pc, cem, tr, ev = cfg.policy, cfg.cem, cfg.train, cfg.evaluate
        model = (
            "the same model as the plant"
            if cfg.vehicle.model == cfg.vehicle.plant
            else f"`{cfg.vehicle.model}` (model mismatch)"
        )
        total = tr.epochs * cem.popsize * tr.steps
        L += [
            f"- **Configuration**: `{cfg.name}` (hash `{cfg.hash()}`), seed {cfg.seed}.",
            f"- **Vehicle**: plant `{cfg.vehicle.plant}`; the controller's internal model is {model}. "
            f"Control at {1 / cfg.sim.dt:g} Hz (dt {cfg.sim.dt:g} s), RK4 with {cfg.sim.substeps} "
            "substep(s) per control period, thrusters with rotor lag and saturation.",
            *_mismatch(cfg, vehicles),
            "- **Controller**: the paper's nonlinear MIMO PID "
            "tau = g(eta) + J^T (kp e + ki ∫e - kd eta_dot), "
            "gains from the Lyapunov map kd = M_eta + M1, ki = M2, kp = kd + (2/alpha) ki + M3, "
            f"M_i = P diag(Lambda_i) P^-1 (P seed {pc.P_seed}); alpha mode `{pc.alpha_mode}` "
            "(the `*_alpha_paper` controllers use the paper's elementwise formula). "
            "Naive PID: M1 = M2 = M3 = (0.5 - 1e-5) I + 1e-5 ones. LB PID: a policy network "
            "18 -> 32 -> 32 (sigmoid) -> 19 means + 19 standard deviations (2918 weights), actions "
            f"sampled every step (input scaling {'on' if pc.input_scaling else 'off'}, "
            f"{'mean action' if pc.deterministic else 'stochastic'} at evaluation).",
            *(
                _baseline_training(baseline, tr)
                if baseline
                else [
                    f"- **Training (CEM)**: population {cem.popsize}, {cem.n_elites} elites, noise "
                    f"variance {cem.noise_var:g}, {cem.covariance} covariance; {tr.epochs} epochs x "
                    f"{cem.popsize} candidates x {tr.steps} steps = {total:,} control steps on "
                    f"`{tr.scenario}`; the final mean and the best candidate are compared on "
                    f"{tr.validation_episodes} validation episodes."
                ]
            ),
            f"- **Evaluation**: {ev.episodes} episodes x {ev.steps} steps ({ev.steps * cfg.sim.dt:g} s) "
            "per scenario, the same initial states and noise draws for every controller; metrics on the "
            "true state.",
        ]
        L += [
            "- **Evaluation rules** (changed since the first reproduction; the paper preset's "
            "training is unchanged, its numbers moved only through these): the scenarios share "
            "their initial states and differ only by their disturbances; the rigorous parameter "
            f"check counts a margin only above {RIGOROUS_TOL:g}; per-episode paired ratios "
            "against the naive PID; the thrust-limited floor as a yardstick (docs/tuning.md §4-§5)."
        ]
        variant_of = cfg.for_variant if resolved is None else resolved.for_variant
        trained = cfg.trained_variants() if resolved is None else resolved.trained_variants()
        tuned = [v for v in trained if variant_of(v).optimizer.name != "cem"]
        for v in tuned:
            vc = variant_of(v)
            n_params = 19 if vc.policy.parameterization == "constant" else 2918
            L += [
                f"- **Tuning of `{v}`**: {_OPT_NAMES[vc.optimizer.name]} "
                f"({vc.cmaes.resolved_covariance(n_params)} "
                f"covariance, sigma0 {vc.cmaes.sigma0:g}), {vc.train.epochs} generations, every candidate "
                f"on the same {vc.train.episodes_per_candidate} episodes of {vc.train.steps} steps "
                f"({'a fixed set' if vc.train.fixed_episodes else 'fresh each generation'}) from "
                f"{', '.join(vc.train.scenario_mix)}; the optimiser's mean scored every "
                f"{vc.train.validation_every} generations on {vc.train.validation_episodes} validation "
                "episodes, the best one kept."
            ]
        if baseline:
            L += [""]
        elif total < 10**6 or ev.steps < 2000 or ev.episodes < 20:
            L += [
                "- **Budget**: reduced (the paper trains for 10^6 control steps and evaluates 2000-step "
                "episodes); the numbers below are a smoke test, not the reproduction.",
                "",
            ]
        else:
            L += [""]
        L += [
            "Scenarios (the paper gives no noise levels; these are ours):",
            "",
            markdown_table(
                [
                    "scenario",
                    "sensor sigma position [m]",
                    "sensor sigma orientation [rad]",
                    "actuator sigma [N]",
                    "current",
                ],
                [
                    _scenario_row(s, cfg.scenario(s), None if vehicles is None else vehicles[0])
                    for s in metrics
                    if s in cfg.scenarios
                ],
            ),
            "",
            *_actuator_note(cfg, metrics),
        ]
    any_m = next((c for per in metrics.values() for c in per.values()), None)
    if any_m is not None:
        L += [
            f"Each metric is the mean ± standard deviation over {any_m.get('episodes', '?')} episodes of "
            f"{any_m.get('steps', '?')} steps.",
            "",
        ]
    walls = {k: v for k, v in info.items() if k.endswith("wall_s")}
    if "train_wall_s" not in walls:
        logs = read_train_logs(RunDir(run).train())
        if logs:
            walls["train_wall_s"] = {v: float(d["wall_s"][-1]) for v, d in logs.items() if "wall_s" in d}
    if walls:
        names = {
            "train_wall_s": "training",
            "eval_wall_s": "evaluation",
            "plot_wall_s": "figures",
            "total_wall_s": "total",
        }
        L += [
            "Wall times: "
            + "; ".join(f"{names.get(k, k.removesuffix('_wall_s'))} {_fmt_wall(v)}" for k, v in walls.items())
            + ".",
            "",
        ]
    rest = {k: v for k, v in info.items() if not k.endswith("wall_s")}
    if rest:
        L += ["Run information: " + ", ".join(f"{k} = `{v}`" for k, v in rest.items()) + ".", ""]
    return L
