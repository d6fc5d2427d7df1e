"""Export a trained controller as a self-describing, versioned JSON bundle for `uuvpid.interop.runtime`.

The bundle (version 2, JSON Schema ``uuvpid/data/schema/bundle-v2.json``; docs/deployment.md §2)
holds everything the control law needs and nothing else: its conventions (NED/FRD, units), the
input, output and action layout, the set-point, the policy (layer spec, flat weights, input
scaling), P and the gain-map settings, the controller's vehicle model (its mass matrix, restoring
data, thruster allocation, limits, rotor and time constants), the control period, provenance
(uuvpid version, the resolved policy file and its SHA-256, the training config hash) and a
SHA-256 of the content. Gains are deterministic (the policy mean) unless sampling is asked for.
ONNX export of the policy network is in `export_onnx` (optional extra ``export``).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path

import numpy as np

from .. import __version__
from ..artifacts import find_policy, load_policy
from ..constants import LAYERS, N_IN, N_OUT, SIGMA_MIN
from ..control.controllers import ConstantGains, LBPolicy, LyapunovPID
from ..control.lyapunov import CERT_FLOOR, EPS_MAX, EPS_MIN
from ..control.policy import DEFAULT_INPUT_SCALE
from ..fileio import atomic_write_bytes, atomic_write_text, load_npz, write_target
from ..physics.simulator import CONTROL_DT
from ..physics.vehicle import Vehicle, load_vehicle
from .runtime import BUNDLE_FORMAT, BUNDLE_VERSION, bundle_hash

# |x_i| beyond which the ONNX network's input counts as corrupted (docs/deployment.md §7): far
# above any reachable p = J^-T M nu, eta - eta_d or integral within the runtime's bounds
ONNX_X_MAX = 1.0e9

__all__ = [
    "ONNX_X_MAX",
    "bundle_from_controller",
    "bundle_of_policy",
    "export_bundle",
    "export_onnx",
    "find_policy",
    "onnx_available",
]


_ETA = (["x", "y", "z", "phi", "theta", "psi"], ["m", "m", "m", "rad", "rad", "rad"])
_NU = (["u", "v", "w", "p", "q", "r"], ["m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s"])
_TAU = (["X", "Y", "Z", "K", "M", "N"], ["N", "N", "N", "N m", "N m", "N m"])


def _signal(name: str, frame: str, comps: tuple[list[str], list[str]], description: str) -> dict:
    return {
        "name": name,
        "frame": frame,
        "size": len(comps[0]),
        "components": comps[0],
        "units": comps[1],
        "description": description,
    }


def _layout(n: int) -> dict:
    """The ``io`` section: what `Controller.step` takes and returns, the policy input and action."""
    forces = ([f"thruster {i}" for i in range(n)], ["N"] * n)
    return {
        "inputs": [
            _signal("eta", "NED", _ETA, "measured pose: NED position, zyx Euler angles (unwrapped)"),
            _signal("nu", "FRD", _NU, "measured body velocity"),
            _signal("eta_d", "NED", _ETA, "set-point pose, held constant (default: setpoint.eta_d)"),
        ],
        "outputs": [
            _signal("forces", "thrusters", forces, "saturated force commands, model.allocation order"),
            _signal("tau", "FRD", _TAU, "body wrench command before allocation"),
        ],
        "policy_input": [
            {"name": "p", "start": 0, "stop": 6, "description": "J^-T M nu (NED momentum)"},
            {"name": "eta_tilde", "start": 6, "stop": 12, "description": "eta - eta_d, angles unwrapped"},
            {"name": "I", "start": 12, "stop": 18, "description": "sum of dt e, e = wrap(eta_d - eta)"},
        ],
        "action": [
            {"name": "Lambda1", "start": 0, "stop": 6, "description": "kd = M_eta + P diag(.) P^-1"},
            {"name": "Lambda2", "start": 6, "stop": 12, "description": "ki = P diag(.) P^-1"},
            {
                "name": "Lambda3",
                "start": 12,
                "stop": 18,
                "description": "kp = kd + 2 ki / alpha + P diag(.) P^-1",
            },
            {"name": "eps", "start": 18, "stop": 19, "description": "alpha's margin"},
        ],
    }


def bundle_from_controller(
    controller,
    model="rexrov2",
    dt: float = CONTROL_DT,
    provenance: dict | None = None,
    setpoint=None,
) -> dict:
    """The bundle dict (version 2) of an `LBPolicy` or `LyapunovPID` using the vehicle ``model``.

    ``setpoint`` (6,) is the bundle's default eta_d (NED m, rad; zero, the training task, if
    omitted); ``provenance`` is merged over ``{"uuvpid_version": ...}``.
    """
    v = load_vehicle(model)
    eta_d = np.zeros(6) if setpoint is None else np.asarray(setpoint, dtype=float)
    if eta_d.shape != (6,) or not np.all(np.isfinite(eta_d)):
        raise ValueError(f"setpoint: expected 6 finite numbers, got {np.shape(setpoint)}")
    th = v.thrusters
    b = {
        "format": BUNDLE_FORMAT,
        "version": BUNDLE_VERSION,
        "created_by": f"uuvpid {__version__}",
        # docs/conventions.md §1-§3, stated so that a robot can check them (docs/deployment.md §2)
        "conventions": {
            "earth_frame": "NED",
            "body_frame": "FRD",
            "euler": "zyx: R = Rz(psi) Ry(theta) Rx(phi)",
            "order": "SNAME",
            "units": {
                "eta": _ETA[1],
                "nu": _NU[1],
                "tau": _TAU[1],
                "forces": "N",
                "rotor_speed": "rad/s",
                "time": "s",
            },
        },
        "io": _layout(v.n_thrusters),
        "setpoint": {"eta_d": eta_d.tolist(), "kind": "constant"},
        "control_period": dt,
        "model": {
            "name": v.name,
            "M": v.M.tolist(),
            "weight": v.weight,
            "buoyancy": v.buoyancy,
            "cog": v.cog.tolist(),
            "cob": v.cob.tolist(),
            "allocation": v.allocation.tolist(),
            "allocation_pinv": v.allocation_pinv.tolist(),
            "max_thrust": [t.max_thrust for t in th],
            "max_thrust_reverse": [t.max_thrust_reverse for t in th],
            "rotor_constant": [t.rotor_constant for t in th],
            "rotor_constant_reverse": [t.rotor_constant_reverse for t in th],
            "time_constant": [t.time_constant for t in th],
            "vehicle": v.to_dict(),
            # an under-actuated model's controlled DOFs (docs/vehicle_model.md §15); absent = all
            **({"dof_mask": v.dof_mask.tolist()} if len(v.controlled_dofs) < 6 else {}),
        },
        "provenance": {"uuvpid_version": __version__, **(provenance or {})},
    }
    if isinstance(controller, ConstantGains):  # constant parameters: the fixed-gain form
        a = np.asarray(controller.action(), dtype=float)
        if a.ndim != 1:
            raise ValueError("export one parameter set (shape (19,)), not a population")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(np.asarray(controller.P, dtype=float)))):
            raise ValueError(f"cannot export {controller.name!r}: its parameters or P contain NaN or inf")
        P = np.asarray(controller.P, dtype=float)
        Pi = np.linalg.inv(P)
        M = np.stack([P @ np.diag(a[6 * k : 6 * k + 6]) @ Pi for k in range(3)])
        controller = LyapunovPID(
            M=M,
            eps=float(a[18]),
            alpha_mode=controller.alpha_mode,
            name=controller.name,
            filter_gain=_filter_gain(controller),
        )
    if isinstance(controller, LBPolicy):
        w = np.asarray(controller.weights, dtype=float)
        if w.ndim != 1:
            raise ValueError("export one policy (weights of shape (2918,)), not a population")
        arrays = {
            "weights": w,
            "P": controller.P,
            "offset": controller.offset,
            "offset_scale": controller.offset_scale,
        }
        for k, arr in arrays.items():
            if arr is not None and not np.all(np.isfinite(np.asarray(arr, dtype=float))):
                raise ValueError(f"cannot export {controller.name!r}: its {k} contain NaN or inf")
        b["controller"] = {"kind": "policy", "name": controller.name, **_filter_entry(controller)}
        b["policy"] = {
            "layers": [dict(layer) for layer in LAYERS],
            "weights": w.tolist(),  # x = [p, eta_tilde, I] (io.policy_input) times input_scale
            "input_scale": (DEFAULT_INPUT_SCALE if controller.input_scaling else np.ones(N_IN)).tolist(),
            "sigma_min": SIGMA_MIN,  # action (io.action) = mu [+ sigma xi when sampling]
        }
        b["gain_map"] = {
            "P": np.asarray(controller.P).tolist(),
            "alpha_mode": controller.alpha_mode,
            "eps_clip": [EPS_MIN, EPS_MAX],
            "positive_actions": bool(controller.positive_actions or controller.certified),
            "deterministic": controller.deterministic,
            # action = floor + softplus(offset + scale * (mu [+ sigma xi])) when positive
            "action_floor": (CERT_FLOOR if controller.certified else np.zeros(19)).tolist(),
            "action_offset": (
                np.zeros(19) if controller.offset is None else np.asarray(controller.offset, float)
            ).tolist(),
            "action_scale": (
                np.ones(19) if controller.offset_scale is None else np.asarray(controller.offset_scale, float)
            ).tolist(),
        }
    elif isinstance(controller, LyapunovPID):
        if not (
            np.all(np.isfinite(np.asarray(controller.M, dtype=float))) and np.isfinite(float(controller.eps))
        ):
            raise ValueError(f"cannot export {controller.name!r}: its M or eps contain NaN or inf")
        b["controller"] = {
            "kind": "fixed",
            "name": controller.name,
            "M": np.asarray(controller.M).tolist(),
            "eps": controller.eps,
            **_filter_entry(controller),
        }
        b["gain_map"] = {
            "alpha_mode": controller.alpha_mode,
            "eps_clip": [EPS_MIN, EPS_MAX],
            "positive_actions": False,
            "deterministic": True,
        }
    else:
        raise ValueError(f"cannot export a {type(controller).__name__}; expected LBPolicy or LyapunovPID")
    b["sha256"] = bundle_hash(b)
    return b


def export_bundle(
    source: str | Path,
    out: str | Path,
    variant: str = "lb",
    deterministic: bool = True,
    overwrite: bool = False,
) -> Path:
    """Write the bundle of the policy in ``source`` (a run directory or policy.npz) to ``out``.

    ``deterministic=False`` keeps a stochastic policy's sampling (docs/deployment.md §6).
    """
    out = Path(out)
    if write_target(out).is_dir():
        raise ValueError(f"{out} is a directory, not a bundle file name")
    if os.path.lexists(out) and not overwrite:
        raise ValueError(f"{out} already exists (pass --overwrite to replace it)")
    bundle = bundle_of_policy(source, variant=variant, deterministic=deterministic)
    write_target(out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(bundle, indent=1) + "\n", overwrite=overwrite)
    return out


def bundle_of_policy(source: str | Path, variant: str = "lb", deterministic: bool = True) -> dict:
    """The bundle dict of the policy in ``source`` (a run directory or policy.npz); writes nothing.

    Provenance names the policy file by its path inside the run (``train/tuned/policy.npz``, or
    its file name) and its SHA-256: no absolute path, nothing that depends on where the run lies
    (docs/deployment.md §2). The model is the vehicle the policy file embeds (``model_vehicle``),
    else the file or name it records.
    """
    path = Path(find_policy(source, variant)).resolve()
    pol = load_policy(path, deterministic=deterministic, variant=variant)
    z = load_npz(path, "uuvpid policy file")
    src = Path(source).resolve()
    try:
        rel = path.relative_to(src if src.is_dir() else src.parent).as_posix()
    except ValueError:
        rel = path.name
    model: Vehicle | str
    try:
        if "model_vehicle" in z:
            from ..physics.vehicle import vehicle_from_dict  # noqa: I001

            model = vehicle_from_dict(json.loads(str(z["model_vehicle"])), f"{rel} (model_vehicle)")
        else:
            model = str(z["model"]) if "model" in z else "rexrov2"
        prov = {
            "policy_file": rel,
            "policy_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            "config_hash": str(z["config_hash"]),
            "variant": str(z["variant"]),
            "selected": str(z["selected"]),
        }
    except KeyError as exc:
        raise ValueError(f"{path}: not a uuvpid policy file (missing field {exc})") from None
    return bundle_from_controller(pol, model=model, provenance=prov)


def onnx_available() -> bool:
    """True if the optional extra ``export`` (the ``onnx`` package) is installed."""
    import importlib.util

    return importlib.util.find_spec("onnx") is not None


def _filter_gain(controller) -> float:
    """The one pose-filter gain l of a controller (docs/pose_filter.md); 1 = off."""
    g = np.asarray(getattr(controller, "filter_gain", 1.0), dtype=float).reshape(-1)
    if g.size != 1:
        raise ValueError("export one controller (one filter gain), not a population")
    return float(g[0])


def _filter_entry(controller) -> dict:
    """The bundle's ``controller.filter_gain`` (only when the filter is on: an older runtime reads
    a bundle without it as unfiltered, which it is)."""
    g = _filter_gain(controller)
    return {"filter_gain": g} if g < 1.0 else {}


def export_onnx(
    policy: LBPolicy, out: str | Path, *, bundle_sha256: str, dtype: str = "float32", overwrite: bool = True
) -> Path:
    """Write the policy network (x (b, 18) -> mu (b, 19), sigma (b, 19), x_ok (b,)) as an ONNX model.

    Needs the optional extra ``export`` (the ``onnx`` package). Input scaling is folded into the
    first layer's weights, so the graph takes the raw x = [p, eta_tilde, I] (io.policy_input of
    the bundle). ``x_ok`` is true where every input of the row is finite and within
    ``+-ONNX_X_MAX``; mu and sigma are finite for every input (NaN is read as 0, the rest
    clipped), and a consumer uses them only where ``x_ok`` holds. ``dtype`` is the type of the
    inputs, outputs and weights: ``"float32"`` (the default: what embedded inference engines
    take) or ``"float64"``. The model's metadata names
    the bundle it belongs to: ``uuvpid.bundle_sha256`` (docs/deployment.md §7).
    """
    try:
        import onnx
        from onnx import TensorProto, helper, numpy_helper
    except ImportError:
        raise ValueError("ONNX export needs the optional extra: pip install 'uuvpid[export]'") from None
    from ..control.policy import unflatten

    if not isinstance(policy, LBPolicy):
        raise ValueError(
            "ONNX export needs a policy network (an LBPolicy), not "
            f"{getattr(policy, 'name', type(policy).__name__)!r}"
        )
    if not (isinstance(bundle_sha256, str) and re.fullmatch("[0-9a-f]{64}", bundle_sha256)):
        raise ValueError(f"bundle_sha256: expected 64 lower-case hex digits, got {bundle_sha256!r}")
    types = {"float32": (np.float32, TensorProto.FLOAT), "float64": (np.float64, TensorProto.DOUBLE)}
    if dtype not in types:
        raise ValueError(f"dtype must be 'float32' or 'float64', got {dtype!r}")
    npt, elem = types[dtype]
    w = np.asarray(policy.weights, dtype=float)
    if w.ndim != 1 or not np.all(np.isfinite(w)):
        raise ValueError("ONNX export needs one finite weight vector of shape (2918,)")
    W1, b1, W2, b2, Wm, bm, Ws, bs = unflatten(np.asarray(policy.weights))
    scale = DEFAULT_INPUT_SCALE if policy.input_scaling else np.ones(N_IN)
    W1 = W1 * scale[None, :]  # folded in float64, then rounded once to dtype
    inits = [
        numpy_helper.from_array(a.T.astype(npt), n)
        for a, n in ((W1, "W1"), (W2, "W2"), (Wm, "Wm"), (Ws, "Ws"))
    ]
    inits += [
        numpy_helper.from_array(np.asarray(a).astype(npt), n)
        for a, n in (
            (b1, "b1"),
            (b2, "b2"),
            (bm, "bm"),
            (bs, "bs"),
            (np.array(SIGMA_MIN), "smin"),
            (np.array(1.0), "one"),
            (np.array(0.0), "zero"),
            (np.array(ONNX_X_MAX), "xmax"),
            (np.array(-ONNX_X_MAX), "xmin"),
        )
    ]
    nodes = [
        # fail safe (docs/deployment.md §7): x_ok says whether every input of a row is finite and
        # within +-ONNX_X_MAX; the network sees NaN as 0 and the rest clipped, so mu and sigma are
        # finite for any input, and a consumer holds its last safe command where x_ok is false
        helper.make_node("Abs", ["x"], ["xa"]),
        helper.make_node("LessOrEqual", ["xa", "xmax"], ["xin"]),
        helper.make_node("Cast", ["xin"], ["xinf"], to=elem),
        helper.make_node("ReduceMin", ["xinf"], ["xokf"], axes=[1], keepdims=0),
        helper.make_node("Cast", ["xokf"], ["x_ok"], to=TensorProto.BOOL),
        helper.make_node("IsNaN", ["x"], ["xnan"]),
        helper.make_node("Where", ["xnan", "zero", "x"], ["xz"]),
        helper.make_node("Clip", ["xz", "xmin", "xmax"], ["xc"]),
        helper.make_node("Gemm", ["xc", "W1", "b1"], ["z1"]),
        helper.make_node("Sigmoid", ["z1"], ["h1"]),
        helper.make_node("Gemm", ["h1", "W2", "b2"], ["z2"]),
        helper.make_node("Sigmoid", ["z2"], ["h2"]),
        helper.make_node("Gemm", ["h2", "Wm", "bm"], ["mu"]),
        helper.make_node("Gemm", ["h2", "Ws", "bs"], ["zs"]),
        # softplus(z) = relu(z) + log(1 + exp(-|z|)): stable, and every op has float32 and float64 kernels
        helper.make_node("Relu", ["zs"], ["zr"]),
        helper.make_node("Abs", ["zs"], ["za"]),
        helper.make_node("Neg", ["za"], ["zn"]),
        helper.make_node("Exp", ["zn"], ["ze"]),
        helper.make_node("Add", ["ze", "one"], ["z1p"]),
        helper.make_node("Log", ["z1p"], ["zl"]),
        helper.make_node("Add", ["zr", "zl"], ["sp"]),
        helper.make_node("Add", ["sp", "smin"], ["sigma"]),
    ]
    graph = helper.make_graph(
        nodes,
        "uuvpid_policy",
        [helper.make_tensor_value_info("x", elem, [None, N_IN])],
        [
            helper.make_tensor_value_info("mu", elem, [None, N_OUT]),
            helper.make_tensor_value_info("sigma", elem, [None, N_OUT]),
            helper.make_tensor_value_info("x_ok", TensorProto.BOOL, [None]),
        ],
        inits,
    )
    model = helper.make_model(graph, producer_name="uuvpid", opset_imports=[helper.make_opsetid("", 17)])
    model.producer_version = __version__
    helper.set_model_props(
        model,
        {
            "uuvpid.bundle_sha256": bundle_sha256,
            "uuvpid.bundle_format": f"{BUNDLE_FORMAT} v{BUNDLE_VERSION}",
            "uuvpid.input": "x = [p = J^-T M nu (6), eta - eta_d (6), I (6)], NED/FRD, SI (raw, unscaled)",
            "uuvpid.output": "mu, sigma (19) = [Lambda1, Lambda2, Lambda3, eps] of the gain map; "
            f"x_ok: every input finite and within +-{ONNX_X_MAX:g} (else hold the last safe command)",
        },
    )
    onnx.checker.check_model(model)
    out = Path(out)
    atomic_write_bytes(out, model.SerializeToString(), overwrite=overwrite)
    return out
