"""Run-directory artefacts: policy files, the run-directory guard, atomic writes.

This module sits below training, evaluation and export, so that none of them needs another to
read what the other wrote. Every file is written to a temporary name in the same folder and then
renamed (`atomic_write_bytes`, `atomic_savez`): a run killed at any point leaves either the
complete file or the previous one, never a truncated file.

A policy file (``policy.npz``) holds the flat parameters and everything needed to rebuild the
controller: ``weights`` (D,), ``P`` (6, 6), ``variant``, ``parameterization`` (``network``,
``constant`` or ``residual``), ``alpha_mode``, ``input_scaling``, ``positive_actions``,
``certified``, ``offset`` and ``offset_scale`` (19,) (the residual's base parameters and correction
scale; zeros and ones otherwise), ``selected``,
``validation_cost``, ``config_hash``, ``plant``, ``model``. Files written before the tuned
variants existed lack the newer keys and load as the network parameterisation.
"""

from __future__ import annotations

import io
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from .control import ConstantGains, LBPolicy

__all__ = ["RunDirError", "atomic_savez", "atomic_write_bytes", "atomic_write_text", "find_policy",
           "load_policy", "prepare_run_dir", "save_policy"]


class RunDirError(ValueError):
    """The run directory cannot be used (exists, or is not a resumable run)."""


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """`atomic_write_bytes` for UTF-8 text."""
    return atomic_write_bytes(path, text.encode())


def atomic_savez(path: str | Path, compressed: bool = False, **arrays) -> Path:
    """``np.savez`` (or ``savez_compressed``) to exactly ``path``, atomically."""
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def load_npz(path: str | Path, what: str = "uuvpid file") -> dict[str, np.ndarray]:
    """Every array of an .npz file; a damaged file raises one ValueError naming it."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ValueError(f"{path}: not a readable {what} ({type(exc).__name__}: {exc})") from None


def prepare_run_dir(out: Path, overwrite: bool = False, resume: bool = False) -> None:
    """Create ``out``; refuse an existing non-empty one unless overwrite/resume says otherwise."""
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out} exists and is not a directory")
    if out.exists() and any(out.iterdir()) and not (overwrite or resume):
        raise RunDirError(f"{out} already exists and is not empty (use --overwrite, or --resume)")
    if resume and not (out / "checkpoint.npz").is_file():
        raise RunDirError(f"{out}: nothing to resume (no checkpoint.npz)")
    if overwrite and not resume and out.exists():
        for name in ("checkpoint.npz", "train_log.csv", "policy.npz", "config.toml"):
            (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)


def find_policy(run_dir: str | Path, variant: str = "lb") -> Path:
    """The policy file of a run: RUN_DIR/policy.npz (a train run) or RUN_DIR/train/VARIANT/policy.npz."""
    p = Path(run_dir)
    for cand in (p if p.suffix == ".npz" else p / "policy.npz", p / "train" / variant / "policy.npz"):
        if cand.is_file():
            return cand
    raise ValueError(f"no trained policy found in {p} (looked for policy.npz and train/{variant}/policy.npz)")


def save_policy(path: str | Path, controller, config, variant: str, selected: str,
                validation_cost: float) -> Path:
    """Write a trained controller (an `LBPolicy` or `ConstantGains`) to an .npz file, atomically."""
    if isinstance(controller, ConstantGains):
        param, weights, offset, oscale = "constant", controller.params, None, None
        scaling = False
    else:
        param = "residual" if controller.offset is not None else "network"
        weights, offset, scaling = controller.weights, controller.offset, controller.input_scaling
        oscale = controller.offset_scale
    return atomic_savez(
        path, weights=np.asarray(weights, dtype=float), P=np.asarray(controller.P, dtype=float),
        variant=np.array(variant), parameterization=np.array(param),
        alpha_mode=np.array(controller.alpha_mode), input_scaling=np.array(bool(scaling)),
        positive_actions=np.array(bool(controller.positive_actions)),
        certified=np.array(bool(controller.certified)),
        offset=np.zeros(19) if offset is None else np.asarray(offset, dtype=float),
        offset_scale=np.ones(19) if oscale is None else np.asarray(oscale, dtype=float),
        selected=np.array(selected), validation_cost=np.array(validation_cost),
        config_hash=np.array(config.hash()), plant=np.array(config.vehicle.plant),
        model=np.array(config.vehicle.model))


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
    try:
        name = str(z["variant"])
        param = str(z["parameterization"]) if "parameterization" in z else "network"
        certified = bool(z["certified"]) if "certified" in z else False
        common = dict(P=z["P"], alpha_mode=str(z["alpha_mode"]),
                      positive_actions=bool(z["positive_actions"]), certified=certified, name=name)
        w = np.asarray(z["weights"], dtype=float)
        if w.ndim != 1 or not np.all(np.isfinite(w)):
            raise ValueError("weights must be one finite vector")
        if param == "constant":
            return ConstantGains(params=w, **common)
        if param == "residual":
            return LBPolicy(weights=w, input_scaling=bool(z["input_scaling"]), deterministic=True,
                            offset=np.asarray(z["offset"], dtype=float),
                            offset_scale=np.asarray(z["offset_scale"], dtype=float), **common)
        if param != "network":
            raise ValueError(f"unknown parameterization {param!r}")
        return LBPolicy(weights=w, input_scaling=bool(z["input_scaling"]),
                        deterministic=deterministic, **common)
    except KeyError as exc:
        raise ValueError(f"{p}: not a uuvpid policy file (missing field {exc})") from None
    except ValueError as exc:
        raise ValueError(f"{p}: not a valid uuvpid policy file ({exc})") from None
