"""Dependency-light runtime of a trained controller (numpy only): what a ROS 2 node calls at 20 Hz.

    ctrl = Controller.from_bundle("controller.json")   # written by `uuvpid export`
    ctrl.reset()                                        # new episode: integral = 0
    f, info = ctrl.step(eta, nu)                        # thruster forces (n,) [N]; info: tau, gains

This module deliberately imports nothing from the rest of uuvpid (no numba, no scipy): it is a
second, plain-numpy implementation of the control law of `uuvpid.control.controllers` and the gain map of
`uuvpid.control.lyapunov`, and the tests check that the two agree to 1e-12 on recorded episodes.

Bundle (JSON, ``format = "uuvpid-controller"``, ``version = 1``): the policy (layer spec and flat
weights, or none for the naive PID), P, the gain-map settings, the controller's vehicle model
(mass matrix, restoring data, thruster allocation, forward limits ``max_thrust`` and reverse
limits ``max_thrust_reverse``, the latter optional: the forward ones if absent), the control
period, and a SHA-256 of the content.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

__all__ = ["BUNDLE_FORMAT", "BUNDLE_VERSION", "Controller", "bundle_hash"]

BUNDLE_FORMAT = "uuvpid-controller"
BUNDLE_VERSION = 1


def bundle_hash(bundle: dict) -> str:
    """SHA-256 of the canonical JSON of a bundle without its ``sha256`` field."""
    body = {k: v for k, v in bundle.items() if k != "sha256"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _wrap(a):
    return a - 2 * math.pi * np.ceil((a - math.pi) / (2 * math.pi))


def _rot(phi, th, psi):
    cf, sf, ct, st, cp, sp = (
        math.cos(phi),
        math.sin(phi),
        math.cos(th),
        math.sin(th),
        math.cos(psi),
        math.sin(psi),
    )
    return np.array(
        [
            [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
            [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
            [-st, ct * sf, ct * cf],
        ]
    )


def _jac(eta):
    phi, th = eta[3], eta[4]
    c = math.cos(th)
    c = c if abs(c) >= 1e-9 else math.copysign(1e-9, c)
    t = math.sin(th) / c
    T = np.array(
        [
            [1, math.sin(phi) * t, math.cos(phi) * t],
            [0, math.cos(phi), -math.sin(phi)],
            [0, math.sin(phi) / c, math.cos(phi) / c],
        ]
    )
    J = np.zeros((6, 6))
    J[:3, :3], J[3:, 3:] = _rot(*eta[3:]), T
    return J


def _jac_inv(eta):
    phi, th = eta[3], eta[4]
    cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
    Ji = np.zeros((6, 6))
    Ji[:3, :3] = _rot(*eta[3:]).T
    Ji[3:, 3:] = [[1, 0, -st], [0, cf, ct * sf], [0, -sf, ct * cf]]
    return Ji


def _jac_inv_derivatives(eta):
    """dJ^-1/dphi, dtheta, dpsi (3, 6, 6) by the product rule on R = Rz Ry Rx."""
    phi, th, psi = eta[3:]
    cf, sf, ct, st, cp, sp = (
        math.cos(phi),
        math.sin(phi),
        math.cos(th),
        math.sin(th),
        math.cos(psi),
        math.sin(psi),
    )
    Rx = np.array([[1, 0, 0], [0, cf, -sf], [0, sf, cf]])
    Ry = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    Rz = np.array([[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]])
    dRx = np.array([[0, 0, 0], [0, -sf, -cf], [0, cf, -sf]])
    dRy = np.array([[-st, 0, ct], [0, 0, 0], [-ct, 0, -st]])
    dRz = np.array([[-sp, -cp, 0], [cp, -sp, 0], [0, 0, 0]])
    dR = [Rz @ Ry @ dRx, Rz @ dRy @ Rx, dRz @ Ry @ Rx]
    dTi = [
        np.array([[0, 0, 0], [0, -sf, ct * cf], [0, -cf, -ct * sf]]),
        np.array([[0, 0, -ct], [0, 0, -st * sf], [0, 0, -st * cf]]),
        np.zeros((3, 3)),
    ]
    out = np.zeros((3, 6, 6))
    for a in range(3):
        out[a, :3, :3], out[a, 3:, 3:] = dR[a].T, dTi[a]
    return out


def _sigmoid(x):
    return np.where(x >= 0, 1 / (1 + np.exp(-np.abs(x))), np.exp(-np.abs(x)) / (1 + np.exp(-np.abs(x))))


def _softplus(x):
    return np.log1p(np.exp(-np.abs(x))) + np.maximum(x, 0.0)


class Controller:
    """A trained LB-PID (or the naive PID) from a bundle, stepped one measurement at a time."""

    def __init__(self, bundle: dict):
        if not isinstance(bundle, dict):
            raise ValueError(
                f"not a {BUNDLE_FORMAT} bundle (expected a JSON object, got {type(bundle).__name__})"
            )
        if bundle.get("format") != BUNDLE_FORMAT:
            raise ValueError(f"not a {BUNDLE_FORMAT} bundle (format = {bundle.get('format')!r})")
        if bundle.get("version") != BUNDLE_VERSION:
            raise ValueError(
                f"bundle version {bundle.get('version')!r} is not supported (expected {BUNDLE_VERSION})"
            )
        if "sha256" not in bundle:  # mandatory: a bundle without it cannot be checked
            raise ValueError("bundle has no sha256: it cannot be checked (re-export it with uuvpid export)")
        if bundle["sha256"] != bundle_hash(bundle):
            raise ValueError("bundle hash mismatch: the file was modified or corrupted")
        try:
            self._load(bundle)
        except (KeyError, TypeError, IndexError, AttributeError) as exc:
            raise ValueError(f"malformed bundle ({type(exc).__name__}: {exc})") from None
        self.reset()

    def _load(self, bundle: dict) -> None:
        self.bundle = bundle
        m = bundle["model"]
        self.M = np.array(m["M"], dtype=float)
        self.W, self.B = float(m["weight"]), float(m["buoyancy"])
        self.r_g, self.r_b = np.array(m["cog"], dtype=float), np.array(m["cob"], dtype=float)
        self.B_pinv = np.array(m["allocation_pinv"], dtype=float)
        self.f_max = np.array(m["max_thrust"], dtype=float)
        # asymmetric thrusters (docs/vehicle_model.md §9); a bundle without the key is symmetric
        self.f_max_reverse = np.array(m.get("max_thrust_reverse", m["max_thrust"]), dtype=float)
        if self.f_max_reverse.shape != self.f_max.shape:
            raise ValueError(
                f"model.max_thrust_reverse: expected {self.f_max.size} limits, got {self.f_max_reverse.size}"
            )
        self.dt = float(bundle["control_period"])
        g = bundle["gain_map"]
        self.alpha_mode = g["alpha_mode"]
        self.eps_clip = tuple(g["eps_clip"])
        self.positive_actions = bool(g["positive_actions"])
        self.action_floor = np.array(g.get("action_floor", [0.0] * 19), dtype=float)
        self.action_offset = np.array(g.get("action_offset", [0.0] * 19), dtype=float)
        self.action_scale = np.array(g.get("action_scale", [1.0] * 19), dtype=float)
        self.deterministic = bool(g["deterministic"])
        self.kind = bundle["controller"]["kind"]
        if self.kind == "fixed":
            self.M_fixed = np.array(bundle["controller"]["M"], dtype=float)
            self.eps_fixed = float(bundle["controller"]["eps"])
        else:
            pol = bundle["policy"]
            w = np.array(pol["weights"], dtype=float)
            self.layers, i = [], 0
            for spec in pol["layers"]:
                n_in, n_out = spec["in"], spec["out"]
                W = w[i : i + n_in * n_out].reshape(n_out, n_in)
                b = w[i + n_in * n_out : i + n_in * n_out + n_out]
                i += n_in * n_out + n_out
                self.layers.append((spec["name"], W, b))
            if i != w.size:
                raise ValueError(f"policy: layer spec uses {i} weights, the bundle has {w.size}")
            self.input_scale = np.array(pol["input_scale"], dtype=float)
            self.sigma_min = float(pol["sigma_min"])
            self.P = np.array(g["P"], dtype=float)
            self.P_inv = np.linalg.inv(self.P)

    @classmethod
    def from_bundle(cls, path: str | Path) -> Controller:
        """Load a controller bundle (JSON) written by `uuvpid export`."""
        p = Path(path)
        if p.is_dir():
            raise ValueError(f"{p}: is a directory, not a controller bundle")
        try:
            bundle = json.loads(p.read_bytes().decode("utf-8"))
        except OSError as exc:
            raise ValueError(f"{p}: cannot read the controller bundle ({exc.strerror or exc})") from None
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise ValueError(f"{p}: not a readable controller bundle ({type(exc).__name__}: {exc})") from None
        try:
            return cls(bundle)
        except ValueError as exc:
            raise ValueError(f"{p}: {exc}") from None

    def reset(self) -> None:
        """Start a new episode: the integral of the error is set to zero."""
        self.integral = np.zeros(6)

    # -- the pieces ------------------------------------------------------------------------

    def policy_heads(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """mu, sigma (19,) of the policy for the input x = [p, eta, I] (18,) (before scaling)."""
        h = np.asarray(x, dtype=float) * self.input_scale
        heads = {}
        for name, W, b in self.layers:
            if name.startswith("hidden"):
                h = _sigmoid(W @ h + b)
            else:
                heads[name] = W @ h + b
        return heads["mu"], _softplus(heads["sigma"]) + self.sigma_min

    def gains(self, eta: np.ndarray, M123: np.ndarray, eps: float) -> dict:
        """kp, ki, kd (6, 6) and alpha of the Lyapunov gain map at the pose eta."""
        Ji = _jac_inv(eta)
        M_eta = Ji.T @ self.M @ Ji
        dJi = _jac_inv_derivatives(eta)
        S = np.zeros((6, 6))
        for a in range(3):
            X = dJi[a].T @ self.M @ Ji
            S += _wrap(eta[3 + a]) * (X + X.T)
        kd, ki = M_eta + M123[0], M123[1].copy()
        if self.alpha_mode == "paper":
            den = -kd - 2 * M_eta + S
            ratio = np.abs(np.divide(-kd, den, out=np.zeros((6, 6)), where=den != 0))
            alpha = ratio.max() + eps
            if abs(alpha) < 1e-12:
                alpha = math.copysign(1e-12, alpha) if alpha != 0 else 1e-12
        else:
            e = min(max(eps, self.eps_clip[0]), self.eps_clip[1])
            A = 0.25 * (kd + kd.T)
            Bm = A + 0.5 * (M_eta + M_eta.T) - 0.25 * (S + S.T)
            amax = 1.0
            if np.all(np.linalg.eigvalsh(A) > 0):
                L = np.linalg.cholesky(A)
                Li = np.linalg.inv(L)
                C = Li @ Bm @ Li.T
                lmax = np.linalg.eigvalsh(0.5 * (C + C.T))[-1]
                if lmax > 1.0:
                    amax = 1.0 / lmax
            alpha = amax * math.exp(-e)
        kp = kd + (2.0 / alpha) * ki + M123[2]
        return {"kp": kp, "ki": ki, "kd": kd, "alpha": alpha, "M_eta": M_eta, "S": S}

    def restoring(self, eta: np.ndarray) -> np.ndarray:
        """g(eta) of the controller's model (Fossen 2011, eq. 4.6)."""
        sf, cf, st, ct = math.sin(eta[3]), math.cos(eta[3]), math.sin(eta[4]), math.cos(eta[4])
        W, B, rg, rb = self.W, self.B, self.r_g, self.r_b
        gx, gy, gz = rg * W - rb * B
        return np.array(
            [
                (W - B) * st,
                -(W - B) * ct * sf,
                -(W - B) * ct * cf,
                -gy * ct * cf + gz * ct * sf,
                gz * st + gx * ct * cf,
                -gx * ct * sf - gy * st,
            ]
        )

    # -- one control step -----------------------------------------------------------------

    def step(self, eta, nu, xi=None, rng: np.random.Generator | None = None):
        """One 20 Hz control step from the measured pose and body velocity.

        Parameters
        ----------
        eta, nu : array_like, shape (6,)
            Measured pose (NED m, rad) and body velocity (m/s, rad/s).
        xi : array_like, shape (19,), optional
            Standard normal draws for the stochastic policy; drawn from ``rng`` if omitted
            (the policy mean is used if the bundle is deterministic or neither is given).

        Returns
        -------
        forces : ndarray, shape (n,)
            Thruster force commands [N], saturated per thruster to [-max_thrust_reverse, max_thrust].
        info : dict
            ``tau`` (6,) body wrench command, ``action`` (19,) or None, and the gains.
        """
        eta = np.asarray(eta, dtype=float)
        nu = np.asarray(nu, dtype=float)
        if (
            eta.shape != (6,)
            or nu.shape != (6,)
            or not (np.all(np.isfinite(eta)) and np.all(np.isfinite(nu)))
        ):
            raise ValueError("eta and nu must be finite arrays of shape (6,)")
        e = -np.concatenate([eta[:3], _wrap(eta[3:])])
        self.integral = self.integral + self.dt * e
        action = None
        if self.kind == "fixed":
            M123, eps = self.M_fixed, self.eps_fixed
        else:
            p = _jac_inv(eta).T @ (self.M @ nu)
            mu, sigma = self.policy_heads(np.concatenate([p, eta, self.integral]))
            if xi is None and rng is not None and not self.deterministic:
                xi = rng.standard_normal(19)
            a = mu if (self.deterministic or xi is None) else mu + sigma * np.asarray(xi, dtype=float)
            a = self.action_offset + self.action_scale * a  # a residual policy's base and scale
            action = self.action_floor + _softplus(a) if self.positive_actions else a
            lam = action[:18].reshape(3, 6)
            M123 = np.stack([self.P @ np.diag(lam[k]) @ self.P_inv for k in range(3)])
            eps = float(action[18])
        g = self.gains(eta, M123, eps)
        J = _jac(eta)
        u = g["kp"] @ e + g["ki"] @ self.integral - g["kd"] @ (J @ nu)
        tau = self.restoring(eta) + J.T @ u
        forces = np.clip(self.B_pinv @ tau, -self.f_max_reverse, self.f_max)
        return forces, {"tau": tau, "action": action, **g}
