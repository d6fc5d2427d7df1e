"""The compiled closed loop: one control step, written once, and the loops that run it.

`_control_step` is the step of one vehicle (docs/architecture.md §9 for its hooks):

1. measure eta_m = eta + sensor noise, nu_m = nu + noise; the pose filter (control/pose_filter.py)
   gives the pose the controller sees (eta_m itself when off);
2. controller -> body wrench command (gains from that pose, `uuvpid.control.controllers`);
3. metrics on the TRUE state with the gains of this step (when asked): V, the frozen-gain V_dot
   with the plant's nu_dot, the five margins, the paper's check (`step_metrics`);
4. the thruster manager on the controller's MODEL (allocation by its method, actuator noise,
   clip, rotor set-points), then one control period of the plant (RK4) (`_actuate`);
5. the divergence check of the new true state, and V(x_{k+1}; g_k) when asked.

It is inlined into the three loops that run it: `_rollout` (the episodes of a batch, one after
another, without the GIL, logging by level), `_loop_step` (one step of B vehicles whose actions
come from Python) and, through `_actuate` alone, `_wrench_step` (B vehicles whose wrenches or
thruster forces come from Python). The steppers' parallel and serial entry points are compiled
from one Python function each (`uuvpid._jit.twins`).

Kernel arguments are grouped in named tuples: `Scratch` (one vehicle's work arrays; every row
named, the workspace table of docs/architecture.md §4), `Noise` (an episode batch's pre-drawn
disturbances), `Logs` (what `_rollout` records), `Plants` (the plant bank of
`closed_loop.plant_bank`), `LoopRows` (a stepper's per-vehicle state) and `StepOut` (a stepper's
per-vehicle outputs).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import prange

from .._jit import njit, twins
from ..constants import N_ACTION
from ..physics.kernels import ALLOCATION_AW_EXTRA, manager_forces
from ..physics.kernels import bank_row as _bank_row
from ..physics.kernels import period_decays as _period_decays
from ..physics.kernels import thruster_clip_forces as _clip_forces
from ..physics.kernels import thruster_period as _thruster_period
from ..physics.kernels import thruster_set_points as _set_points
from ..physics.kernels import wrap_angle as _wrap
from .controllers import CW_WIDTH, KIND_FIXED_GAINS, N_CW, _control
from .lyapunov import N_GW
from .pose_filter import _filter_update
from .step_metrics import _metrics_now, _V_next

# Divergence bounds on the true state (`closed_loop` docstring); compiled in as constants.
POSITION_MAX = 1.0e4  # m, |x|, |y|, |z|
VELOCITY_MAX = 1.0e3  # m/s and rad/s, every |nu_i|
PITCH_MAX = 0.5 * np.pi - 1.0e-3  # rad, |theta| (cos(theta) >= ~1e-3)
ANGLE_MAX = 1.0e4  # rad, unwrapped |phi| and |psi|

N_MARGINS = 5  # c1..c5
N_DIAG = 2  # lmin sym(P), lmin(Q)
N_PLANT_WS = 17  # rows of the plant's RK4 workspace (physics/simulator.py WS_*)


class Scratch(NamedTuple):
    """One vehicle's work arrays for `_control_step` (docs/architecture.md §4). n thrusters."""

    ws: np.ndarray  # (17, 6) the plant's RK4 workspace, rows WS_* of physics/simulator.py
    J: np.ndarray  # (6, 6) the plant's J; the pose filter's J(eta_hat) before the period
    R: np.ndarray  # (3, 3) the plant's rotation
    gw: np.ndarray  # (N_GW, 6, 6) the gain workspace, slots GW_* (control/lyapunov.py)
    dJi: np.ndarray  # (3, 6, 6) dJ^-1/d(phi, theta, psi)
    cw: np.ndarray  # (N_CW, CW_WIDTH) the control law's scratch, rows CW_* (controllers.py)
    v6: np.ndarray  # (4, 6) the metrics' 6-vectors
    J6: np.ndarray  # (6, 6) the metrics' matrix scratch
    ev: tuple  # (P (18, 18), Q (12, 12), wP (4, 18), wQ (4, 12)): the metrics' eigen scratch
    eta: np.ndarray  # (6,) the true pose (state)
    nu: np.ndarray  # (6,) the true body velocity (state)
    integral: np.ndarray  # (6,) the controller's I (state)
    omega: np.ndarray  # (n,) rotor speeds (state)
    eta_hat: np.ndarray  # (6,) the pose filter's estimate (state; NaN: not started)
    nu_prev: np.ndarray  # (6,) the previous step's measured nu (the filter's state)
    eta_m: np.ndarray  # (6,) the measured pose
    nu_m: np.ndarray  # (6,) the measured body velocity
    tau: np.ndarray  # (6,) the body wrench command
    f: np.ndarray  # (n,) the saturated force commands [N]
    omega_cmd: np.ndarray  # (n,) the rotor set-points
    aw: np.ndarray  # (n + ALLOCATION_AW_EXTRA, n) the bounded least squares' workspace
    action: np.ndarray  # (19,) the applied action
    tau_thr: np.ndarray  # (6,) the metrics' thruster wrench
    nud: np.ndarray  # (6,) the metrics' nu_dot
    z: np.ndarray  # (6,) the metrics' -I
    marg: np.ndarray  # (5,) the margins c1..c5
    diag: np.ndarray  # (2,) lmin sym(P), lmin(Q)


