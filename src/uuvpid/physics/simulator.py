"""Fixed-step RK4 integration of the plant, one control period at a time, for a batch of vehicles.

A control period (0.05 s, 20 Hz) is split into ``substeps`` RK4 steps. Within the period the
thruster set-points are held; the rotor speeds follow their first-order lag in closed form, so the
thrust is exact at every RK4 stage time, and the current is held constant (docs/vehicle_model.md §10).

DEFAULT_SUBSTEPS = 2 (h = 0.025 s) keeps the open-loop error against scipy's DOP853 at rtol 1e-10
below 1e-5 over 20 s (tests/test_physics.py measures it).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numba import prange
from numpy.typing import ArrayLike

from .._jit import ROLLOUT_PARALLEL_MIN, STEP_PARALLEL_MIN, njit, parallel_batch, twins
from ..constants import CONTROL_DT, DEFAULT_SUBSTEPS
from .dynamics import _rhs
from .kinematics import as_batch, broadcast, check_pose
from .scenarios import Episodes, Scenario
from .thrusters import _command, _decay, _lag_decayed, _wrench_decayed
from .vehicle import VehicleKernel, VehicleLike, load_vehicle

__all__ = [
    "CONTROL_DT",
    "DEFAULT_SUBSTEPS",
    "BatchSimulator",
    "SimulatorState",
    "Trajectory",
    "simulate_open_loop",
]


# ---------------------------------------------------------------------------------------------
# Compiled kernels (one vehicle; the workspace ``ws`` (N_WS, 6), ``J`` (6, 6), ``R`` (3, 3) is scratch)

# Rows of the plant's workspace ``ws`` (N_WS, 6) (docs/architecture.md §4, the workspace table):
WS_KE = 0  # 0..3: the RK4 stages' eta derivatives k1..k4
WS_KN = 4  # 4..7: the RK4 stages' nu derivatives
WS_ETA_T = 8  # the stage's trial eta
WS_NU_T = 9  # the stage's trial nu
WS_TAU0 = 10  # the thrusters' wrench at the start of a substep
WS_TAUH = 11  # ... at its midpoint
WS_WORK = 12  # 12..15: nu_dot's work rows (nu_r, rhs, tmp, R^T v_c)
WS_TAU1 = 16  # ... at its end (the next substep's start)
N_WS = 17


@njit
def _new_workspace():
    return np.empty((N_WS, 6)), np.empty((6, 6)), np.empty((3, 3))


@njit(nrt=False, inline="always")
def _bank_row(bank, p):
    """Vehicle p of a bank of vehicle kernels (`uuvpid.physics.vehicle.stack_kernels`) as a
    `VehicleKernel` of views: the same types as a single vehicle's kernel, nothing copied."""
    return VehicleKernel(
        bank.M[p],
        bank.M_inv[p],
        bank.M_rb[p],
        bank.M_a[p],
        bank.D_lin[p],
        bank.D_lin_full[p],
        bank.D_quad[p],
        bank.W[p],
        bank.B[p],
        bank.r_g[p],
        bank.r_b[p],
        bank.allocation[p],
        bank.allocation_pinv[p],
        bank.max_thrust[p],
        bank.time_constant[p],
        bank.rotor_constant[p],
        bank.max_thrust_reverse[p],
        bank.rotor_constant_reverse[p],
        bank.efficiency[p],
        bank.allocation_method[p],
        bank.allocation_weight[p],
        bank.allocation_weighted[p],
        bank.allocation_gram[p],
    )


