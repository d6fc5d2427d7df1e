"""Control and stability metrics of closed-loop episodes (docs/training_and_evaluation.md §7).

Pure functions on arrays.

- squared error per step: e2_k = 1/6 sum_i e_i(t_k)^2 on the true pose, angles wrapped
  (the paper's cost integrand; "MSE on the setpoint");
- ``mse``: mean of e2 over the steps 1..T of an episode; ``final_mse``: over the last 10 %;
- ``state_stability_pct``: % of steps with V > 0 and V_dot < 0 (paper eq. stab_1);
- ``param_stability_paper_pct``: % of steps whose 19 sampled parameters are all > 0;
- ``param_stability_rigorous_pct``: % of steps with all five constraint margins > RIGOROUS_TOL
  (1e-9: a margin of +-1e-12 is rounding and proves nothing); ``min_margin`` beside it is the
  smallest margin seen over all steps and episodes, so a reader sees how close to zero it came;
- ``final_abs_error_per_dof``: per degree of freedom, the mean |e_i| over the last 10 % of the
  steps (does the controller regulate that DOF?);
- ``mse_per_episode``: the MSE of every episode, for paired comparisons (`add_paired_statistics`).

Each is computed per episode; `summarize` gives the mean over episodes and, as ``*_std``, their
standard deviation (ddof = 0).

Diverged episodes (`uuvpid.control.closed_loop`: the state left the divergence bounds; their logs are NaN
from there on) are a result, not an error: their per-episode metrics are NaN, `summarize` averages
over the other episodes only (NaN when every episode diverged) and adds ``diverged``, the number
of diverged episodes, whenever it is non-zero (no key = none diverged); ``mse_per_episode`` holds
None (JSON null) for them, and `add_paired_statistics` leaves them out of the comparisons.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..constants import RIGOROUS_TOL
from ..physics.angles import wrap
from ..rundir import NON_CONTROLLER_KEYS  # entries of a scenario in metrics.json that are not controllers

__all__ = [
    "METRIC_KEYS",
    "NON_CONTROLLER_KEYS",
    "RIGOROUS_TOL",
    "add_paired_statistics",
    "controllers_of",
    "episode_metrics",
    "running_pct",
    "squared_error",
    "summarize",
]

METRIC_KEYS = (
    "mse",
    "final_mse",
    "state_stability_pct",
    "param_stability_paper_pct",
    "param_stability_rigorous_pct",
)


def controllers_of(per_scenario: dict) -> list[str]:
    """The controller names of one scenario's metrics (without ``floor``)."""
    return [c for c in per_scenario if c not in NON_CONTROLLER_KEYS]


def squared_error(eta: np.ndarray, dof_mask=None) -> np.ndarray:
    """Per-step squared setpoint error 1/6 sum_i e_i^2: eta (..., T, 6) -> (..., T) [m^2, rad^2 mixed].

    With ``dof_mask`` (6,) of 0/1 (an under-actuated vehicle's controlled DOFs,
    `uuvpid.physics.vehicle.Vehicle.dof_mask`): sum_i mask_i e_i^2 / sum_i mask_i, the mean over
    the controlled DOFs, as the loop's cost (docs/vehicle_model.md §15). All ones: the same bits.
    """
    eta = np.asarray(eta, dtype=float)
    e = np.concatenate([eta[..., :3], wrap(eta[..., 3:])], axis=-1)
    if dof_mask is None or np.all(np.asarray(dof_mask) == 1.0):
        return np.mean(e * e, axis=-1)
    m = np.asarray(dof_mask, dtype=float)
    return np.sum(m * e * e, axis=-1) / np.sum(m)


def running_pct(flags: np.ndarray) -> np.ndarray:
    """Running percentage of True along the last axis: (..., T) bool -> (..., T) in [0, 100]."""
    f = np.asarray(flags, dtype=float)
    return 100.0 * np.cumsum(f, axis=-1) / np.arange(1, f.shape[-1] + 1)