def _make_scratch(n_thr):
    """A zeroed `Scratch` for n_thr thrusters; plain numpy here, and compiled as `_new_scratch_nb`
    (the steppers make one per vehicle inside their kernels): one definition of the layout."""
    z = np.zeros
    return Scratch(
        z((N_PLANT_WS, 6)),
        z((6, 6)),
        z((3, 3)),
        z((N_GW, 6, 6)),
        z((3, 6, 6)),
        z((N_CW, CW_WIDTH)),
        z((4, 6)),
        z((6, 6)),
        (z((18, 18)), z((12, 12)), z((4, 18)), z((4, 12))),
        z(6),
        z(6),
        z(6),
        z(n_thr),
        z(6),
        z(6),
        z(6),
        z(6),
        z(6),
        z(n_thr),
        z(n_thr),
        z((n_thr + ALLOCATION_AW_EXTRA, n_thr)),
        z(N_ACTION),
        z(6),
        z(6),
        z(6),
        z(N_MARGINS),
        z(N_DIAG),
    )


_new_scratch_nb = njit(_make_scratch)


class Noise(NamedTuple):
    """The pre-drawn disturbances of B episodes of T steps (`physics.scenarios.Episodes`)."""

    sensor: np.ndarray  # (B, T + 1, 6)
    sensor_nu: np.ndarray  # (B, T + 1, 6)
    actuator: np.ndarray  # (B, T, n)
    current: np.ndarray  # (B, T, 3)
    action_noise: np.ndarray  # (B, T, 19)


class Plants(NamedTuple):
    """The plants of a batch (`closed_loop.plant_bank`): episode b simulates bank row
    rows[b, 0] before control step event[b] and row rows[b, 1] from it on (-1: never)."""

    bank: tuple  # a VehicleKernel whose fields have a leading axis P
    rows: np.ndarray  # (B, 2) int64: the bank rows before and after the event
    event: np.ndarray  # (B,) int64


class Logs(NamedTuple):
    """`_rollout`'s records; an array not recorded at the log level has size 0."""

    eta: np.ndarray  # (B, T + 1, 6)   log >= 1
    nu: np.ndarray  # (B, T + 1, 6)
    tau: np.ndarray  # (B, T, 6)
    thrust: np.ndarray  # (B, T, n)
    action: np.ndarray  # (B, T, 19)
    alpha: np.ndarray  # (B, T)
    V: np.ndarray  # (B, T)   log >= 2
    Vdot: np.ndarray  # (B, T)
    Vnext: np.ndarray  # (B, T)
    margins: np.ndarray  # (B, T, 5)
    diag: np.ndarray  # (B, T, 2)
    paper: np.ndarray  # (B, T) bool


