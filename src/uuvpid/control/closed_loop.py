"""The compiled closed loop: controller, thrusters, RK4 plant and the Lyapunov metrics, per step.

`rollout` runs B episodes of T control steps (in threads over slices of the batch); `LoopStepper`
steps B closed loops one control step at a time with the controller's action given from Python;
`WrenchStepper` steps B vehicles whose body wrench or thruster forces come from Python (a
controller written in Python: LQR, MPC). The compiled step itself, written once, is in
`uuvpid.control.loop_kernels` (measure, pose filter, controller, metrics, thruster manager on the
model, plant period, divergence check); cost += sum_i m_i e_i^2 / sum_i m_i per step (true
state, angles wrapped; m = the controller's dof_mask, all ones: 1/6 sum_i e_i^2).

Log levels: 0 = cost only (training), 1 = + states, wrench commands and actions, 2 = + metrics.

Divergence is a result, not a crash. Before the first step and after every control period the true
state is checked against the bounds below (`state_within_bounds`); a state outside them (or any
NaN/inf) is never given to the controller or the Lyapunov metrics (no eigvalsh or inv on it). The
episode then stops: ``diverged_step`` records the index d of that state in ``eta`` (0 = the initial
state; d = k + 1 when control period k produced it), every log entry from there on is NaN
(``eta[d:]``, ``nu[d:]``, the per-step logs of steps >= d, and ``V_next[d - 1]``, which would be V of
the bad state; the flags are False) and the cost is +inf. The other episodes of the batch carry on.

- ``POSITION_MAX`` = 1e4 m on |x|, |y|, |z|;
- ``VELOCITY_MAX`` = 1e3 (m/s, rad/s) on every |nu_i|;
- ``PITCH_MAX`` = pi/2 - 1e-3 rad on |theta|: the Euler angles (and J, J^-1, M_eta) are singular at
  cos(theta) = 0, and the unwrapped pitch can only pass pi/2 through that singularity;
  1e-3 rad is the 0.06 deg of the up-front check of `simulate_closed_loop`;
- ``ANGLE_MAX`` = 1e4 rad (about 1600 turns) on the unwrapped |phi| and |psi|.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from .._jit import (
    ROLLOUT_PARALLEL_MIN,
    STEP_PARALLEL_MIN,
    parallel_batch,
    run_in_threads,
)
from ..constants import CONTROL_DT, DEFAULT_SUBSTEPS, N_ACTION
from ..physics.scenarios import Episodes
from .loop_kernels import (
    ANGLE_MAX,
    PITCH_MAX,
    POSITION_MAX,
    VELOCITY_MAX,
    LoopRows,
    Noise,
    Plants,
    StepOut,
    _loop_step,
    _loop_step_serial,
    _make_logs,
    _make_scratch,
    _rollout,
    _state_ok,  # noqa: F401  (the kernels' names that tests and benchmarks use)
    _wrench_step,
    _wrench_step_serial,
)
from .warmup import compile_closed_loop

__all__ = [
    "ANGLE_MAX",
    "PITCH_MAX",
    "POSITION_MAX",
    "VELOCITY_MAX",
    "LoopState",
    "LoopStepper",
    "RolloutLog",
    "WrenchStepper",
    "plant_bank",
    "rollout",
    "state_within_bounds",
]


def state_within_bounds(eta, nu) -> np.ndarray:
    """Whether each state (..., 6), (..., 6) is finite and within the divergence bounds, (...,) bool.

    The NumPy twin of the compiled check of `rollout` and `LoopStepper`.
    """
    eta, nu = np.asarray(eta, dtype=float), np.asarray(nu, dtype=float)
    with np.errstate(invalid="ignore"):
        return (
            np.all(np.abs(nu) <= VELOCITY_MAX, axis=-1)
            & np.all(np.abs(eta[..., :3]) <= POSITION_MAX, axis=-1)
            & (np.abs(eta[..., 4]) <= PITCH_MAX)
            & (np.abs(eta[..., 3]) <= ANGLE_MAX)
            & (np.abs(eta[..., 5]) <= ANGLE_MAX)
        )


@dataclass
class RolloutLog:
    """What a closed-loop rollout of B episodes of T steps returns.

    Attributes
    ----------
    cost : (B,)      sum over the T steps of 1/6 sum_i e_i^2 (true state) [m^2, rad^2]
    eta, nu : (B, T + 1, 6) true states at t = 0, dt, ..., T dt  (log >= 1)
    tau_cmd : (B, T, 6)  body wrench commands [N, N m]         (log >= 1)
    thrust : (B, T, n)  saturated force commands of the thrusters [N]: the model's allocation of
        tau_cmd, plus actuator noise, clipped to the model's limits  (log >= 1)
    action : (B, T, 19)  applied LB actions (NaN for fixed gains)  (log >= 1)
    alpha : (B, T)                                              (log >= 1)
    V, V_dot, V_next : (B, T)  V(x_k; g_k), frozen V_dot, V(x_{k+1}; g_k)  (log >= 2)
    margins : (B, T, 5)  c1..c5                                 (log >= 2)
    lmin_PQ : (B, T, 2)  lmin sym(P) of V and lmin(Q) of the local V_dot form (diagnostics)
    paper_ok : (B, T) bool  all 19 parameters > 0               (log >= 2)
    diverged_step : (B,) int64  index in ``eta`` of the first state outside the divergence bounds
        (module docstring), -1 if the episode did not diverge; the logs are NaN from there on and
        the cost is +inf
    """

    cost: np.ndarray
    dt: float
    eta: np.ndarray | None = None
    nu: np.ndarray | None = None
    tau_cmd: np.ndarray | None = None
    thrust: np.ndarray | None = None
    action: np.ndarray | None = None
    alpha: np.ndarray | None = None
    V: np.ndarray | None = None
    V_dot: np.ndarray | None = None
    V_next: np.ndarray | None = None
    margins: np.ndarray | None = None
    lmin_PQ: np.ndarray | None = None
    paper_ok: np.ndarray | None = None
    diverged_step: np.ndarray | None = None

    def logged(self, name: str) -> np.ndarray:
        """The field ``name``, or a ValueError saying which log level records it."""
        value = getattr(self, name)
        if value is None:
            raise ValueError(f"{name} was not logged: rollout(..., log=2) records every field")
        return value

    @property
    def diverged(self) -> np.ndarray:
        """Which episodes diverged, (B,) bool."""
        return np.asarray(self.diverged_step) >= 0

    @property
    def t(self) -> np.ndarray:
        """Sample times of ``eta``/``nu`` [s]."""
        return np.arange(self.logged("eta").shape[1]) * self.dt

    @property
    def V_dot_fd_frozen(self) -> np.ndarray:
        """[V(x_{k+1}; g_k) - V(x_k; g_k)] / dt, (B, T)."""
        return (self.logged("V_next") - self.logged("V")) / self.dt

    @property
    def V_dot_fd_realized(self) -> np.ndarray:
        """[V(x_{k+1}; g_{k+1}) - V(x_k; g_k)] / dt, (B, T - 1)."""
        return np.asarray(np.diff(self.logged("V"), axis=1) / self.dt)

    @property
    def state_stable(self) -> np.ndarray:
        """V > 0 and V_dot < 0 per step, (B, T) bool."""
        return np.asarray((self.logged("V") > 0) & (self.logged("V_dot") < 0))

    @property
    def fd_sign_agreement(self) -> float:
        """Fraction of steps where the analytic V_dot and FD_frozen have the same sign."""
        return float(np.mean(np.sign(self.logged("V_dot")) == np.sign(self.V_dot_fd_frozen)))

    @property
    def rigorous_ok(self) -> np.ndarray:
        """All five margins > RIGOROUS_TOL per step, (B, T) bool."""
        from .lyapunov import RIGOROUS_TOL

        return np.asarray(np.all(self.logged("margins") > RIGOROUS_TOL, axis=-1))


def plant_bank(plant, episodes: Episodes, model=None) -> tuple:
    """The plants of a batch as the closed loop's kernels take them: (bank, index (B, 2), event
    (B,)). ``bank`` stacks the distinct vehicles (`uuvpid.physics.vehicle.stack_kernels`; row 0
    is ``plant``), episode b simulates row index[b, 0] before control step event[b] and row
    index[b, 1] from it on (event -1: no change). Without ``episodes.plants`` every episode
    simulates ``plant``. Every vehicle must have as many thrusters as ``model`` (the controller's
    thruster manager computes their set-points)."""
    from ..physics.vehicle import stack_kernels

    B = episodes.batch
    if episodes.plants is None and (model is None or model.n_thrusters == plant.n_thrusters):
        if "_bank" not in plant.__dict__:  # one vehicle: made once per Vehicle (read only)
            object.__setattr__(plant, "_bank", stack_kernels([plant.kernel()]))
        return Plants(
            plant.__dict__["_bank"],
            np.zeros((B, 2), np.int64),
            np.full(B, -1, np.int64),
        )
    n = (plant if model is None else model).n_thrusters
    vehicles, rows = [plant], {id(plant): 0}
    idx = np.zeros((B, 2), np.int64)
    event = np.full(B, -1, np.int64)

    def row(v, where: str) -> int:
        if v.n_thrusters != n:
            raise ValueError(f"{where}: {v.n_thrusters} thrusters, the controller's model has {n}")
        if id(v) not in rows:
            rows[id(v)] = len(vehicles)
            vehicles.append(v)
        return rows[id(v)]

    if plant.n_thrusters != n:
        raise ValueError(f"plant: {plant.n_thrusters} thrusters, the controller's model has {n}")
    for b, s in enumerate(episodes.plants or ()):
        idx[b, 0] = row(s.plant, f"episodes.plants[{b}].plant")
        idx[b, 1] = idx[b, 0] if s.after is None else row(s.after, f"episodes.plants[{b}].after")
        event[b] = s.event_step
    return Plants(stack_kernels([v.kernel() for v in vehicles]), idx, event)


_SCRATCH = threading.local()  # each thread's work arrays, by thruster count


def _thread_scratch(n_thr: int) -> tuple:
    """This thread's (`loop_kernels.Scratch`, rotor decays (2, 2 n_sub + 2, n) are per call)
    scratch, made once per thread and thruster count: `_rollout` sets up what an episode needs
    at its start, so reuse changes no bit."""
    if not hasattr(_SCRATCH, "by_shape"):
        _SCRATCH.by_shape = {}
    cache = _SCRATCH.by_shape
    if n_thr not in cache:
        cache[n_thr] = _make_scratch(n_thr)
    return cache[n_thr]


def _noise(episodes: Episodes) -> Noise:
    """The episodes' disturbances as the kernels take them (C-contiguous)."""
    c = np.ascontiguousarray
    return Noise(
        c(episodes.sensor), c(episodes.sensor_nu), c(episodes.actuator), c(episodes.current),
        c(episodes.action_noise),
    )  # fmt: skip


