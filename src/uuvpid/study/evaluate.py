"""Evaluation: every compared controller on every scenario, with common random numbers.

For each scenario, ``evaluate.episodes`` episodes of ``evaluate.steps`` control steps are drawn once
(initial states, sensor/actuator noise, currents, action noise) and every controller runs on the
same draws. The scenarios share one random stream, so they share their initial states and differ
only by their disturbances. Metrics are computed on the true state (`uuvpid.study.metrics`).

Beside the controllers, each scenario gets a ``floor`` entry (``evaluate.floor``): the idealised
thrust-limited bound of `uuvpid.study.floor` on the same episodes. It is a yardstick, not a controller.

Files written to the run directory: ``metrics.json`` (``{scenario: {controller: {mse, mse_std,
final_mse, ..., episodes, steps}}}``) and ``timeseries.npz`` with, for each ``{scenario}__{controller}``:
``eta`` (E, T+1, 6), ``V``, ``V_dot``, ``V_next`` (E, T), ``paper_ok``, ``rigorous_ok``, ``state_ok``
(E, T) bool, ``margins`` (E, T, 5), ``lmin_PQ`` (E, T, 2), ``alpha`` (E, T), ``thrust`` (E, T, n) the
saturated force command of each thruster [N], all float32 except the flags. Besides the keys of
docs/training_and_evaluation.md, ``metrics.json`` carries diagnostics:
``P_posdef_pct`` and ``Q_posdef_pct`` (% of steps with sym(P) of V, and the local V_dot form Q,
positive definite) and
``fd_sign_agreement_pct`` (analytic V_dot vs the frozen-gain finite difference).

Every controller entry also has ``effort`` (`uuvpid.study.effort`: saturation, steady saturation
after 20 s, mean thrust fraction, thrust rate, from the applied force commands) and ``margins``
(`uuvpid.study.margins`: the multiloop disk margins of its loop linearised at rest, the same in
every scenario); docs/effort_and_margins.md defines both. (The time series' ``margins`` are the
Lyapunov constraint margins c1..c5, another thing.)

Divergence is a result: an episode whose state leaves the bounds of `uuvpid.control.closed_loop` stops
there. Its time series are NaN from the divergence on (flags False); the metrics of a controller
are over its other episodes, with ``diverged`` (the count; present only when non-zero) and None in
``mse_per_episode`` for the diverged ones; the Lyapunov diagnostics are over the non-diverged
episodes; paired ratios skip an episode that diverged under either controller. `evaluate` raises
ValueError only when every episode of every controller diverged. ``metrics.json`` is strict JSON:
NaN and inf (a mean over no episode, say) are written as null.

Controllers: a name (``naive``, ``lb``, ...; `resolve_controller` with the trained policies) or any
object of one of three protocols. A `CompiledController` (``kernel(batch)``: every controller of
`uuvpid.control.controllers`) runs in the compiled loop, `uuvpid.control.closed_loop.rollout`. A
`StepController` (``act(observation (B, 18)) -> action (B, 19)``: an RL agent, say) runs step by
step through `uuvpid.control.closed_loop.LoopStepper`, its actions going through the gain map of an
`ActionPID`, on the same episodes; its logs are gathered into the same `RolloutLog`, so the metrics
and the time series come out of the same code. A `WrenchController`
(`uuvpid.control.wrench_protocol`: ``output`` "wrench" or "thrust", ``reset``/``act``/``applied``;
the LQR and MPC baselines) computes the body wrench or the thrusts itself and runs through
`uuvpid.study.wrench_eval.wrench_rollout` (docs/baselines.md §1); its Lyapunov metrics are null.

Beside ``floor``, each scenario gets ``floor_lag``: the same bound with a first-order thrust lag per
thruster (docs/baselines.md §5). Every controller's entry has its compute time per control step,
``compute``: ``step_ms_median``, ``step_ms_p99`` and ``basis`` ("controller" for a wrench-level
controller's own calls, "loop" for the compiled and step loops' wall time per episode step). It is
a wall time, the one entry of metrics.json that differs between two runs of the same study.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from tqdm.auto import tqdm

from ..config import TUNED_VARIANTS, VARIANTS, Config
from ..constants import CONTROL_DT, N_ACTION
from ..control.closed_loop import LoopStepper, RolloutLog, rollout
from ..control.controllers import ActionPID, ControllerKernel
from ..control.dofs import masked_kernel
from ..control.lyapunov import make_P
from ..control.resolve import resolve_controller
from ..control.simulate import LOGGED
from ..control.wrench_protocol import WrenchController, is_wrench_controller
from ..physics.scenarios import Episodes, sample_episodes
from ..physics.vehicle import Vehicle
from .baselines import baseline_names, make_baseline
from .effort import effort_metrics
from .metrics import NON_CONTROLLER_KEYS, add_paired_statistics, episode_metrics, squared_error, summarize
from .wrench_eval import wrench_rollout

__all__ = [
    "CompiledController",
    "EvalResult",
    "StepController",
    "WrenchController",
    "evaluate",
    "make_controller",
    "pick_tuned",
    "step_rollout",
]

TRAINED = tuple(VARIANTS)


def pick_tuned(policies: dict, validation_costs: dict) -> str | None:
    """The certified tuned variant with the lowest validation cost (ties: the first listed)."""
    have = [v for v in TUNED_VARIANTS if v in policies and v in validation_costs]
    return min(have, key=lambda v: validation_costs[v]) if have else None


@runtime_checkable
class CompiledController(Protocol):
    """A controller of the compiled loop: every class of `uuvpid.control.controllers`."""

    def kernel(self, batch: int) -> ControllerKernel:
        """Its arrays for ``batch`` vehicles (`uuvpid.control.controllers.ControllerKernel`)."""


@runtime_checkable
class StepController(Protocol):
    """A controller that gives the 19 gain-map parameters of every step from outside (an RL agent).

    ``act`` gets the observation x = [p, eta, I] (B, 18) of `LoopStepper.observe` (measured state;
    rows of diverged episodes are NaN, their actions are ignored) and returns the raw actions
    a = [Lambda1, Lambda2, Lambda3, eps] (B, 19). The actions go through the gain map of the
    controller's ``pid`` attribute (an `ActionPID`) if it has one, else of the config's policy
    settings (P, alpha mode, positive actions), as for the trained LB PIDs.
    """

    def act(self, observation: np.ndarray) -> np.ndarray:
        """Actions (B, 19) for the observations (B, 18)."""


def _is_step(ctrl) -> bool:
    # ``act`` wins over ``kernel``: a step controller may expose the kernel of the PID it drives;
    # a wrench-level controller (``output`` wrench/thrust) has an ``act`` of its own
    return callable(getattr(ctrl, "act", None)) and not is_wrench_controller(ctrl)


def make_controller(name: str, policies: dict, deterministic: bool = False):
    """Deprecated: ``resolve_controller(name, policies=policies, deterministic=deterministic)``
    (`uuvpid.control.resolve.resolve_controller`, the one controller resolver)."""
    import warnings

    warnings.warn(
        "make_controller(name, policies) is deprecated: use "
        "uuvpid.resolve_controller(name, policies=policies)",
        DeprecationWarning,
        stacklevel=2,
    )
    return resolve_controller(name, policies=policies, deterministic=deterministic)


def _default_pid(config: Config) -> ActionPID:
    """The gain map a step controller's actions go through: the config's policy settings."""
    pc = config.policy
    return ActionPID(
        make_P(pc.P_kind, pc.P_seed, pc.P_max_cond),
        alpha_mode=pc.alpha_mode,
        positive_actions=pc.positive_actions,
    )


# what a stepper's step returns and the step-by-step rollout logs (the closed-loop result's
# logged quantities, `uuvpid.control.simulate.LOGGED`, but the running cost and the divergence)
_STEP_KEYS = tuple(k for k in LOGGED if k not in ("cost", "diverged_step"))


def step_rollout(
    plant, controller, episodes: Episodes, *, pid: ActionPID, model=None, dt: float, substeps: int
) -> RolloutLog:
    """Run a `StepController` on B episodes of T steps through `LoopStepper`, logging as `rollout`.

    Parameters
    ----------
    plant, model : Vehicle
    controller : StepController
        ``act(x (B, 18)) -> a (B, 19)``, called once per control step.
    episodes : Episodes
        Initial states and pre-drawn disturbances (the action noise is not used: the actions are
        the controller's).
    pid : ActionPID
        The gain map and PID law the actions drive.
    dt : float
        Control period [s].
    substeps : int
        RK4 substeps per control period.

    Returns
    -------
    RolloutLog
        With every log of ``rollout(..., log=2)``: ``eta``, ``nu`` (B, T + 1, 6), ``tau_cmd``,
        ``action``, ``alpha``, ``V``, ``V_dot``, ``V_next``, ``margins``, ``lmin_PQ``,
        ``paper_ok``; ``cost`` (B,) (+inf for a diverged episode) and ``diverged_step`` (B,),
        NaN from the diverged state on as in `rollout` (`LoopStepper` stops such a row).
    """
    B, T = episodes.batch, episodes.steps
    loop = LoopStepper(plant, pid, B, model=model, dt=dt, substeps=substeps)
    obs = loop.reset(episodes)
    log = {
        "eta": np.empty((B, T + 1, 6)),
        "nu": np.empty((B, T + 1, 6)),
        "tau_cmd": np.empty((B, T, 6)),
        "action": np.empty((B, T, N_ACTION)),
        "alpha": np.empty((B, T)),
        "V": np.empty((B, T)),
        "V_dot": np.empty((B, T)),
        "V_next": np.empty((B, T)),
        "margins": np.empty((B, T, 5)),
        "lmin_PQ": np.empty((B, T, 2)),
        "paper_ok": np.empty((B, T), np.bool_),
        "thrust": np.empty((B, T, loop.plant.n_thrusters)),
    }
    log["eta"][:, 0], log["nu"][:, 0] = loop.eta, loop.nu
    for k in range(T):
        a = np.asarray(controller.act(obs), dtype=float)
        if a.shape != (B, N_ACTION):
            raise ValueError(
                f"controller {getattr(controller, 'name', type(controller).__name__)!r}: "
                f"act() returned shape {a.shape}, expected ({B}, {N_ACTION})"
            )
        info = loop.step(a, metrics=True)
        for key in _STEP_KEYS:
            log[key][:, k] = info[key]
        log["eta"][:, k + 1], log["nu"][:, k + 1] = loop.eta, loop.nu
        if k + 1 < T:
            obs = loop.observe()
    d = loop.diverged_step.copy()
    bad = d >= 0
    if bad.any():  # as `rollout`: NaN (flags False) from the diverged state d on
        for b in np.flatnonzero(bad):
            for key in ("eta", "nu", "tau_cmd", "action", "alpha", "V", "V_dot", "margins", "lmin_PQ"):
                log[key][b, d[b] :] = np.nan
            log["thrust"][b, d[b] :] = np.nan
            log["V_next"][b, max(d[b] - 1, 0) :] = np.nan
            log["paper_ok"][b, d[b] :] = False
    with np.errstate(invalid="ignore"):  # summed step after step, in the compiled loop's order
        cost = np.cumsum(squared_error(log["eta"][:, 1:]), axis=1)[:, -1]
    cost[bad] = np.inf
    return RolloutLog(cost=cost, dt=float(dt), diverged_step=d, **log)


@dataclass
class EvalResult:
    """Metrics per scenario and controller, and the time series behind them.

    ``metrics[scenario][controller]`` is what ``metrics.json`` holds; ``timeseries`` maps
    ``"scenario__controller"`` to that pair's arrays (``eta`` (E, T + 1, 6), ``V``, ``V_dot``,
    ``paper_ok``, ... (E, T)), as ``timeseries.npz``. `plot` draws one scenario.
    """

    metrics: dict
    timeseries: dict
    wall_s: float
    margins_wall_s: float = 0.0  # of wall_s, the disk margins' (docs/effort_and_margins.md §2)
    dt: float = CONTROL_DT  # the control period [s] of the time series

    @property
    def scenarios(self) -> list[str]:
        """The evaluated scenarios, in evaluation order."""
        return list(self.metrics)

    def series(self, scenario: str) -> dict[str, dict[str, np.ndarray]]:
        """``{controller: arrays}`` of one scenario (the controllers in the figures' order)."""
        from .plots import order_controllers

        if scenario not in self.metrics:
            raise ValueError(f"scenario: {scenario!r} was not evaluated (have: {', '.join(self.metrics)})")
        prefix = f"{scenario}__"
        found = {k[len(prefix) :]: v for k, v in self.timeseries.items() if k.startswith(prefix)}
        return {c: found[c] for c in order_controllers(found)}

    def plot(self, scenario: str | None = None, *, kind: str = "mse", controller: str | None = None, ax=None):
        """One scenario's figure, as `uuvpid.study.plots.plot_run` draws it into a run directory.

        Parameters
        ----------
        scenario : str, optional
            Default: the first evaluated scenario.
        kind : ``"mse"``, ``"stability"`` or ``"errors"``
            Squared error vs step of every controller (`plot_mse`), the running stability
            percentages (`plot_stability`), or one controller's per-DOF errors (`plot_errors`,
            episode 0; ``controller`` defaults to the first).
        ax : Axes (``"mse"``) or a sequence of Axes (3 for ``"stability"``, 2 for ``"errors"``)

        Returns
        -------
        uuvpid.plotting.Plot
            ``figure``, ``axes``, ``lines``.
        """
        from ..plotting import Plot
        from .plots import plot_errors, plot_mse, plot_stability

        scenario = self.scenarios[0] if scenario is None and self.metrics else scenario
        data = self.series(str(scenario))
        if not data:
            raise ValueError(f"scenario {scenario!r}: no time series to draw")
        if kind == "mse":
            fig = plot_mse(data, str(scenario), ax=ax, dt=self.dt)
        elif kind == "stability":
            fig = plot_stability(data, str(scenario), axes=ax, dt=self.dt)
        elif kind == "errors":
            c = controller or next(iter(data))
            if c not in data:
                raise ValueError(f"controller: {c!r} not evaluated on {scenario!r} (have: {', '.join(data)})")
            fig = plot_errors(data[c]["eta"], str(scenario), c, axes=ax, dt=self.dt)
        else:
            raise ValueError(f"kind: expected 'mse', 'stability' or 'errors', got {kind!r}")
        return Plot.of(fig)


def evaluate(
    config: Config,
    policies: dict | None = None,
    out_dir: str | Path | None = None,
    *,
    controllers=None,
    scenarios=None,
    progress: bool = False,
    floor: bool | None = None,
    raise_if_all_diverged: bool = True,
    margins: bool = True,
    plant: Vehicle | None = None,
    model: Vehicle | None = None,
) -> EvalResult:
    """Evaluate the configured controllers on the configured scenarios.

    Parameters
    ----------
    config : Config
    policies : dict, optional
        Trained policies by controller name (``lb``, ``lb_constrained``, ...): controller objects
        or their policy files / run directories (`resolve_controller`).
    out_dir : path, optional
        Where ``metrics.json`` and ``timeseries.npz`` go.
    controllers : sequence of str, or mapping, optional
        Overrides the config's list: names (`resolve_controller`), or ``{name: controller}`` where a
        controller is a `CompiledController`, a `StepController`, a policy path, or None (the name
        is resolved as in a list).
    scenarios : sequence of str, optional
        Overrides the config's list.
    floor : bool, optional
        Add the thrust-limited floor (default: the config's ``evaluate.floor``).
    raise_if_all_diverged : bool
        Raise ValueError when every episode of every controller diverged (the module docstring);
        False returns such an evaluation (its metrics null), as a baseline evaluated beside a
        finished study needs.
    margins : bool
        Add each controller's disk margins at rest (`uuvpid.study.margins.margins_of`) as its
        ``margins`` entry in every scenario (the same numbers: the loop at rest has no
        disturbance); without the extra ``control`` the entry says so.
    plant, model : Vehicle, optional
        The config's vehicles when already loaded (`uuvpid.resolved.ResolvedRun`); loaded from
        ``config.vehicle`` when not given.
    """
    t0 = time.perf_counter()
    policies = policies or {}
    controllers = controllers or config.evaluate.controllers
    if not isinstance(controllers, Mapping):
        controllers = dict.fromkeys(controllers)
    scenarios = tuple(scenarios or config.evaluate.scenarios)
    for s in scenarios:
        config.scenario(s)  # validates the name
    plant = config.vehicle.load_plant() if plant is None else plant
    model = config.vehicle.load_model() if model is None else model
    # the LQR and MPC baselines, built from the model with weights chosen on validation
    # episodes (uuvpid.study.baselines), unless given
    choices: dict = {}
    policies = dict(policies)
    for c in baseline_names([c for c, obj in controllers.items() if obj is None and c not in policies]):
        policies[c], choices[c] = make_baseline(c, config, choices.get("lqr"), plant=plant, model=model)
    ctrls = {
        c: (
            resolve_controller(c, policies=policies, deterministic=config.policy.deterministic)
            if obj is None
            else resolve_controller(obj, variant=c, argument=f"controller {c!r}")
        )
        for c, obj in controllers.items()
    }
    pids = {
        c: getattr(obj, "pid", None) or _default_pid(config)  # the gain maps of step controllers
        for c, obj in ctrls.items()
        if _is_step(obj)
    }
    # which certified variant 'tuned' stands for (its controller object is renamed 'tuned')
    tuned_variant = (
        str(resolve_controller(policies["tuned"], variant="tuned").name)
        if "tuned" in ctrls and "tuned" in policies
        else None
    )
    # an under-actuated model: metrics over its controlled DOFs, the passive ones reported beside
    # (final_abs_error_per_dof); all ones otherwise (docs/vehicle_model.md §15)
    mask = None if len(model.controlled_dofs) == 6 else model.dof_mask
    E, T = config.evaluate.episodes, config.evaluate.steps
    # the same stream for every scenario (a fresh SeedSequence each: spawning advances it), the one
    # the first scenario always had: the initial states, drawn first in each episode's child
    # stream, are the same in all scenarios, which differ only by their disturbances
    metrics: dict = {}
    series: dict = {}
    floors: dict = {}
    margin_of: dict = {}
    t_margins = time.perf_counter()
    if margins:
        from .margins import margins_of

        # the LTI-at-rest loop of each controller, once (docs/effort_and_margins.md §2)
        margin_of = {c: margins_of(ctrl, plant, model, dt=config.sim.dt, name=c) for c, ctrl in ctrls.items()}
    t_margins = time.perf_counter() - t_margins
    n_runs = n_diverged = 0
    warm = False
    bar = tqdm(total=len(scenarios) * len(ctrls), desc="evaluate", disable=not progress, leave=False)
    for sname in scenarios:
        ep = sample_episodes(
            config.scenario(sname),
            E,
            T,
            plant,  # its limits scale the noise
            np.random.default_rng(np.random.SeedSequence([config.seed, 1]).spawn(1)[0]),
            config.sim.dt,
        )
        metrics[sname] = {}
        for cname, ctrl in ctrls.items():
            thrust = None
            t_run = time.perf_counter()
            if is_wrench_controller(ctrl):
                r, thrust, step_s = wrench_rollout(
                    plant, ctrl, ep, model=model, dt=config.sim.dt, substeps=config.sim.substeps
                )
                timing = step_time_summary(step_s, "controller")
            elif cname in pids:
                r = step_rollout(
                    plant,
                    ctrl,
                    ep,
                    pid=pids[cname],
                    model=model,
                    dt=config.sim.dt,
                    substeps=config.sim.substeps,
                )
                timing = step_time_summary((time.perf_counter() - t_run) / (E * T), "loop")
            else:
                if not warm:  # load (or compile) the loop before it is timed: 1 episode, 2 steps
                    from ..control import closed_loop

                    closed_loop.rollout(
                        plant,
                        masked_kernel(ctrl.kernel(1), model),
                        _head(ep),
                        model=model,
                        log=2,
                        dt=config.sim.dt,
                    )
                    warm, t_run = True, time.perf_counter()
                r = rollout(
                    plant,
                    masked_kernel(ctrl.kernel(E), model),
                    ep,
                    model=model,
                    log=2,
                    dt=config.sim.dt,
                    substeps=config.sim.substeps,
                )
                timing = step_time_summary((time.perf_counter() - t_run) / (E * T), "loop")
            per = episode_metrics(
                r.eta,
                r.V,
                r.V_dot,
                r.paper_ok,
                r.margins,
                diverged_step=r.diverged_step,
                dof_mask=mask,
            )
            n_runs += E
            n_diverged += int(np.sum(r.diverged))
            metrics[sname][cname] = summarize(per, T)
            if thrust is not None:  # a wrench-level controller has no Lyapunov metrics: null
                _null_lyapunov(metrics[sname][cname])
            metrics[sname][cname].update(_diagnostics(r))
            metrics[sname][cname]["compute"] = timing  # wall times: the one non-reproducible entry
            if cname in choices:
                metrics[sname][cname]["choice"] = choices[cname]
            if thrust is None:  # a wrench-level controller's are its own loop's
                thrust = _applied_thrust(r, model, ep.actuator)
            # the thruster manager clips at the model's limits (docs/architecture.md §9)
            metrics[sname][cname]["effort"] = effort_metrics(
                thrust,
                model.max_thrust,
                model.max_thrust_reverse,
                dt=config.sim.dt,
                diverged_step=r.diverged_step,
            )
            if cname in margin_of:
                metrics[sname][cname]["margins"] = margin_of[cname]
            if cname == "tuned" and tuned_variant is not None:
                metrics[sname][cname]["variant"] = tuned_variant
            if mask is not None:
                metrics[sname][cname].update(_dof_report(model))
            f32 = lambda a: np.asarray(a, dtype=np.float32)  # noqa: E731
            series[f"{sname}__{cname}"] = {
                "eta": f32(r.eta),
                "V": f32(r.V),
                "V_dot": f32(r.V_dot),
                "V_next": f32(r.V_next),
                "lmin_PQ": f32(r.lmin_PQ),
                "alpha": f32(r.alpha),
                "margins": f32(r.margins),
                "paper_ok": r.paper_ok,
                "rigorous_ok": r.rigorous_ok,
                "state_ok": r.state_stable,
                "thrust": f32(thrust),
            }
            bar.update(1)
        if config.evaluate.floor if floor is None else floor:
            from .floor import thrust_floor

            # the floor sees only the initial state and the current: scenarios that share both
            # (nominal and sensor noise) share their floor, solved once; ``floor_lag`` is the same
            # QP with a first-order thrust lag per thruster (docs/baselines.md §5)
            for fname, lag in (("floor", False), ("floor_lag", True)):
                # (with process variation the plants differ too: such a scenario has its own floor)
                key = (fname, ep.eta0.tobytes(), ep.nu0.tobytes(), ep.current.tobytes(), ep.plants and sname)
                if key not in floors:
                    floors[key] = thrust_floor(
                        plant,
                        ep,
                        steps=T,
                        dt=config.sim.dt,
                        horizon=config.evaluate.floor_horizon,
                        dof_mask=model.dof_mask,
                        rotor_lag=lag,
                    )
                metrics[sname][fname] = _floor_entry(floors[key], E, T, lag)
        add_paired_statistics(metrics[sname])
    bar.close()
    if raise_if_all_diverged and n_runs and n_diverged == n_runs:
        raise ValueError(
            f"every episode diverged ({n_runs} episodes of {len(ctrls)} controller(s) on "
            f"{len(scenarios)} scenario(s), plant {config.vehicle.plant}): the state left "
            "the bounds of uuvpid.control.closed_loop; nothing to evaluate"
        )
    wall = time.perf_counter() - t0
    if out_dir is not None:
        write_results(out_dir, metrics, series)
    return EvalResult(
        metrics=metrics,
        timeseries=series,
        wall_s=wall,
        dt=float(config.sim.dt),
        margins_wall_s=round(t_margins, 2),
    )


def _head(ep: Episodes, steps: int = 2) -> Episodes:
    """The first episode's first ``steps`` steps (a warm-up of the compiled loop)."""
    return Episodes(
        eta0=ep.eta0[:1],
        nu0=ep.nu0[:1],
        sensor=ep.sensor[:1, : steps + 1],
        sensor_nu=ep.sensor_nu[:1, : steps + 1],
        actuator=ep.actuator[:1, :steps],
        current=ep.current[:1, :steps],
        action_noise=ep.action_noise[:1, :steps],
    )


def _floor_entry(fl, E: int, T: int, lag: bool) -> dict:
    """The metrics.json entry of a floor (`uuvpid.study.floor.FloorResult`)."""
    ok = np.isfinite(fl.mse)  # NaN: the QP solver gave up on that episode
    nan_or = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731
    what = "with a first-order thrust lag per thruster, " if lag else ""
    return {
        "mse": nan_or(np.mean(fl.mse[ok])) if ok.any() else None,
        "mse_std": nan_or(np.std(fl.mse[ok])) if ok.any() else None,
        "mse_per_episode": [nan_or(x) for x in fl.mse],
        "horizon": int(fl.horizon),
        "saturated_pct": nan_or(np.mean(fl.saturated_pct[ok])) if ok.any() else None,
        "unsolved": int(np.sum(~ok)),
        "episodes": int(E),
        "steps": int(T),
        "note": f"idealised thrust-limited bound ({what}open loop, linearised at rest), not a controller",
    }


_LYAPUNOV_KEYS = ("state_stability_pct", "param_stability_paper_pct", "param_stability_rigorous_pct")


def _null_lyapunov(m: dict) -> None:
    """Set the Lyapunov metrics of a wrench-level controller's entry to NaN (null in JSON)."""
    for k in _LYAPUNOV_KEYS:
        m[k] = m[f"{k}_std"] = float("nan")
    if "min_margin" in m:
        m["min_margin"] = float("nan")


def step_time_summary(step_s, basis: str) -> dict:
    """Compute time per control step of one episode, the ``compute`` entry of a controller:
    ``step_ms_median``, ``step_ms_p99`` [ms] and ``basis`` (docs/baselines.md §1). ``step_s``:
    per-step times [s] (an array: a wrench-level controller's own calls, divided by the rows they
    served; basis "controller"), or one number, the rollout's wall time over its episode steps
    (plant included; basis "loop")."""
    t = np.asarray(step_s, dtype=float).ravel()
    t = t[np.isfinite(t)]
    if not t.size:
        return {"step_ms_median": None, "step_ms_p99": None, "basis": basis}
    return {
        "step_ms_median": float(1e3 * np.median(t)),
        "step_ms_p99": float(1e3 * np.percentile(t, 99)),
        "basis": basis,
    }


def _applied_thrust(r: RolloutLog, model, actuator: np.ndarray) -> np.ndarray:
    """The applied force commands (E, T, n) [N] of a rollout: its logged ``thrust``, or, for a log
    without it, `_force_commands` of its wrench commands through the thruster manager of the
    controller's ``model`` (the same numbers for the pinv_clip allocation: tests/test_effort.py)."""
    logged = getattr(r, "thrust", None)
    if logged is not None:
        return np.asarray(logged, dtype=float)
    return _force_commands(model, r.logged("tau_cmd"), actuator)


def _dof_report(model) -> dict:
    """Which DOFs the metrics of an under-actuated vehicle average over (docs/vehicle_model.md §15)."""
    from ..physics.actuation import DOFS

    return {
        "controlled_dofs": [DOFS[i] for i in model.controlled_dofs],
        "passive_dofs": [DOFS[i] for i in model.passive_dofs],
    }


def _force_commands(plant, tau_cmd: np.ndarray, actuator: np.ndarray) -> np.ndarray:
    """Saturated thruster force commands (E, T, n) [N] of the logged wrench commands: the thruster
    chain's first two lines, f = clip(B^+ tau_cmd + actuator noise, -f_max,rev, f_max)
    (docs/vehicle_model.md §9) with the allocation and limits of ``plant`` (pass the controller's
    model: its thruster manager's); the pinv_clip allocation's reconstruction of ``thrust``."""
    f = np.einsum("ij,etj->eti", plant.allocation_pinv, tau_cmd) + actuator
    with np.errstate(invalid="ignore"):  # NaN after a divergence stays NaN
        return np.clip(f, -plant.max_thrust_reverse, plant.max_thrust)


def _diagnostics(r) -> dict:
    """Lyapunov diagnostics beside the paper's metrics (docs/lyapunov.md), in %, NaN-free; over
    the episodes that did not diverge."""
    keep = ~r.diverged
    if not keep.any():
        return {}
    V, lmin, V_dot, V_next = r.V, r.lmin_PQ, r.V_dot, r.V_next
    if not keep.all():
        V, lmin, V_dot, V_next = V[keep], lmin[keep], V_dot[keep], V_next[keep]
    if not np.all(np.isfinite(V)):
        return {}
    fd = (V_next - V) / r.dt
    return {
        "P_posdef_pct": float(100 * np.mean(lmin[..., 0] > 0)),
        "Q_posdef_pct": float(100 * np.mean(lmin[..., 1] > 0)),
        "fd_sign_agreement_pct": float(100 * np.mean(np.sign(V_dot) == np.sign(fd))),
    }


def write_results(out_dir: str | Path, metrics: dict, series: dict) -> None:
    """Write ``metrics.json`` and ``timeseries.npz`` (the layout `uuvpid plot` reads)."""
    from ..rundir import RunDir

    rd = RunDir(out_dir)
    rd.root.mkdir(parents=True, exist_ok=True)
    rd.write_metrics(metrics)
    rd.write_timeseries(series)


def merge_results(a: EvalResult, metrics: dict, series: dict) -> EvalResult:
    """Add another controller's metrics and time series (same scenarios) to an evaluation."""
    m = {
        s: {
            **a.metrics.get(s, {}),
            **{c: v for c, v in metrics.get(s, {}).items() if c not in NON_CONTROLLER_KEYS},
        }
        for s in {**a.metrics, **metrics}
    }
    return EvalResult(metrics=m, timeseries={**a.timeseries, **series}, wall_s=a.wall_s, dt=a.dt)


def load_timeseries(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """Read ``timeseries.npz`` back into ``{"scenario__controller": {field: array}}``
    (`uuvpid.rundir.read_timeseries`, the one reader of that file; damaged: ValueError)."""
    from ..rundir import read_timeseries

    return read_timeseries(path)
