"""Figures of a study (docs/training_and_evaluation.md §8): every figure of the paper has its counterpart.

All functions build `matplotlib.figure.Figure` objects directly (Agg canvas): no pyplot state is
touched, nothing is shown, and the user's matplotlib backend is left alone. Each plotting function
takes plain arrays or dicts of arrays, draws into the keyword-only ``ax``/``axes`` when given (and
returns their figure) or creates a new figure, and returns the `Figure`; the result objects'
``.plot()`` methods wrap it in a `uuvpid.plotting.Plot` (figure, axes, lines).

======================================  ========================================  ==============
figure                                  function                                  paper
======================================  ========================================  ==============
training curve (all variants)           `plot_training_curves`                    (none)
MSE vs step, all controllers            `plot_mse`                                figs 2-4
per-DOF errors of one episode           `plot_errors`                             figs 5-10
running state / parameter stability     `plot_stability`                          figs 11-16
one closed-loop run: errors, V, alpha   `plot_closed_loop`                        (none)
======================================  ========================================  ==============

`plot_run` draws all but the last for a run directory into ``run_dir/figures/``:
``training_curve.png`` (only when ``train/*/train_log.csv`` exist), and per scenario
``mse_{scenario}.png``, ``stability_{scenario}.png`` and ``errors_{scenario}_{controller}.png``.

Colours are fixed per controller (the paper's: naive PID blue, LB PID orange), so a controller has
the same colour in every figure; line styles differ too, so curves that coincide (e.g. several
controllers at 100 % parameter stability) stay distinguishable.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import rundir
from ..control import registry as _registry
from ..control.closed_loop_plot import plot_closed_loop
from ..learning.train_plot import plot_training_curves
from ..plotting import DOF_COLORS as _DOF_COLORS
from ..plotting import FIGURE_DPI
from ..plotting import new_figure as _new_figure
from ..plotting import one_axes as _one_axes
from ..rundir import RunDir
from .metrics import controllers_of

__all__ = [
    "CONTROLLER_COLORS",
    "FIGURE_DPI",
    "controller_color",
    "controller_label",
    "check_run",
    "figure_names",
    "plot_closed_loop",
    "plot_errors",
    "plot_mse",
    "plot_robustness",
    "plot_run",
    "plot_stability",
    "plot_thrust",
    "plot_training_curves",
    "read_metrics",
    "read_train_references",
    "read_timeseries",
    "read_train_logs",
    "scenario_title",
]


# colours, labels and line styles come from the controller registry (uuvpid.control.registry)
CONTROLLER_COLORS = {c: s.color for c, s in _registry.CONTROLLERS.items()}
_SCENARIO_TITLES = {
    "nominal": "nominal (no disturbance)",
    "sensor_noise": "sensor noise (noisy position and orientation feedback)",
    "actuator_noise_current": "actuator noise + sea current",
}


def controller_color(name: str) -> str:
    """The fixed colour of a controller (unknown names get a stable colour from their hash)."""
    return _registry.spec(name).color


def controller_label(name: str) -> str:
    """A readable legend label for a controller name."""
    return _registry.spec(name).label


def scenario_title(name: str) -> str:
    """A readable title for a scenario name."""
    return _SCENARIO_TITLES.get(name, name.replace("_", " "))


def _style(name: str) -> dict:
    s = _registry.spec(name)
    return {"color": s.color, "linestyle": s.linestyle, "linewidth": s.linewidth, "label": s.label}


def order_controllers(names) -> list[str]:
    """Controllers in a stable order: the registered ones first (naive, lb, ...), then the rest."""
    return _registry.order(names)


_order = order_controllers  # the old private name, kept for callers outside this module


def _seconds_axis(ax, dt: float) -> None:
    """A secondary x axis on top in seconds for an axis in control steps."""
    sec = ax.secondary_xaxis("top", functions=(lambda s: s * dt, lambda t: t / dt))
    sec.set_xlabel(f"time [s]  (control period {dt:g} s)", fontsize=9)
    sec.tick_params(labelsize=8)


# ---------------------------------------------------------------------------------------------
# Training curve


def read_train_references(train_dir: str | Path) -> dict[str, float]:
    """The naive PID's validation cost of each variant's validation episodes
    (``train_dir/<variant>/reference.json``, `uuvpid.rundir.read_references`)."""
    return rundir.read_references(train_dir)


def read_train_logs(train_dir: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """Read ``train_dir/<variant>/train_log.csv`` files: ``{variant: {column: (n_epochs,) array}}``.

    Variants without a readable, non-empty log are skipped.
    """
    out: dict[str, dict[str, np.ndarray]] = {}
    root = Path(train_dir)
    if not root.is_dir():
        return out
    from ..fileio import read_csv_rows

    for log in sorted(root.glob(f"*/{rundir.TRAIN_LOG}")):
        rows = read_csv_rows(log, "training log")
        if not rows:
            continue
        try:  # an empty cell (e.g. an epoch whose validation cost was not scored) reads as NaN
            cols = {
                k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows])
                for k in rows[0]
                if k
            }
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{log}: damaged training log ({exc})") from None
        if "epoch" in cols and "best_cost" in cols:
            out[log.parent.name] = cols
    return out


# ---------------------------------------------------------------------------------------------
# MSE vs step


def _eta_of(v) -> np.ndarray:
    return np.asarray(v["eta"] if isinstance(v, Mapping) else v, dtype=float)


def plot_mse(
    series: Mapping[str, Mapping[str, np.ndarray]],
    scenario: str,
    *,
    ax=None,
    dt: float = 0.05,
    band: tuple[float, float] = (25.0, 75.0),
):
    """Squared setpoint error vs control step, every controller (paper figs 2-4).

    Parameters
    ----------
    series : mapping
        ``{controller: eta}`` with ``eta`` (E, T + 1, 6) true poses [m, rad], or
        ``{controller: {"eta": ...}}`` (an entry of `uuvpid.study.evaluate.load_timeseries`).
    scenario : str
        Named in the title.
    ax : matplotlib Axes, optional
    dt : float
        Control period [s] (secondary time axis).
    band : (low, high)
        Percentiles across episodes of the shaded band.

    Returns
    -------
    matplotlib.figure.Figure
        Mean over episodes of e2_k = 1/6 sum_i e_i(t_k)^2 as a line, the median as a thin dotted
        line of the same colour (a few episodes can pull the mean above the band), the band
        shaded; log y.
    """
    from .metrics import squared_error

    fig, ax = _one_axes(ax, (10.0, 4.8))
    n_ep = None
    for c in _order(list(series)):
        e2 = squared_error(_eta_of(series[c]))
        if e2.ndim == 1:
            e2 = e2[None]
        n_ep = e2.shape[0]
        k = np.arange(e2.shape[1])
        st = _style(c)
        ax.plot(k, e2.mean(axis=0), **st)
        if e2.shape[0] > 1:
            lo, hi = np.percentile(e2, band, axis=0)
            ax.fill_between(k, lo, hi, color=st["color"], alpha=0.18, linewidth=0)
            ax.plot(k, np.median(e2, axis=0), color=st["color"], linestyle=":", linewidth=1.0)
    ax.set_yscale("log")
    ax.set_xlabel("control step")
    ax.set_ylabel(r"squared error $\frac{1}{6}\sum_i e_i^2$  [m², rad²]")
    ep = f"{n_ep} episodes" if n_ep else "no data"
    ax.set_title(
        f"Setpoint error, {scenario_title(scenario)}\n"
        f"mean over {ep} (dotted: median), band {band[0]:g}-{band[1]:g} percentile",
        fontsize=10,
    )
    ax.grid(True, which="major", alpha=0.35)
    ax.grid(True, which="minor", alpha=0.12)
    _seconds_axis(ax, dt)
    if n_ep:
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8)
    return fig


# ---------------------------------------------------------------------------------------------
# Per-DOF errors of one episode


def plot_errors(
    eta: np.ndarray, scenario: str, controller: str, *, axes=None, dt: float = 0.05, episode: int = 0
):
    """Position and orientation errors of one episode (paper figs 5-10).

    Parameters
    ----------
    eta : ndarray, shape (T + 1, 6) or (E, T + 1, 6)
        True poses [m, rad]; with a batch, ``episode`` is plotted.
    scenario, controller : str
        Named in the title.
    axes : two matplotlib Axes, optional
        (position panel, orientation panel).
    dt : float
        Control period [s].
    episode : int

    Returns
    -------
    matplotlib.figure.Figure
        Top: e = eta_d - eta for x, y, z [m]; bottom: phi, theta, psi [deg], wrapped to (-180, 180].
    """
    from ..physics.angles import wrap

    eta = np.asarray(eta, dtype=float)
    if eta.ndim == 3:
        eta = eta[episode]
    if eta.ndim != 2 or eta.shape[-1] != 6:
        raise ValueError(f"eta must have shape (T + 1, 6) or (E, T + 1, 6), got {eta.shape}")
    if axes is None:
        fig, axes = _new_figure((9.0, 5.8), nrows=2)
    else:
        axes = list(axes)
        fig = axes[0].figure
    e = -eta  # eta_d = 0
    e_ang = np.degrees(wrap(e[:, 3:]))
    k = np.arange(eta.shape[0])
    names_p = ("x", "y", "z")
    names_o = (r"$\phi$ (roll)", r"$\theta$ (pitch)", r"$\psi$ (yaw)")
    for i in range(3):
        axes[0].plot(k, e[:, i], color=_DOF_COLORS[i], linewidth=1.5, label=names_p[i])
        axes[1].plot(k, e_ang[:, i], color=_DOF_COLORS[i], linewidth=1.5, label=names_o[i])
    axes[0].set_ylabel("position error [m]")
    axes[1].set_ylabel("orientation error [deg]")
    axes[-1].set_xlabel("control step")
    for a in axes:
        a.axhline(0.0, color="0.4", linewidth=0.8, zorder=0)
        a.grid(True, alpha=0.35)
        a.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=9)
    _seconds_axis(axes[0], dt)
    axes[0].set_title(
        f"{controller_label(controller)}: errors $e = \\eta_d - \\eta$ of episode {episode}\n"
        f"{scenario_title(scenario)}",
        fontsize=10,
    )
    return fig


# ---------------------------------------------------------------------------------------------
# Running stability percentages


def _flags(d: Mapping[str, np.ndarray], key: str) -> np.ndarray | None:
    if key in d:
        return np.asarray(d[key], dtype=bool)
    if key == "rigorous_ok" and "margins" in d:
        return np.all(np.asarray(d["margins"]) > 0, axis=-1)
    if key == "state_ok" and "V" in d and "V_dot" in d:
        return (np.asarray(d["V"]) > 0) & (np.asarray(d["V_dot"]) < 0)
    return None


def plot_stability(
    flags: Mapping[str, Mapping[str, np.ndarray]], scenario: str, *, axes=None, dt: float = 0.05
):
    """Running state- and parameter-stability percentages vs step (paper figs 11-16).

    Parameters
    ----------
    flags : mapping
        ``{controller: {"state_ok": (E, T) bool, "paper_ok": (E, T) bool, "rigorous_ok": (E, T)
        bool}}`` (an entry of `uuvpid.study.evaluate.load_timeseries`; ``rigorous_ok`` may be replaced
        by ``margins`` (E, T, 5), ``state_ok`` by ``V`` and ``V_dot``).
    scenario : str
    axes : three matplotlib Axes, optional
        (state, parameter paper check, parameter rigorous check).
    dt : float
        Control period [s].

    Returns
    -------
    matplotlib.figure.Figure
        Each curve is the mean over episodes of `uuvpid.study.metrics.running_pct`: the % of the steps
        0..k that pass the check.
    """
    from .metrics import running_pct

    if axes is None:
        fig, axes = _new_figure((10.0, 8.2), nrows=3)
    else:
        axes = list(axes)
        fig = axes[0].figure
    panels = (
        ("state_ok", "state stability [%]", "state stability: V > 0 and dV/dt < 0"),
        (
            "paper_ok",
            "parameter stability [%]",
            "parameter stability, paper's check: all 19 sampled parameters > 0",
        ),
        (
            "rigorous_ok",
            "parameter stability [%]",
            "parameter stability, rigorous check: constraints 1-5 hold (eigenvalue margins > 0)",
        ),
    )
    names = _order(list(flags))
    for a, (key, ylab, sub) in zip(axes, panels):
        for c in names:
            f = _flags(flags[c], key)
            if f is None:
                continue
            if f.ndim == 1:
                f = f[None]
            pct = running_pct(f).mean(axis=0)
            st = _style(c)
            st["label"] = f"{st['label']}: {pct[-1]:.1f} %"  # curves often coincide at 0 or 100 %
            a.plot(np.arange(pct.shape[0]), pct, **st)
        a.set_ylim(-4, 104)
        a.set_yticks([0, 25, 50, 75, 100])
        a.set_ylabel(ylab)
        a.set_title(sub, fontsize=9, loc="left")
        a.grid(True, alpha=0.35)
        if a.get_legend_handles_labels()[0]:
            a.legend(
                loc="center left",
                bbox_to_anchor=(1.01, 0.5),
                fontsize=8,
                title="final value",
                title_fontsize=8,
            )
    T = max((len(line.get_xdata()) for a in axes for line in a.get_lines()), default=0)
    axes[-1].set_xlabel(f"control step  (time = step x {dt:g} s; {T} steps = {T * dt:g} s)")
    state_ok = {c: _flags(flags[c], "state_ok") for c in names}
    n_ep = next((np.atleast_2d(f).shape[0] for f in state_ok.values() if f is not None), None)
    fig.suptitle(
        f"Running stability, {scenario_title(scenario)}" + (f", mean over {n_ep} episodes" if n_ep else ""),
        fontsize=11,
    )
    return fig


# ---------------------------------------------------------------------------------------------
# Control effort and robustness (docs/effort_and_margins.md)


def plot_thrust(
    thrust: Mapping[str, np.ndarray],
    max_thrust,
    max_thrust_reverse=None,
    *,
    scenario: str = "",
    episode: int = 0,
    dt: float = 0.05,
    steady_after: float | None = None,
):
    """Each thruster's applied force command against time in one episode, one panel per controller.

    Parameters
    ----------
    thrust : mapping
        ``{controller: thrust}`` with ``thrust`` (E, T, n) [N] (the time series' ``thrust``).
    max_thrust, max_thrust_reverse : array_like, shape (n,)
        The clip's limits [N]; the forces are drawn as fractions of the limit in their direction,
        so both limits are at +-1 and a saturated thruster sits on a grey line.
    episode : int
        Which episode.
    steady_after : float, optional
        Draw the start of the steady window of ``steady_saturated_pct`` [s] (default 20 s).

    Returns
    -------
    matplotlib.figure.Figure
        Panel titles give the episode's saturated and steady saturated percentages.
    """
    from .effort import STEADY_AFTER_S, episode_effort

    t_steady = STEADY_AFTER_S if steady_after is None else steady_after
    ctrls = _order(list(thrust))
    if not ctrls:
        raise ValueError("thrust: no controller to draw")
    fig, axes = _new_figure((10.0, 1.0 + 1.9 * len(ctrls)), nrows=len(ctrls))
    fmax = np.asarray(max_thrust, dtype=float)
    frev = fmax if max_thrust_reverse is None else np.asarray(max_thrust_reverse, dtype=float)
    for ax, c in zip(axes, ctrls):
        f = np.asarray(thrust[c], dtype=float)
        if f.ndim != 3 or not 0 <= episode < f.shape[0]:
            raise ValueError(f"thrust[{c!r}]: expected (episodes, steps, n) with episode {episode}")
        fe = f[episode]
        t = np.arange(fe.shape[0]) * dt
        with np.errstate(invalid="ignore"):
            frac = fe / np.where(fe >= 0, fmax, frev)
        cmap = _thruster_colors(fe.shape[1])
        for i in range(fe.shape[1]):
            ax.plot(t, frac[:, i], color=cmap[i], linewidth=0.8, label=f"thruster {i}")
        ax.axhline(1.0, color="0.4", linewidth=1.0)
        ax.axhline(-1.0, color="0.4", linewidth=1.0)
        if t.size and t_steady <= t[-1]:
            ax.axvline(t_steady, color="0.5", linestyle="--", linewidth=0.8)
        per = episode_effort(f[episode : episode + 1], fmax, frev, dt=dt, steady_after=t_steady)
        sat, steady = per["saturated_pct"][0], per["steady_saturated_pct"][0]
        steady_txt = f"{steady:.1f} %" if np.isfinite(steady) else "n/a"
        ax.set_title(
            f"{controller_label(c)}: saturated {sat:.1f} % of the steps, {steady_txt} after {t_steady:g} s",
            fontsize=9,
        )
        ax.set_ylim(-1.1, 1.1)
        ax.set_ylabel("f / f_max")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    axes[0].legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=7)
    fig.suptitle(
        f"Thruster force commands, {scenario_title(scenario)}, episode {episode}\n"
        "fraction of the limit in their direction; dashed: start of the steady window",
        fontsize=10,
    )
    return fig


def _thruster_colors(n: int) -> list:
    from matplotlib import colormaps

    cm = colormaps["tab10"] if n <= 10 else colormaps["tab20"]
    return [cm(i % cm.N) for i in range(n)]


_FACTOR_TITLES = {
    "mass": "mass and inertia (net buoyancy kept)",
    "added_mass": "added mass",
    "damping": "linear and quadratic damping",
    "rotor_time_constant": "rotor time constant",
}


def plot_robustness(result: Mapping[str, Any]):
    """The robustness map of `uuvpid.study.robustness.robustness_map`: one panel per factor, the
    mean MSE of each controller against the plant's scale factor (log-log), a red ring where some
    episodes diverged and a cross on the axis where all did."""
    factors = result["factors"]
    names = list(factors)
    if not names:
        raise ValueError("robustness result: no factor")
    ncol = 2 if len(names) > 1 else 1
    nrow = (len(names) + ncol - 1) // ncol
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.2 * ncol, 3.6 * nrow + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    # one y axis for all panels: the factors compare on the same scale
    axes = np.atleast_1d(fig.subplots(nrow, ncol, squeeze=False, sharey=True)).ravel()
    for ax, fname in zip(axes, names):
        d = factors[fname]
        x = np.asarray(d["scales"], dtype=float)
        allm = [m for c in d["controllers"].values() for m in c["mse"]]
        finite = [m for m in allm if m is not None and np.isfinite(m) and m > 0]
        floor_y = min(finite) * 0.5 if finite else 1e-3
        for c in _order(list(d["controllers"])):
            e = d["controllers"][c]
            y = np.array([np.nan if m is None else m for m in e["mse"]], dtype=float)
            div = np.asarray(e["diverged_pct"], dtype=float)
            st = _style(c)
            ax.plot(x, y, marker="o", markersize=3.5, **st)
            some = (div > 0) & np.isfinite(y)
            ax.plot(x[some], y[some], "o", markersize=9, markerfacecolor="none", markeredgecolor="red")
            allbad = ~np.isfinite(y)
            ax.plot(x[allbad], np.full(allbad.sum(), floor_y), "x", color=st["color"], markersize=8)
        ax.axvline(1.0, color="0.5", linestyle="--", linewidth=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(x)
        ax.set_xticklabels([f"{v:g}" for v in x], fontsize=8)
        ax.minorticks_off()
        ax.set_xlabel("plant / model")
        ax.set_ylabel("MSE")
        ax.set_title(_FACTOR_TITLES.get(fname, fname), fontsize=10)
        ax.grid(True, alpha=0.3)
    for ax in axes[len(names) :]:
        ax.set_visible(False)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(
        f"Robustness map: plant {result.get('plant', '')} scaled, model {result.get('model', '')} nominal; "
        f"{result.get('episodes')} episodes x {result.get('steps')} steps\n"
        "red ring: some episodes diverged (MSE over the others); x on the axis: all diverged",
        fontsize=10,
    )
    return fig


# ---------------------------------------------------------------------------------------------
# A whole run directory


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", name)


def figure_names(
    scenarios: Sequence[str],
    controllers: Sequence[str],
    training: bool = True,
    effort: bool = False,
    robustness: bool = False,
) -> dict[str, list[str]]:
    """The stable PNG file names `plot_run` writes, grouped: ``{"training": [...], scenario: [...]}``;
    with ``effort`` also ``"thrust"`` (one per scenario, for runs with a thrust series), with
    ``robustness`` ``"robustness"`` (runs with a ``robustness.json``)."""
    out: dict[str, list[str]] = {"training": ["training_curve.png"] if training else []}
    for s in scenarios:
        out[s] = [f"mse_{_safe(s)}.png", f"stability_{_safe(s)}.png"] + [
            f"errors_{_safe(s)}_{_safe(c)}.png" for c in _order(list(controllers))
        ]
    if effort:  # docs/effort_and_margins.md: thrust of one episode per scenario, the robustness map
        out["thrust"] = [f"thrust_{_safe(s)}.png" for s in scenarios]
    if robustness:
        out["robustness"] = ["robustness.png"]
    return out


def _run_dt_and_steps(run: Path) -> tuple[float, int | None]:
    """Control period and training-episode length from the run's config (defaults if absent)."""
    from ..config import load_config

    for p in [RunDir(run).config, *RunDir(run).train_configs()]:
        if p.is_file():
            try:
                cfg = load_config(p)
            except ValueError:
                continue
            return cfg.sim.dt, cfg.train.steps
    return 0.05, None


def read_metrics(path: str | Path) -> dict:
    """``metrics.json`` of a run: {scenario: {controller: {metric: value}}}, checked
    (`uuvpid.rundir.read_metrics`; a damaged file is one ValueError naming it)."""
    return rundir.read_metrics(path)


def read_timeseries(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """``timeseries.npz`` of a run as {"scenario__controller": {field: array}}; damaged: ValueError
    (`uuvpid.rundir.read_timeseries`, the one reader of that file)."""
    return rundir.read_timeseries(path)


def check_run(run_dir: str | Path) -> None:
    """Read everything `plot_run` and the report read, so that a damaged file fails before any
    figure is written: ``metrics.json``, ``timeseries.npz``, ``run.json``, ``train/*/train_log.csv``."""
    run, rd = Path(run_dir), RunDir(run_dir)
    if not rd.metrics.is_file():
        raise ValueError(f"{run}: no {rundir.METRICS} (not an evaluated run directory)")
    if not rd.timeseries.is_file():
        raise ValueError(f"{run}: no {rundir.TIMESERIES} (not an evaluated run directory)")
    rd.read_metrics()
    rd.read_timeseries()
    rd.read_run()
    read_train_logs(rd.train())


def plot_run(run_dir: str | Path, *, dpi: int = FIGURE_DPI, plant=None) -> list[Path]:
    """Draw every figure of a run directory into ``run_dir/figures/`` (PNG).

    Reads ``metrics.json`` (scenario and controller order), ``timeseries.npz`` and, when present,
    ``train/*/train_log.csv`` (the training curve is skipped for evaluate-only run directories).
    ``plant``: the run's plant `Vehicle` when already loaded (its thruster limits), else the
    plant of its ``config.toml``.

    Returns
    -------
    list of Path
        The PNG files written, training curve first, then per scenario: MSE, stability, errors.
    """
    run, rd = Path(run_dir), RunDir(run_dir)
    mpath, tpath = rd.metrics, rd.timeseries
    if not mpath.is_file():
        raise ValueError(f"{run}: no {rundir.METRICS} (not an evaluated run directory)")
    if not tpath.is_file():
        raise ValueError(f"{run}: no {rundir.TIMESERIES} (not an evaluated run directory)")
    metrics = rd.read_metrics()
    ts = rd.read_timeseries()
    dt, train_steps = _run_dt_and_steps(run)
    figdir = rd.figures
    figdir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    from ..fileio import atomic_savefig

    def save(fig, name: str) -> None:  # a complete PNG or none: temporary name, then a rename
        p = figdir / name
        atomic_savefig(fig, p, dpi=dpi)
        written.append(p)

    limits = _run_limits(run, plant)  # once: the plant's thruster limits
    logs = read_train_logs(rd.train())
    if logs:
        refs = rd.read_references()
        save(plot_training_curves(logs, episode_steps=train_steps, reference=refs), "training_curve.png")
    for s, per in metrics.items():
        ctrls = [c for c in _order(controllers_of(per)) if f"{s}__{c}" in ts]
        if not ctrls:
            continue
        data = {c: ts[f"{s}__{c}"] for c in ctrls}
        names = figure_names([s], ctrls, training=False)[s]
        save(plot_mse(data, s, dt=dt), names[0])
        save(plot_stability(data, s, dt=dt), names[1])
        for c, name in zip(ctrls, names[2:]):
            save(plot_errors(data[c]["eta"], s, c, dt=dt), name)
        with_thrust = {c: data[c]["thrust"] for c in ctrls if "thrust" in data[c]}
        if with_thrust and limits is not None:
            save(
                plot_thrust(with_thrust, *limits, scenario=s, dt=dt),
                figure_names([s], ctrls, training=False, effort=True)["thrust"][0],
            )
    rob = rd.read_robustness()
    if rob is not None:
        save(plot_robustness(rob), "robustness.png")
    return written


def _run_limits(run: Path, plant=None) -> tuple[np.ndarray, np.ndarray] | None:
    """The thruster limits (forward, reverse) [N] of ``plant``, or of the run's plant (None
    without a config)."""
    if plant is None:
        from ..config import load_config

        p = RunDir(run).config
        if not p.is_file():
            return None
        try:
            plant = load_config(p).vehicle.load_plant()
        except ValueError:
            return None
    return plant.max_thrust, plant.max_thrust_reverse