@njit(nrt=False, inline="always")
def _rk4(vk, eta, nu, tau0, tauh, tau1, v_c, h, ws, J, R):
    """One classical RK4 step of (eta, nu) in place; tau0, tauh, tau1 at t, t + h/2, t + h.

    Inlined into its callers, with `_rhs` inlined once (one call site for the four stages; the
    first stage's trial state is the state itself, copied): a compiled call passes the whole
    VehicleKernel, flattened, as about 160 machine words (docs/architecture.md §6)."""
    ke, kn = ws[WS_KE : WS_KE + 4], ws[WS_KN : WS_KN + 4]
    et, nt, wk = ws[WS_ETA_T], ws[WS_NU_T], ws[WS_WORK : WS_WORK + 4]
    for s in range(4):
        c = 0.5 * h if s < 3 else h
        for i in range(6):  # the stage's trial state (the state itself at the first stage)
            et[i] = eta[i] if s == 0 else eta[i] + c * ke[s - 1, i]
            nt[i] = nu[i] if s == 0 else nu[i] + c * kn[s - 1, i]
        _rhs(vk, et, nt, tau0 if s == 0 else tauh if s < 3 else tau1, v_c, ke[s], kn[s], wk, R)
    for i in range(6):
        eta[i] += h / 6.0 * (ke[0, i] + 2.0 * ke[1, i] + 2.0 * ke[2, i] + ke[3, i])
        nu[i] += h / 6.0 * (kn[0, i] + 2.0 * kn[1, i] + 2.0 * kn[2, i] + kn[3, i])


@njit(nrt=False)
def _period_decays(vk, dt, n_sub, out):
    """The rotor lag's decay exp(-t / T_i) into out (2 n_sub + 2, n) at every time a control
    period evaluates it: t = 0, then (s + 1/2) h and (s + 1) h for each RK4 substep s, then dt
    (h = dt / n_sub). They depend on the vehicle and the period only: computed once per episode,
    they spare 2 n_sub + 2 exponentials per thruster at every step."""
    h = dt / n_sub
    for i in range(out.shape[1]):
        out[0, i] = _decay(vk, i, 0.0)
        for s in range(n_sub):
            out[1 + 2 * s, i] = _decay(vk, i, (s + 0.5) * h)
            out[2 + 2 * s, i] = _decay(vk, i, (s + 1.0) * h)
        out[2 * n_sub + 1, i] = _decay(vk, i, dt)


@njit
def _new_decays(vk, dt, n_sub):
    """`_period_decays` in a new array."""
    out = np.empty((2 * n_sub + 2, vk.allocation.shape[1]))
    _period_decays(vk, dt, n_sub, out)
    return out


@njit(nrt=False)
def _thruster_period(vk, eta, nu, omega, omega_cmd, v_c, dt, n_sub, ws, J, R, decays):
    """Advance (eta, nu, omega) in place over one control period with rotor set-points omega_cmd;
    ``decays`` is `_period_decays` of (vk, dt, n_sub).

    One compiled function: the thrust (`_wrench_decayed`), RK4 (`_rk4`), the state derivative
    (`_rhs`, `_nu_dot_R`) are inlined into it, so a period makes one call that passes the vehicle
    instead of 24 (docs/architecture.md §6)."""
    h = dt / n_sub
    tau0, tauh, t0 = ws[WS_TAU0], ws[WS_TAUH], ws[WS_TAU1]  # rows _rk4 leaves alone
    _wrench_decayed(vk, omega, omega_cmd, decays[0], t0)
    for s in range(n_sub):
        for i in range(6):
            tau0[i] = t0[i]
        _wrench_decayed(vk, omega, omega_cmd, decays[1 + 2 * s], tauh)
        _wrench_decayed(vk, omega, omega_cmd, decays[2 + 2 * s], t0)
        _rk4(vk, eta, nu, tau0, tauh, t0, v_c, h, ws, J, R)
    _lag_decayed(omega, omega_cmd, decays[2 * n_sub + 1])


