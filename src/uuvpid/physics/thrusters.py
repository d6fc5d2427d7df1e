"""The thruster chain: allocation, saturation, rotor-speed lag and quadratic thrust (docs/vehicle_model.md §9).

    f_cmd = B_thr^+ tau_cmd (+ actuator noise)        pseudo-inverse allocation (thruster manager)
    f_cmd <- clip(f_cmd, -f_max, f_max)                per thruster, not rescaled as a vector
    w_cmd = sign(f_cmd) sqrt(|f_cmd| / k)              rotor-speed set-point [rad/s]
    w(t)  = w_cmd + (w(0) - w_cmd) exp(-t / T)        first-order lag, solved exactly
    f     = k |w| w,   tau_thr = B_thr f               quadratic thrust, body wrench

The set-point is held over the control period, so w(t) is known in closed form at every
Runge-Kutta stage time: the integrator sees the exact thrust curve.
"""

from __future__ import annotations

import math

import numpy as np
from .._jit import njit

from .kinematics import as_batch

__all__ = ["allocate", "rotor_speed", "thrust"]


@njit
def _command(vk, tau_cmd, f_noise, omega_cmd):
    """Rotor set-points (n,) into omega_cmd from a commanded body wrench (6,) plus force noise (n,)."""
    for i in range(vk.allocation_pinv.shape[0]):
        f = f_noise[i]
        for j in range(6):
            f += vk.allocation_pinv[i, j] * tau_cmd[j]
        fmax = vk.max_thrust[i]
        if f > fmax:
            f = fmax
        elif f < -fmax:
            f = -fmax
        w = math.sqrt(abs(f) / vk.rotor_constant[i])
        omega_cmd[i] = w if f >= 0.0 else -w


@njit
def _wrench(vk, omega0, omega_cmd, t, tau):
    """Thruster body wrench (6,) into tau at time t after the set-point omega_cmd was applied."""
    for j in range(6):
        tau[j] = 0.0
    for i in range(omega0.shape[0]):
        w = omega_cmd[i] + (omega0[i] - omega_cmd[i]) * math.exp(-t / vk.time_constant[i])
        f = vk.rotor_constant[i] * abs(w) * w
        for j in range(6):
            tau[j] += vk.allocation[j, i] * f


@njit
def _lag(vk, omega, omega_cmd, t):
    """Advance the rotor speeds (n,) in place by t seconds of first-order lag (exact)."""
    for i in range(omega.shape[0]):
        omega[i] = omega_cmd[i] + (omega[i] - omega_cmd[i]) * math.exp(-t / vk.time_constant[i])


def allocate(vehicle, tau_cmd) -> np.ndarray:
    """Saturated thruster force commands f (..., n) [N] for body wrenches tau_cmd (..., 6) [N, N m]."""
    t, lead = as_batch(tau_cmd, 6, "tau_cmd")
    f = t @ vehicle.allocation_pinv.T
    lim = np.array([th.max_thrust for th in vehicle.thrusters])
    return np.clip(f, -lim, lim).reshape(lead + (vehicle.n_thrusters,))


def rotor_speed(vehicle, force) -> np.ndarray:
    """Rotor speed w (..., n) [rad/s] that produces a steady thrust ``force`` (..., n) [N]."""
    f = np.asarray(force, dtype=float)
    k = np.array([th.rotor_constant for th in vehicle.thrusters])
    return np.sign(f) * np.sqrt(np.abs(f) / k)


def thrust(vehicle, omega) -> np.ndarray:
    """Thrust f = k |w| w (..., n) [N] of rotor speeds omega (..., n) [rad/s]."""
    w = np.asarray(omega, dtype=float)
    k = np.array([th.rotor_constant for th in vehicle.thrusters])
    return k * np.abs(w) * w