def rollout(
    plant,
    controller_kernel,
    episodes: Episodes,
    *,
    model=None,
    log: int = 1,
    dt: float = CONTROL_DT,
    substeps: int = DEFAULT_SUBSTEPS,
) -> RolloutLog:
    """Run B closed-loop episodes in compiled code.

    Parameters
    ----------
    plant : Vehicle
        The simulated vehicle.
    controller_kernel : ControllerKernel
        From ``controller.kernel(B)`` (`uuvpid.control.controllers`).
    episodes : Episodes
        Initial states and pre-drawn disturbances, batch B, T steps.
    model : Vehicle, optional
        The controller's model (defaults to the plant): its gain map, feed-forward and its
        thruster manager (allocation, limits, rotor set-points).
    log : int
        0 cost only, 1 + trajectories, 2 + Lyapunov metrics.

    ``episodes.plants`` (one `PlantSchedule` per episode), when given, replaces ``plant`` episode
    by episode (the plant's data of each episode and its scheduled change).

    Returns
    -------
    RolloutLog
        An episode whose state leaves the divergence bounds (module docstring) stops there:
        ``diverged_step`` says where, its logs are NaN from there on and its cost is +inf.
    """
    if log not in (0, 1, 2):
        raise ValueError(f"log must be 0, 1 or 2, got {log}")
    model = plant if model is None else model
    if plant.n_thrusters == 0:
        raise ValueError(
            f"vehicle {plant.name!r} has no thrusters: the closed loop needs them "
            "(use simulate_open_loop to apply a body wrench directly)"
        )
    B, T = episodes.batch, episodes.steps
    if episodes.actuator.shape[2] != plant.n_thrusters:
        raise ValueError(
            f"episodes: drawn for {episodes.actuator.shape[2]} thrusters, the plant has {plant.n_thrusters}"
        )
    if controller_kernel.member.shape != (B,):
        raise ValueError(
            f"controller kernel built for batch {controller_kernel.member.shape[0]}, episodes have {B}"
        )

    n_thr, n_sub = plant.n_thrusters, int(substeps)
    logs = _make_logs(B, T, n_thr, log)
    cost = np.empty(B)
    diverged_step = np.empty(B, np.int64)
    c = np.ascontiguousarray
    eta0, nu0, noise = c(episodes.eta0), c(episodes.nu0), _noise(episodes)
    plants, mk = plant_bank(plant, episodes, model), model.kernel()
    ck = controller_kernel

    def run(lo: int, hi: int) -> None:
        s = _thread_scratch(n_thr)
        decays = np.empty((2, 2 * n_sub + 2, n_thr))
        _rollout(
            plants,
            mk,
            ck,
            eta0,
            nu0,
            noise,
            float(dt),
            n_sub,
            int(log),
            logs,
            cost,
            diverged_step,
            s,
            decays,
            lo,
            hi,
        )

    compile_closed_loop()  # on a cold cache, on two cores (docs/architecture.md §8)
    # contiguous slices of the batch in threads (docs/architecture.md §6, §7)
    run_in_threads(run, B, ROLLOUT_PARALLEL_MIN)
    names = dict(tau="tau_cmd", Vdot="V_dot", Vnext="V_next", diag="lmin_PQ", paper="paper_ok")
    return RolloutLog(
        cost=cost,
        dt=dt,
        diverged_step=diverged_step,
        **{names.get(k, k): v for k, v in logs._asdict().items() if v.size},
    )


