"""Controllers: the paper's nonlinear MIMO PID with the Lyapunov gain map, and simple baselines.

The paper's law (docs/lyapunov.md §1), with e = eta_d - eta (angles wrapped), eta_d = 0:

    tau = g(eta) + J(eta)^T [kp e + ki I - kd eta_dot],   I_k = I_{k-1} + dt e_k,  eta_dot = J nu

evaluated on the measured state with the controller's own vehicle model (g, M), and sent through
the thruster chain (u = B^+ tau). The gains come from `uuvpid.control.lyapunov` every step: fixed M_i for
the naive PID, or M_i = P diag(Lambda_i) P^-1 from a trained policy's sampled action for the LB PID.

Each controller below is a small frozen description; `kernel()` turns it into the arrays the
compiled closed loop (`uuvpid.control.closed_loop`) runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from .._jit import njit
from ..physics.kernels import jacobian_inv_trig as _jacobian_inv_trig
from ..physics.kernels import jacobian_trig as _jacobian_trig
from ..physics.kernels import restoring_trig as _restoring_trig
from ..physics.kernels import wrap_angle as _wrap
from .lyapunov import (
    ALPHA_MODES,
    CERT_FLOOR,
    GW_J,
    GW_JINV,
    GW_KD,
    GW_KI,
    GW_KP,
    GW_M1,
    N_ACTION,
    NAIVE_EPS,
    _fill_from_lambda,
    _gains,
    naive_matrices,
)
from .policy import DEFAULT_INPUT_SCALE, N_IN, N_WEIGHTS, _forward, _softplus, kernel_weights

__all__ = [
    "loop_options",
    "ActionPID",
    "ConstantGains",
    "FixedWrench",
    "LBPolicy",
    "LyapunovPID",
    "PD",
    "ControllerKernel",
    "NaivePID",
]

KIND_WRENCH, KIND_PD, KIND_FIXED_GAINS, KIND_POLICY, KIND_ACTION, KIND_CONSTANT = 0, 1, 2, 3, 4, 5

# The control law's scratch ``cw`` (N_CW, CW_WIDTH) (docs/architecture.md §4, the workspace table):
CW_PID = 0  # row 0: e = wrap(eta_d - eta) at [CW_E, +6), eta_dot at [CW_ED, +6), u at [CW_U, +6)
CW_E, CW_ED, CW_U = 0, 6, 12
CW_X = 1  # the policy's input x = [p, eta, I] (N_IN)
CW_MU = 2  # the policy's mean action (N_ACTION)
CW_SIGMA = 3  # its standard deviations (N_ACTION)
CW_NET = 4  # rows 4-5: the network's hidden layers; row 4's first 6 also hold M nu
N_CW, CW_WIDTH = 6, 32


class ControllerKernel(NamedTuple):
    """Arrays of a controller for the compiled loop (same types for every kind)."""

    kind: int
    wrench: np.ndarray  # (6,) fixed body wrench
    kp_diag: np.ndarray  # (6,) PD
    kd_diag: np.ndarray  # (6,)
    M_fixed: np.ndarray  # (3, 6, 6) fixed M1..M3
    eps: float
    fixed_params_positive: bool  # the paper check for fixed M_i: eig(M_i) > 0 and eps > 0
    P: np.ndarray  # (6, 6)
    P_inv: np.ndarray
    weights: np.ndarray  # (n_policies, 2918) in `policy.kernel_weights` order; constant: (n, 19)
    member: np.ndarray  # (B,) int64: the policy row each vehicle uses
    alpha_mode: int
    positive_actions: bool
    deterministic: bool
    input_scale: np.ndarray  # (18,)
    action_floor: np.ndarray  # (19,) added after softplus (positive actions): the certified map
    action_offset: np.ndarray  # (19,) added to the policy's action before the map (residual policy)
    action_scale: np.ndarray  # (19,) multiplies the policy's action (residual policy; else ones)
    dof_mask: np.ndarray  # (6,) 1 = controlled DOF, 0 = passive: e, I, e_dot (and the cost) there are 0
    filter_gain: np.ndarray  # (B,) the pose filter's gain l per vehicle (>= 1: off), control/pose_filter.py


def loop_options(ck: ControllerKernel, *, dof_mask=None, filter_gain=None) -> ControllerKernel:
    """``ck`` with the closed loop's options set (docs/architecture.md §9), for every kind.

    Parameters
    ----------
    dof_mask : array of 6 zeros and ones, optional
        The controlled DOFs (1) and the passive ones (0): the controller's e, I and e_dot are zero
        in passive DOFs and the loop's cost is sum_i m_i e_i^2 / sum_i m_i. Default: all ones.
    filter_gain : float or array (B,), optional
        The pose filter's gain l per vehicle (control/pose_filter.py); l >= 1 turns it off (the
        controller sees the measured pose), 0 < l < 1 blends the velocity-aided prediction with
        the measurement. Default: 1 (off).
    """
    B = ck.member.shape[0]
    kw: dict[str, Any] = {}
    if dof_mask is not None:
        m = np.array(dof_mask, dtype=float).reshape(-1)
        if m.shape != (6,) or not np.all((m == 0.0) | (m == 1.0)) or not m.any():
            raise ValueError(f"dof_mask: expected 6 zeros and ones, at least one 1, got {dof_mask!r}")
        kw["dof_mask"] = np.ascontiguousarray(m)
    if filter_gain is not None:
        kw["filter_gain"] = np.ascontiguousarray(check_filter_gain(filter_gain, B))
    return ck._replace(**kw)


def _base_kernel(kind: int, batch: int, **kw) -> ControllerKernel:
    d: dict[str, Any] = dict(
        kind=kind,
        wrench=np.zeros(6),
        kp_diag=np.zeros(6),
        kd_diag=np.zeros(6),
        M_fixed=np.zeros((3, 6, 6)),
        eps=0.0,
        fixed_params_positive=False,
        P=np.eye(6),
        P_inv=np.eye(6),
        weights=np.zeros((1, N_WEIGHTS)),
        member=np.zeros(batch, np.int64),
        alpha_mode=0,
        positive_actions=False,
        deterministic=False,
        input_scale=np.ones(N_IN),
        action_floor=np.zeros(N_ACTION),
        action_offset=np.zeros(N_ACTION),
        action_scale=np.ones(N_ACTION),
        dof_mask=np.ones(6),
        filter_gain=np.ones(batch),
    )
    d.update(kw)
    fields: dict[str, Any] = {
        k: (np.ascontiguousarray(v, dtype=float) if isinstance(v, np.ndarray) and k != "member" else v)
        for k, v in d.items()
    }
    return ControllerKernel(**fields)


@dataclass(frozen=True)
class FixedWrench:
    """A constant body wrench command (N, N m)."""

    wrench: tuple = (0.0,) * 6
    name: str = "wrench"

    def kernel(self, batch: int) -> ControllerKernel:
        """Arrays for the compiled loop."""
        return _base_kernel(KIND_WRENCH, batch, wrench=np.asarray(self.wrench, dtype=float))


@dataclass(frozen=True)
class PD:
    """tau = g(eta) + J^T [kp e - kd eta_dot] with diagonal gains (N/m, N s/m; per DOF)."""

    kp: tuple = (2000.0, 2000.0, 4000.0, 1000.0, 1500.0, 1000.0)
    kd: tuple = (4000.0, 4000.0, 8000.0, 1500.0, 2000.0, 1500.0)
    name: str = "pd"

    def kernel(self, batch: int) -> ControllerKernel:
        """Arrays for the compiled loop."""
        return _base_kernel(
            KIND_PD, batch, kp_diag=np.asarray(self.kp, dtype=float), kd_diag=np.asarray(self.kd, dtype=float)
        )


@dataclass(frozen=True)
class LyapunovPID:
    """The paper's PID with fixed M1, M2, M3 (3, 6, 6) and eps; `LyapunovPID.naive()` is the baseline."""

    M: np.ndarray = field(default_factory=naive_matrices)
    eps: float = NAIVE_EPS
    alpha_mode: str = "corrected"
    name: str = "naive"
    filter_gain: float = 1.0  # the pose filter's gain l (docs/pose_filter.md); >= 1: off

    def __post_init__(self):
        if self.alpha_mode not in ALPHA_MODES:
            raise ValueError(f"alpha_mode must be one of {sorted(ALPHA_MODES)}, got {self.alpha_mode!r}")
        if np.shape(self.M) != (3, 6, 6):
            raise ValueError(f"M: expected shape (3, 6, 6), got {np.shape(self.M)}")
        check_filter_gain(self.filter_gain)

    @classmethod
    def naive(cls, alpha_mode: str = "corrected") -> LyapunovPID:
        """The paper's naive (Lyapunov-based) PID: M_i = (0.5 - 1e-5) I + 1e-5 ones, eps = 1e-5."""
        return cls(
            alpha_mode=alpha_mode, name="naive" if alpha_mode == "corrected" else f"naive_alpha_{alpha_mode}"
        )

    def kernel(self, batch: int) -> ControllerKernel:
        """Arrays for the compiled loop."""
        M = np.asarray(self.M, dtype=float)
        # the paper's check for directly-given M_i: their eigenvalues (the Lambda) and eps > 0
        ev = np.linalg.eigvals(M)
        positive = bool(np.all(np.isreal(ev)) and np.all(ev.real > 0) and self.eps > 0)
        return _base_kernel(
            KIND_FIXED_GAINS,
            batch,
            M_fixed=M,
            eps=float(self.eps),
            fixed_params_positive=positive,
            alpha_mode=ALPHA_MODES[self.alpha_mode],
            filter_gain=np.full(batch, float(self.filter_gain)),
        )


