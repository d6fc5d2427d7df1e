"""Controllers on disk: save, find and load the policy file of a run (``policy.npz``).

This module sits above the controllers and below training, evaluation and export, so that none
of them needs another to read what the other wrote. It is written atomically (`uuvpid.fileio`).

A policy file (``policy.npz``) holds the flat parameters and everything needed to rebuild the
controller: ``weights`` (D,), ``P`` (6, 6), ``variant``, ``parameterization`` (``network``,
``constant`` or ``residual``), ``alpha_mode``, ``input_scaling``, ``positive_actions``,
``certified``, ``offset`` and ``offset_scale`` (19,) (the residual's base parameters and correction
scale; zeros and ones otherwise), ``filter_gain`` (the pose filter's gain l, 1 = off;
docs/pose_filter.md), ``selected``,
``validation_cost``, ``config_hash``, ``plant``, ``model`` and ``model_vehicle`` (the model's
vehicle file as JSON in the TOML layout, with its controlled DOFs: a bundle exported from a moved
run needs no vehicle file; docs/training_and_evaluation.md §8). Files written before the tuned
variants existed lack the newer keys and load as the network parameterisation.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from . import rundir
from .constants import N_ACTION, N_WEIGHTS
from .control.controllers import ConstantGains, LBPolicy
from .fileio import atomic_savez, load_npz

__all__ = ["find_policy", "load_policy", "save_policy"]


def find_policy(run_dir: str | Path, variant: str = "lb") -> Path:
    """The policy file of a run: RUN_DIR/policy.npz (a train run) or RUN_DIR/train/VARIANT/policy.npz."""
    p = Path(run_dir)
    for cand in (p if p.suffix == ".npz" else p / rundir.POLICY, rundir.RunDir(p).policy(variant)):
        if cand.is_file():
            return cand
    raise ValueError(f"no trained policy found in {p} (looked for policy.npz and train/{variant}/policy.npz)")


def save_policy(
    path: str | Path,
    controller,
    config,
    variant: str,
    selected: str,
    validation_cost: float,
    *,
    model=None,
) -> Path:
    """Write a trained controller (an `LBPolicy` or `ConstantGains`) to an .npz file, atomically;
    ``model`` is the controller's model `Vehicle` (default: the config's)."""
    if isinstance(controller, ConstantGains):
        param, weights, offset, oscale = "constant", controller.params, None, None
        scaling = False
    else:
        param = "residual" if controller.offset is not None else "network"
        weights, offset, scaling = controller.weights, controller.offset, controller.input_scaling
        oscale = controller.offset_scale
    return atomic_savez(
        path,
        weights=np.asarray(weights, dtype=float),
        P=np.asarray(controller.P, dtype=float),
        variant=np.array(variant),
        parameterization=np.array(param),
        alpha_mode=np.array(controller.alpha_mode),
        input_scaling=np.array(bool(scaling)),
        positive_actions=np.array(bool(controller.positive_actions)),
        certified=np.array(bool(controller.certified)),
        offset=np.zeros(19) if offset is None else np.asarray(offset, dtype=float),
        offset_scale=np.ones(19) if oscale is None else np.asarray(oscale, dtype=float),
        filter_gain=np.array(float(np.asarray(controller.filter_gain, dtype=float).reshape(-1)[0])),
        selected=np.array(selected),
        validation_cost=np.array(validation_cost),
        config_hash=np.array(config.hash()),
        plant=np.array(config.vehicle.plant),
        model=np.array(config.vehicle.model),
        model_vehicle=np.array(json.dumps((model or config.vehicle.load_model()).to_dict())),
    )


def load_policy(path: str | Path, deterministic: bool = False, variant: str = "lb"):
    """Read a controller written by `save_policy`: a ``policy.npz``, a train run directory, or a
    reproduce run directory (its ``train/<variant>/policy.npz``).

    Returns an `LBPolicy` (network and residual parameterisations; a residual is always
    deterministic) or a `ConstantGains`.
    """
    p = Path(path)
    if not p.exists():
        raise ValueError(f"policy file {p} not found")
    p = find_policy(p, variant)
    z = load_npz(p, "uuvpid policy file")

    def text(k: str, default: str | None = None) -> str:
        if k not in z and default is not None:
            return default
        a = z[k]
        if a.shape != () or a.dtype.kind not in "US":
            raise ValueError(f"{k}: expected a string, got an array of shape {a.shape}")
        return str(a)

    def flag(k: str, default: bool | None = None) -> bool:
        if k not in z and default is not None:
            return default
        a = z[k]
        if a.shape != () or a.dtype.kind not in "bi":
            raise ValueError(f"{k}: expected true or false, got an array of shape {a.shape}")
        return bool(a)

    def vector(k: str, n: int) -> np.ndarray:
        a = np.asarray(z[k], dtype=float)
        if a.shape != (n,):
            raise ValueError(f"{k}: expected one vector of shape ({n},), got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{k}: contains NaN or inf")
        return a

    def number(k: str, default: float) -> float:
        if k not in z:
            return default
        a = np.asarray(z[k])
        if a.shape != () or a.dtype.kind not in "fi" or not (math.isfinite(float(a)) and float(a) > 0):
            raise ValueError(f"{k}: expected one finite number > 0")
        return float(a)

    try:
        name = text("variant")
        param = text("parameterization", "network")
        if param not in ("network", "constant", "residual"):
            raise ValueError(f"unknown parameterization {param!r}")
        P = np.asarray(z["P"], dtype=float)
        if P.shape != (6, 6) or not np.all(np.isfinite(P)):
            raise ValueError(f"P: expected a finite (6, 6) matrix, got shape {P.shape}")
        cond = np.linalg.cond(P)
        if not math.isfinite(cond) or cond > 1e12:
            raise ValueError(f"P: singular (condition number {cond:.3g})")
        common: dict[str, Any] = dict(
            P=P,
            alpha_mode=text("alpha_mode"),
            positive_actions=flag("positive_actions"),
            certified=flag("certified", False),
            name=name,
            filter_gain=number("filter_gain", 1.0),  # a file from before the pose filter: off
        )
        w = vector("weights", N_ACTION if param == "constant" else N_WEIGHTS)
        if param == "constant":
            return ConstantGains(params=w, **common)
        if param == "residual":
            return LBPolicy(
                weights=w,
                input_scaling=flag("input_scaling"),
                deterministic=True,
                offset=vector("offset", N_ACTION),
                offset_scale=vector("offset_scale", N_ACTION),
                **common,
            )
        return LBPolicy(weights=w, input_scaling=flag("input_scaling"), deterministic=deterministic, **common)
    except KeyError as exc:
        raise ValueError(f"{p}: not a uuvpid policy file (missing field {exc})") from None
    except (TypeError, ValueError, np.linalg.LinAlgError) as exc:
        raise ValueError(f"{p}: not a valid uuvpid policy file ({exc})") from None
