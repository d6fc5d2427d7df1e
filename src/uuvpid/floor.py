"""The thrust-limited floor: an idealised yardstick for controllers, not a controller.

For every episode: the optimal OPEN-LOOP thrust sequence on the plant linearised at rest, under the
thruster limits, and the episode MSE it reaches. It tells how far a controller is from what thrust
saturation allows (docs/tuning.md §4).

Model
-----
State x = [eta, nu] (12), linearised at eta = 0, nu = 0 with zero current (so J(eta) = I):

    x_dot = A x + B_f f + [0; c(t)],   A = [[0, I], [-M^-1 G, -M^-1 D_lin]],   B_f = [0; M^-1 B_thr]

G = dg/deta at rest is the restoring-force stiffness (Fossen 2011, eq. 4.6 linearised); M the
total mass matrix (rigid body + added mass), D_lin the linear damping, B_thr the thruster allocation.
The affine term c_k is the exact nu_dot of `uuvpid.dynamics.state_derivative` at eta = 0, nu = 0,
tau = 0 with the current of step k: the net buoyancy W - B that thrust must hold against, and the
drag (and Munk moment) of the current on the vehicle at rest. f and c are held over each control
period and discretised exactly (`discretize`, matrix exponential of the augmented system):

    x_{k+1} = Ad x_k + Bd f_k + Cd c_k.

Problem: minimise sum_{k=1..H} 1/6 ||eta_k||^2 over f_0 .. f_{H-1}, |f_k,i| <= max_thrust_i; with
eta_k linear in f this is a box-constrained linear least-squares problem, solved by
`scipy.optimize.lsq_linear`. The episode's floor MSE is that sum divided by the episode length T.

Approximations (all idealisations; the floor is a yardstick, not a strict bound on the real plant)
--------------
- linearised at rest (eta = 0, nu = 0: J = I; the current's Jacobian is dropped, its force at rest
  is kept in c_k); no Coriolis terms and no quadratic damping in the dynamics matrix;
- no rotor lag: thrust equals the command, clipped per thruster at its max_thrust;
- zero-order hold at the control period dt (0.05 s) for thrust and current;
- horizon H = min(400, T) control steps, the error after the horizon counted as zero;
- omniscient: the true initial state and the episode's whole current are known in advance;
- sensor and actuator noise ignored (sensor noise cannot affect an omniscient open-loop plan, and
  actuator noise has zero mean).

How it is solved, and why so
----------------------------
Unknowns are scaled to u = f / max_thrust in [-1, 1], residual rows to eta_k / sqrt(6), so that
0.5 ||L u - b||^2 = 1/2 sum_k e2_k; L (6H, nH) stacks the eta-rows of the impulse responses and is
shared by all episodes of a vehicle (only b, the free response, changes).

The full problem (H = 400, six thrusters: 2400 unknowns, 2400 residuals) is slow for every solver
of `lsq_linear` and it is ill-conditioned (cond(L) ~ 2e8): the ZOH-sampled plant has six
transmission zeros at -0.9955 .. -0.9996, so thrust chattering at the Nyquist frequency barely
moves the sampled pose, and the optimum uses it (bang-bang chatter that hides velocity between
samples). Measured on one RexROV2 episode, 2 cores: 'bvls' 93 s (1075 iterations), 'trf' with
lsq_solver='exact' 155 s and not converged after 100 iterations (cost 2x the optimum), 'trf' with
'lsmr' > 5 min. Since the optimal error is over after a few seconds of saturated transient, the
floor solves a SHORT problem and proves it is the long one's optimum up to ``rtol``:

1. horizon H1 (3 s first), with a stiff penalty on the state x_{H1} (it must end at rest at the
   setpoint), by 'bvls' (an active-set method: exact to its KKT tolerance; 'trf' did not converge
   on these problems even at H1 = 60, see above);
2. after H1 the thrust that holds the vehicle at rest exactly, f_k = -B_thr^+ M c_k (clipped), so
   the returned sequence is feasible for the full horizon H; its cost U is evaluated by simulating
   the discrete model over all H steps (this is what ``e2`` and ``mse`` report);
3. a certified lower bound: the optimum over H1 steps without the terminal penalty cannot exceed
   the optimum over H steps (it drops non-negative terms), and weak duality bounds it from below at
   any dual point y: min >= -1/2 ||y||^2 - b.y - ||L^T y||_1. With y = r + delta, where
   L^T delta = (terminal-penalty gradient), the bound is 1/2 ||r||^2 - 1/2 ||delta||^2: tight when
   the terminal state costs nothing, loose (so the next step is taken) when it does;
4. if (U - lower bound) > rtol U, the horizon H1 grows by 1 s and the solve is repeated, up to H,
   where the full problem is solved directly (no terminal penalty).

``mse_lower`` reports that certified lower bound (as an MSE): every episode's floor is exact to
within mse - mse_lower <= rtol mse. With 20 RexROV2 episodes, one solve of H1 = 60 takes about
0.25 s and H1 = 80 about 0.4 s.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg
from scipy.optimize import lsq_linear

from .dynamics import state_derivative
from .vehicle import Vehicle, load_vehicle

__all__ = ["FloorResult", "discretize", "linearize_at_rest", "restoring_stiffness", "thrust_floor"]

# Solve-horizon schedule [s]: the first short horizon and its increment (see the module docstring).
_FIRST_HORIZON_S = 3.5
_HORIZON_STEP_S = 1.0
# Longest short horizon tried before the full one [s]: bvls time grows steeply with it (about
# 0.05 s at 2 s, 0.5 s at 3.5 s, several s beyond 8 s), so past it the floor keeps its best
# certified bracket and warns rather than run for minutes.
_MAX_SOLVE_HORIZON_S = 8.0
# Terminal-state penalty of the short problem, in the residual's units (m): eta_{H1} [m, rad] times
# 10, nu_{H1} [m/s, rad/s] times 100 s. Stiff enough that the hold after H1 costs ~1e-7 of the
# floor; much stiffer only slows bvls down.
_TERMINAL_WEIGHT_ETA = 10.0
_TERMINAL_WEIGHT_NU = 100.0
_SAT_RTOL = 1e-9  # |f| >= (1 - this) max_thrust counts as "at a limit"


def restoring_stiffness(vehicle) -> np.ndarray:
    """Stiffness G = dg/deta of the restoring forces at eta = 0 (Fossen 2011, eq. 4.6), (6, 6).

    Only roll and pitch give restoring forces; g does not depend on x, y, z or psi. Rows: force
    [N] and moment [N m]; columns: per m (zero) and per rad.
    """
    v = load_vehicle(vehicle)
    W, B = v.weight, v.buoyancy
    gx, gy, gz = v.cog * W - v.cob * B  # r_g W - r_b B [N m]
    # g = [(W-B) s_th, -(W-B) c_th s_ph, -(W-B) c_th c_ph, -gy c_th c_ph + gz c_th s_ph,
    #      gz s_th + gx c_th c_ph, -gx c_th s_ph - gy s_th]; at 0: d s_th = d th, d(c_th s_ph) = d ph,
    # and c_th c_ph is stationary.
    G = np.zeros((6, 6))
    G[0, 4] = W - B
    G[1, 3] = -(W - B)
    G[3, 3] = gz
    G[4, 4] = gz
    G[5, 3] = -gx
    G[5, 4] = -gy
    return G


def linearize_at_rest(vehicle) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time linearisation of the plant at rest, with zero current.

    x = [eta, nu] (NED pose m, rad; body velocity m/s, rad/s), input f = thruster forces [N]:

        x_dot = A x + B f (+ the affine term at rest, see the module docstring)
        A = [[0, I], [-M^-1 G, -M^-1 D_lin]],   B = [0; M^-1 B_thr]

    At nu = 0 the Coriolis terms (quadratic in nu) and the quadratic damping (|nu| nu) have zero
    Jacobian, and d(J(eta) nu)/d eta = 0, d(J(eta) nu)/d nu = J(0) = I.

    Parameters
    ----------
    vehicle : Vehicle or str
        A `Vehicle` or a built-in name / TOML path (`uuvpid.vehicle.load_vehicle`).

    Returns
    -------
    A : ndarray, shape (12, 12)
        [1/s, 1/s^2 and 1/s blocks].
    B : ndarray, shape (12, n)
        n = number of thrusters [(m/s^2)/N, (rad/s^2)/N].
    """
    v = load_vehicle(vehicle)
    A = np.zeros((12, 12))
    A[:6, 6:] = np.eye(6)
    A[6:, :6] = -v.M_inv @ restoring_stiffness(v)
    A[6:, 6:] = -v.M_inv @ v.D_lin
    B = np.zeros((12, v.n_thrusters))
    B[6:] = v.M_inv @ v.allocation
    return A, B