def NaivePID(alpha_mode: str = "corrected") -> LyapunovPID:
    """Deprecated: use :meth:`LyapunovPID.naive` (the same controller; kept for existing scripts)."""
    import warnings

    warnings.warn("NaivePID() is deprecated: use LyapunovPID.naive()", DeprecationWarning, stacklevel=2)
    return LyapunovPID.naive(alpha_mode)


@dataclass(frozen=True)
class LBPolicy:
    """The learning-based PID: a policy (weights (2918,) or a population (n, 2918)) and its settings.

    Attributes
    ----------
    weights : ndarray
        Flat policy weights; a 2-D array holds several policies (``member`` picks one per vehicle).
    P : ndarray, shape (6, 6)
        The fixed matrix of M_i = P diag(Lambda_i) P^-1.
    input_scaling, positive_actions, deterministic : bool
        See `uuvpid.control.policy`.
    certified : bool
        The certified map (`uuvpid.control.lyapunov.certified_action`) instead of the plain softplus;
        with an orthogonal P or P = I every constraint then holds with a positive margin.
    offset : ndarray, shape (19,), optional
        Residual policy: the raw action is ``offset + offset_scale * mu`` (before the map), so a
        network whose output is zero (all weights zero) reproduces the constant parameters
        ``offset`` exactly.
    offset_scale : ndarray, shape (19,), optional
        The residual's correction scale (ones if omitted).
    filter_gain : float or ndarray (n,)
        The pose filter's gain l (docs/pose_filter.md), for every policy or one per policy row;
        l >= 1 (the default) is off: the policy reads the measured pose.
    """

    weights: np.ndarray
    P: np.ndarray
    alpha_mode: str = "corrected"
    input_scaling: bool = False
    positive_actions: bool = False
    deterministic: bool = False
    name: str = "lb"
    certified: bool = False
    offset: np.ndarray | None = None
    offset_scale: np.ndarray | None = None
    filter_gain: float | np.ndarray = 1.0

    def __post_init__(self):
        w = np.asarray(self.weights)
        if w.shape[-1] != N_WEIGHTS or w.ndim not in (1, 2):
            raise ValueError(f"weights: expected shape ({N_WEIGHTS},) or (n, {N_WEIGHTS}), got {w.shape}")
        if np.shape(self.P) != (6, 6):
            raise ValueError(f"P: expected shape (6, 6), got {np.shape(self.P)}")
        if self.alpha_mode not in ALPHA_MODES:
            raise ValueError(f"alpha_mode must be one of {sorted(ALPHA_MODES)}, got {self.alpha_mode!r}")
        for k in ("offset", "offset_scale"):
            if getattr(self, k) is not None and np.shape(getattr(self, k)) != (N_ACTION,):
                raise ValueError(f"{k}: expected shape ({N_ACTION},), got {np.shape(getattr(self, k))}")
        check_filter_gain(self.filter_gain, 1 if w.ndim == 1 else w.shape[0])

    def kernel(self, batch: int, member=None) -> ControllerKernel:
        """Arrays for the compiled loop; ``member`` (B,) maps vehicles to policy rows."""
        w = np.atleast_2d(np.asarray(self.weights, dtype=float))
        m = _member(batch, member, w.shape[0])
        P = np.asarray(self.P, dtype=float)
        return _base_kernel(
            KIND_POLICY,
            batch,
            P=P,
            P_inv=np.linalg.inv(P),
            weights=kernel_weights(w),  # the compiled network's order
            member=m,
            alpha_mode=ALPHA_MODES[self.alpha_mode],
            positive_actions=bool(self.positive_actions or self.certified),
            deterministic=bool(self.deterministic),
            input_scale=DEFAULT_INPUT_SCALE if self.input_scaling else np.ones(N_IN),
            action_floor=CERT_FLOOR if self.certified else np.zeros(N_ACTION),
            action_offset=(
                np.zeros(N_ACTION) if self.offset is None else np.asarray(self.offset, dtype=float)
            ),
            action_scale=(
                np.ones(N_ACTION) if self.offset_scale is None else np.asarray(self.offset_scale, dtype=float)
            ),
            filter_gain=_filter_rows(self.filter_gain, m, w.shape[0]),
        )