def _make_logs(B, T, n_thr, log):
    """Empty `Logs` for B episodes of T steps and n_thr thrusters at log level ``log`` (plain
    numpy): the arrays a level does not record have size 0, with the same dimensions."""

    def arr(*shape, on=1, dtype=float):
        return np.empty(shape if log >= on else (0,) * len(shape), dtype=dtype)

    return Logs(
        eta=arr(B, T + 1, 6),
        nu=arr(B, T + 1, 6),
        tau=arr(B, T, 6),
        thrust=arr(B, T, n_thr),
        action=arr(B, T, N_ACTION),
        alpha=arr(B, T),
        V=arr(B, T, on=2),
        Vdot=arr(B, T, on=2),
        Vnext=arr(B, T, on=2),
        margins=arr(B, T, N_MARGINS, on=2),
        diag=arr(B, T, N_DIAG, on=2),
        paper=arr(B, T, on=2, dtype=np.bool_),
    )


class LoopRows(NamedTuple):
    """A stepper's state, one row per vehicle (updated in place)."""

    eta: np.ndarray  # (B, 6)
    nu: np.ndarray  # (B, 6)
    omega: np.ndarray  # (B, n)
    integral: np.ndarray  # (B, 6)
    eta_hat: np.ndarray  # (B, 6) the pose filter's estimate (NaN: not started)
    nu_prev: np.ndarray  # (B, 6) the previous step's measured nu


class StepOut(NamedTuple):
    """`_loop_step`'s outputs, one row per vehicle (left as they were on a row not stepped)."""

    tau: np.ndarray  # (B, 6)
    thrust: np.ndarray  # (B, n)
    alpha: np.ndarray  # (B,)
    paper: np.ndarray  # (B,) bool
    V: np.ndarray  # (B,)
    Vdot: np.ndarray  # (B,)
    Vnext: np.ndarray  # (B,)
    margins: np.ndarray  # (B, 5)
    diag: np.ndarray  # (B, 2)


# ---------------------------------------------------------------------------------------------
# The step


@njit(nrt=False, inline="always")
def _state_ok(eta, nu):
    """Whether (eta, nu) (6,) is finite and within the divergence bounds (NaN compares False)."""
    for i in range(6):
        if not abs(nu[i]) <= VELOCITY_MAX:
            return False
    for i in range(3):
        if not abs(eta[i]) <= POSITION_MAX:
            return False
    return abs(eta[4]) <= PITCH_MAX and abs(eta[3]) <= ANGLE_MAX and abs(eta[5]) <= ANGLE_MAX


@njit(nrt=False, inline="always")
def _sq_error(eta, mask):
    """sum_i m_i e_i^2 / sum_i m_i of the true pose (angles wrapped); all-ones m: 1/6 sum e_i^2."""
    e2 = 0.0
    m = 0.0
    for i in range(6):
        ei = eta[i] if i < 3 else _wrap(eta[i])
        e2 += mask[i] * ei * ei
        m += mask[i]
    return e2 / m


@njit(nrt=False, inline="always")
def _plant_at(bank, index, event, b, k):
    """(the plant of vehicle b at control step k, its bank row p) (`Plants`' fields)."""
    ev = event[b]
    p = index[b, 0] if ev < 0 or k < ev else index[b, 1]
    return _bank_row(bank, p), p


