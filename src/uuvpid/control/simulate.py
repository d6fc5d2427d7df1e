"""`simulate_closed_loop`: one call from an initial pose to a closed-loop trajectory.

The convenience front of the compiled loop (`uuvpid.control.closed_loop.rollout`) for scripts and
notebooks: it checks the inputs, draws the disturbances of a scenario and returns every logged
quantity (docs/lyapunov.md §1 for the control law, docs/training_and_evaluation.md §7 for the
logged fields).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..artifacts import load_policy
from ..constants import CONTROL_DT, DEFAULT_SUBSTEPS
from ..physics.kinematics import check_pose
from ..physics.scenarios import Episodes, sample_episodes
from ..physics.simulator import Trajectory
from ..physics.vehicle import load_vehicle
from .closed_loop import rollout
from .controllers import LyapunovPID

__all__ = ["simulate_closed_loop"]


def simulate_closed_loop(vehicle, eta0, nu0=None, steps: int = 2000, controller="naive",
                         scenario="nominal", seed: int = 0, *, model=None,
                         substeps: int = DEFAULT_SUBSTEPS):
    """One closed-loop episode (or a batch) of the paper's loop: 20 Hz control, thrusters, RK4.

    Parameters
    ----------
    vehicle : Vehicle or str
        The plant.
    eta0 : ndarray, shape (6,) or (B, 6)
        Initial pose (m, rad).
    nu0 : ndarray, shape (6,) or (B, 6), optional
        Initial body velocity (zero if omitted).
    steps : int
        Control steps (0.05 s each).
    controller : str or controller object
        ``"naive"``, ``"naive_alpha_paper"``, a trained policy (an `LBPolicy`, a ``policy.npz``
        path or a run directory), or any object of `uuvpid.control.controllers` (``PD()``, ``FixedWrench()``).
    scenario : str or Scenario
        Disturbances (`uuvpid.physics.scenarios`); the initial pose is ``eta0``, not drawn.
    seed : int
        Seed of the disturbance and action-noise draws.
    model : Vehicle or str, optional
        The controller's internal model (defaults to the plant).

    Returns
    -------
    Trajectory
        ``t`` (steps + 1,), ``eta``, ``nu`` (..., steps + 1, 6) true states at every control step,
        and extras ``tau_cmd``, ``action``, ``alpha``, ``V``, ``V_dot``, ``V_next``, ``margins``,
        ``paper_ok``, ``cost`` and ``diverged_step`` (the batch shape first). ``diverged_step`` is
        the index in ``eta`` of the first state outside the divergence bounds (module docstring),
        -1 if none; from there on every array holds NaN and ``cost`` is +inf.

    Raises
    ------
    ValueError
        For NaN or inf in ``eta0`` or ``nu0`` (named), bad shapes, or a pitch at +-90 deg.
    """
    plant = load_vehicle(vehicle)
    mdl = plant if model is None else load_vehicle(model)
    e0 = np.asarray(eta0, dtype=float)
    single = e0.ndim == 1
    e0 = np.atleast_2d(e0)
    if e0.shape[-1] != 6 or e0.ndim != 2:
        raise ValueError(f"eta0: expected finite values of shape (6,) or (B, 6), got {np.shape(eta0)}")
    if not np.all(np.isfinite(e0)):
        raise ValueError("eta0: contains NaN or inf (expected finite values)")
    if nu0 is not None:
        n0 = np.asarray(nu0, dtype=float)
        try:
            np.broadcast_to(n0, (e0.shape[0], 6))
        except ValueError:
            raise ValueError(f"nu0: expected finite values of shape (6,) or ({e0.shape[0]}, 6), "
                             f"got {n0.shape}") from None
        if not np.all(np.isfinite(n0)):
            raise ValueError("nu0: contains NaN or inf (expected finite values)")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be a positive integer, got {steps!r}")
    check_pose(e0, "eta0")  # the one pose guard: finite, pitch away from +-90 deg
    B = e0.shape[0]
    if isinstance(controller, str) and controller in ("naive", "naive_alpha_paper"):
        ctrl = LyapunovPID.naive("paper" if controller == "naive_alpha_paper" else "corrected")
    elif isinstance(controller, (str, Path)):
        ctrl = load_policy(controller)
    else:
        ctrl = controller
    if not hasattr(ctrl, "kernel"):
        raise ValueError(f"controller: expected 'naive', a policy path or a controller object, got {controller!r}")
    ep = sample_episodes(scenario, B, int(steps), plant.n_thrusters, np.random.default_rng(seed),
                         CONTROL_DT, eta0=e0)
    if nu0 is not None:
        ep = Episodes(**{**ep.__dict__, "nu0": np.broadcast_to(np.asarray(nu0, float), (B, 6)).copy()})
    r = rollout(plant, ctrl.kernel(B), ep, model=mdl, log=2, substeps=substeps)
    extras = {k: getattr(r, k) for k in ("tau_cmd", "action", "alpha", "V", "V_dot", "V_next",
                                         "margins", "lmin_PQ", "paper_ok")}
    extras["cost"] = r.cost
    extras["diverged_step"] = r.diverged_step
    if single:
        extras = {k: v[0] for k, v in extras.items()}
        return Trajectory(t=r.t, eta=r.eta[0], nu=r.nu[0], extras=extras)
    return Trajectory(t=r.t, eta=r.eta, nu=r.nu, extras=extras)