def _member(batch: int, member, n: int) -> np.ndarray:
    m = np.zeros(batch, np.int64) if member is None else np.asarray(member, np.int64)
    if m.shape != (batch,) or m.min() < 0 or m.max() >= n:
        raise ValueError(f"member: expected {batch} indices into {n} parameter sets")
    return m


def check_filter_gain(filter_gain, n: int = 1) -> np.ndarray:
    """The pose filter's gain l (docs/pose_filter.md) as an array (n,): one number for every
    parameter set, or one per set; 0 < l, and l >= 1 is off. Errors name the field."""
    try:
        g = np.array(np.broadcast_to(np.asarray(filter_gain, dtype=float), (n,)))
    except (TypeError, ValueError):
        raise ValueError(f"filter_gain: expected a number or {n} numbers, got {filter_gain!r}") from None
    if not (np.all(np.isfinite(g)) and np.all(g > 0.0)):
        raise ValueError(f"filter_gain: expected numbers > 0 (>= 1: off), got {filter_gain!r}")
    return g


def _filter_rows(filter_gain, member: np.ndarray, n: int) -> np.ndarray:
    """The filter gain of every vehicle (B,): parameter set ``member[b]``'s."""
    return check_filter_gain(filter_gain, n)[member]


@dataclass(frozen=True)
class ConstantGains:
    """The paper's gain map with its 19 parameters held constant over the episode.

    The raw parameters a = [Lambda1, Lambda2, Lambda3, eps] (19,) (or a population (n, 19)) go
    through the same map as an LB action: used as they are, through softplus
    (``positive_actions``) or through the certified map (``certified``); then
    M_i = P diag(Lambda_i) P^-1 and the gain map of `uuvpid.control.lyapunov` at every step (kd and kp
    still follow the pose through M_eta). ``filter_gain``: the pose filter's gain l
    (docs/pose_filter.md), one number or one per parameter row; l >= 1 (the default) is off.
    """

    params: np.ndarray
    P: np.ndarray
    alpha_mode: str = "corrected"
    positive_actions: bool = False
    certified: bool = False
    name: str = "constant"
    filter_gain: float | np.ndarray = 1.0

    def __post_init__(self):
        a = np.asarray(self.params)
        if a.ndim not in (1, 2) or a.shape[-1] != N_ACTION:
            raise ValueError(f"params: expected shape ({N_ACTION},) or (n, {N_ACTION}), got {a.shape}")
        if np.shape(self.P) != (6, 6):
            raise ValueError(f"P: expected shape (6, 6), got {np.shape(self.P)}")
        if self.alpha_mode not in ALPHA_MODES:
            raise ValueError(f"alpha_mode must be one of {sorted(ALPHA_MODES)}, got {self.alpha_mode!r}")
        check_filter_gain(self.filter_gain, 1 if a.ndim == 1 else a.shape[0])

    def action(self) -> np.ndarray:
        """The applied parameters (..., 19) after the map."""
        from .lyapunov import certified_action

        a = np.asarray(self.params, dtype=float)
        if self.certified:
            return certified_action(a)
        return np.logaddexp(0.0, a) if self.positive_actions else a

    def kernel(self, batch: int, member=None) -> ControllerKernel:
        """Arrays for the compiled loop; ``member`` (B,) maps vehicles to parameter rows."""
        a = np.atleast_2d(np.asarray(self.params, dtype=float))
        P = np.asarray(self.P, dtype=float)
        m = _member(batch, member, a.shape[0])
        return _base_kernel(
            KIND_CONSTANT,
            batch,
            P=P,
            P_inv=np.linalg.inv(P),
            weights=a,
            member=m,
            filter_gain=_filter_rows(self.filter_gain, m, a.shape[0]),
            alpha_mode=ALPHA_MODES[self.alpha_mode],
            positive_actions=bool(self.positive_actions or self.certified),
            deterministic=True,
            action_floor=CERT_FLOOR if self.certified else np.zeros(N_ACTION),
        )