def discretize(A, B, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: x_{k+1} = Ad x_k + Bd u_k, u held over [t_k, t_k + dt).

    From the matrix exponential of the augmented system, expm([[A, B], [0, 0]] dt) =
    [[Ad, Bd], [0, I]] (no inverse of A needed: A is singular here).

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    dt : float
        Hold period [s], > 0.

    Returns
    -------
    Ad : ndarray, shape (n, n)
    Bd : ndarray, shape (n, m)
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
    if B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ValueError(f"B: expected shape ({A.shape[0]}, m), got {B.shape}")
    if not (isinstance(dt, (int, float, np.floating)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: expected a finite number > 0, got {dt!r}")
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A
    aug[:n, n:] = B
    Phi = scipy.linalg.expm(aug * float(dt))
    return Phi[:n, :n], Phi[:n, n:]


@dataclass(frozen=True)
class FloorResult:
    """The thrust-limited floor of E episodes (see `thrust_floor`).

    Attributes
    ----------
    mse : ndarray, shape (E,)
        Per-episode floor MSE: sum of ``e2`` over steps 1..H divided by T [m^2, rad^2 mixed].
    e2 : ndarray, shape (E, H)
        Per-step squared error 1/6 ||eta_k||^2, k = 1..H, of the linear trajectory under ``thrust``.
    thrust : ndarray, shape (E, H, n)
        The optimal thrust sequence f_0 .. f_{H-1} [N].
    horizon : int
        H = min(horizon, T) control steps.
    steps : int
        T, the episode length the MSE is averaged over.
    saturated_pct : ndarray, shape (E,)
        % of (step, thruster) pairs of ``thrust`` at a limit.
    mse_lower : ndarray, shape (E,)
        A certified lower bound on the exact optimum's MSE (weak duality; see the module
        docstring): mse_lower <= exact floor <= mse.
    """

    mse: np.ndarray
    e2: np.ndarray
    thrust: np.ndarray
    horizon: int
    steps: int
    saturated_pct: np.ndarray
    mse_lower: np.ndarray

    @property
    def mean_mse(self) -> float:
        """Mean floor MSE over the episodes [m^2, rad^2 mixed]."""
        return float(np.mean(self.mse))


class _Level:
    """The shared matrices of one solve horizon h (scaled units, see the module docstring)."""

    def __init__(self, L: np.ndarray, Tw: np.ndarray | None):
        self.L = L  # (6h, nh) eta rows / sqrt(6)
        self.Tw = Tw  # (12, nh) weighted terminal state, or None for the full problem
        self.w = np.r_[np.full(6, _TERMINAL_WEIGHT_ETA), np.full(6, _TERMINAL_WEIGHT_NU)]
        if Tw is not None:
            self.LT = np.vstack([L, Tw])
            # K with L^T K = Tw^T moves the terminal gradient into the dual point (lower bound)
            self.K = np.linalg.lstsq(L.T, Tw.T, rcond=None)[0]


def _impulse_blocks(Ad: np.ndarray, Bd: np.ndarray, h: int) -> np.ndarray:
    """Ad^d Bd for d = 0 .. h - 1, (h, 12, n): the state d + 1 steps after a unit thrust pulse."""
    out = np.empty((h,) + Bd.shape)
    X = Bd.copy()
    for d in range(h):
        out[d] = X
        X = Ad @ X
    return out


def _level(blocks: np.ndarray, h: int, terminal: bool) -> _Level:
    n = blocks.shape[2]
    L = np.zeros((h, 6, h, n))
    for d in range(h):  # block (k, j) = C Ad^(k-j) Bd for eta_{k+1} from f_j, j <= k
        k = np.arange(d, h)
        L[k, :, k - d, :] = blocks[d, :6]
    L = L.reshape(6 * h, n * h) / math.sqrt(6.0)
    Tw = None
    if terminal:  # x_h from f_j: Ad^(h-1-j) Bd
        w = np.r_[np.full(6, _TERMINAL_WEIGHT_ETA), np.full(6, _TERMINAL_WEIGHT_NU)]
        Tw = (blocks[:h][::-1] * w[None, :, None]).transpose(1, 0, 2).reshape(12, n * h)
    return _Level(L, Tw)


def _dual_bound(L: np.ndarray, b: np.ndarray, y: np.ndarray) -> float:
    """Weak-duality lower bound on min 0.5 ||L u - b||^2 over |u_i| <= 1, along the ray a y, a >= 0.

    For any y: min >= d(y) = -1/2 ||y||^2 - b.y - ||L^T y||_1 (min over u of the Lagrangian
    y.(L u - b) - 1/2 ||y||^2). The best a is s / ||y||^2 with s = -(b.y + ||L^T y||_1), giving
    s^2 / (2 ||y||^2) if s > 0 (at the optimum's residual a = 1 and the bound is the optimum), and
    the trivial bound 0 otherwise.
    """
    s = -float(b @ y + np.abs(L.T @ y).sum())
    yy = float(y @ y)
    return 0.5 * s * s / yy if s > 0 and yy > 0 else 0.0


def _simulate(Ad, Bd, Cd, x0, f, c) -> np.ndarray:
    """States x_0 .. x_H (H + 1, 12) of the discrete model from x0 (12,), f (H, n), c (H, 6)."""
    H = f.shape[0]
    x = np.empty((H + 1, x0.shape[0]))
    x[0] = x0
    u = f @ Bd.T + c @ Cd.T  # (H, 12) input per step
    for k in range(H):
        x[k + 1] = Ad @ x[k] + u[k]
    return x


@lru_cache(maxsize=1)
def _openblas_local_setters() -> tuple:
    """``openblas_set_num_threads_local`` of every OpenBLAS loaded in this process (maybe none).

    Found through /proc/self/maps (Linux); elsewhere, or for another BLAS, the tuple is empty and
    the BLAS keeps its own threading. Read-only discovery, cached: the libraries do not change.
    """
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln.lower() and "/" in ln})
    except OSError:
        return ()
    setters = []
    for p in paths:
        try:
            fn = ctypes.CDLL(p).openblas_set_num_threads_local  # OpenBLAS >= 0.3.27
        except (OSError, AttributeError):
            continue
        fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_int]
        setters.append(fn)
    return tuple(setters)