# ---------------------------------------------------------------------------------------------
# Step-by-step loops driven from Python


@dataclass(frozen=True)
class LoopState:
    """The stepped state of a `LoopStepper` of batch B (arrays are copies, owned by the state).

    Attributes
    ----------
    eta, nu : ndarray, shape (B, 6)
        True pose (m, rad; angles not wrapped) and body velocity (m/s, rad/s); NaN on a row that
        has diverged.
    omega : ndarray, shape (B, n)
        Rotor speeds of the n thrusters [rad/s].
    integral : ndarray, shape (B, 6)
        The controller's integral I of e = wrap(eta_d - eta) (m s, rad s).
    k : int
        Index of the next control step in the stepper's episodes (0 right after `reset`).
    diverged_step : ndarray of int64, shape (B,), optional
        As `LoopStepper.diverged_step`; None means every row is running (all -1).
    eta_hat, nu_prev : ndarray, shape (B, 6), optional
        The pose filter's estimate and the previous measured nu (control/pose_filter.py); None
        (or NaN rows of eta_hat) starts the filter afresh at the next step.
    """

    eta: np.ndarray
    nu: np.ndarray
    omega: np.ndarray
    integral: np.ndarray
    k: int = 0
    diverged_step: np.ndarray | None = None
    eta_hat: np.ndarray | None = None
    nu_prev: np.ndarray | None = None