def episode_metrics(
    eta,
    V=None,
    V_dot=None,
    paper_ok=None,
    margins=None,
    final_frac: float = 0.1,
    diverged_step=None,
    dof_mask=None,
) -> dict[str, np.ndarray]:
    """Metrics of each episode.

    Parameters
    ----------
    eta : ndarray, shape (E, T + 1, 6)
        True poses at t_0 .. t_T.
    V, V_dot : ndarray, shape (E, T), optional
        Lyapunov function and its derivative at t_0 .. t_{T-1}.
    paper_ok : ndarray of bool, shape (E, T), optional
    margins : ndarray, shape (E, T, 5), optional
    final_frac : float
        Fraction of the last steps for ``final_mse``.
    diverged_step : ndarray of int, shape (E,), optional
        `uuvpid.control.closed_loop.RolloutLog.diverged_step` (-1 = did not diverge); without it an
        episode diverged when its ``eta`` is not finite everywhere.
    dof_mask : ndarray, shape (6,), optional
        The controlled DOFs (1) of an under-actuated vehicle: ``mse`` and ``final_mse`` average
        over them only; ``final_abs_error_per_dof`` reports every DOF, the passive ones beside.

    Returns
    -------
    dict of ndarray, shape (E,)
        Missing inputs give NaN for their metrics; ``diverged`` (E,) bool, and every metric of a
        diverged episode is NaN.
    """
    eta = np.asarray(eta, dtype=float)
    if diverged_step is None:
        diverged = ~np.all(np.isfinite(eta), axis=(1, 2))
    else:
        diverged = np.asarray(diverged_step).reshape(eta.shape[0]) >= 0
    with np.errstate(invalid="ignore", over="ignore"):
        out = _episode_metrics(eta, V, V_dot, paper_ok, margins, final_frac, dof_mask)
    if diverged.any():
        for v in out.values():
            v[diverged] = np.nan
    out["diverged"] = diverged
    return out


def _episode_metrics(eta, V, V_dot, paper_ok, margins, final_frac, dof_mask) -> dict[str, np.ndarray]:
    e2 = squared_error(eta, dof_mask)[:, 1:]
    E, T = e2.shape
    n_final = max(1, int(round(final_frac * T)))
    nan = np.full(E, np.nan)
    out = {"mse": e2.mean(axis=1), "final_mse": e2[:, -n_final:].mean(axis=1)}
    out["state_stability_pct"] = (
        100.0 * np.mean((np.asarray(V) > 0) & (np.asarray(V_dot) < 0), axis=1)
        if V is not None and V_dot is not None
        else nan
    )
    out["param_stability_paper_pct"] = 100.0 * np.mean(paper_ok, axis=1) if paper_ok is not None else nan
    out["param_stability_rigorous_pct"] = (
        100.0 * np.mean(np.all(np.asarray(margins) > RIGOROUS_TOL, axis=-1), axis=1)
        if margins is not None
        else nan
    )
    out["min_margin"] = np.min(np.asarray(margins, dtype=float), axis=(1, 2)) if margins is not None else nan
    e = np.abs(np.concatenate([eta[:, 1:, :3], wrap(eta[:, 1:, 3:])], axis=-1))
    out["final_abs_error_per_dof"] = e[:, -n_final:].mean(axis=1)  # (E, 6)
    return {k: np.array(v, dtype=float) for k, v in out.items()}  # writable copies