@njit(nrt=False, inline="always")
def _actuate(b, k, plant, model, noise, s, forces_given, dt, n_sub, decays):
    """The thruster manager on the model and one control period of the plant, in place in s.

    The forces: from the wrench command s.tau by the model's allocation method, or (with
    ``forces_given``) s.f as given; + the actuator noise of (b, k), clipped to the model's
    limits (into s.f). Then the model's rotor set-points and the plant's period (its thrust,
    dynamics and the current of (b, k)); ``decays`` is `period_decays` of the plant."""
    if forces_given:
        _clip_forces(model, s.f, noise.actuator[b, k], s.f)
    else:
        manager_forces(model, s.tau, noise.actuator[b, k], s.f, s.aw)
    _set_points(model, s.f, s.omega_cmd)
    _thruster_period(
        plant,
        s.eta,
        s.nu,
        s.omega,
        s.omega_cmd,
        noise.current[b, k],
        dt,
        n_sub,
        s.ws,
        s.J,
        s.R,
        decays,
    )


@njit(nrt=False, inline="always")
def _control_step(b, k, plant, model, ck, noise, s, xi, dt, n_sub, metrics, decays):
    """Control step k of vehicle b (module docstring) from its state in s, in place.

    ``xi`` (19,) is the action noise of the step (or the action given, kind ACTION, which must
    also be in s.action). With ``metrics`` (Lyapunov kinds) also V, V_dot, the margins (s.marg)
    and lmin (s.diag) before the period and V_next after it; else those are NaN.
    Returns (alpha, paper check, V, V_dot, V_next, the new state within the bounds).
    """
    for i in range(6):
        s.eta_m[i] = s.eta[i] + noise.sensor[b, k, i]
        s.nu_m[i] = s.nu[i] + noise.sensor_nu[b, k, i]
    pose = s.eta_m
    gain = ck.filter_gain[b]
    if gain < 1.0:  # the pose filter (off: the measured pose itself)
        _filter_update(s.eta_hat, s.nu_prev, s.eta_m, s.nu_m, gain, dt, s.J)
        for i in range(6):
            s.nu_prev[i] = s.nu_m[i]
        pose = s.eta_hat
    alpha, ok = _control(
        ck,
        model,
        b,
        pose,
        s.nu_m,
        s.integral,
        xi,
        dt,
        s.gw,
        s.dJi,
        s.cw,
        s.action,
        s.tau,
    )
    lyap = metrics and ck.kind >= KIND_FIXED_GAINS
    V = Vdot = Vnext = np.nan
    if lyap:
        V, Vdot = _metrics_now(plant, model, s, alpha, noise.current[b, k])
    else:
        ok = ok and not metrics
        for i in range(N_MARGINS):
            s.marg[i] = np.nan
        for i in range(N_DIAG):
            s.diag[i] = np.nan
    _actuate(b, k, plant, model, noise, s, False, dt, n_sub, decays)
    fine = _state_ok(s.eta, s.nu)
    if lyap and fine:
        Vnext = _V_next(
            model,
            s.eta,
            s.nu,
            s.integral,
            noise.sensor[b, k + 1],
            dt,
            s.gw,
            alpha,
            s.v6,
            s.z,
        )
    return alpha, ok, V, Vdot, Vnext, fine


# ---------------------------------------------------------------------------------------------
# The episode loop


@njit(nrt=False, inline="always")
def _start_episode(s, eta0, nu0):
    """The zero-started scratch and the initial state of an episode."""
    for k in range(s.gw.shape[0]):
        for i in range(6):
            for j in range(6):
                s.gw[k, i, j] = 0.0
    for i in range(s.cw.shape[0]):
        for j in range(s.cw.shape[1]):
            s.cw[i, j] = 0.0
    for i in range(6):
        s.integral[i] = 0.0
        s.eta[i] = eta0[i]
        s.nu[i] = nu0[i]
        s.eta_hat[i] = np.nan
        s.nu_prev[i] = 0.0
    for i in range(s.omega.shape[0]):
        s.omega[i] = 0.0
    for i in range(s.action.shape[0]):
        s.action[i] = 0.0