def _copy(state, name: str, shape: tuple, dtype=float, default=None) -> np.ndarray:
    """A C-contiguous copy of state.<name> of the given shape (the compiled steps update it in
    place), or ``default`` if the field is None."""
    v = getattr(state, name)
    if v is None and default is not None:
        return np.full(shape, default, dtype=dtype)
    a = np.array(v, dtype=dtype, order="C")
    if a.shape != shape:
        raise ValueError(f"state.{name}: expected shape {shape}, got {a.shape}")
    return a


class _Stepper:
    """What `LoopStepper` and `WrenchStepper` share: episodes, plants, state rows, divergence."""

    def __init__(self, plant, batch: int, model, dt: float, substeps: int):
        self.plant, self.model = plant, plant if model is None else model
        if self.plant.n_thrusters != self.model.n_thrusters:
            raise ValueError(
                f"model: {self.model.n_thrusters} thrusters, the plant has {self.plant.n_thrusters}"
            )
        self.batch, self.dt, self.substeps = int(batch), float(dt), int(substeps)
        self.episodes: Episodes | None = None

    def _set(self, state: LoopState, episodes: Episodes | None) -> None:
        ep = self.episodes if episodes is None else episodes
        if ep is None:
            raise RuntimeError("call reset() first, or give the episodes")
        B, n = self.batch, self.plant.n_thrusters
        if ep.batch != B:
            raise ValueError(f"episodes: batch {ep.batch} != {B}")
        rows = LoopRows(
            eta=_copy(state, "eta", (B, 6)),
            nu=_copy(state, "nu", (B, 6)),
            omega=_copy(state, "omega", (B, n)),
            integral=_copy(state, "integral", (B, 6)),
            eta_hat=_copy(state, "eta_hat", (B, 6), default=np.nan),
            nu_prev=_copy(state, "nu_prev", (B, 6), default=0.0),
        )
        d = _copy(state, "diverged_step", (B,), np.int64, default=-1)
        k = state.k
        if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or not 0 <= k <= ep.steps:
            raise ValueError(f"state.k: expected an integer from 0 to {ep.steps}, got {k!r}")
        if ep is not self.episodes:
            self._plants, self._noise = (
                plant_bank(self.plant, ep, self.model),
                _noise(ep),
            )
        self.episodes, self.rows = ep, rows
        self.k, self.diverged_step = int(k), d

    def _state(self) -> LoopState:
        if self.episodes is None:
            raise RuntimeError("call reset() first")
        r = self.rows
        return LoopState(
            eta=r.eta.copy(),
            nu=r.nu.copy(),
            omega=r.omega.copy(),
            integral=r.integral.copy(),
            k=self.k,
            diverged_step=self.diverged_step.copy(),
            eta_hat=r.eta_hat.copy(),
            nu_prev=r.nu_prev.copy(),
        )

    def _start(self, episodes: Episodes) -> None:
        B = self.batch
        zeros = np.zeros((B, 6))
        self._set(
            LoopState(
                episodes.eta0,
                episodes.nu0,
                np.zeros((B, self.plant.n_thrusters)),
                zeros,
            ),
            episodes,
        )

    def _check_step(self) -> None:
        if self.episodes is None:
            raise RuntimeError("call reset() first")
        if self.k >= self.episodes.steps:
            raise RuntimeError(f"episode horizon of {self.episodes.steps} steps reached; reset()")

    eta = property(
        lambda self: self.rows.eta,
        doc="True poses (B, 6) (read only; updated in place).",
    )
    nu = property(lambda self: self.rows.nu, doc="True body velocities (B, 6).")
    omega = property(lambda self: self.rows.omega, doc="Rotor speeds (B, n) [rad/s].")
    integral = property(lambda self: self.rows.integral, doc="The controller's integral (B, 6).")

    def measured(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured (eta, nu) at the current step (B, 6) each."""
        ep = self.episodes
        if ep is None:
            raise RuntimeError("call reset() first")
        return self.rows.eta + ep.sensor[:, self.k], self.rows.nu + ep.sensor_nu[:, self.k]


class LoopStepper(_Stepper):
    """B closed loops advanced one control step at a time, the controller's action given per step.

    The state is the true (eta, nu), the rotor speeds, the controller's integral and the pose
    filter's state (`LoopState`: `get_state` reads it, `set_state` puts the loops in a given one).
    The observation at step k is the LB policy's input x_k = [p, eta, I] (B, 18) on the measured
    state, with I already including dt e_k (as the policy sees it).

    Each step is `uuvpid.control.loop_kernels._control_step`, the step of `rollout`: with the same
    episodes (their ``plants`` included) a controller stepped here gives the rollout's numbers.

    A row whose state leaves the divergence bounds (module docstring) stops: ``diverged_step``
    (B,) records the step (-1 while running; k when the state at step k was already outside,
    k + 1 when step k's period took it out), its state becomes NaN (so is its observation) and
    later steps leave it alone, with NaN outputs.

    The attributes ``eta``, ``nu``, ``omega``, ``integral``, ``k`` and ``diverged_step`` are for
    reading; the compiled step updates them in place.

    Parameters
    ----------
    plant, model : Vehicle
    controller : object with ``kernel(B)``
        `uuvpid.control.controllers.ActionPID`, or ``LyapunovPID.naive()`` whose action is ignored
    batch : int
    dof_mask, filter_gain : optional
        The loop's options (`uuvpid.control.controllers.loop_options`).
    """

    def __init__(
        self,
        plant,
        controller,
        batch: int,
        model=None,
        dt: float = CONTROL_DT,
        substeps: int = DEFAULT_SUBSTEPS,
        *,
        dof_mask=None,
        filter_gain=None,
    ):
        from .controllers import loop_options

        super().__init__(plant, batch, model, dt, substeps)
        self.ck = loop_options(controller.kernel(batch), dof_mask=dof_mask, filter_gain=filter_gain)

    def reset(self, episodes: Episodes) -> np.ndarray:
        """Start the episodes; returns the first observation (B, 18)."""
        self._start(episodes)
        return self.observe()

    def get_state(self) -> LoopState:
        """A copy of the current state (what `set_state` takes back)."""
        return self._state()

    def set_state(self, state: LoopState, episodes: Episodes | None = None) -> None:
        """Put the loops in ``state`` (copied), on ``episodes`` if given, else on the current ones.

        With ``episodes`` this is `reset` from an arbitrary state and without computing the
        observation: step ``state.k`` of those episodes (their noise and current) is the next.
        """
        self._set(state, episodes)

    def observe(self) -> np.ndarray:
        """x = [p, eta, I] (B, 18) on the measured state (p = J^-T M nu); NaN on diverged rows.

        With the pose filter on, eta is the filtered pose of this step (`pose_filter.filter_step`,
        the numpy twin of the step's filter) and I includes dt e of it."""
        from ..physics.kinematics import jacobian_inv, wrap
        from .pose_filter import filter_step

        eta_m, nu_m = self.measured()
        g = self.ck.filter_gain
        if np.any(g < 1.0):
            eta_m = filter_step(self.rows.eta_hat, self.rows.nu_prev, eta_m, nu_m, g, self.dt)
        bad = ~(np.all(np.isfinite(eta_m), axis=1) & np.all(np.isfinite(nu_m), axis=1))
        if bad.any():  # a diverged row (NaN state): computed on zeros, then NaN
            eta_m, nu_m = (
                np.where(bad[:, None], 0.0, eta_m),
                np.where(bad[:, None], 0.0, nu_m),
            )
        e = -np.concatenate([eta_m[:, :3], wrap(eta_m[:, 3:])], axis=1) * self.ck.dof_mask
        p = np.einsum("bji,bj->bi", jacobian_inv(eta_m), nu_m @ self.model.M.T)
        x = np.concatenate([p, eta_m, self.integral + self.dt * e], axis=1)
        x[bad] = np.nan
        return x

    def step(self, actions, metrics: bool = False) -> dict:
        """Apply actions (B, 19) for one control step.

        Returns ``tau_cmd`` (B, 6), ``thrust`` (B, n) (the saturated force commands [N], as
        `RolloutLog.thrust`), ``alpha`` (B,), ``action`` (B, 19) applied, ``paper_ok`` (B,),
        ``diverged`` (B,) bool (the row has diverged, on this step or before), and with
        ``metrics`` also ``V``, ``V_dot``, ``V_next`` (B,) and ``margins`` (B, 5) of this step.
        Rows not controlled on this step (diverged) read NaN (``paper_ok`` False).
        """
        self._check_step()
        a = np.array(actions, dtype=float, copy=True).reshape(self.batch, N_ACTION)
        k, B = self.k, self.batch
        if not np.all(np.isfinite(a[self.diverged_step < 0])):  # diverged rows ignore theirs
            raise ValueError("actions: contains NaN or inf")
        out = StepOut(
            tau=np.full((B, 6), np.nan),
            thrust=np.full((B, self.plant.n_thrusters), np.nan),
            alpha=np.full(B, np.nan),
            paper=np.zeros(B, np.bool_),
            V=np.full(B, np.nan),
            Vdot=np.full(B, np.nan),
            Vnext=np.full(B, np.nan),
            margins=np.full((B, 5), np.nan),
            diag=np.full((B, 2), np.nan),
        )
        # a step is one short parallel region: below STEP_PARALLEL_MIN rows, starting the threads
        # costs more than they save (docs/architecture.md §7)
        kernel = _loop_step if parallel_batch(B, STEP_PARALLEL_MIN) else _loop_step_serial
        kernel(
            *self._plants, self.model.kernel(), self.ck, self.rows, a, self._noise, int(k), self.dt,
            self.substeps, bool(metrics), out, self.diverged_step,
        )  # fmt: skip
        idle = (self.diverged_step >= 0) & (self.diverged_step <= k)  # not controlled on this step
        a[idle] = np.nan
        self.k += 1
        res = {
            "tau_cmd": out.tau,
            "thrust": out.thrust,
            "alpha": out.alpha,
            "paper_ok": out.paper,
            "action": a,
            "diverged": self.diverged_step >= 0,
        }
        if metrics:
            res.update(
                V=out.V,
                V_dot=out.Vdot,
                V_next=out.Vnext,
                margins=out.margins,
                lmin_PQ=out.diag,
            )
        return res


class WrenchStepper(_Stepper):
    """B vehicles stepped one control period at a time by a controller written in Python.

    Per step the command is a body wrench (B, 6) [N, N m], which goes through the controller's
    thruster manager (the MODEL's allocation method, limits and rotor set-points), or the
    thruster forces (B, n) [N] themselves; then the actuator noise, the clip to the model's
    limits, and one control period of each episode's plant (``episodes.plants`` and their
    events honoured). This is `rollout`'s step without the controller (the same compiled
    `_actuate`): replaying a rollout's logged wrench commands reproduces its states and cost.

    The cost is `rollout`'s, sum_k sum_i m_i e_i^2 / sum_i m_i of the true states after each
    step (``dof_mask`` m, default all ones), +inf from a divergence on; a row whose state leaves
    the divergence bounds (module docstring) stops as in `LoopStepper` (``diverged_step``, NaN
    state and outputs).

    Parameters
    ----------
    plant, model : Vehicle
        The simulated vehicle and the controller's model (default: the plant).
    batch : int
    dof_mask : 6 zeros and ones, optional
    """

    def __init__(
        self,
        plant,
        batch: int,
        model=None,
        dt: float = CONTROL_DT,
        substeps: int = DEFAULT_SUBSTEPS,
        *,
        dof_mask=None,
    ):
        from .controllers import FixedWrench, loop_options

        super().__init__(plant, batch, model, dt, substeps)
        self.dof_mask = loop_options(FixedWrench().kernel(batch), dof_mask=dof_mask).dof_mask
        self.cost = np.zeros(self.batch)

    def reset(self, episodes: Episodes) -> tuple[np.ndarray, np.ndarray]:
        """Start the episodes (rotors at rest, cost 0); returns the measured (eta, nu) (B, 6)."""
        self._start(episodes)
        self.cost = np.zeros(self.batch)
        self.cost[~state_within_bounds(self.eta, self.nu)] = np.inf
        return self.measured()

    def get_state(self) -> tuple[LoopState, np.ndarray]:
        """A copy of (the state, the cost so far (B,))."""
        return self._state(), self.cost.copy()

    def set_state(self, state: LoopState, cost=None, episodes: Episodes | None = None) -> None:
        """Put the vehicles in ``state`` (and the cost so far, default 0), on ``episodes`` if given."""
        self._set(state, episodes)
        self.cost = np.zeros(self.batch) if cost is None else np.array(cost, dtype=float).reshape(self.batch)

    def step(self, wrench=None, *, thrust=None) -> dict:
        """One control period with body wrenches ``wrench`` (B, 6) or thruster forces ``thrust``
        (B, n) (exactly one of the two).

        Returns ``thrust`` (B, n) the applied saturated forces [N]; ``eta``, ``nu`` (B, 6) the true
        state after the period; ``eta_m``, ``nu_m`` (B, 6) its measurement (the sensor noise of
        the next step); ``cost`` (B,) so far; ``diverged`` (B,) bool. Diverged rows read NaN.
        """
        self._check_step()
        if (wrench is None) == (thrust is None):
            raise ValueError("give exactly one of wrench (B, 6) and thrust (B, n)")
        B, n, k = self.batch, self.plant.n_thrusters, self.k
        given = thrust is not None
        name, width = ("thrust", n) if given else ("wrench", 6)
        try:
            cmd = np.array(np.broadcast_to(np.asarray(thrust if given else wrench, dtype=float), (B, width)))
        except ValueError:
            raise ValueError(f"{name}: expected shape ({B}, {width})") from None
        if not np.all(np.isfinite(cmd[self.diverged_step < 0])):
            raise ValueError(f"{name}: contains NaN or inf")
        out = np.full((B, n), np.nan)
        kernel = _wrench_step if parallel_batch(B, STEP_PARALLEL_MIN) else _wrench_step_serial
        kernel(
            *self._plants, self.model.kernel(), self.dof_mask, self.rows, cmd, given, self._noise, int(k),
            self.dt, self.substeps, (out, self.cost), self.diverged_step,
        )  # fmt: skip
        self.k += 1
        eta_m, nu_m = self.measured()
        return {
            "thrust": out,
            "eta": self.eta.copy(),
            "nu": self.nu.copy(),
            "eta_m": eta_m,
            "nu_m": nu_m,
            "cost": self.cost.copy(),
            "diverged": self.diverged_step >= 0,
        }