@dataclass(frozen=True)
class ActionPID:
    """The paper's PID with the 19 gain-map parameters given from outside at every step.

    Used by the gymnasium environment: an agent's action a = [Lambda1, Lambda2, Lambda3, eps]
    goes through the same gain map and control law as the LB PID's sampled action.
    """

    P: np.ndarray
    alpha_mode: str = "corrected"
    positive_actions: bool = False
    name: str = "action"

    def kernel(self, batch: int) -> ControllerKernel:
        """Arrays for the compiled loop."""
        P = np.asarray(self.P, dtype=float)
        return _base_kernel(
            KIND_ACTION,
            batch,
            P=P,
            P_inv=np.linalg.inv(P),
            alpha_mode=ALPHA_MODES[self.alpha_mode],
            positive_actions=bool(self.positive_actions),
        )


# ---------------------------------------------------------------------------------------------
# The compiled control law (one vehicle, one step)


@njit(nrt=False)
def _jinv_T_M_nu(M, nu, Ji, mn, out):
    """p = J^-T M nu into out[:6] from Ji = J^-1(eta) (6, 6); mn (6,) is scratch (M nu)."""
    for j in range(6):
        s = 0.0
        for k in range(6):
            s += M[j, k] * nu[k]
        mn[j] = s
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += Ji[j, i] * mn[j]
        out[i] = s