def _step_rows(vk, eta, nu, omega, tau_cmd, f_noise, v_c, dt, n_sub):
    """Allocate, saturate and integrate one control period for each of B vehicles (in place).

    One body, two entry points (`_step_batch` parallel, `_step_batch_serial`; `uuvpid._jit.twins`):
    numba runs ``prange`` as ``range`` in the serial one."""
    decays = _new_decays(vk, dt, n_sub)
    for b in prange(eta.shape[0]):
        ws, J, R = _new_workspace()
        omega_cmd = np.empty(omega.shape[1])
        _command(vk, tau_cmd[b], f_noise[b], omega_cmd)
        _thruster_period(vk, eta[b], nu[b], omega[b], omega_cmd, v_c[b], dt, n_sub, ws, J, R, decays)


_step_batch, _step_batch_serial = twins(_step_rows, "_step_batch", "_step_batch_serial")


def _open_loop_rows(vk, eta, nu, tau, n_steps, h, out_eta, out_nu):
    """RK4 with a constant body wrench and no current; samples every step (`twins`: `_open_loop`
    parallel, `_open_loop_serial`)."""
    for b in prange(eta.shape[0]):
        zero = np.zeros(3)
        ws, J, R = _new_workspace()
        e, v = eta[b].copy(), nu[b].copy()
        out_eta[b, 0] = e
        out_nu[b, 0] = v
        for k in range(n_steps):
            _rk4(vk, e, v, tau[b], tau[b], tau[b], zero, h, ws, J, R)
            out_eta[b, k + 1] = e
            out_nu[b, k + 1] = v


_open_loop, _open_loop_serial = twins(_open_loop_rows, "_open_loop", "_open_loop_serial")


# ---------------------------------------------------------------------------------------------
# Results and the stateful shell


@dataclass
class Trajectory:
    """Sampled states of one or more episodes.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times [s].
    eta : ndarray, shape (..., T, 6)
        True pose (NED m, rad; angles not wrapped).
    nu : ndarray, shape (..., T, 6)
        True body velocity (m/s, rad/s).
    extras : dict[str, ndarray]
        Per-step logs (e.g. ``tau_cmd``, ``V``, ``V_dot``, ``margins``), each with the batch shape first.
    """

    t: np.ndarray
    eta: np.ndarray
    nu: np.ndarray
    extras: dict = field(default_factory=dict)

    def __getattr__(self, name: str) -> Any:
        extras = self.__dict__.get("extras", {})
        if name in extras:
            return extras[name]
        raise AttributeError(name)

    def save_npz(self, path: str | Path, *, overwrite: bool = True) -> Path:
        """Write all arrays to an .npz file, atomically; returns the path written.

        As with ``np.savez``, ``.npz`` is appended to a name without it (`uuvpid.artifacts.npz_path`);
        ``overwrite=False`` refuses to replace an existing file (`uuvpid.fileio`).
        """
        from ..fileio import atomic_savez, npz_path

        return atomic_savez(
            npz_path(path),
            compressed=True,
            overwrite=overwrite,
            t=self.t,
            eta=self.eta,
            nu=self.nu,
            **self.extras,
        )

    @classmethod
    def load_npz(cls, path: str | Path) -> Trajectory:
        """Read a file written by `save_npz` (a damaged file is one ValueError naming it)."""
        from ..fileio import load_npz

        d = load_npz(path, "trajectory file")
        try:
            return cls(t=d.pop("t"), eta=d.pop("eta"), nu=d.pop("nu"), extras=d)
        except KeyError as exc:
            raise ValueError(f"{path}: not a trajectory file (missing {exc})") from None


MAX_OPEN_LOOP_SAMPLES = 10_000_000  # steps of simulate_open_loop (its output is (..., n + 1, 6))


def _finite_real(x: object) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x)


