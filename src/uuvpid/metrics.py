"""Control and stability metrics of closed-loop episodes (DESIGN §9). Pure functions on arrays.

- squared error per step: e2_k = 1/6 sum_i e_i(t_k)^2 on the true pose, angles wrapped
  (the paper's cost integrand; "MSE on the setpoint");
- ``mse``: mean of e2 over the steps 1..T of an episode; ``final_mse``: over the last 10 %;
- ``state_stability_pct``: % of steps with V > 0 and V_dot < 0 (paper eq. stab_1);
- ``param_stability_paper_pct``: % of steps whose 19 sampled parameters are all > 0;
- ``param_stability_rigorous_pct``: % of steps with all five constraint margins > 0.

Each is computed per episode; `summarize` gives the mean over episodes and, as ``*_std``, their
standard deviation (ddof = 0).
"""

from __future__ import annotations

import numpy as np

from .kinematics import wrap

__all__ = ["METRIC_KEYS", "episode_metrics", "running_pct", "squared_error", "summarize"]

METRIC_KEYS = ("mse", "final_mse", "state_stability_pct", "param_stability_paper_pct",
               "param_stability_rigorous_pct")


def squared_error(eta: np.ndarray) -> np.ndarray:
    """Per-step squared setpoint error 1/6 sum_i e_i^2: eta (..., T, 6) -> (..., T) [m^2, rad^2 mixed]."""
    eta = np.asarray(eta, dtype=float)
    e = np.concatenate([eta[..., :3], wrap(eta[..., 3:])], axis=-1)
    return np.mean(e * e, axis=-1)


def running_pct(flags: np.ndarray) -> np.ndarray:
    """Running percentage of True along the last axis: (..., T) bool -> (..., T) in [0, 100]."""
    f = np.asarray(flags, dtype=float)
    return 100.0 * np.cumsum(f, axis=-1) / np.arange(1, f.shape[-1] + 1)


def episode_metrics(eta, V=None, V_dot=None, paper_ok=None, margins=None,
                    final_frac: float = 0.1) -> dict[str, np.ndarray]:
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

    Returns
    -------
    dict of ndarray, shape (E,)
        Missing inputs give NaN for their metrics.
    """
    e2 = squared_error(eta)[:, 1:]
    E, T = e2.shape
    n_final = max(1, int(round(final_frac * T)))
    nan = np.full(E, np.nan)
    out = {"mse": e2.mean(axis=1), "final_mse": e2[:, -n_final:].mean(axis=1)}
    out["state_stability_pct"] = (100.0 * np.mean((np.asarray(V) > 0) & (np.asarray(V_dot) < 0), axis=1)
                                  if V is not None and V_dot is not None else nan)
    out["param_stability_paper_pct"] = (100.0 * np.mean(paper_ok, axis=1) if paper_ok is not None else nan)
    out["param_stability_rigorous_pct"] = (100.0 * np.mean(np.all(np.asarray(margins) > 0, axis=-1), axis=1)
                                           if margins is not None else nan)
    return out


def summarize(per_episode: dict[str, np.ndarray], steps: int) -> dict[str, float | int]:
    """Mean and spread across episodes: ``{key: mean, key_std: std, episodes, steps}``."""
    out: dict[str, float | int] = {}
    for k in METRIC_KEYS:
        v = np.asarray(per_episode[k], dtype=float)
        out[k] = float(np.mean(v))
        out[f"{k}_std"] = float(np.std(v))
    out["episodes"] = int(len(per_episode["mse"]))
    out["steps"] = int(steps)
    return out