@njit(nrt=False)
def _control(ck, vm, b, eta, nu, integral, xi, dt, gw, dJi, cw, action, tau):
    """Body wrench command tau (6,) from the measured eta, nu (6,); updates ``integral`` in place.

    ``vm`` is the controller's model (VehicleKernel); xi (19,) the action noise of this step; the
    applied action is written to ``action`` (19,). ``cw`` (6, 32) and dJi are scratch. The
    Lyapunov kinds leave the step's gains in gw (GW_JINV .. GW_M3, docs/architecture.md §4) for the
    metrics; every kind may overwrite gw[GW_J] (J(eta)) and the policy gw[GW_JINV].
    Returns (alpha, paper_check); alpha is NaN for the non-Lyapunov kinds. The passive DOFs of
    ``ck.dof_mask`` have e = I = e_dot = 0 (a mask of ones changes no bit: 1.0 x = x).
    """
    e, ed, u, J = (
        cw[CW_PID, CW_E : CW_E + 6],
        cw[CW_PID, CW_ED : CW_ED + 6],
        cw[CW_PID, CW_U : CW_U + 6],
        gw[GW_J],
    )
    mask = ck.dof_mask
    for i in range(6):
        e[i] = mask[i] * (-eta[i] if i < 3 else -_wrap(eta[i]))
        integral[i] += dt * e[i]
    if ck.kind == KIND_WRENCH:
        for i in range(6):
            tau[i] = ck.wrench[i]
        return np.nan, False
    # the angles' cosines and sines once: J, J^-1 and g(eta) below all use them
    cf, sf, ct, st = math.cos(eta[3]), math.sin(eta[3]), math.cos(eta[4]), math.sin(eta[4])
    cp, sp = math.cos(eta[5]), math.sin(eta[5])
    _jacobian_trig(cf, sf, ct, st, cp, sp, J)
    for i in range(6):
        s = 0.0
        for j in range(6):
            s += J[i, j] * nu[j]
        ed[i] = mask[i] * s
    alpha = np.nan
    ok = False
    if ck.kind == KIND_PD:
        for i in range(6):
            u[i] = ck.kp_diag[i] * e[i] - ck.kd_diag[i] * ed[i]
    else:
        _jacobian_inv_trig(cf, sf, ct, st, cp, sp, gw[GW_JINV])  # the policy's input, the gain map
        if ck.kind == KIND_FIXED_GAINS:
            for k in range(3):  # element by element: an array copy would allocate
                for i in range(6):
                    for j in range(6):
                        gw[GW_M1 + k, i, j] = ck.M_fixed[k, i, j]
            eps = ck.eps
            ok = ck.fixed_params_positive
            for i in range(N_ACTION):
                action[i] = np.nan
        else:
            if ck.kind == KIND_POLICY:
                # policy input x = [p, eta, I], p = J^-T M nu
                x, mu, sig = (
                    cw[CW_X, :N_IN],
                    cw[CW_MU, :N_ACTION],
                    cw[CW_SIGMA, :N_ACTION],
                )
                _jinv_T_M_nu(vm.M, nu, gw[GW_JINV], cw[CW_NET, :6], x)
                for i in range(6):
                    x[6 + i] = eta[i]
                    x[12 + i] = integral[i]
                for i in range(N_IN):
                    x[i] *= ck.input_scale[i]
                _forward(ck.weights[ck.member[b]], x, mu, sig, cw[CW_NET : CW_NET + 2])
                for i in range(N_ACTION):  # the offset is 0 except for a residual policy
                    a = mu[i] if ck.deterministic else mu[i] + sig[i] * xi[i]
                    action[i] = ck.action_offset[i] + ck.action_scale[i] * a
            elif ck.kind == KIND_CONSTANT:
                for i in range(N_ACTION):
                    action[i] = ck.weights[ck.member[b], i]
            # KIND_ACTION: ``action`` holds the raw action given from outside (e.g. an RL agent)
            ok = True
            for i in range(N_ACTION):  # floor 0 unless certified: floor + softplus(a)
                a = ck.action_floor[i] + _softplus(action[i]) if ck.positive_actions else action[i]
                action[i] = a
                ok = ok and a > 0.0
            for k in range(3):
                _fill_from_lambda(ck.P, ck.P_inv, action[6 * k : 6 * k + 6], gw[GW_M1 + k])
            eps = action[N_ACTION - 1]
        alpha = _gains(vm.M, eta, gw, dJi, eps, ck.alpha_mode, True)
        kd, ki, kp = gw[GW_KD], gw[GW_KI], gw[GW_KP]
        for i in range(6):
            s = 0.0
            for j in range(6):
                s += kp[i, j] * e[j] + ki[i, j] * integral[j] - kd[i, j] * ed[j]
            u[i] = s
    _restoring_trig(vm.W, vm.B, vm.r_g, vm.r_b, st, ct * sf, ct * cf, tau)  # as `_restoring`
    for i in range(6):  # tau = g + J^T u
        s = 0.0
        for j in range(6):
            s += J[j, i] * u[j]
        tau[i] += s
    return alpha, ok