def _count(x: object) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def simulate_open_loop(
    vehicle: VehicleLike,
    eta0: ArrayLike,
    nu0: ArrayLike | None = None,
    wrench: ArrayLike | None = None,
    duration: float | None = None,
    dt: float = CONTROL_DT / DEFAULT_SUBSTEPS,
    *,
    steps: int | None = None,
) -> Trajectory:
    """Integrate the plant under a constant body wrench (no thrusters, no current) with RK4 at ``dt``.

    The arguments read as `uuvpid.control.simulate.simulate_closed_loop`'s: vehicle, eta0, nu0
    (zero if omitted), then the length, as ``steps`` (samples after the first) or ``duration``.

    Parameters
    ----------
    vehicle : Vehicle or str
    eta0, nu0 : ndarray, shape (..., 6)
        Initial pose (m, rad) and body velocity (m/s, rad/s; zero if omitted).
    wrench : ndarray, shape (..., 6), optional
        Body wrench held constant (N, N m; zero if omitted: the free motion).
    duration, dt : float
        Length and step [s] (dt defaults to the closed loop's RK4 step, 0.025 s); duration must be
        a whole number of steps.
    steps : int, optional
        The length in steps of dt instead of ``duration`` (give one of the two).

    Returns
    -------
    Trajectory
        Samples at t = 0, dt, ..., duration; ``eta``, ``nu`` of shape (..., T, 6).
    """
    v = load_vehicle(vehicle)
    if not _finite_real(dt) or not dt > 0:
        raise ValueError(f"dt: expected a finite number > 0, got {dt!r}")
    if (duration is None) == (steps is None):
        raise ValueError("simulate_open_loop: give the length as one of duration [s] or steps")
    if steps is not None:
        if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 0:
            raise ValueError(f"steps: expected an integer >= 0, got {steps!r}")
        duration = int(steps) * dt
    assert duration is not None  # exactly one of duration and steps is given (checked above)
    nu0 = np.zeros(6) if nu0 is None else nu0
    wrench = np.zeros(6) if wrench is None else wrench
    if not _finite_real(duration) or not duration >= 0:
        raise ValueError(f"duration: expected a finite number >= 0, got {duration!r}")
    n = int(round(duration / dt))
    if abs(n * dt - duration) > 1e-9 * max(1.0, duration):
        raise ValueError(f"duration ({duration}) must be a multiple of dt ({dt})")
    if n > MAX_OPEN_LOOP_SAMPLES:
        raise ValueError(f"duration / dt = {n} steps: at most {MAX_OPEN_LOOP_SAMPLES} are sampled")
    e, lead = check_pose(eta0, "eta0")
    nu, _ = as_batch(broadcast(nu0, lead + (6,), "nu0"), 6, "nu0")
    tau, _ = as_batch(broadcast(wrench, lead + (6,), "wrench"), 6, "wrench")
    out_e = np.empty((e.shape[0], n + 1, 6))
    out_n = np.empty_like(out_e)
    kernel = _open_loop if parallel_batch(e.shape[0], ROLLOUT_PARALLEL_MIN) else _open_loop_serial
    kernel(v.kernel(), e, nu.copy(), tau.copy(), n, float(dt), out_e, out_n)
    t = np.arange(n + 1) * dt
    return Trajectory(t=t, eta=out_e.reshape(lead + (n + 1, 6)), nu=out_n.reshape(lead + (n + 1, 6)))


@dataclass(frozen=True)
class SimulatorState:
    """The stepped state of a `BatchSimulator` of batch B (arrays are copies, owned by the state).

    Attributes
    ----------
    eta, nu : ndarray, shape (B, 6)
        True pose (m, rad; angles not wrapped) and body velocity (m/s, rad/s).
    omega : ndarray, shape (B, n)
        Rotor speeds of the n thrusters [rad/s].
    k : int
        Index of the next control step in the simulator's episodes (0 right after `reset`).
    """

    eta: np.ndarray
    nu: np.ndarray
    omega: np.ndarray
    k: int = 0