@contextlib.contextmanager
def _single_threaded_blas():
    """Run BLAS/LAPACK single-threaded inside the block, then restore the previous setting.

    Why: bvls makes hundreds of small LAPACK calls (lstsq of a few hundred columns); a threaded
    OpenBLAS spends them spinning, badly so on a busy machine (one 372 x 360 solve measured 27-60 s
    threaded against 0.7 s single-threaded). The episodes run in parallel threads instead.

    ``openblas_set_num_threads_local`` is thread-local in OpenMP builds of OpenBLAS but sets the
    process-wide count in pthreads builds (the wheels of numpy and scipy). So the caller's thread
    sets and restores it around the whole computation (no race between workers), and each worker
    thread also sets it for itself (`_blas_one_thread`, for OpenMP builds; the pool's threads end
    with the computation). Other threads of the process see single-threaded BLAS meanwhile.
    """
    setters = _openblas_local_setters()
    old = [fn(1) for fn in setters]
    try:
        yield
    finally:
        for fn, o in zip(setters, old):
            fn(o)


def _blas_one_thread() -> None:
    """Single-threaded BLAS for the calling worker thread (see `_single_threaded_blas`)."""
    for fn in _openblas_local_setters():
        fn(1)


def _check_int(value, name: str, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
    return int(value)


def thrust_floor(vehicle, episodes, steps: int | None = None, dt: float = 0.05,
                 horizon: int = 400, *, rtol: float = 1e-4, workers: int | None = None) -> FloorResult:
    """The thrust-limited floor of every episode: best open-loop thrust on the linearised plant.

    See the module docstring for the model, its approximations and how the problem is solved.

    Parameters
    ----------
    vehicle : Vehicle or str
        The plant, or a built-in name / TOML path (`uuvpid.vehicle.load_vehicle`); needs thrusters.
    episodes : Episodes
        Uses ``eta0`` (E, 6) [m, rad], ``nu0`` (E, 6) [m/s, rad/s] and ``current`` (E, T_ep, 3)
        [m/s, NED], held over each control period; the noise arrays are ignored.
    steps : int, optional
        Episode length T (control steps) the MSE is averaged over; default and maximum: the
        episodes' own T_ep.
    dt : float
        Control period [s] (the hold period of thrust and current).
    horizon : int
        Optimisation horizon [control steps]; the floor uses H = min(horizon, T).
    rtol : float
        Accepted relative optimality gap per episode: (mse - mse_lower) <= rtol mse.
    workers : int, optional
        Threads solving episodes in parallel (LAPACK releases the GIL); default: the CPUs available.

    Returns
    -------
    FloorResult

    Raises
    ------
    ValueError
        Invalid argument (the message names it), or a vehicle without thrusters.
    """
    try:
        v = load_vehicle(vehicle)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"vehicle: {exc}") from None
    if not isinstance(v, Vehicle):
        raise ValueError(f"vehicle: expected a Vehicle or a vehicle name, got {vehicle!r}")
    if v.n_thrusters == 0:
        raise ValueError(f"vehicle: {v.name!r} has no thrusters; the floor limits thrust")
    try:
        eta0 = np.asarray(episodes.eta0, dtype=float)
        nu0 = np.asarray(episodes.nu0, dtype=float)
        current = np.asarray(episodes.current, dtype=float)
    except (AttributeError, TypeError, ValueError):
        raise ValueError("episodes: expected an Episodes (eta0, nu0, current arrays)") from None
    if eta0.ndim != 2 or eta0.shape[1] != 6 or eta0.shape[0] < 1:
        raise ValueError(f"episodes: eta0 must have shape (E, 6) with E >= 1, got {eta0.shape}")
    E = eta0.shape[0]
    if nu0.shape != (E, 6):
        raise ValueError(f"episodes: nu0 must have shape ({E}, 6), got {nu0.shape}")
    if current.ndim != 3 or current.shape[0] != E or current.shape[2] != 3 or current.shape[1] < 1:
        raise ValueError(f"episodes: current must have shape ({E}, T, 3), got {current.shape}")
    if not (np.all(np.isfinite(eta0)) and np.all(np.isfinite(nu0)) and np.all(np.isfinite(current))):
        raise ValueError("episodes: eta0, nu0 or current contains NaN or inf")
    T_ep = current.shape[1]
    T = T_ep if steps is None else _check_int(steps, "steps")
    if T > T_ep:
        raise ValueError(f"steps: {T} exceeds the episodes' length {T_ep}")
    H = min(_check_int(horizon, "horizon"), T)
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating)) or not (
            math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: expected a finite number > 0, got {dt!r}")
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float, np.floating)) or not (
            math.isfinite(rtol) and rtol >= 0):
        raise ValueError(f"rtol: expected a finite number >= 0, got {rtol!r}")
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    workers = min(_check_int(workers or 1, "workers"), E)

    n = v.n_thrusters
    fmax = np.array([t.max_thrust for t in v.thrusters])
    A, B = linearize_at_rest(v)
    Bc = np.zeros((12, 6))
    Bc[6:] = np.eye(6)  # c enters nu_dot directly
    Ad, Bdc = discretize(A, np.hstack([B, Bc]), float(dt))
    Bd, Cd = Bdc[:, :n], Bdc[:, n:]
    blocks = _impulse_blocks(Ad, Bd * fmax, H)  # scaled unknowns u = f / fmax

    # affine term c_k at rest with each step's current, and the free response (f = 0) over H steps
    c = state_derivative(v, np.zeros((E * H, 6)), np.zeros(6), np.zeros(6),
                         current=current[:, :H].reshape(E * H, 3))[1].reshape(E, H, 6)
    x0 = np.hstack([eta0, nu0])
    free = np.empty((E, H + 1, 12))
    free[:, 0] = x0
    for k in range(H):
        free[:, k + 1] = free[:, k] @ Ad.T + c[:, k] @ Cd.T
    idle = 0.5 * np.sum(free[:, 1:, :6] ** 2, axis=(1, 2)) / 6.0  # the cost of no thrust at all
    # the thrust that holds x = 0 exactly: Bd f + Cd c = Cd (M^-1 B_thr f + c) = 0
    hold = np.clip(-c @ (v.allocation_pinv @ v.M).T, -fmax, fmax)  # (E, H, n) [N]

    steps_of = lambda sec: max(1, math.ceil(sec / dt - 1e-9))  # noqa: E731
    first = min(H, steps_of(_FIRST_HORIZON_S))
    last = min(H, max(first, steps_of(_MAX_SOLVE_HORIZON_S)))
    horizons = list(range(first, last, steps_of(_HORIZON_STEP_S))) + [last]
    levels: dict[int, _Level] = {}
    lock = threading.Lock()

    def level(h: int) -> _Level:
        with lock:  # built once per horizon, shared by all episodes (only b changes)
            if h not in levels:
                levels[h] = _level(blocks, h, terminal=h < H)
            return levels[h]

    def certified(upper: float, lower: float, e: int) -> bool:
        # relative gap, with an absolute floor far below the cost of no thrust at all (a floor
        # of ~0, e.g. without limits, is then certified by a bound of ~0 of either sign)
        return upper - lower <= rtol * upper + 1e-12 * idle[e]

    def solve(e: int) -> tuple[np.ndarray, float, float]:
        """Thrust (H, n) [N], its cost and a certified lower bound (both 0.5 sum e2), episode e."""
        _blas_one_thread()
        best = None
        for h in horizons:
            lv = level(h)
            b = -free[e, 1:h + 1, :6].ravel() / math.sqrt(6.0)
            max_iter = 20 * n * h  # bvls moves one variable per iteration; ~1x is typical
            if lv.Tw is None:  # the full problem: exact to bvls's KKT tolerance
                res = lsq_linear(lv.L, b, bounds=(-1.0, 1.0), method="bvls", max_iter=max_iter)
                return res.x.reshape(h, n) * fmax, float(res.cost), _dual_bound(lv.L, b, res.fun)
            t = -free[e, h] * lv.w  # the forced response must cancel the free one at step h
            res = lsq_linear(lv.LT, np.concatenate([b, t]), bounds=(-1.0, 1.0), method="bvls",
                             max_iter=max_iter)
            r, s = res.fun[:6 * h], res.fun[6 * h:]  # eta residual, weighted terminal residual
            lower = _dual_bound(lv.L, b, r + lv.K @ s)
            f = np.concatenate([res.x.reshape(h, n) * fmax, hold[e, h:]])
            x = _simulate(Ad, Bd, Cd, x0[e], f, c[e])
            upper = 0.5 * float(np.sum(x[1:, :6] ** 2)) / 6.0
            if best is None or upper - lower < best[1] - best[2]:
                best = (f, upper, lower)
            if certified(upper, lower, e):
                break
        return best

    with _single_threaded_blas():
        if workers > 1:
            with ThreadPoolExecutor(max_workers=workers) as pool:
                out = list(pool.map(solve, range(E)))
        else:
            out = [solve(e) for e in range(E)]

    thrust = np.stack([o[0] for o in out])  # (E, H, n) [N]
    upper = np.array([o[1] for o in out])
    lower = np.array([o[2] for o in out])  # 0.5 sum e2, certified
    bad = [e for e in range(E) if not certified(upper[e], lower[e], e)]
    if bad:
        gap = max((upper[e] - lower[e]) / upper[e] for e in bad)
        warnings.warn(f"thrust_floor: {len(bad)} of {E} episodes not certified to rtol={rtol:g} "
                      f"within a {last}-step solve horizon (largest relative gap {gap:.2g}); "
                      "mse_lower gives their certified lower bound", RuntimeWarning, stacklevel=2)
    # the reported trajectory: the discrete model under the returned thrust, all episodes at once
    x = free[:, 0].copy()
    e2 = np.empty((E, H))
    for k in range(H):
        x = x @ Ad.T + thrust[:, k] @ Bd.T + c[:, k] @ Cd.T
        e2[:, k] = np.mean(x[:, :6] ** 2, axis=1)
    sat = 100.0 * np.mean(np.abs(thrust) >= (1.0 - _SAT_RTOL) * fmax, axis=(1, 2))
    return FloorResult(mse=e2.sum(axis=1) / T, e2=e2, thrust=thrust, horizon=int(H), steps=int(T),
                       saturated_pct=sat, mse_lower=np.maximum(2.0 * lower, 0.0) / T)
