"""Multiloop disk margins of the closed loop linearised at rest (docs/effort_and_margins.md §2).

    lin = linear_controller(controller, model, dt=0.05)     # the compiled law, linearised at rest
    m = disk_margins_at_rest(plant, lin, model=model)       # {"gain_db", "phase_deg", ...}

The loop: the plant linearised at the set-point (eta = 0, nu = 0; `uuvpid.physics.linearize`)
with each thruster's rotor lag as a first-order lag of its thrust, sampled with a zero-order hold
at the control period; the controller linearised at the same point, discrete (its integral is the
loop's I_k = I_{k-1} + dt e_k); the allocation f_cmd = B^+ tau of the controller's model. The loop
is broken at the plant input, the n thruster force commands, and python-control's
``disk_margins`` (balanced, skew 0) gives the multiloop disk margin: the gain factor in
[1/g, g] (``gain_db`` = 20 log10 g) and the phase shift in [-phase, +phase] that every thruster
channel may take at once, independently, before the loop loses stability.

The controller's linearisation is taken from the compiled control law itself (`linear_controller`:
central differences of the first step's wrench command over one-step rollouts from rest), so any
controller of the compiled loop works, whatever its gain map; a controller with another law (an
LQR, say) passes a `LinearController` of its own.

Needs python-control >= 0.10.2 (``disk_margins``) and slycot (its structured singular value for
MIMO loops): the extra ``control``. `margins_available` says whether they are there;
`disk_margins_at_rest` raises ImportError with the install line when not.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..physics.linearize import linearize
from ..physics.scenarios import Episodes
from ..physics.vehicle import load_vehicle

__all__ = [
    "MISSING_MESSAGE",
    "LinearController",
    "closed_loop_at_rest",
    "disk_margins_at_rest",
    "linear_controller",
    "margins_available",
    "margins_of",
    "plant_at_rest",
    "with_pose_filter",
]

MISSING_MESSAGE = "disk margins need python-control >= 0.10.2 with slycot: pip install 'uuvpid[control]'"
# perturbation of the state for the controller's central differences: small against the
# scenario's offsets (1 m, 0.1 rad) so that the gain map's curvature stays below 1e-8 relative,
# large against rounding of wrenches ~1e3 N
_H = 1e-5


@dataclass(frozen=True)
class LinearController:
    """A discrete linear controller from the measurement y = [eta, nu] (12,) to the wrench tau (6,).

    s_{k+1} = A s_k + B y_k,   tau_k = C s_k + D y_k,   period ``dt`` [s]; s has ``A.shape[0]``
    states (the integral state of a PID: 6). Units: tau in N, N m; eta in m, rad; nu in m/s, rad/s.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    name: str = "controller"
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        ns = np.shape(self.A)[0] if np.ndim(self.A) == 2 else -1
        shapes = {"A": (ns, ns), "B": (ns, 12), "C": (6, ns), "D": (6, 12)}
        for k, s in shapes.items():
            a = np.asarray(getattr(self, k), dtype=float)
            if a.shape != s or not np.all(np.isfinite(a)):
                raise ValueError(f"LinearController.{k}: expected finite {s}, got shape {a.shape}")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"LinearController.dt: expected a positive period [s], got {self.dt}")


def margins_available() -> bool:
    """python-control with ``disk_margins`` and slycot importable."""
    try:
        import control
        import slycot  # noqa: F401
    except ImportError:
        return False
    return hasattr(control, "disk_margins")


def _control():
    if not margins_available():
        raise ImportError(MISSING_MESSAGE)
    import control

    return control


