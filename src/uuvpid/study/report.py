"""The Markdown report of a run directory: set-up, result tables, figures, and the paper's claims.

`write_report` reads ``metrics.json`` (and, when present, ``timeseries.npz``, ``config.toml``,
``run.json``, ``train/*/train_log.csv`` and ``figures/*.png``) and writes ``report.md``.

This module only writes: the verdicts on the paper's claims and the numbers behind them come from
`uuvpid.study.claims` (whose names are re-exported here), their prose from
`uuvpid.study.claims_prose`, the set-up section from `uuvpid.study.report_setup`, the tables from
`uuvpid.study.tables`.
The sections beyond the paper (extra variants, the tuned PID) are comparisons written as prose,
never verdicts on the paper.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .. import rundir
from ..control.registry import order as _order
from ..rundir import RunDir
from .claims import (
    FULL_PCT,
    GAP_PP,
    NOT_REPRODUCED,
    NOT_TESTABLE,
    REPRODUCED,
    SIMILAR_PP,
    Claim,
    evaluate_claims,
)
from .claims_prose import render_claim
from .comparison import comparison_table
from .metrics import RIGOROUS_TOL, controllers_of
from .plots import controller_label, figure_names, scenario_title
from .report_setup import _BASELINE_INTRO, _baseline_facts, _load_run_config, _setup, report_run
from .tables import fmt as _f
from .tables import fmt_pm, markdown_table

__all__ = [
    "Claim",
    "GAP_PP",
    "NOT_REPRODUCED",
    "NOT_TESTABLE",
    "REPRODUCED",
    "SIMILAR_PP",
    "evaluate_claims",
    "render_claim",
    "write_report",
]

PAPER_PRESETS = ("paper", "quick", "improved")  # the runs whose report judges the paper's claims

# Fixed text of the report (templates; the numbers in braces are constants of the package)
_TITLE = "# uuvpid report: PID tuning by Cross-Entropy deep learning, a Lyapunov stability analysis"
_PAPER = (
    "Reproduction of Kohler, Clement, Chaffre and Le Chenadec, *PID Tuning using Cross-Entropy Deep "
    "Learning: a Lyapunov Stability Analysis*, on the fast batched simulator of uuvpid. "
)
_RESULTS_INTRO = (
    "MSE is the mean over steps of 1/6 sum_i e_i^2 on the true pose (angles wrapped; m² and rad² "
    "mixed, as in the paper's cost). State stability: % of steps with V > 0 and dV/dt < 0. "
    "Parameter stability, paper's check: % of steps whose 19 sampled parameters are all positive; "
    "rigorous check: % of steps at which the five constraints of the paper hold as matrix "
    "inequalities, each margin (smallest eigenvalue of each symmetric part, and alpha) above "
    "the tolerance {tol:g} (eigenvalues of these ~1e3-norm matrices carry ~1e-12 of "
    "rounding, so a margin of ±1e-12 proves nothing); in brackets the smallest margin seen "
    "over all steps and episodes. MSE / naive is the geometric mean over episodes of the "
    "per-episode ratio (the same episodes for every controller), with the number of episodes "
    "in which the controller beats the naive PID. The floor is the idealised thrust-limited "
    "bound of each episode: the best open-loop thrust sequence on the model linearised at "
    "rest, thrusters clipped at their limits, no rotor lag and no quadratic damping, the "
    "initial state and the current known in advance (docs/tuning.md §4); it is a yardstick, "
    "not a controller, and it ignores sensor and actuator noise."
)
_CLAIMS_INTRO = (
    'Each claim is judged from this run\'s numbers (thresholds: "similar" = within '
    '{similar:g} percentage points; "well above" = more than {gap:g} points).'
)
_FILES = {
    rundir.CONFIG: "resolved configuration",
    rundir.METRICS: "metrics per scenario and controller",
    rundir.TIMESERIES: "per-step time series",
    rundir.RUN: "run facts",
    rundir.FIGURES: "PNG figures",
    rundir.TRAIN: "per variant: training log, policy, checkpoint",
}


# ---------------------------------------------------------------------------------------------
# Small helpers


def _pm(m: dict, key: str, spec: str) -> str:
    return fmt_pm(m.get(key, float("nan")), m.get(f"{key}_std", float("nan")), spec)


def _gmean(xs) -> float:
    xs = [x for x in xs if x is not None and math.isfinite(x) and x > 0]
    return math.exp(sum(map(math.log, xs)) / len(xs)) if xs else float("nan")


def _null_as_nan(x):
    """metrics.json writes NaN (e.g. the mean of a controller whose every episode diverged) as
    null: read it back as NaN so that the numbers stay numbers."""
    if isinstance(x, dict):
        return {k: _null_as_nan(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_null_as_nan(v) for v in x]
    return float("nan") if x is None else x


def _c(name: str) -> str:
    return f"{controller_label(name)} (`{name}`)"


def _violations(ts, scenario: str, controller: str) -> np.ndarray | None:
    """% of steps at which each constraint margin c1..c5 is <= 0 (None without time series)."""
    if ts is None or f"{scenario}__{controller}" not in ts:
        return None
    m = ts[f"{scenario}__{controller}"].get("margins")
    if m is None:
        return None
    m = np.asarray(m, dtype=float).reshape(-1, np.shape(m)[-1])
    return 100.0 * np.mean(~(m > RIGOROUS_TOL), axis=0)


def _worst_margin(ts, scenarios, controller: str) -> float | None:
    """The most negative constraint margin over all steps (None without time series)."""
    vals = []
    for s in scenarios:
        d = ts.get(f"{s}__{controller}") if ts is not None else None
        if d is not None and d.get("margins") is not None:
            vals.append(float(np.min(np.asarray(d["margins"], dtype=float)[..., :4])))
    return min(vals) if vals else None


# margins above -this are rounding, not violations (eigenvalues of ~1e3 matrices carry ~1e-13 error)
_NUMERICAL_ZERO = 1e-9


def _why_rigorous(viol: np.ndarray, worst: float | None = None, orthogonal_P: bool = False) -> str:
    """Which constraints make the rigorous check fail, in words."""
    bad = [i for i, x in enumerate(viol) if x > 1.0]
    if worst is not None and worst > -_NUMERICAL_ZERO:
        return (
            f"Every failing margin is within {_NUMERICAL_ZERO:g} of zero (the most negative is "
            f"{worst:.2g}): the policy drives some Lambda towards 0 through the softplus, so those "
            "constraints hold only up to rounding, i.e. marginally."
        )
    if not bad:
        return "The rigorous failures are spread thinly over the constraints (each <= 1 % of steps)."
    txt = "The rigorous check fails mainly through " + ", ".join(f"c{i + 1}" for i in bad) + "."
    if any(i < 3 for i in bad) and not orthogonal_P:
        txt += (
            " For c1-c3 the symmetric part of M_i = P diag(Lambda_i) P^-1 must be positive definite; "
            "P is not orthogonal, so even positive Lambda_i do not guarantee it."
        )
    if 3 in bad:
        txt += " c4 couples alpha, kd and M_eta (the constraint the paper's alpha formula breaks)."
    if 4 in bad:
        txt += " c5 is alpha > 0."
    return txt


def _viol_text(v: np.ndarray | None) -> str:
    if v is None:
        return ""
    return ", ".join(f"c{i + 1} {x:.1f} %" for i, x in enumerate(v))


# ---------------------------------------------------------------------------------------------
# Beyond the paper


def _beyond(metrics: dict, ts: dict | None) -> list[str]:
    """Paragraphs comparing the extra variants to lb and naive, and the alpha ablation."""
    ctrls = _order({c for per in metrics.values() for c in controllers_of(per)})
    out: list[str] = []
    m = lambda s, c, k: float(metrics[s][c].get(k, float("nan")))  # noqa: E731

    def avg(c, k, scen):
        v = [m(s, c, k) for s in scen]
        return float(np.mean(v)) if v else float("nan")

    def avg_viol(c, scen):
        vs = [_violations(ts, s, c) for s in scen]
        vs = [v for v in vs if v is not None]
        return np.mean(vs, axis=0) if vs else None

    for v in [c for c in ctrls if c not in ("naive", "lb", "naive_alpha_paper", "tuned")]:
        scen = [s for s in metrics if v in metrics[s] and "naive" in metrics[s]]
        if not scen:
            continue
        has_lb = all("lb" in metrics[s] for s in scen)
        r_n = _gmean([m(s, v, "mse") / m(s, "naive", "mse") for s in scen])
        txt = f"**{_c(v)}**, over {len(scen)} scenario(s): MSE {_f(r_n, '.3f')}x the naive PID's"
        if has_lb:
            r_l = _gmean([m(s, v, "mse") / m(s, "lb", "mse") for s in scen])
            txt += f" and {_f(r_l, '.3f')}x the LB PID's"
        txt += " (geometric mean of the per-scenario ratios); mean state stability "
        txt += f"{_f(avg(v, 'state_stability_pct', scen), '.1f')} %"
        txt += f" (LB {_f(avg('lb', 'state_stability_pct', scen), '.1f')} %, " if has_lb else " ("
        txt += f"naive {_f(avg('naive', 'state_stability_pct', scen), '.1f')} %); parameter stability "
        txt += (
            f"{_f(avg(v, 'param_stability_paper_pct', scen), '.1f')} % by the paper's check and "
            f"{_f(avg(v, 'param_stability_rigorous_pct', scen), '.1f')} % by the rigorous one"
        )
        if has_lb:
            txt += (
                f" (LB {_f(avg('lb', 'param_stability_paper_pct', scen), '.1f')} / "
                f"{_f(avg('lb', 'param_stability_rigorous_pct', scen), '.1f')} %)"
            )
        viol = avg_viol(v, scen)
        if viol is not None:
            txt += f". Steps violating each constraint: {_viol_text(viol)}"
        txt += "."
        if has_lb:
            verdicts = []
            verdicts.append(
                "tracks about as well as the LB PID"
                if abs(r_l - 1) < 0.02
                else "tracks better than the LB PID"
                if r_l < 1
                else "tracks worse than the LB PID"
            )
            dss = avg(v, "state_stability_pct", scen) - avg("lb", "state_stability_pct", scen)
            if abs(dss) < 1.0:
                verdicts.append(f"is about as state-stable ({_f(dss, '+.1f')} points)")
            else:
                verdicts.append(f"is {'more' if dss > 0 else 'less'} state-stable ({_f(dss, '+.1f')} points)")
            txt += " So it " + " and ".join(verdicts) + "."
        if v == "lb_constrained":
            txt += " Positive actions make the paper's check hold by construction."
        if v == "lb_deterministic" and has_lb:
            txt += (
                " Sampling is therefore not what costs the LB PID its stability (the paper's explanation)"
                if abs(dss) < 5.0
                else " Sampling changes the LB PID's stability"
            )
            txt += f": without it, state stability moves by {_f(dss, '+.1f')} points."
        if viol is not None and avg(v, "param_stability_rigorous_pct", scen) < FULL_PCT:
            txt += " " + _why_rigorous(viol, _worst_margin(ts, scen, v), "orth" in v or v == "lb_improved")
        out.append(txt)

    scen = [s for s in metrics if "naive" in metrics[s] and "naive_alpha_paper" in metrics[s]]
    if scen:
        rk = "param_stability_rigorous_pct"
        r_n, r_p = avg("naive", rk, scen), avg("naive_alpha_paper", rk, scen)
        viol = avg_viol("naive_alpha_paper", scen)
        ratio = _gmean([m(s, "naive_alpha_paper", "mse") / m(s, "naive", "mse") for s in scen])
        txt = (
            "**Alpha ablation** (naive PID with our alpha, `naive`, vs with the paper's elementwise "
            f"alpha formula, `naive_alpha_paper`, over {len(scen)} scenario(s)): rigorous parameter "
            f"stability {_f(r_n, '.1f')} % vs {_f(r_p, '.1f')} %"
        )
        txt += "; per scenario " + ", ".join(
            f"{s} {_f(m(s, 'naive', rk), '.1f')} vs {_f(m(s, 'naive_alpha_paper', rk), '.1f')} %"
            for s in scen
        )
        if viol is not None:
            txt += f". With the paper's alpha, constraint 4 fails at {viol[3]:.1f} % of the steps"
        txt += (
            f"; the paper's check (only the 19 parameters) gives "
            f"{_f(avg('naive_alpha_paper', 'param_stability_paper_pct', scen), '.1f')} % and cannot "
            f"see it. State stability {_f(avg('naive', 'state_stability_pct', scen), '.1f')} % vs "
            f"{_f(avg('naive_alpha_paper', 'state_stability_pct', scen), '.1f')} %, MSE ratio "
            f"{_f(ratio, '.3f')}x."
        )
        if r_p < r_n - 1e-9 and viol is not None and viol[3] > 0:
            txt += (
                " The drop confirms that the paper's alpha formula violates its own 4th "
                "constraint (docs/lyapunov.md §6)."
            )
        elif r_p < r_n - 1e-9:
            txt += " The rigorous parameter stability drops with the paper's alpha."
        if r_p < r_n - 1e-9:
            txt += (
                " Tracking barely changes (the gains differ only through alpha)."
                if abs(ratio - 1) < 0.05
                else f" Tracking changes too (MSE {_f(ratio, '.3f')}x)."
            )
        else:
            txt += " No drop of the rigorous parameter stability is seen in this run."
        out.append(txt)
    return out


def _tuned_table(metrics: dict, scen: list[str]) -> str:
    rows = []
    for s in scen:
        t, n = metrics[s]["tuned"], metrics[s]["naive"]
        pv = t.get("paired_vs_naive", {})
        rows.append(
            [
                f"`{s}`",
                _f(t["mse"] / n["mse"], ".3f"),
                f"{_f(pv.get('gmean_ratio'), '.3f')} ({pv.get('better_episodes', '?')}/"
                f"{pv.get('episodes', '?')})",
                _f(t.get("mse_over_floor"), ".2f"),
                _f(n.get("mse_over_floor"), ".2f"),
                f"{_f(t['param_stability_rigorous_pct'], '.1f')} ({_f(t.get('min_margin'), '.2g')})",
            ]
        )
    return markdown_table(
        [
            "scenario",
            "MSE tuned / naive (ratio of means)",
            "paired, geometric mean (better episodes)",
            "tuned / floor",
            "naive / floor",
            "rigorous parameter stability [%] (smallest margin)",
        ],
        rows,
    )


def _tuned_section(metrics: dict) -> list[str]:
    """What the tuned PID achieves against the naive PID and the floor, and whether the
    state-dependent residual adds anything over the constant gains."""
    scen = [s for s, per in metrics.items() if "tuned" in per and "naive" in per]
    if not scen:
        return []
    variant = metrics[scen[0]]["tuned"].get("variant", "?")
    L = [
        "## The tuned PID",
        "",
        f"`tuned` is **{controller_label(variant)}** (`{variant}`), the certified tuned variant with "
        "the lower validation cost (the choice never looks at the evaluation episodes). Every Lyapunov "
        "constraint holds with a positive margin at every step by construction (docs/tuning.md §2).",
        "",
        _tuned_table(metrics, scen),
        "",
    ]
    both = [s for s in scen if "constant_certified" in metrics[s] and "residual_certified" in metrics[s]]
    if both:
        r = [metrics[s]["residual_certified"]["mse"] / metrics[s]["constant_certified"]["mse"] for s in both]
        g = _gmean(r)
        verdict = (
            "adds a measurable improvement over the constant gains"
            if g < 0.98
            else "adds nothing measurable over the constant gains"
            if g <= 1.02
            else "does worse than the constant gains"
        )
        L += [
            "State-dependent adaptation: the certified residual policy (a network correcting the tuned "
            "constant parameters, starting exactly at them) reaches "
            + ", ".join(f"{_f(x, '.3f')}x ({s})" for x, s in zip(r, both))
            + f" the constant gains' MSE (geometric mean {_f(g, '.3f')}): it {verdict} here.",
            "",
        ]
    return L


# ---------------------------------------------------------------------------------------------
# The report


_RESULT_HEADER = [
    "controller",
    "MSE [m², rad²]",
    "MSE / naive, paired (better episodes)",
    "MSE / floor",
    "final MSE (last 10 %)",
    "state stability [%]",
    "parameter stability, paper's check [%]",
    "parameter stability, rigorous [%] (smallest margin)",
]


def _paired(pv: dict | None, default: str) -> str:
    return f"{_f(pv['gmean_ratio'], '.3f')} ({pv['better_episodes']}/{pv['episodes']})" if pv else default


def _table(per: dict) -> list[str]:
    """The result table of one scenario and the notes under it (diverged episodes, diagnostics)."""
    rows = []
    for c in _order(controllers_of(per)):
        m = per[c]
        paired = _paired(m.get("paired_vs_naive"), "1" if c == "naive" else "n/a")
        rows.append(
            [
                _c(c),
                _pm(m, "mse", ".3g"),
                paired,
                _f(m.get("mse_over_floor"), ".2f"),
                _pm(m, "final_mse", ".3g"),
                _pm(m, "state_stability_pct", ".1f"),
                _pm(m, "param_stability_paper_pct", ".1f"),
                f"{_pm(m, 'param_stability_rigorous_pct', '.1f')} ({_f(m.get('min_margin'), '.2g')})",
            ]
        )
    fl = per.get("floor")
    if fl:  # a bound, not a controller: no stability columns
        rows.append(
            [
                "thrust-limited floor (idealised bound, not a controller)",
                _pm(fl, "mse", ".3g"),
                _paired(fl.get("paired_vs_naive"), "n/a"),
                "1",
                "",
                "",
                "",
                "",
            ]
        )
    L = [markdown_table(_RESULT_HEADER, rows)]
    div = [c for c in _order(controllers_of(per)) if (per[c].get("diverged") or 0) > 0]
    if div:
        L += [
            "",
            "Diverged episodes (the simulated state left the bounds of `uuvpid.control.closed_loop`: "
            "non-finite, runaway or at the pitch singularity; left out of the means above and of "
            "the paired ratios; n/a when every episode diverged): "
            + "; ".join(f"{c} {int(per[c]['diverged'])}/{per[c].get('episodes', '?')}" for c in div)
            + ".",
        ]
    diag = [c for c in _order(controllers_of(per)) if "P_posdef_pct" in per[c]]
    if diag:
        L += [
            "",
            "Lyapunov diagnostics (% of steps): sym(P) of V positive definite / the local "
            "V_dot form Q positive definite / analytic V_dot and the frozen-gain finite difference "
            "of the same sign: "
            + "; ".join(
                f"{c} {per[c]['P_posdef_pct']:.1f} / {per[c]['Q_posdef_pct']:.1f} / "
                f"{per[c]['fd_sign_agreement_pct']:.1f}"
                for c in diag
            )
            + ".",
        ]
    return L


def _fig(run: Path, name: str, caption: str, used: set) -> list[str]:
    if not RunDir(run).figure(name).is_file():
        return []
    used.add(name)
    return [f"![{caption}](figures/{name})", ""]


def write_report(run_dir: str | Path, run_info: dict | None = None, *, resolved=None) -> Path:
    """Write ``run_dir/report.md`` and return its path.

    Parameters
    ----------
    run_dir : path
        A run directory with ``metrics.json`` (and optionally ``timeseries.npz``, ``config.toml``,
        ``run.json``, ``train/*/train_log.csv``, ``figures/*.png`` from `uuvpid.study.plots.plot_run`).
    run_info : dict, optional
        Extra run facts, e.g. ``{"train_wall_s": {"lb": 4.2}, "eval_wall_s": 3.1,
        "total_wall_s": 9.0}``; merged over ``run.json`` (keys given here win).
    resolved : uuvpid.resolved.ResolvedRun, optional
        The study's resolved run (its vehicles); else the report resolves the run's ``config.toml``
        once.
    """
    run, rd = Path(run_dir), RunDir(run_dir)
    if not rd.metrics.is_file():
        raise ValueError(f"{run}: no {rundir.METRICS} (not an evaluated run directory)")
    metrics = _null_as_nan(rd.read_metrics())
    info: dict = {}
    try:
        info.update(rd.read_run() or {})
    except ValueError:  # damaged run facts: the report goes without them
        pass
    info.update(run_info or {})
    ts = rd.read_timeseries() if rd.timeseries.is_file() else None
    cfg, _ = _load_run_config(run)
    resolved = report_run(cfg, resolved)  # the names resolved once for the whole report
    vehicles = (None, None) if resolved is None else (resolved.plant, resolved.model)

    ctrls = _order({c for p in metrics.values() for c in controllers_of(p)})
    baseline = _baseline_facts(run)
    L = [
        _TITLE,
        "",
        (_BASELINE_INTRO.format(algo=str(baseline.get("algorithm", "?")).upper()) if baseline else _PAPER)
        + "Controllers: "
        + ", ".join(map(_c, ctrls))
        + ". Scenarios: "
        + ", ".join(f"`{s}`" for s in metrics)
        + ".",
        "",
    ]
    from .owner import owner_section  # the owner's section first (docs/tuning.md §6)

    L += owner_section(run, metrics, cfg, ts, vehicles)
    L += _setup(run, metrics, info, resolved)

    used: set[str] = set()
    L += ["## Results", ""]
    L += [_RESULTS_INTRO.format(tol=RIGOROUS_TOL), ""]
    if rd.figure("training_curve.png").is_file():
        L += ["### Training", ""]
        L += _fig(
            run,
            "training_curve.png",
            "Training curves of every variant and optimiser; dashed: the naive PID's cost on the "
            "same validation episodes, and below, each validation cost relative to it",
            used,
        )
    if not rd.figures.is_dir():
        L += ["(No figures yet: run `uuvpid plot RUN_DIR` to draw them.)", ""]
    for s, per in metrics.items():
        L += [f"### Scenario `{s}`: {scenario_title(s)}", ""]
        L += _table(per) + [""]
        mse_f, stab_f, *err_f = figure_names([s], controllers_of(per), training=False)[s]
        L += _fig(run, mse_f, f"Squared setpoint error vs step, {s}", used)
        L += _fig(run, stab_f, f"Running state and parameter stability, {s}", used)
        for c, fname in zip(_order(controllers_of(per)), err_f):  # figure_names' order
            L += _fig(run, fname, f"Position and orientation errors, {c}, {s}", used)
    from .effort_report import effort_section  # effort, disk margins, robustness map

    L += effort_section(run, metrics, lambda name, caption: _fig(run, name, caption, used))
    extra = sorted(p.name for p in rd.figures.glob("*.png")) if rd.figures.is_dir() else []
    extra = [n for n in extra if n not in used]
    if extra:
        L += ["### Other figures", ""]
        for n in extra:
            L += _fig(run, n, n.removesuffix(".png").replace("_", " "), used)

    L += comparison_table(metrics, _order)  # every controller, ratios, effort, compute (one table)
    if cfg is None or cfg.name in PAPER_PRESETS:  # the claims belong to the paper's studies
        L += ["## The paper's claims", "", _CLAIMS_INTRO.format(similar=SIMILAR_PP, gap=GAP_PP), ""]
        for cl in evaluate_claims(metrics, ts, cfg):
            L += render_claim(cl)
    else:
        L += [
            "## The paper's claims",
            "",
            f"Not judged here: the paper's claims (a)-(f) are judged in runs of its own presets "
            f"({', '.join(PAPER_PRESETS)}); this run is `{cfg.name}`.",
            "",
        ]

    L += _tuned_section(metrics)
    from .variation_claim import render_variation_claim, variation_claim

    L += render_variation_claim(variation_claim({str(cfg.seed) if cfg else "0": metrics}), one_run=True)
    L += ["## Beyond the paper", ""]
    beyond = _beyond(metrics, ts)
    L += (
        [p + "\n" for p in beyond]
        if beyond
        else ["No variant beyond the paper's two controllers was evaluated in this run.", ""]
    )

    L += (
        ["## Files", ""]
        + [
            f"- `{k}{'/' if (run / k).is_dir() else ''}`: {v}"
            for k, v in _FILES.items()
            if (run / k).exists()
        ]
        + [f"- `{rundir.REPORT}`: this report", ""]
    )
    out = rd.report
    from ..fileio import atomic_write_text

    atomic_write_text(out, "\n".join(L))
    return out
