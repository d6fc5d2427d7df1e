"""Dependency-light runtime of a trained controller (numpy only): what a ROS 2 node calls at 20 Hz.

    ctrl = Controller.from_bundle("controller.json")   # written by `uuvpid export`; checked on load
    ctrl.reset()                                        # new episode: integral = 0
    f, info = ctrl.step(eta, nu, eta_d=eta_d)           # thruster forces (n,) [N]; info: tau, gains
    w = ctrl.rotor_speeds(f)                            # rotor-speed set-points (n,) [rad/s]

This module deliberately imports nothing from the rest of uuvpid (no numba, no scipy): it is a
second, plain-numpy implementation of the control law of `uuvpid.control.controllers` and the gain map of
`uuvpid.control.lyapunov`, and the tests check that the two agree to 1e-12 on recorded episodes.

Bundle (JSON, ``format = "uuvpid-controller"``, ``version = 2``; docs/deployment.md §2): its
conventions (NED/FRD, SNAME order, units), the input, output and action layout, the set-point,
the policy (layer spec and flat weights, or none for the naive PID), P, the gain-map settings,
the controller's vehicle model (mass matrix, restoring data, thruster allocation, forward limits
``max_thrust`` and reverse limits ``max_thrust_reverse``, the latter optional: the forward ones if
absent; rotor constants and time constants), the control period, provenance and a mandatory
SHA-256 of the content. The layout is fixed by the JSON Schema ``uuvpid/data/schema/bundle-v2.json``,
checked on load by the small built-in checker below (docs/deployment.md §3).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

__all__ = [
    "ANGLE_MAX",
    "BUNDLE_FORMAT",
    "BUNDLE_VERSION",
    "PITCH_MAX",
    "POSITION_MAX",
    "VELOCITY_MAX",
    "XI_MAX",
    "Controller",
    "bundle_hash",
    "bundle_schema",
    "schema_path",
    "validate_bundle",
]

BUNDLE_FORMAT = "uuvpid-controller"
BUNDLE_VERSION = 2

# The readings `Controller.step` accepts (docs/deployment.md §10): the divergence bounds of the
# simulator the controller was trained in (uuvpid.control.closed_loop, equal by a test), since the
# control law was never run outside them. Anything else is refused before any state changes.
POSITION_MAX = 1.0e4  # m, |x|, |y|, |z| of eta and eta_d
VELOCITY_MAX = 1.0e3  # m/s and rad/s, every |nu_i|
PITCH_MAX = 0.5 * math.pi - 1.0e-3  # rad, |theta| of eta and eta_d: the Euler angles are singular at +-90 deg
ANGLE_MAX = 1.0e4  # rad, unwrapped |phi| and |psi| (about 1600 turns)
XI_MAX = 10.0  # |xi_i| of the standard normal draws: beyond 10 sigma (p ~ 1e-23) is a corrupted draw
DT_MAX_PERIODS = 10.0  # dt of a step: 0 < dt <= 10 control periods (a longer gap is a restart)
P_COND_MAX = 1.0e12  # condition number of the gain map's P beyond which it counts as singular
_NAMES = ("x", "y", "z", "phi", "theta", "psi")
_SCHEMA_DIR = Path(__file__).resolve().parents[1] / "data" / "schema"


def bundle_hash(bundle: dict) -> str:
    """SHA-256 (64 hex digits) of the canonical JSON of a bundle without its ``sha256`` field.

    Canonical: sorted keys, no spaces, and no NaN or inf (a non-finite number raises ValueError).
    """
    body = {k: v for k, v in bundle.items() if k != "sha256"}
    try:
        text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    except ValueError:
        where = next(_nonfinite(body, "bundle"), "bundle")
        raise ValueError(f"{where}: NaN or inf: the bundle cannot be hashed or trusted") from None
    return hashlib.sha256(text.encode()).hexdigest()


# -- the schema and its checker (docs/deployment.md §3) -------------------------------------------


def schema_path(version: int = BUNDLE_VERSION) -> Path:
    """The JSON Schema file of bundle ``version`` shipped in the package."""
    return _SCHEMA_DIR / f"bundle-v{version}.json"


def bundle_schema(version: int = BUNDLE_VERSION) -> dict:
    """The JSON Schema (a dict) of bundle ``version``."""
    return json.loads(schema_path(version).read_text(encoding="utf-8"))


# keywords the built-in checker implements; those that only annotate are accepted and ignored
_ANNOTATIONS = {"$schema", "$id", "$defs", "title", "description"}
_KEYWORDS = {
    "type",
    "enum",
    "const",
    "required",
    "properties",
    "additionalProperties",
    "items",
    "minItems",
    "maxItems",
    "minimum",
    "maximum",
    "exclusiveMinimum",
    "pattern",
    "$ref",
    "allOf",
    "if",
    "then",
    "else",
    "not",
}


def _nonfinite(x, where: str) -> Iterator[str]:
    """The paths of every NaN or infinite number in a JSON value."""
    if isinstance(x, float) and not math.isfinite(x):
        yield where
    elif isinstance(x, dict):
        for k, v in x.items():
            yield from _nonfinite(v, f"{where}.{k}")
    elif isinstance(x, list):
        for i, v in enumerate(x):
            yield from _nonfinite(v, f"{where}[{i}]")


def _is_type(x, t: str) -> bool:
    if t == "object":
        return isinstance(x, dict)
    if t == "array":
        return isinstance(x, list)
    if t == "string":
        return isinstance(x, str)
    if t == "boolean":
        return isinstance(x, bool)
    if t == "null":
        return x is None
    if isinstance(x, bool):  # JSON true is not the number 1
        return False
    if t == "number":
        return isinstance(x, int | float)
    if t == "integer":  # JSON Schema: 2.0 is an integer
        return isinstance(x, int) or (isinstance(x, float) and x.is_integer())
    raise ValueError(f"bundle schema: unknown type {t!r}")


def _same(a, b) -> bool:
    """JSON equality: booleans differ from numbers, 1 equals 1.0, containers compare deeply."""
    if isinstance(a, bool) or isinstance(b, bool):
        return isinstance(a, bool) and isinstance(b, bool) and a == b
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    numbers = _is_type(a, "number") and _is_type(b, "number")
    return (numbers or type(a) is type(b)) and a == b


def _errors(x, schema: dict, root: dict, where: str) -> Iterator[str]:
    """Every violation of ``schema`` by ``x`` (messages naming the field), for the keywords above."""
    unknown = set(schema) - _KEYWORDS - _ANNOTATIONS
    if unknown:  # a schema the checker would silently misread is a programming error
        raise ValueError(f"bundle schema uses keywords the built-in checker lacks: {sorted(unknown)}")
    if "$ref" in schema:
        node = root
        for part in schema["$ref"].removeprefix("#/").split("/"):
            node = node[part]
        yield from _errors(x, node, root, where)
    if "type" in schema:
        types = schema["type"] if isinstance(schema["type"], list) else [schema["type"]]
        if not any(_is_type(x, t) for t in types):
            yield f"{where}: expected {' or '.join(types)}, got {type(x).__name__}"
            return
    if "const" in schema and not _same(x, schema["const"]):
        yield f"{where}: must be {json.dumps(schema['const'])}, got {json.dumps(x)[:80]}"
    if "enum" in schema and not any(_same(x, v) for v in schema["enum"]):
        yield f"{where}: must be one of {json.dumps(schema['enum'])}, got {json.dumps(x)[:80]}"
    if _is_type(x, "number"):
        if "minimum" in schema and not x >= schema["minimum"]:
            yield f"{where}: {x} is below the minimum {schema['minimum']}"
        if "maximum" in schema and not x <= schema["maximum"]:
            yield f"{where}: {x} is above the maximum {schema['maximum']}"
        if "exclusiveMinimum" in schema and not x > schema["exclusiveMinimum"]:
            yield f"{where}: {x} must be > {schema['exclusiveMinimum']}"
    if isinstance(x, str) and "pattern" in schema and not re.search(schema["pattern"], x):
        yield f"{where}: {x[:80]!r} does not match {schema['pattern']!r}"
    if isinstance(x, list):
        if "minItems" in schema and len(x) < schema["minItems"]:
            yield f"{where}: expected at least {schema['minItems']} items, got {len(x)}"
        if "maxItems" in schema and len(x) > schema["maxItems"]:
            yield f"{where}: expected at most {schema['maxItems']} items, got {len(x)}"
        if "items" in schema:
            for i, item in enumerate(x):
                yield from _errors(item, schema["items"], root, f"{where}[{i}]")
    if isinstance(x, dict):
        for k in schema.get("required", ()):
            if k not in x:
                yield f"{where}: missing required field {k!r}"
        props = schema.get("properties", {})
        for k, v in x.items():
            if k in props:
                yield from _errors(v, props[k], root, f"{where}.{k}")
            elif schema.get("additionalProperties", True) is False:
                yield f"{where}: unexpected field {k!r}"
    for sub in schema.get("allOf", ()):
        yield from _errors(x, sub, root, where)
    if "if" in schema:
        branch = "then" if next(_errors(x, schema["if"], root, where), None) is None else "else"
        if branch in schema:
            yield from _errors(x, schema[branch], root, where)
    if "not" in schema and next(_errors(x, schema["not"], root, where), None) is None:
        yield f"{where}: must not match {json.dumps(schema['not'])}"


def validate_bundle(bundle: dict, backend: str = "builtin") -> None:
    """Check ``bundle`` against the JSON Schema of its version; raise ValueError naming the field.

    ``backend="builtin"`` (the default, what `Controller` uses) is the checker above, numpy-free
    and dependency-free; ``"jsonschema"`` uses the `jsonschema` package (if installed) on the same
    schema file. Both refuse the same bundles (tests/test_bundle_schema.py; docs/deployment.md §3).
    """
    version = bundle.get("version") if isinstance(bundle, dict) else None
    if not (isinstance(version, int) and not isinstance(version, bool) and schema_path(version).is_file()):
        raise ValueError(
            f"bundle version {version!r} has no schema (this runtime reads version {BUNDLE_VERSION})"
        )
    schema = bundle_schema(version)
    if backend == "builtin":  # every violation, so that each bad field is named (the first 12)
        errs = list(dict.fromkeys(e for e, _ in zip(_errors(bundle, schema, schema, "bundle"), range(12))))
        err = "; ".join(errs) if errs else None
    elif backend == "jsonschema":
        import jsonschema  # optional: only when asked for

        best = jsonschema.exceptions.best_match(jsonschema.Draft202012Validator(schema).iter_errors(bundle))
        err = None if best is None else f"bundle{best.json_path.removeprefix('$')}: {best.message}"
    else:
        raise ValueError(f"backend must be 'builtin' or 'jsonschema', got {backend!r}")
    if err is not None:
        raise ValueError(f"bundle does not follow its schema ({schema_path(version).name}): {err}")


def _vector(x, n: int, name: str) -> np.ndarray:
    """``x`` as a float array of shape (n,), or a ValueError naming ``name`` (a number, not a
    string, bool, complex or object; the right shape; every entry finite)."""
    try:
        a = np.asarray(x)
    except Exception:
        raise ValueError(f"{name}: expected {n} numbers, got {type(x).__name__}") from None
    if a.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected {n} real numbers, got an array of {a.dtype}")
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    a = a.astype(float)
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        raise ValueError(f"{name}[{bad[0]}]: not finite ({a[bad[0]]})")
    return a


def _pose_errors(eta: np.ndarray, name: str) -> list[str]:
    """The bounds of a pose (6,) (docs/deployment.md §10), each violation naming the component."""
    errs = []
    for i in range(6):
        v = float(eta[i])
        lim = POSITION_MAX if i < 3 else PITCH_MAX if i == 4 else ANGLE_MAX
        if not abs(v) <= lim:
            unit = "m" if i < 3 else "rad"
            why = ", where the Euler angles are singular (+-90 deg)" if i == 4 else ""
            errs.append(f"{name}[{i}] ({_NAMES[i]}) = {v:.6g} {unit}: outside +-{lim:.6g} {unit}{why}")
    return errs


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
    """A trained LB-PID (or the naive PID) from a bundle, stepped one measurement at a time.

    The bundle is checked before anything is read from it: format and version, a mandatory
    ``sha256``, the JSON Schema of its version, the hash, then the rules the schema cannot state
    (equal thruster counts, the weight count of the layer spec). Any failure is a ValueError.
    Gains are deterministic (the policy mean) unless a step is given ``xi`` or ``rng``.

    Attributes
    ----------
    setpoint : ndarray, shape (6,)
        The bundle's set-point eta_d (NED m, rad), used when `step` is given none.
    rotor_constant, rotor_constant_reverse : ndarray, shape (n,)
        Thrust per squared rotor speed [N/(rad/s)^2] for forward (f >= 0) and reverse forces.
    """

    def __init__(self, bundle: dict):
        if not isinstance(bundle, dict):
            raise ValueError(
                f"not a {BUNDLE_FORMAT} bundle (expected a JSON object, got {type(bundle).__name__})"
            )
        if bundle.get("format") != BUNDLE_FORMAT:
            raise ValueError(f"not a {BUNDLE_FORMAT} bundle (format = {bundle.get('format')!r})")
        version = bundle.get("version")
        if version == 1:  # docs/deployment.md §4: no frames, units or set-point to check against
            raise ValueError(
                "bundle version 1 predates the bundle schema (it declares no frames, units or "
                "set-point): re-export it with `uuvpid export`"
            )
        if version != BUNDLE_VERSION:
            raise ValueError(f"bundle version {version!r} is not supported (expected {BUNDLE_VERSION})")
        if "sha256" not in bundle:  # mandatory: a bundle without it cannot be checked
            raise ValueError("bundle has no sha256: it cannot be checked (re-export it with uuvpid export)")
        bad = list(dict.fromkeys(_nonfinite(bundle, "bundle")))
        if bad:  # JSON may hold NaN and Infinity: name each such field
            raise ValueError(f"bundle holds NaN or inf in {', '.join(bad[:12])}: it cannot be trusted")
        validate_bundle(bundle)
        if bundle["sha256"] != bundle_hash(bundle):
            raise ValueError("bundle hash mismatch: the file was modified or corrupted")
        try:
            self._load(bundle)
        except (KeyError, TypeError, IndexError, AttributeError) as exc:
            raise ValueError(f"malformed bundle ({type(exc).__name__}: {exc})") from None
        errs = self._check_values()
        if errs:
            raise ValueError("bad bundle: " + "; ".join(errs))
        self.reset()
        # the law at rest on the set-point: a bundle whose weights or gains overflow there is refused
        with np.errstate(all="ignore"):
            try:
                f0, info0, _ = self._law(self.setpoint, np.zeros(6), self.setpoint, None, self.dt)
                finite = bool(np.all(np.isfinite(f0)) and np.all(np.isfinite(info0["tau"])))
            except (ArithmeticError, np.linalg.LinAlgError, ValueError):
                finite = False
        if not finite:
            raise ValueError(
                "bad bundle: the control law gives no finite command at rest on the set-point "
                "(policy.weights, gain_map or controller hold values that overflow)"
            )

    def _load(self, bundle: dict) -> None:
        self.bundle = bundle
        self.sha256 = bundle["sha256"]
        self.setpoint = np.array(bundle["setpoint"]["eta_d"], dtype=float)
        m = bundle["model"]
        self.M = np.array(m["M"], dtype=float)
        self.W, self.B = float(m["weight"]), float(m["buoyancy"])
        self.r_g, self.r_b = np.array(m["cog"], dtype=float), np.array(m["cob"], dtype=float)
        self.B_pinv = np.array(m["allocation_pinv"], dtype=float)
        # the controlled DOFs of an under-actuated vehicle (docs/vehicle_model.md §15): e, the
        # integral and eta_dot are zero in the passive ones; B_pinv allocates the controlled only
        self.dof_mask = np.array(m.get("dof_mask", [1.0] * 6), dtype=float)
        n = self.B_pinv.shape[0]
        self.n_thrusters = n
        self.f_max = np.array(m["max_thrust"], dtype=float)
        # asymmetric thrusters (docs/vehicle_model.md §9); a bundle without the key is symmetric
        self.f_max_reverse = np.array(m.get("max_thrust_reverse", m["max_thrust"]), dtype=float)
        self.rotor_constant = np.array(m["rotor_constant"], dtype=float)
        self.rotor_constant_reverse = np.array(m["rotor_constant_reverse"], dtype=float)
        self.time_constant = np.array(m["time_constant"], dtype=float)
        for key in ("max_thrust", "max_thrust_reverse", "rotor_constant", "rotor_constant_reverse"):
            size = len(m.get(key, m["max_thrust"]))
            if size != n:
                raise ValueError(f"model.{key}: expected {n} values (one per thruster), got {size}")
        if any(len(row) != n for row in m["allocation"]):
            raise ValueError(f"model.allocation: expected 6 rows of {n} thrusters")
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
        # the pose filter run before the law (docs/pose_filter.md); a bundle without it: off
        self.filter_gain = float(bundle["controller"].get("filter_gain", 1.0))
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
            self.P_inv: np.ndarray | None = None  # set by _check_values once P is invertible

    def _check_values(self) -> list[str]:
        """The rules on values a schema cannot state, each error naming its field (all of them)."""
        errs: list[str] = []
        n = self.n_thrusters

        def shaped(name: str, a: np.ndarray, shape: tuple) -> bool:
            if a.shape != shape:
                errs.append(f"{name}: expected shape {shape}, got {a.shape}")
                return False
            return True

        errs += _pose_errors(self.setpoint, "setpoint.eta_d")
        if shaped("model.M", self.M, (6, 6)):
            sym = np.allclose(self.M, self.M.T, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(self.M).max()))
            if not sym or np.linalg.eigvalsh(0.5 * (self.M + self.M.T))[0] <= 0:
                errs.append("model.M: not symmetric positive definite (a mass matrix is)")
        mask_ok = shaped("model.dof_mask", self.dof_mask, (6,))
        if mask_ok and not np.all((self.dof_mask == 0) | (self.dof_mask == 1)):
            errs.append(f"model.dof_mask: expected six 0/1 values, got {self.dof_mask.tolist()}")
            mask_ok = False
        if shaped("model.allocation_pinv", self.B_pinv, (n, 6)) and mask_ok:
            # B^+, or (S B)^+ with S = diag(dof_mask) for an under-actuated model (docs/vehicle_model.md §15)
            A = np.array(self.bundle["model"]["allocation"], dtype=float)
            ref = np.linalg.pinv(self.dof_mask[:, None] * A)
            if not np.allclose(self.B_pinv, ref, rtol=1e-6, atol=1e-9 * max(1.0, np.abs(ref).max())):
                errs.append(
                    "model.allocation_pinv: not the pseudo-inverse of model.allocation (its controlled rows)"
                )
        if not self.dt > 0:
            errs.append(f"control_period: expected > 0 s, got {self.dt}")
        lo, hi = self.eps_clip
        if not lo <= hi:
            errs.append(
                f"gain_map.eps_clip: expected [low, high] with low <= high, got {list(self.eps_clip)}"
            )
        for key in ("action_floor", "action_offset", "action_scale"):
            shaped(f"gain_map.{key}", getattr(self, key), (19,))
        if self.kind == "fixed":
            shaped("controller.M", self.M_fixed, (3, 6, 6))
        else:
            shaped("policy.input_scale", self.input_scale, (18,))
            if not self.sigma_min >= 0:
                errs.append(f"policy.sigma_min: expected >= 0, got {self.sigma_min}")
            if shaped("gain_map.P", self.P, (6, 6)):
                cond = np.linalg.cond(self.P)
                if not cond <= P_COND_MAX:  # NaN and inf too
                    errs.append(
                        f"gain_map.P: singular (condition number {cond:.3g} > {P_COND_MAX:.0e}): "
                        "P diag(Lambda) P^-1 cannot be formed"
                    )
                else:
                    self.P_inv = np.linalg.inv(self.P)
        return errs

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
        """Start a new episode: the integral of the error and the last safe command are zero, and
        the pose filter (if the bundle has one) starts again from the next measured pose."""
        self.integral = np.zeros(6)
        self.last_forces = np.zeros(self.n_thrusters)
        self.eta_hat: np.ndarray | None = None  # the pose filter's estimate (None: not started)
        self.nu_prev = np.zeros(6)

    def filtered_pose(self, eta, nu, dt: float) -> np.ndarray:
        """The pose the law uses: eta itself, or the velocity-aided filter's estimate
        (docs/pose_filter.md): pred = eta_hat + dt J(eta_hat) (nu_prev + nu) / 2,
        eta_hat = pred + l (eta - pred) with the angles' innovation wrapped. No state changes."""
        if self.filter_gain >= 1.0 or self.eta_hat is None:
            return np.array(eta, dtype=float)
        pred = self.eta_hat + dt * (_jac(self.eta_hat) @ (0.5 * (self.nu_prev + nu)))
        innov = eta - pred
        innov[3:] = _wrap(innov[3:])
        return pred + self.filter_gain * innov

    def rotor_speeds(self, forces) -> np.ndarray:
        """Rotor-speed set-points (n,) [rad/s] of thruster forces (n,) [N]: sign(f) sqrt(|f| / k(f)).

        k(f) is the forward rotor constant for f >= 0 and the reverse one for f < 0, as in the
        simulator's thruster chain (docs/vehicle_model.md §9).
        """
        f = _vector(forces, self.n_thrusters, "forces")
        out = np.flatnonzero(~((f <= self.f_max) & (f >= -self.f_max_reverse)))
        if out.size:  # never a set-point beyond what the thruster may produce
            i = out[0]
            raise ValueError(
                f"forces[{i}] = {f[i]:.6g} N: outside the thruster's limits "
                f"[-{self.f_max_reverse[i]:g}, {self.f_max[i]:g}] N"
            )
        k = np.where(f >= 0.0, self.rotor_constant, self.rotor_constant_reverse)
        return np.sign(f) * np.sqrt(np.abs(f) / k)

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

    def gains(self, eta: np.ndarray, M123: np.ndarray, eps: float, eta_d: np.ndarray | None = None) -> dict:
        """kp, ki, kd (6, 6) and alpha of the Lyapunov gain map at the pose eta (6,).

        M_eta follows the true pose; the S term weighs dJ^-1/deta by the wrapped angle errors of
        eta_tilde = eta - eta_d (docs/deployment.md §5; eta_d = 0: docs/lyapunov.md §2.2).
        """
        eta_t = eta if eta_d is None else eta - eta_d
        Ji = _jac_inv(eta)
        M_eta = Ji.T @ self.M @ Ji
        dJi = _jac_inv_derivatives(eta)
        S = np.zeros((6, 6))
        for a in range(3):
            X = dJi[a].T @ self.M @ Ji
            S += _wrap(eta_t[3 + a]) * (X + X.T)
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

    def step(self, eta, nu, eta_d=None, xi=None, rng: np.random.Generator | None = None, dt=None):
        """One 20 Hz control step from the measured pose and body velocity towards a set-point.

        Parameters
        ----------
        eta, nu : array_like, shape (6,)
            Measured pose (NED m, zyx Euler rad; angles unwrapped or not) and body velocity (FRD
            m/s, rad/s).
        eta_d : array_like, shape (6,), optional
            Set-point pose (NED m, rad), held constant; the bundle's ``setpoint`` if omitted. The
            error is e = eta_d - eta with the angles wrapped (docs/deployment.md §5).
        xi : array_like, shape (19,), optional
            Standard normal draws for a stochastic policy. Sampling happens only on request: with
            ``xi``, or with ``rng`` (drawn from it), and only if the bundle is not deterministic;
            otherwise the policy mean gives the gains. |xi_i| <= ``XI_MAX``.
        rng : numpy.random.Generator, optional
            Draws ``xi`` when the bundle samples and no ``xi`` is given.
        dt : float, optional
            Seconds since the previous step (default the bundle's ``control_period``), for the
            integral: 0 < dt <= ``DT_MAX_PERIODS`` control periods.

        Every input is checked before any state changes (docs/deployment.md §10): a non-finite
        or non-physical one (outside the simulator's bounds: ``POSITION_MAX``, ``VELOCITY_MAX``,
        ``PITCH_MAX``, ``ANGLE_MAX``) is a ValueError naming it, and so is a reading at which the
        law would give a non-finite command. After a ValueError the integral is as it was, and
        ``last_forces`` holds the last safe command for the caller to hold (or zero thrust).

        Returns
        -------
        forces : ndarray, shape (n,)
            Thruster force commands [N], finite and saturated per thruster to
            [-max_thrust_reverse, max_thrust].
        info : dict
            ``tau`` (6,) body wrench command [N, N m], ``action`` (19,) or None, and the gains.
        """
        eta = _vector(eta, 6, "eta")
        nu = _vector(nu, 6, "nu")
        eta_d = self.setpoint if eta_d is None else _vector(eta_d, 6, "eta_d")
        errs = _pose_errors(eta, "eta") + _pose_errors(eta_d, "eta_d")
        bad = np.flatnonzero(~(np.abs(nu) <= VELOCITY_MAX))
        if bad.size:
            errs.append(f"nu[{bad[0]}] = {nu[bad[0]]:.6g}: outside +-{VELOCITY_MAX:g} (m/s, rad/s)")
        if errs:
            raise ValueError(f"{errs[0]}; the controller's state is unchanged (docs/deployment.md §10)")
        if xi is not None:
            xi = _vector(xi, 19, "xi")
            big = np.flatnonzero(~(np.abs(xi) <= XI_MAX))
            if big.size:
                raise ValueError(
                    f"xi[{big[0]}] = {xi[big[0]]:.6g}: a standard normal draw beyond +-{XI_MAX:g}; "
                    "the controller's state is unchanged"
                )
        if rng is not None and not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
        if xi is None and rng is not None and not self.deterministic and self.kind != "fixed":
            xi = rng.standard_normal(19)
        if dt is None:
            dt = self.dt
        else:
            if isinstance(dt, bool) or not isinstance(dt, int | float | np.integer | np.floating):
                raise ValueError(f"dt: expected a number of seconds, got {type(dt).__name__}")
            dt = float(dt)
            if not 0.0 < dt <= DT_MAX_PERIODS * self.dt:
                raise ValueError(
                    f"dt = {dt:.6g} s: expected 0 < dt <= {DT_MAX_PERIODS:g} control periods "
                    f"({DT_MAX_PERIODS * self.dt:g} s); after a longer gap, reset() and start again"
                )
        with np.errstate(all="ignore"):
            try:
                eta = self.filtered_pose(eta, nu, dt)
                forces, info, integral = self._law(eta, nu, eta_d, xi, dt)
            except (ArithmeticError, np.linalg.LinAlgError) as exc:
                raise ValueError(
                    f"eta, nu, eta_d: the control law failed at this reading ({type(exc).__name__}); "
                    "the controller's state is unchanged"
                ) from None
        if not (
            np.all(np.isfinite(forces)) and np.all(np.isfinite(info["tau"])) and np.all(np.isfinite(integral))
        ):
            raise ValueError(
                "eta, nu, eta_d: the control law gave a non-finite command at this reading; "
                "the controller's state is unchanged (docs/deployment.md §10)"
            )
        self.integral = integral
        self.last_forces = forces.copy()
        if self.filter_gain < 1.0:
            self.eta_hat, self.nu_prev = eta, nu.copy()
            info["eta_hat"] = eta
        return forces, info

    def _law(self, eta, nu, eta_d, xi, dt):
        """The control law on checked inputs: (forces, info, the new integral); no state changes."""
        # eta_tilde = eta - eta_d, unwrapped, is what the policy sees in place of eta (trained at
        # eta_d = 0: docs/conventions.md §5); e = -eta_tilde with the angles wrapped
        eta_t = eta - eta_d
        e = -np.concatenate([eta_t[:3], _wrap(eta_t[3:])]) * self.dof_mask
        integral = self.integral + dt * e
        action = None
        if self.kind == "fixed":
            M123, eps = self.M_fixed, self.eps_fixed
        else:
            p = _jac_inv(eta).T @ (self.M @ nu)
            mu, sigma = self.policy_heads(np.concatenate([p, eta_t, integral]))
            a = mu if (self.deterministic or xi is None) else mu + sigma * xi
            a = self.action_offset + self.action_scale * a  # a residual policy's base and scale
            action = self.action_floor + _softplus(a) if self.positive_actions else a
            lam = action[:18].reshape(3, 6)
            M123 = np.stack([self.P @ np.diag(lam[k]) @ self.P_inv for k in range(3)])
            eps = float(action[18])
        g = self.gains(eta, M123, eps, eta_d)
        J = _jac(eta)
        u = g["kp"] @ e + g["ki"] @ integral - g["kd"] @ (self.dof_mask * (J @ nu))
        tau = self.restoring(eta) + J.T @ u
        forces = np.clip(self.B_pinv @ tau, -self.f_max_reverse, self.f_max)
        return forces, {"tau": tau, "action": action, **g}, integral