def _first_tau(plant, kernel_of, model, dt: float, eta0: np.ndarray, nu0: np.ndarray) -> np.ndarray:
    """The first step's wrench command (B, 6) of one-step rollouts from the states (B, 6)."""
    from ..control.closed_loop import rollout

    B = eta0.shape[0]
    n = plant.n_thrusters
    ep = Episodes(
        eta0=eta0,
        nu0=nu0,
        sensor=np.zeros((B, 2, 6)),
        sensor_nu=np.zeros((B, 2, 6)),
        actuator=np.zeros((B, 1, n)),
        current=np.zeros((B, 1, 3)),
        action_noise=np.zeros((B, 1, 19)),  # a stochastic policy's mean action
    )
    r = rollout(plant, kernel_of(B), ep, model=model, log=1, dt=dt)
    return np.asarray(r.logged("tau_cmd"))[:, 0]


def linear_controller(controller, model, *, dt: float, name: str | None = None) -> LinearController:
    """The compiled control law of ``controller`` linearised at rest (eta = nu = I = 0).

    The first command of an episode is tau_0 = g(eta) + J^T [kp e_0 + ki dt e_0 - kd J nu]
    (docs/lyapunov.md §1, I_0 = dt e_0): its central differences in eta and nu from rest give
    X(dt) = dtau/deta = dg/deta - kp - dt ki and D_nu = dtau/dnu = -kd, and those at the period
    2 dt give ki = (X(dt) - X(2 dt)) / dt (the law uses dt only in the integral). The gains'
    own dependence on the state is multiplied by the zero error at rest, so these are the exact
    Jacobians (to O(h^2)). The discrete controller: s = I_{k-1},

        s_{k+1} = s_k - dt eta_k,   tau_k = ki s_k + X(dt) eta_k + D_nu nu_k.

    Parameters
    ----------
    controller : object with ``kernel(batch)``
        Any controller of the compiled loop (`uuvpid.control.controllers`).
    model : Vehicle or name
        The controller's model (its g(eta) and mass matrix); also the rollouts' plant, which the
        first command does not depend on.
    dt : float
        Control period [s].
    """
    if not callable(getattr(controller, "kernel", None)):
        raise ValueError(
            f"controller {name or type(controller).__name__!r}: not a controller of the compiled loop "
            "(no kernel(batch)); pass a LinearController of its own law"
        )
    v = load_vehicle(model)
    h = _H
    E = np.eye(12) * h
    X = np.concatenate([E, -E])  # (24, 12): +h then -h in each state
    taus = []
    for period in (dt, 2 * dt):
        t = _first_tau(v, controller.kernel, v, period, X[:, :6].copy(), X[:, 6:].copy())
        taus.append(((t[:12] - t[12:]) / (2 * h)).T)  # (6, 12): column j = dtau/dx_j
    J1, J2 = taus
    X1, D_nu = J1[:, :6], J1[:, 6:]
    ki = (X1 - J2[:, :6]) / dt
    A = np.eye(6)
    B = np.concatenate([-dt * np.eye(6), np.zeros((6, 6))], axis=1)
    D = np.concatenate([X1, D_nu], axis=1)
    kd = -D_nu
    lin = LinearController(
        A=A,
        B=B,
        C=ki,
        D=D,
        dt=float(dt),
        name=name or str(getattr(controller, "name", "controller")),
        info={"kd": kd, "ki": ki, "dtau_deta": X1},
    )
    gain = float(np.min(controller.kernel(1).filter_gain))
    return with_pose_filter(lin, gain) if gain < 1.0 else lin