class BatchSimulator:
    """B vehicles stepped together at the control period, with per-vehicle disturbance streams.

    The randomness of each episode is drawn at `reset` (see `uuvpid.physics.scenarios.sample_episodes`).
    A controller is any callable ``(eta_measured (B, 6), nu_measured (B, 6)) -> wrench (B, 6)``.
    The true state (``eta``, ``nu``, ``omega``, ``k``: read them, the step updates them in place)
    is also available as a `SimulatorState` copy (`get_state`), and `set_state` puts the
    vehicles in a given one.

    Parameters
    ----------
    vehicle : Vehicle or str
        The plant.
    batch_size : int
    scenario : str or Scenario
    dt : float
        Control period [s].
    substeps : int
        RK4 steps per control period.
    """

    eta: np.ndarray  # (B, 6), set by reset
    nu: np.ndarray  # (B, 6)
    omega: np.ndarray  # (B, n)
    k: int

    def __init__(
        self,
        vehicle: VehicleLike = "rexrov2",
        batch_size: int = 1,
        scenario: str | Scenario = "nominal",
        *,
        dt: float = CONTROL_DT,
        substeps: int = DEFAULT_SUBSTEPS,
    ) -> None:
        from .scenarios import get_scenario

        if not _count(batch_size) or batch_size < 1:
            raise ValueError(f"batch_size: expected an integer >= 1, got {batch_size!r}")
        if not _count(substeps) or substeps < 1:
            raise ValueError(f"substeps: expected an integer >= 1, got {substeps!r}")
        if not _finite_real(dt) or not dt > 0:
            raise ValueError(f"dt: expected a finite number > 0, got {dt!r}")
        self.vehicle = load_vehicle(vehicle)
        if self.vehicle.n_thrusters == 0:
            raise ValueError(
                f"vehicle {self.vehicle.name!r} has no thrusters: BatchSimulator sends "
                "wrenches through them (use simulate_open_loop for a direct wrench)"
            )
        self.batch_size, self.dt, self.substeps = int(batch_size), float(dt), int(substeps)
        self.scenario = get_scenario(scenario)
        self.episodes: Episodes | None = None

    def _episodes(self) -> Episodes:
        if self.episodes is None:
            raise RuntimeError("call reset() first")
        return self.episodes

    def reset(
        self,
        rng: np.random.Generator | int | None = None,
        steps: int = 2000,
        eta0: ArrayLike | None = None,
        nu0: ArrayLike | None = None,
        episodes: Episodes | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Start new episodes: draw ``steps`` control steps of randomness (or use ``episodes``).

        Returns the measured (eta, nu), each (B, 6).
        """
        from .scenarios import sample_episodes

        B = self.batch_size
        e0: np.ndarray | None = None
        v0: np.ndarray | None = None
        if eta0 is not None:
            e, _ = check_pose(eta0, "eta0")
            e0 = broadcast(e.reshape(np.shape(eta0)), (B, 6), "eta0")
        if nu0 is not None:
            v0, _ = as_batch(broadcast(nu0, (B, 6), "nu0"), 6, "nu0")
        if episodes is None:
            if not _count(steps) or steps < 1:
                raise ValueError(f"steps: expected an integer >= 1, got {steps!r}")
            if not (rng is None or isinstance(rng, np.random.Generator) or _count(rng)):
                raise ValueError(f"rng: expected a numpy Generator, an integer seed or None, got {rng!r}")
            try:
                rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
            except ValueError as exc:  # a negative seed
                raise ValueError(f"rng: {exc}") from None
            episodes = sample_episodes(self.scenario, B, int(steps), self.vehicle, rng, self.dt, eta0=e0)
        elif not isinstance(episodes, Episodes):
            raise ValueError(f"episodes: expected an Episodes, got {type(episodes).__name__}")
        elif e0 is not None:
            raise ValueError("eta0: give the initial poses in episodes.eta0, not both")
        if episodes.batch != B:
            raise ValueError(f"episodes: batch {episodes.batch} != batch_size {B}")
        if episodes.actuator.shape[-1] != self.vehicle.n_thrusters:
            raise ValueError(
                f"episodes: actuator noise for {episodes.actuator.shape[-1]} thrusters, "
                f"the vehicle has {self.vehicle.n_thrusters}"
            )
        check_pose(episodes.eta0, "episodes.eta0")
        as_batch(episodes.nu0, 6, "episodes.nu0")
        self.episodes = episodes
        self.eta = episodes.eta0.copy()
        self.nu = episodes.nu0.copy() if v0 is None else v0.copy()
        self.omega = np.zeros((self.batch_size, self.vehicle.n_thrusters))
        self.k = 0
        return self.measure()

    def get_state(self) -> SimulatorState:
        """A copy of the current state (what `set_state` takes back)."""
        self._episodes()
        return SimulatorState(eta=self.eta.copy(), nu=self.nu.copy(), omega=self.omega.copy(), k=self.k)

    def set_state(self, state: SimulatorState) -> None:
        """Put the vehicles in ``state`` (copied) within the current episodes."""
        ep = self._episodes()
        B, n = self.batch_size, self.vehicle.n_thrusters

        def arr(name: str, shape: tuple[int, ...]) -> np.ndarray:
            # a C-contiguous copy of our own: the compiled step updates it in place
            a = np.array(getattr(state, name), dtype=float, order="C")
            if a.shape != shape:
                raise ValueError(f"state.{name}: expected shape {shape}, got {a.shape}")
            return a

        eta, nu, omega = arr("eta", (B, 6)), arr("nu", (B, 6)), arr("omega", (B, n))
        k = state.k
        if not _count(k) or not 0 <= k <= ep.steps:
            raise ValueError(f"state.k: expected an integer from 0 to {ep.steps}, got {k!r}")
        self.eta, self.nu, self.omega, self.k = eta, nu, omega, int(k)

    @property
    def t(self) -> float:
        """Simulated time of the current state [s]."""
        return self.k * self.dt

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured (eta, nu) of the current state: truth plus the scenario's sensor noise."""
        ep = self._episodes()
        return self.eta + ep.sensor[:, self.k], self.nu + ep.sensor_nu[:, self.k]

    def step(self, wrench_cmd: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Send body wrench commands (B, 6) through the thrusters and advance one control period.

        Returns the measured (eta, nu) at the new time.
        """
        ep = self._episodes()
        if self.k >= ep.steps:
            raise RuntimeError(f"episode horizon of {ep.steps} steps reached; reset()")
        tau, _ = as_batch(np.broadcast_to(wrench_cmd, (self.batch_size, 6)), 6, "wrench_cmd")
        # one short parallel region per step: serial below STEP_PARALLEL_MIN (docs/architecture.md §7)
        kernel = _step_batch if parallel_batch(self.batch_size, STEP_PARALLEL_MIN) else _step_batch_serial
        kernel(
            self.vehicle.kernel(),
            self.eta,
            self.nu,
            self.omega,
            tau.copy(),
            np.ascontiguousarray(ep.actuator[:, self.k]),
            np.ascontiguousarray(ep.current[:, self.k]),
            self.dt,
            self.substeps,
        )
        self.k += 1
        return self.measure()

    def run(
        self, controller: Callable[[np.ndarray, np.ndarray], ArrayLike], steps: int | None = None
    ) -> Trajectory:
        """Run ``controller`` for ``steps`` control steps from the current state; true states sampled."""
        ep = self._episodes()
        steps = ep.steps - self.k if steps is None else steps
        if not _count(steps) or not 0 <= steps <= ep.steps - self.k:
            raise ValueError(
                f"steps: expected an integer from 0 to {ep.steps - self.k} "
                f"(the rest of the episode), got {steps!r}"
            )
        eta = np.empty((self.batch_size, steps + 1, 6))
        nu = np.empty_like(eta)
        eta[:, 0], nu[:, 0] = self.eta, self.nu
        t0 = self.t
        m = self.measure()
        for k in range(steps):
            m = self.step(controller(*m))
            eta[:, k + 1], nu[:, k + 1] = self.eta, self.nu
        return Trajectory(t=t0 + np.arange(steps + 1) * self.dt, eta=eta, nu=nu)