@njit(nrt=False, inline="always")
def _log_step(logs, b, k, s, alpha, log):
    """Step k's control (log >= 1) and metrics (log >= 2; the caller writes V, V_dot, V_next)."""
    if log >= 1:
        logs.alpha[b, k] = alpha
        for i in range(6):
            logs.tau[b, k, i] = s.tau[i]
        for i in range(s.f.shape[0]):
            logs.thrust[b, k, i] = s.f[i]
        for i in range(N_ACTION):
            logs.action[b, k, i] = s.action[i]
    if log >= 2:
        for i in range(N_MARGINS):
            logs.margins[b, k, i] = s.marg[i]
        for i in range(N_DIAG):
            logs.diag[b, k, i] = s.diag[i]


@njit(nrt=False, nogil=True)
def _rollout(
    plants,
    model,
    ck,
    eta0,
    nu0,
    noise,
    dt,
    n_sub,
    log,
    logs,
    cost,
    diverged,
    s,
    decays,
    lo,
    hi,
):
    """Episodes lo .. hi - 1 of the closed loop, one after another, without the GIL.

    ``s`` is one thread's `Scratch` and ``decays`` (2, 2 n_sub + 2, n) its rotor decays (the plant
    before and after an episode's event), set up again for each episode. Writes cost (B,),
    diverged (B,) (the index in eta of the first state outside the bounds, -1 if none) and the
    logs of level ``log``. `closed_loop.rollout` runs slices of a batch in several threads
    (docs/architecture.md §7); each episode is independent, so the split changes no bit.
    """
    T = noise.current.shape[1]
    for b in range(lo, hi):
        _start_episode(s, eta0[b], nu0[b])
        ev = plants.event[b]
        event = ev if ev >= 0 else T
        plant0 = _bank_row(plants.bank, plants.rows[b, 0])
        plant1 = _bank_row(plants.bank, plants.rows[b, 1])
        _period_decays(plant0, dt, n_sub, decays[0])
        _period_decays(plant1, dt, n_sub, decays[1])
        c = 0.0
        d = -1  # index in eta of the first state outside the bounds
        if not _state_ok(s.eta, s.nu):
            d = 0
        elif log >= 1:
            for i in range(6):
                logs.eta[b, 0, i] = s.eta[i]
                logs.nu[b, 0, i] = s.nu[i]
        for k in range(T if d < 0 else 0):
            before = k < event
            alpha, ok, V, Vdot, Vnext, fine = _control_step(
                b,
                k,
                plant0 if before else plant1,
                model,
                ck,
                noise,
                s,
                noise.action_noise[b, k],
                dt,
                n_sub,
                log >= 2,
                decays[0] if before else decays[1],
            )
            _log_step(logs, b, k, s, alpha, log)
            if log >= 2:
                logs.V[b, k], logs.Vdot[b, k], logs.Vnext[b, k], logs.paper[b, k] = (
                    V,
                    Vdot,
                    Vnext,
                    ok,
                )
            if not fine:
                d = k + 1
                break
            c += _sq_error(s.eta, ck.dof_mask)
            if log >= 1:
                for i in range(6):
                    logs.eta[b, k + 1, i] = s.eta[i]
                    logs.nu[b, k + 1, i] = s.nu[i]
        diverged[b] = d
        if d < 0:
            cost[b] = c
        else:
            cost[b] = np.inf
            _fill_diverged(d, log, logs, b)