def with_pose_filter(lin: LinearController, gain: float) -> LinearController:
    """``lin`` reading the pose filter's estimate instead of the measured pose (in series).

    The first command of a rollout does not see the filter (it starts at the measurement), so
    `linear_controller` differentiates the law alone and adds the filter here, linearised at
    rest (J = I; docs/pose_filter.md §1): with z = [eta_hat_{k-1}, nu_{k-1}] and a = 1 - l,

        eta_hat_k = a eta_hat_{k-1} + a dt/2 nu_{k-1} + l eta_k + a dt/2 nu_k,

    the law's input [eta_hat_k, nu_k] = Cy z + Dy y_k, and the series connection has the states
    [s, z] (ns + 12).
    """
    l, dt, a = float(gain), lin.dt, 1.0 - float(gain)
    I6, Z6 = np.eye(6), np.zeros((6, 6))
    Cf = np.hstack([a * I6, 0.5 * a * dt * I6])  # eta_hat from z
    Df = np.hstack([l * I6, 0.5 * a * dt * I6])  # eta_hat from y = [eta_m, nu_m]
    Af = np.vstack([Cf, np.zeros((6, 12))])  # z' = [eta_hat, nu]
    Bf = np.vstack([Df, np.hstack([Z6, I6])])
    Cy = np.vstack([Cf, np.zeros((6, 12))])
    Dy = np.vstack([Df, np.hstack([Z6, I6])])
    ns = lin.A.shape[0]
    A = np.block([[lin.A, lin.B @ Cy], [np.zeros((12, ns)), Af]])
    B = np.vstack([lin.B @ Dy, Bf])
    C = np.hstack([lin.C, lin.D @ Cy])
    return LinearController(
        A=A, B=B, C=C, D=lin.D @ Dy, dt=dt, name=lin.name, info={**lin.info, "filter_gain": l}
    )


def plant_at_rest(plant, *, dt: float):
    """The plant at rest from the n thruster force commands to y = [eta, nu], sampled at dt.

    x = [eta, nu, f] (12 + n): the rigid-body linearisation (`uuvpid.physics.linearize`, thruster
    input) driven by the produced thrusts f, each a first-order lag T_i f_dot = f_cmd - f of its
    command (the small-signal form of the rotor lag, docs/effort_and_margins.md §2; a thruster
    with T_i = 0 passes its command through), times its ``efficiency`` when the vehicle has one.
    Zero-order hold at dt (the command is held over the control period).

    Returns
    -------
    (Ad, Bd, Cd) : ndarray, shapes (12 + n, 12 + n), (12 + n, n), (12, 12 + n)
    """
    from scipy.linalg import expm

    v = load_vehicle(plant)
    n = v.n_thrusters
    A, Bf = linearize(v, np.zeros(6), np.zeros(6), input="thrusters")
    eff = np.array([float(getattr(t, "efficiency", 1.0)) for t in v.thrusters])
    Bf = Bf * eff[None, :]
    T = np.array([t.time_constant for t in v.thrusters], dtype=float)
    lag = T > 0
    Ac = np.zeros((12 + n, 12 + n))
    Bc = np.zeros((12 + n, n))
    Ac[:12, :12] = A
    Ac[:12, 12:] = Bf * lag[None, :]
    Bc[:12, :] = Bf * (~lag)[None, :]
    idx = np.flatnonzero(lag)
    Ac[12 + idx, 12 + idx] = -1.0 / T[idx]
    Bc[12 + idx, idx] = 1.0 / T[idx]
    # ZOH: exp([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]
    big = np.zeros((12 + 2 * n, 12 + 2 * n))
    big[: 12 + n, : 12 + n] = Ac
    big[: 12 + n, 12 + n :] = Bc
    Md = expm(big * dt)
    Ad, Bd = Md[: 12 + n, : 12 + n], Md[: 12 + n, 12 + n :]
    Cd = np.zeros((12, 12 + n))
    Cd[:, :12] = np.eye(12)
    return Ad, Bd, Cd


def _loop(plant, lin: LinearController, model):
    """(L, P, K): python-control systems of the loop broken at the plant input."""
    ct = _control()
    Ad, Bd, Cd = plant_at_rest(plant, dt=lin.dt)
    alloc = load_vehicle(model).allocation_pinv  # the controller's thruster manager (n, 6)
    P = ct.ss(Ad, Bd, Cd, np.zeros((12, Bd.shape[1])), lin.dt)
    K = ct.ss(lin.A, lin.B, alloc @ lin.C, alloc @ lin.D, lin.dt)
    # u = K y = K P u: negative feedback of L = -K P, python-control's convention for disk_margins
    return -(K * P), P, K