def add_paired_statistics(per_scenario: dict, reference: str = "naive") -> dict:
    """Per-episode comparisons of every controller against ``reference`` on the same episodes.

    Adds to each controller (and the ``floor``) ``paired_vs_<reference>``: the geometric mean and
    the median of the per-episode MSE ratios and in how many episodes the controller is better;
    and to each controller ``mse_over_floor`` (``mse_over_floor_lag``) when a ``floor``
    (``floor_lag``) entry is there. An episode that
    diverged under either controller (its ``mse_per_episode`` entry None, NaN or inf) is left
    out: ``episodes`` counts the compared ones, ``skipped_diverged`` (present when non-zero) the
    others. Modifies and returns ``per_scenario``.
    """
    ref = per_scenario.get(reference)
    floor = per_scenario.get("floor")
    for c, m in per_scenario.items():
        if ref is not None and c != reference and "mse_per_episode" in m:
            a = _per_episode(m["mse_per_episode"])
            b = _per_episode(ref["mse_per_episode"])
            both = np.isfinite(a) & np.isfinite(b)
            r = a[both] / b[both] if not both.all() else a / b
            ok = np.isfinite(r) & (r > 0)
            m[f"paired_vs_{reference}"] = {
                "gmean_ratio": (
                    float(np.exp(np.mean(np.log(r[ok])))) if r.size and ok.all() else float("nan")
                ),
                "median_ratio": float(np.median(r)) if r.size else float("nan"),
                "better_episodes": int(np.sum(r < 1)),
                "episodes": int(r.size),
            }
            if not both.all():
                m[f"paired_vs_{reference}"]["skipped_diverged"] = int(np.sum(~both))
        cmse = m.get("mse")
        for fkey, fentry in (("floor", floor), ("floor_lag", per_scenario.get("floor_lag"))):
            fmse = (fentry or {}).get("mse")
            if (
                c not in NON_CONTROLLER_KEYS
                and isinstance(fmse, float)
                and fmse > 0
                and isinstance(cmse, (int, float))
                and np.isfinite(cmse)
            ):
                m[f"mse_over_{fkey}"] = float(cmse / fmse)
    return per_scenario


def _per_episode(values) -> np.ndarray:
    """A per-episode list with None entries (diverged) as a float array, None -> NaN."""
    return np.array([np.nan if x is None else x for x in values], dtype=float)


def summarize(per_episode: dict[str, np.ndarray], steps: int) -> dict[str, float | int]:
    """Mean and spread across episodes: ``{key: mean, key_std: std, episodes, steps}``.

    Diverged episodes (``per_episode["diverged"]``; without that key, those with a non-finite
    ``mse``) are left out of the means, spreads and ``min_margin``; ``diverged`` counts them
    (the key is there only when some did) and their ``mse_per_episode`` entries are None. The
    means are NaN when every episode diverged; ``episodes`` counts all of them.
    """
    mse = np.asarray(per_episode["mse"], dtype=float)
    div = np.asarray(per_episode["diverged"], dtype=bool) if "diverged" in per_episode else ~np.isfinite(mse)
    keep = ~div
    n_keep = int(np.sum(keep))

    def kept(v):
        v = np.asarray(v, dtype=float)
        return v if n_keep == len(v) else v[keep]

    out: dict[str, Any] = {}  # floats and ints, per-DOF and per-episode lists
    for k in METRIC_KEYS:
        v = kept(per_episode[k])
        out[k] = float(np.mean(v)) if n_keep else float("nan")
        out[f"{k}_std"] = float(np.std(v)) if n_keep else float("nan")
    if "min_margin" in per_episode:
        out["min_margin"] = float(np.min(kept(per_episode["min_margin"]))) if n_keep else float("nan")
    if "final_abs_error_per_dof" in per_episode:
        fe = kept(per_episode["final_abs_error_per_dof"])
        out["final_abs_error_per_dof"] = (
            [float(x) for x in np.mean(fe, axis=0)] if n_keep else [float("nan")] * fe.shape[-1]
        )
    out["mse_per_episode"] = [None if d else float(x) for x, d in zip(mse, div)]
    out["episodes"] = int(len(mse))
    if n_keep < len(mse):
        out["diverged"] = int(len(mse) - n_keep)
    out["steps"] = int(steps)
    return out
