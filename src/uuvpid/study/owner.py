"""The report's first section for a vehicle's owner: which controller to use, and what it is.

When a run has tuned controllers (the certified variants of docs/tuning.md), `owner_section`
writes, before anything about the paper: the recommended controller, its gains at the set-point
(Lambda_1..3, eps, and the PID matrices kp, ki, kd of the gain map at eta = eta_d, nu = 0), its
Lyapunov margins and thrust effort on the evaluation episodes, the DOFs it regulates, and the
command that exports it. `recommend` is the one rule for "which tuned controller" that the report
and ``uuvpid export`` share (docs/tuning.md §6):

- among the trained certified variants, the one with the lowest validation cost, unless a
  simpler one (constant gains rather than a state-dependent network) is within
  `SIMPLER_RTOL` (2 %) of it: a network that is worth its constant start is not worth deploying.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..control.registry import TUNED_VARIANTS
from ..rundir import RunDir
from .tables import fmt as _f
from .tables import markdown_table

__all__ = ["SIMPLER_RTOL", "owner_section", "recommend", "setpoint_gains"]

SIMPLER_RTOL = 0.02  # a simpler certified controller within 2 % of the best validation cost wins
# simplest first: constant gains (19 numbers) before a residual network (2918 weights)
_SIMPLICITY = {"constant_certified": 0, "constant_nominal": 0, "residual_certified": 1}

NEGATIVE_MARGIN = (
    "A margin is the smallest eigenvalue of one of the five matrix inequalities of the Lyapunov "
    "argument (docs/lyapunov.md §5; alpha for the fifth): positive means the inequality holds at "
    "that step with room to spare, negative means it fails there, so the step is not certified. "
    "Its size is not a physical quantity: a huge negative value such as -1e16 comes from a gain "
    "map near singular (eps close to zero makes alpha blow up) and reads simply as violated."
)


def _validation_cost(policy_file: Path) -> float:
    from ..fileio import load_npz

    try:
        return float(load_npz(policy_file, "uuvpid policy file")["validation_cost"])
    except (KeyError, ValueError, TypeError):
        return math.nan


def recommend(run_dir: str | Path, rtol: float = SIMPLER_RTOL) -> dict | None:
    """The recommended tuned controller of a run (module docstring), or None without one.

    Returns
    -------
    dict
        ``variant`` (the recommended one), ``best`` (the lowest validation cost's), ``costs``
        ({variant: validation cost}), ``simpler`` (True when the rule chose a simpler one than
        ``best``) and ``reason`` (one sentence).
    """
    run = Path(run_dir)
    costs = {}
    for v in TUNED_VARIANTS:
        p = RunDir(run).policy(v)
        if p.is_file():
            c = _validation_cost(p)
            if math.isfinite(c):
                costs[v] = c
    if not costs:
        return None
    best = min(costs, key=lambda v: costs[v])
    pick = min(
        (v for v in costs if costs[v] <= costs[best] * (1.0 + rtol)),
        key=lambda v: (_SIMPLICITY.get(v, 1), costs[v]),
    )
    simpler = pick != best
    if simpler:
        reason = (
            f"`{pick}` is within {100 * rtol:g} % of the lowest validation cost "
            f"({_f(costs[pick], '.4g')} against {_f(costs[best], '.4g')} for `{best}`) and simpler, "
            "so it is recommended (docs/tuning.md §6)"
        )
    else:
        reason = f"`{pick}` has the lowest validation cost ({_f(costs[pick], '.4g')})" + (
            f"; the simpler alternatives are more than {100 * rtol:g} % worse" if len(costs) > 1 else ""
        )
    return {"variant": pick, "best": best, "costs": costs, "simpler": simpler, "reason": reason}


def setpoint_gains(policy, model) -> dict:
    """Lambda (3, 6), eps, and kp, ki, kd (6, 6) of a tuned controller at the set-point.

    ``policy`` is a `ConstantGains` or an `LBPolicy` (a residual's network is evaluated at the
    input it sees at the set-point, x = 0: p = 0, eta_tilde = 0, I = 0); ``model`` the
    controller's vehicle. Units: kp [N/m, N m/rad], ki [N/(m s), N m/(rad s)], kd [N s/m, N m s/rad]
    in the NED pose coordinates (docs/lyapunov.md §1-§2).
    """
    from ..control.controllers import ConstantGains
    from ..control.lyapunov import certified_action, gains_from_action
    from ..control.policy import forward

    if isinstance(policy, ConstantGains):
        a = np.asarray(policy.action(), dtype=float)
    else:
        mu, _ = forward(np.asarray(policy.weights, dtype=float), np.zeros(18))
        raw = np.asarray(mu, dtype=float).reshape(-1)
        if policy.offset is not None:
            scale = np.ones(19) if policy.offset_scale is None else np.asarray(policy.offset_scale)
            raw = np.asarray(policy.offset) + scale * raw
        if policy.certified:
            a = certified_action(raw)
        elif policy.positive_actions:
            a = np.logaddexp(0.0, raw)
        else:
            a = raw
    g = gains_from_action(model, np.zeros(6), a, np.asarray(policy.P, dtype=float), policy.alpha_mode)
    return {
        "Lambda": a[:18].reshape(3, 6),
        "eps": float(a[18]),
        "kp": np.asarray(g.kp),
        "ki": np.asarray(g.ki),
        "kd": np.asarray(g.kd),
        "alpha": float(np.asarray(g.alpha)),
    }


_DOF = ("x", "y", "z", "roll", "pitch", "yaw")


def _gains_table(gs: dict, controlled) -> list[str]:
    rows = []
    for i, d in enumerate(_DOF):
        mark = "" if i in controlled else " (passive)"
        rows.append(
            [f"{d}{mark}"]
            + [_f(gs["Lambda"][k, i], ".4g") for k in range(3)]
            + [_f(gs[k][i, i], ".4g") for k in ("kp", "ki", "kd")]
        )
    head = ["DOF", "Lambda_1", "Lambda_2", "Lambda_3", "kp (diagonal)", "ki (diagonal)", "kd (diagonal)"]
    off = max(
        float(
            np.max(np.abs(gs[k] - np.diag(np.diag(gs[k]))))
            / max(1e-300, float(np.max(np.abs(np.diag(gs[k])))))
        )
        for k in ("kp", "ki", "kd")
    )
    return [
        markdown_table(head, rows),
        "",
        f"eps = {_f(gs['eps'], '.4g')}; alpha = {_f(gs['alpha'], '.4g')}. The gain matrices are full "
        f"6x6 in general; their largest off-diagonal entry is {_f(100 * off, '.2g')} % of the largest "
        "diagonal one here. Units: kp in N/m and N m/rad, ki per second more, kd in N s/m and "
        "N m s/rad, on the NED pose error (docs/lyapunov.md §2). They hold at the set-point; away "
        "from it the gain map follows the pose (kd and kp through M_eta).",
        "",
    ]


def _effort(ts, scenario: str, controller: str, plant) -> tuple[float, float] | None:
    """Mean |f| / limit [%] and the % of thruster-steps at a limit, from the logged thrust."""
    if ts is None or plant is None:
        return None
    d = ts.get(f"{scenario}__{controller}")
    if d is None or "thrust" not in d:
        return None
    f = np.asarray(d["thrust"], dtype=float)
    if f.ndim != 3 or f.shape[-1] != plant.n_thrusters:
        return None
    lim = np.where(f >= 0, plant.max_thrust, plant.max_thrust_reverse)
    ok = np.isfinite(f)
    if not ok.any():
        return None
    r = np.abs(f[ok]) / lim[ok]
    return 100.0 * float(np.mean(r)), 100.0 * float(np.mean(r >= 0.999))


def owner_section(run: Path, metrics: dict, cfg, ts=None, vehicles: tuple | None = None) -> list[str]:
    """Markdown lines of the owner's section (module docstring); [] without tuned controllers.
    ``vehicles``: the run's (plant, model) when already loaded
    (`uuvpid.study.report_setup.run_vehicles`), else loaded from ``cfg``."""
    rec = recommend(run)
    if rec is None:
        return []
    v = rec["variant"]
    scen = [s for s in metrics if "tuned" in metrics[s] or v in metrics[s]]
    name = v if scen and v in metrics[scen[0]] else "tuned"
    L = ["## Recommended controller", ""]
    L += [f"**{v}** ({rec['reason']}).", ""]
    if vehicles is None:
        from .report_setup import run_vehicles

        vehicles = run_vehicles(cfg)
    plant, model = vehicles
    controlled = tuple(range(6)) if model is None else model.controlled_dofs
    if model is not None and len(controlled) < 6:
        L += [
            f"It regulates {', '.join(_DOF[i] for i in controlled)} of `{model.name}`; "
            f"{', '.join(_DOF[i] for i in model.passive_dofs)} are passive, left to the restoring "
            "forces (docs/vehicle_model.md §15). Every MSE of this report averages over the "
            "controlled DOFs; the passive ones are reported beside them below.",
            "",
        ]
    try:
        from ..artifacts import load_policy

        pol = load_policy(RunDir(run).policy(v), variant=v, deterministic=True)
        gs = setpoint_gains(pol, model if model is not None else "rexrov2")
    except (ValueError, OSError) as exc:
        L += [f"(Gains at the set-point unavailable: {exc}.)", ""]
    else:
        L += ["Its gains at the set-point (eta = eta_d, nu = 0):", ""]
        L += _gains_table(gs, controlled)
    if scen:
        rows = []
        for s in scen:
            m = metrics[s].get(name, {})
            n = metrics[s].get("naive", {})
            eff = m.get("effort") if isinstance(m.get("effort"), dict) else None
            if eff is not None and eff.get("mean_abs_thrust_fraction") is not None:
                effort = (
                    f"{_f(100 * eff['mean_abs_thrust_fraction'], '.1f')} % "
                    f"({_f(eff.get('saturated_pct'), '.1f')} %)"
                )
            else:
                e = _effort(ts, s, name, plant)
                effort = "n/a" if e is None else f"{e[0]:.1f} % ({e[1]:.1f} %)"
            mg = m.get("margins") if isinstance(m.get("margins"), dict) else {}
            disk = (
                f"{_f(mg['gain_db'], '.3g')} dB, {_f(mg['phase_deg'], '.3g')} deg"
                if mg.get("gain_db") is not None and mg.get("phase_deg") is not None
                else "n/a"
            )
            rows.append(
                [
                    f"`{s}`",
                    _f(m.get("mse"), ".4g"),
                    _f(m.get("mse", math.nan) / n["mse"], ".3f") if n.get("mse") else "n/a",
                    _f(m.get("param_stability_rigorous_pct"), ".1f"),
                    _f(m.get("min_margin"), ".3g"),
                    disk,
                    effort,
                ]
            )
        L += [
            markdown_table(
                [
                    "scenario",
                    "MSE",
                    "MSE / naive",
                    "certified steps [%]",
                    "smallest Lyapunov margin",
                    "disk margins at rest (gain, phase)",
                    "mean thrust / limit (steps at a limit)",
                ],
                rows,
            ),
            "",
            "Disk margins: how much gain and phase every thruster channel may take at once before "
            "the loop linearised at rest loses stability (docs/effort_and_margins.md §2; n/a "
            "without the extra `control`). Effort from the logged thrust commands "
            "(docs/effort_and_margins.md §1).",
            "",
            NEGATIVE_MARGIN,
            "",
        ]
        if model is not None and len(controlled) < 6:
            s0 = scen[0]
            err = metrics[s0].get(name, {}).get("final_abs_error_per_dof")
            if isinstance(err, list) and len(err) == 6:
                L += [
                    f"Final mean |error| per DOF (`{s0}`, last 10 % of the steps): "
                    + ", ".join(
                        f"{_DOF[i]} {_f(err[i], '.3g')}{'' if i in controlled else ' (passive)'}"
                        for i in range(6)
                    )
                    + ".",
                    "",
                ]
    flag = "" if v == _default_export(run) else f" --variant {v}"
    L += [
        "To deploy it: `uuvpid export "
        + f"{run.name}{flag} --out controller.json` writes the controller bundle (gains, model, "
        "allocation; docs/deployment.md), which `uuvpid.interop.runtime.Controller` or the ROS 2 "
        "node runs with numpy alone. `uuvpid export` applies the same choice when no --variant "
        "is given.",
        "",
    ]
    return L


def _default_export(run: Path) -> str:
    rec = recommend(run)
    return rec["variant"] if rec else "lb"


def tuned_json(run: Path) -> dict:
    """``train/tuned/tuned.json`` of a run ({} if absent)."""
    return RunDir(run).read_tuned()