def closed_loop_at_rest(plant, lin: LinearController, model=None) -> np.ndarray:
    """The closed loop's poles (discrete, |z| < 1 = stable) of `disk_margins_at_rest`'s loop."""
    model = plant if model is None else model
    Ad, Bd, Cd = plant_at_rest(plant, dt=lin.dt)
    alloc = load_vehicle(model).allocation_pinv
    nx, ns = Ad.shape[0], lin.A.shape[0]
    # x+ = Ad x + Bd u, s+ = A s + B C_d x, u = alloc (C s + D Cd x)
    Acl = np.zeros((nx + ns, nx + ns))
    Acl[:nx, :nx] = Ad + Bd @ alloc @ lin.D @ Cd
    Acl[:nx, nx:] = Bd @ alloc @ lin.C
    Acl[nx:, :nx] = lin.B @ Cd
    Acl[nx:, nx:] = lin.A
    return np.linalg.eigvals(Acl)


def disk_margins_at_rest(plant, lin: LinearController, model=None, *, n_freq: int = 400) -> dict:
    """Multiloop disk margins of the loop broken at the plant input (module docstring).

    Parameters
    ----------
    plant : Vehicle or name
        The plant linearised at rest (`plant_at_rest`).
    lin : LinearController
        The controller linearised at rest (`linear_controller`, or any controller's own).
    model : Vehicle or name, optional
        The controller's model, whose allocation maps tau to the thruster commands (the plant's
        when omitted).
    n_freq : int
        Frequencies, log-spaced from 1e-3 rad/s to just below the Nyquist frequency pi / dt.

    Returns
    -------
    dict
        ``gain_db`` (>= 0; inf: any gain factor in (0, inf) is tolerated), ``phase_deg``,
        ``disk_margin`` (alpha of the balanced disk), ``frequency_rad_s`` (where the smallest
        margin is), ``closed_loop_stable``, ``spectral_radius`` (largest |z| of the closed loop),
        ``channels`` (n), ``loop`` (where it is broken). An unstable nominal loop has no margin:
        0 dB, 0 deg, disk margin 0 (docs/effort_and_margins.md §2).
    """
    ct = _control()
    model = plant if model is None else model
    L, _, _ = _loop(plant, lin, model)
    poles = closed_loop_at_rest(plant, lin, model)
    rho = float(np.max(np.abs(poles)))
    stable = rho < 1.0
    n = L.ninputs
    out: dict = {
        "loop": f"broken at the plant input: {n} thruster force commands, all perturbed at once",
        "channels": int(n),
        "closed_loop_stable": bool(stable),
        "spectral_radius": rho,
        "dt": float(lin.dt),
    }
    if not stable:
        out.update(gain_db=0.0, phase_deg=0.0, disk_margin=0.0, frequency_rad_s=None)
        return out
    w = np.logspace(-3, np.log10(0.999 * np.pi / lin.dt), n_freq)
    DM, DGM, DPM = ct.disk_margins(L, w, skew=0.0, returnall=True)
    i = int(np.argmin(DM))
    gain = float(np.min(DGM))
    out.update(
        gain_db=gain,
        phase_deg=float(np.min(DPM)),
        disk_margin=float(DM[i]),
        frequency_rad_s=float(w[i]),
    )
    if not np.isfinite(gain):
        out["gain_infinite"] = True
    return out


def margins_of(controller, plant, model, *, dt: float, name: str | None = None) -> dict:
    """The ``margins`` entry of a controller in ``metrics.json``: `disk_margins_at_rest` of
    `linear_controller` (or of the controller's own ``linear_at_rest(model, dt)`` when it has
    one, a `LinearController`), with ``kp``-free facts; ``{"unavailable": why}`` when the extra
    ``control`` is missing or the controller has no linearisation."""
    if not margins_available():
        return {"unavailable": MISSING_MESSAGE}
    own = getattr(controller, "linear_at_rest", None)
    try:
        lin = own(model, dt) if callable(own) else linear_controller(controller, model, dt=dt, name=name)
    except ValueError as e:
        return {"unavailable": str(e)}
    return disk_margins_at_rest(plant, lin, model)