@njit(nrt=False)
def _fill_diverged(d, log, logs, b):
    """NaN (flags False) in the logs of episode b from the diverged state d on."""
    if log >= 1:
        for k in range(d, logs.eta.shape[1]):
            for i in range(6):
                logs.eta[b, k, i] = np.nan
                logs.nu[b, k, i] = np.nan
        for k in range(d, logs.tau.shape[1]):
            logs.alpha[b, k] = np.nan
            for i in range(6):
                logs.tau[b, k, i] = np.nan
            for i in range(logs.thrust.shape[2]):
                logs.thrust[b, k, i] = np.nan
            for i in range(logs.action.shape[2]):
                logs.action[b, k, i] = np.nan
    if log >= 2:
        for k in range(max(d - 1, 0), logs.Vnext.shape[1]):
            logs.Vnext[b, k] = np.nan
        for k in range(d, logs.V.shape[1]):
            logs.V[b, k] = np.nan
            logs.Vdot[b, k] = np.nan
            logs.paper[b, k] = False
            for i in range(logs.margins.shape[2]):
                logs.margins[b, k, i] = np.nan
            for i in range(logs.diag.shape[2]):
                logs.diag[b, k, i] = np.nan


# ---------------------------------------------------------------------------------------------
# Steppers: one control step of B vehicles, driven from Python


@njit(inline="always")
def _plant_decays(bank, dt, n_sub, n_thr):
    """`period_decays` of every vehicle of the bank, (P, 2 n_sub + 2, n) (once per call)."""
    P = bank.W.shape[0]
    decays = np.empty((P, 2 * n_sub + 2, n_thr))
    for p in range(P):
        _period_decays(_bank_row(bank, p), dt, n_sub, decays[p])
    return decays


@njit(nrt=False, inline="always")
def _nan_row(rows, b):
    for i in range(6):
        rows.eta[b, i] = np.nan
        rows.nu[b, i] = np.nan


@njit(nrt=False, inline="always")
def _load_row(s, rows, b):
    for i in range(6):
        s.eta[i] = rows.eta[b, i]
        s.nu[i] = rows.nu[b, i]
        s.integral[i] = rows.integral[b, i]
        s.eta_hat[i] = rows.eta_hat[b, i]
        s.nu_prev[i] = rows.nu_prev[b, i]
    for i in range(s.omega.shape[0]):
        s.omega[i] = rows.omega[b, i]


@njit(nrt=False, inline="always")
def _store_row(s, rows, b):
    for i in range(6):
        rows.eta[b, i] = s.eta[i]
        rows.nu[b, i] = s.nu[i]
        rows.integral[b, i] = s.integral[i]
        rows.eta_hat[b, i] = s.eta_hat[i]
        rows.nu_prev[b, i] = s.nu_prev[i]
    for i in range(s.omega.shape[0]):
        rows.omega[b, i] = s.omega[i]


@njit
def _loop_step_row(
    b, bank, index, event, model, ck, rows, actions, noise, k, dt, n_sub, metrics, out, dstep, decays
):
    """Vehicle b of `_loop_step_rows` (its own compiled function: the parallel loop's body is one
    call, shared by both entry points)."""
    n = rows.omega.shape[1]
    if dstep[b] < 0 and not _state_ok(rows.eta[b], rows.nu[b]):
        dstep[b] = k
    if dstep[b] >= 0:
        _nan_row(rows, b)
        return
    s = _new_scratch_nb(n)
    _load_row(s, rows, b)
    for i in range(N_ACTION):
        s.action[i] = actions[b, i]
    plant, p = _plant_at(bank, index, event, b, k)
    alpha, ok, V, Vdot, Vnext, fine = _control_step(
        b, k, plant, model, ck, noise, s, actions[b], dt, n_sub, metrics, decays[p]
    )
    _store_row(s, rows, b)
    for i in range(N_ACTION):
        actions[b, i] = s.action[i]
    out.alpha[b], out.paper[b] = alpha, ok
    for i in range(6):
        out.tau[b, i] = s.tau[i]
    for i in range(n):
        out.thrust[b, i] = s.f[i]
    if metrics:
        out.V[b], out.Vdot[b] = V, Vdot
        for i in range(N_MARGINS):
            out.margins[b, i] = s.marg[i]
        for i in range(N_DIAG):
            out.diag[b, i] = s.diag[i]
    if not fine:
        dstep[b] = k + 1
        _nan_row(rows, b)
    elif metrics:
        out.Vnext[b] = Vnext


