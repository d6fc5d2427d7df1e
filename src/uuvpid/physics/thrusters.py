"""The thruster chain: allocation, saturation, rotor-speed lag, quadratic thrust (docs/vehicle_model.md §9).

    f_cmd = B_thr^+ tau_cmd (+ actuator noise)        pseudo-inverse allocation (thruster manager)
    f_cmd <- clip(f_cmd, -f_max,rev, f_max,fwd)        per thruster, not rescaled as a vector
    w_cmd = sign(f_cmd) sqrt(|f_cmd| / k(f_cmd))       rotor-speed set-point [rad/s]
    w(t)  = w_cmd + (w(0) - w_cmd) exp(-t / T)        first-order lag, solved exactly
    f     = e k(w) |w| w,  tau_thr = B_thr f           quadratic thrust (efficiency e), body wrench

k(x) is the forward rotor constant for x >= 0 and the reverse one for x < 0: a thruster may push
harder along its axis than against it (docs/vehicle_model.md §9). With equal forward and reverse
values every expression is the symmetric one, bit for bit.

The set-point is held over the control period, so w(t) is known in closed form at every
Runge-Kutta stage time: the integrator sees the exact thrust curve.

The first four lines are the thruster manager, on the controller's side: the closed loop runs
them with the controller's MODEL (its allocation, limits and rotor constants; `_forces`,
`_set_points`). The plant only turns rotor set-points into thrust (its time constants, rotor
constants and efficiencies e; `_wrench_decayed`). With e = 1 the thrust is bit for bit
k |w| w (1.0 k = k exactly).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from .._jit import njit
from .kinematics import _brief, as_batch
from .vehicle import VehicleLike, load_vehicle

__all__ = ["allocate", "rotor_speed", "thrust"]


# ---------------------------------------------------------------------------------------------
# Compiled kernels (one vehicle ``vk``, a VehicleKernel; thruster i of its n)


@njit(nrt=False, inline="always")
def _force_command(vk, tau_cmd, f_noise, i):
    """Saturated force command of thruster i [N]: B^+_i tau_cmd (6,) + f_noise clipped to
    [-f_max,rev,i, f_max,i]."""
    f = f_noise
    for j in range(6):
        f += vk.allocation_pinv[i, j] * tau_cmd[j]
    fmax = vk.max_thrust[i]
    fmin = -vk.max_thrust_reverse[i]
    if f > fmax:
        f = fmax
    elif f < fmin:
        f = fmin
    return f


@njit(nrt=False, inline="always")
def _rotor_speed(vk, i, f):
    """Rotor speed [rad/s] of thruster i with the steady thrust f [N]: sign(f) sqrt(|f| / k_i),
    k_i the forward rotor constant for f >= 0, the reverse one for f < 0."""
    if f >= 0.0:  # abs(): -0.0 gives +0.0, as the symmetric form always did
        return math.sqrt(abs(f) / vk.rotor_constant[i])
    return -math.sqrt(abs(f) / vk.rotor_constant_reverse[i])


@njit(nrt=False, inline="always")
def _thrust(vk, i, w):
    """Thrust [N] of thruster i at rotor speed w [rad/s]: e_i k_i |w| w (forward k for w >= 0,
    e_i the thruster's efficiency)."""
    k = vk.rotor_constant[i] if w >= 0.0 else vk.rotor_constant_reverse[i]
    return vk.efficiency[i] * k * abs(w) * w


@njit(nrt=False, inline="always")
def _lagged_by(w0, w_cmd, decay):
    """Rotor speed from w0 towards the set-point w_cmd once the lag has decayed to ``decay``."""
    return w_cmd + (w0 - w_cmd) * decay


@njit(nrt=False, inline="always")
def _decay(vk, i, t):
    """exp(-t / T_i): what remains of thruster i's speed error t seconds after a set-point."""
    return math.exp(-t / vk.time_constant[i])


@njit(nrt=False, inline="always")
def _forces(vk, tau_cmd, f_noise, f):
    """Saturated force commands f (n,) [N] from a body wrench command (6,) plus force noise (n,):
    clip(B^+ tau_cmd + f_noise) (the pseudo-inverse allocation)."""
    for i in range(f.shape[0]):
        f[i] = _force_command(vk, tau_cmd, f_noise[i], i)


@njit(nrt=False, inline="always")
def _clip_forces(vk, f_in, f_noise, f):
    """Saturated force commands f (n,) [N] from given forces f_in (n,) plus force noise (n,)."""
    for i in range(f.shape[0]):
        x = f_in[i] + f_noise[i]
        fmax = vk.max_thrust[i]
        fmin = -vk.max_thrust_reverse[i]
        if x > fmax:
            x = fmax
        elif x < fmin:
            x = fmin
        f[i] = x


@njit(nrt=False, inline="always")
def _set_points(vk, f, omega_cmd):
    """Rotor set-points omega_cmd (n,) [rad/s] for the force commands f (n,) (vk's rotor constants)."""
    for i in range(f.shape[0]):
        omega_cmd[i] = _rotor_speed(vk, i, f[i])


@njit(nrt=False)
def _command(vk, tau_cmd, f_noise, omega_cmd):
    """Rotor set-points (n,) into omega_cmd from a commanded body wrench (6,) plus force noise (n,)."""
    for i in range(vk.allocation_pinv.shape[0]):
        omega_cmd[i] = _rotor_speed(vk, i, _force_command(vk, tau_cmd, f_noise[i], i))


@njit(nrt=False, inline="always")
def _add_thrust(vk, i, w, tau):
    """tau (6,) += the body wrench of thruster i at rotor speed w."""
    f = _thrust(vk, i, w)
    for j in range(6):
        tau[j] += vk.allocation[j, i] * f


@njit(nrt=False)
def _wrench(vk, omega0, omega_cmd, t, tau):
    """Thruster body wrench (6,) into tau at time t after the set-point omega_cmd was applied."""
    for j in range(6):
        tau[j] = 0.0
    for i in range(omega0.shape[0]):
        _add_thrust(vk, i, _lagged_by(omega0[i], omega_cmd[i], _decay(vk, i, t)), tau)


@njit(nrt=False, inline="always")
def _wrench_decayed(vk, omega0, omega_cmd, decay, tau):
    """As `_wrench`, with the lag's decay exp(-t / T_i) (n,) at that time given (inlined into the
    plant's period, `physics.simulator._thruster_period`)."""
    for j in range(6):
        tau[j] = 0.0
    for i in range(omega0.shape[0]):
        _add_thrust(vk, i, _lagged_by(omega0[i], omega_cmd[i], decay[i]), tau)


@njit(nrt=False)
def _lag_decayed(omega, omega_cmd, decay):
    """Advance the rotor speeds (n,) in place by a lag whose decay (n,) is given (exact)."""
    for i in range(omega.shape[0]):
        omega[i] = _lagged_by(omega[i], omega_cmd[i], decay[i])


# ---------------------------------------------------------------------------------------------
# Public, broadcasting wrappers


@njit
def _allocate_many(vk, tau, out):
    for n in range(tau.shape[0]):
        for i in range(out.shape[1]):
            out[n, i] = _force_command(vk, tau[n], 0.0, i)


@njit
def _per_thruster_many(vk, x, out, to_speed):
    for n in range(x.shape[0]):
        for i in range(x.shape[1]):
            out[n, i] = _rotor_speed(vk, i, x[n, i]) if to_speed else _thrust(vk, i, x[n, i])


def _per_thruster(x: ArrayLike, n: int, name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """``x`` broadcast to (..., n) as numpy would broadcast it against a (n,) array, as_batch'ed."""
    try:
        if isinstance(x, (str, bytes)):
            raise TypeError
        a = np.asarray(x, dtype=float)
        shape = np.broadcast_shapes(a.shape, (n,))
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name}: expected numbers of shape (..., {n}), got {_brief(x)}") from None
    if n == 0:  # a vehicle without thrusters: (..., 0) in and out (as_batch cannot reshape it)
        return np.empty((math.prod(shape[:-1]), 0)), shape[:-1]
    return as_batch(np.broadcast_to(a, shape), n, name)


def allocate(vehicle: VehicleLike, tau_cmd: ArrayLike) -> np.ndarray:
    """Saturated thruster force commands f (..., n) [N] for body wrenches tau_cmd (..., 6) [N, N m],
    each in [-max_thrust_reverse, max_thrust]."""
    v = load_vehicle(vehicle)
    t, lead = as_batch(tau_cmd, 6, "tau_cmd")
    out = np.empty((t.shape[0], v.n_thrusters))
    _allocate_many(v.kernel(), t, out)
    return out.reshape(lead + (v.n_thrusters,))


def rotor_speed(vehicle: VehicleLike, force: ArrayLike) -> np.ndarray:
    """Rotor speed w (..., n) [rad/s] that produces a steady thrust ``force`` (..., n) [N]."""
    v = load_vehicle(vehicle)
    f, lead = _per_thruster(force, v.n_thrusters, "force")
    out = np.empty_like(f)
    _per_thruster_many(v.kernel(), f, out, True)
    return out.reshape(lead + (v.n_thrusters,))


def thrust(vehicle: VehicleLike, omega: ArrayLike) -> np.ndarray:
    """Thrust f = e k |w| w (..., n) [N] of rotor speeds omega (..., n) [rad/s] (k: forward for
    w >= 0, reverse for w < 0; e the thrusters' efficiencies)."""
    v = load_vehicle(vehicle)
    w, lead = _per_thruster(omega, v.n_thrusters, "omega")
    out = np.empty_like(w)
    _per_thruster_many(v.kernel(), w, out, False)
    return out.reshape(lead + (v.n_thrusters,))