def _loop_step_rows(bank, index, event, model, ck, rows, actions, noise, k, dt, n_sub, metrics, out, dstep):
    """Control step k of B vehicles (`_control_step`), their state in ``rows`` (`LoopRows`).

    ``actions`` (B, 19): the controller's action (kind ACTION) or the action noise xi (the other
    kinds); the applied action is written back. ``noise`` holds the episodes' whole arrays
    (step k is read). ``dstep`` (B,) is the diverged step of each row (-1: running): a row whose
    state is outside the bounds at step k (dstep = k) or after the period (k + 1) gets a NaN
    state and is not stepped again; the outputs of a row not stepped are left as they were.
    (bank, index, event) are `Plants`' fields, as arguments: numba's parallel loop passes a
    named tuple into its threads only if it is an argument and holds no tuple. Compiled twice
    (`_loop_step` parallel, `_loop_step_serial`).
    """
    decays = _plant_decays(bank, dt, n_sub, rows.omega.shape[1])
    for b in prange(rows.eta.shape[0]):
        _loop_step_row(
            b, bank, index, event, model, ck, rows, actions, noise, k, dt, n_sub, metrics, out, dstep, decays
        )


_loop_step, _loop_step_serial = twins(_loop_step_rows, "_loop_step", "_loop_step_serial")


@njit
def _wrench_step_row(
    b, bank, index, event, model, mask, rows, cmd, forces, noise, k, dt, n_sub, out, dstep, decays
):
    """Vehicle b of `_wrench_step_rows` (its own compiled function, as `_loop_step_row`)."""
    n = rows.omega.shape[1]
    thrust, cost = out
    if dstep[b] < 0 and not _state_ok(rows.eta[b], rows.nu[b]):
        dstep[b] = k
        cost[b] = np.inf
    if dstep[b] >= 0:
        _nan_row(rows, b)
        for i in range(n):
            thrust[b, i] = np.nan
        return
    s = _new_scratch_nb(n)
    _load_row(s, rows, b)
    if forces:
        for i in range(n):
            s.f[i] = cmd[b, i]
    else:
        for i in range(6):
            s.tau[i] = cmd[b, i]
    plant, p = _plant_at(bank, index, event, b, k)
    _actuate(b, k, plant, model, noise, s, forces, dt, n_sub, decays[p])
    _store_row(s, rows, b)
    for i in range(n):
        thrust[b, i] = s.f[i]
    if _state_ok(s.eta, s.nu):
        cost[b] += _sq_error(s.eta, mask)
    else:
        dstep[b] = k + 1
        cost[b] = np.inf
        _nan_row(rows, b)


def _wrench_step_rows(bank, index, event, model, mask, rows, cmd, forces, noise, k, dt, n_sub, out, dstep):
    """Step k of B vehicles whose command comes from Python: a body wrench cmd (B, 6) through the
    model's thruster manager, or (``forces``) thruster forces cmd (B, n); + actuator noise, the
    clip, one period of each vehicle's plant (`_actuate`). ``out`` = (thrust (B, n), cost (B,)):
    the applied saturated forces, and the cost plus sum_i m_i e_i^2 / sum_i m_i of the new true
    state (+inf once diverged); ``dstep`` as in `_loop_step_rows`. Compiled twice
    (`_wrench_step`, `_wrench_step_serial`)."""
    decays = _plant_decays(bank, dt, n_sub, rows.omega.shape[1])
    for b in prange(rows.eta.shape[0]):
        _wrench_step_row(
            b, bank, index, event, model, mask, rows, cmd, forces, noise, k, dt, n_sub, out, dstep, decays
        )


_wrench_step, _wrench_step_serial = twins(_wrench_step_rows, "_wrench_step", "_wrench_step_serial")
