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

import csv
import contextlib
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from .control import ConstantGains, LBPolicy
from .lyapunov import N_ACTION
from .policy import N_WEIGHTS

__all__ = ["RunDirError", "atomic_savefig", "atomic_savez", "atomic_write_bytes", "atomic_write_text",
           "find_policy", "load_json", "load_npz", "load_policy", "npz_path", "prepare_run_dir",
           "read_csv_rows", "save_policy"]


class RunDirError(ValueError):
    """The run directory cannot be used (exists, or is not a resumable run)."""


@contextlib.contextmanager
def _atomic_file(path: Path):
    """A binary file object that becomes ``path`` only when the block completes: a temporary file
    in the same folder, flushed to disk, then renamed over ``path`` (removed on any error)."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    with _atomic_file(path) as f:
        f.write(data)
    return path


def atomic_write_text(path: str | Path, text: str) -> Path:
    """`atomic_write_bytes` for UTF-8 text."""
    return atomic_write_bytes(path, text.encode())


def atomic_savez(path: str | Path, compressed: bool = False, **arrays) -> Path:
    """``np.savez`` (or ``savez_compressed``) to exactly ``path``, atomically."""
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def atomic_savefig(fig, path: str | Path, **kw) -> Path:
    """``fig.savefig(path)`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    fmt = kw.pop("format", None) or path.suffix.lstrip(".") or "png"
    with _atomic_file(path) as f:
        fig.savefig(f, format=fmt, **kw)
    return path


def npz_path(path: str | Path) -> Path:
    """The file ``np.savez(path)`` writes: ``path`` with ``.npz`` appended unless it ends so."""
    p = Path(path)
    return p if p.name.endswith(".npz") else p.with_name(p.name + ".npz")


def _short(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {msg[:200]}" if msg else type(exc).__name__


def load_npz(path: str | Path, what: str = "uuvpid file") -> dict[str, np.ndarray]:
    """Every array of an .npz file; a missing, truncated, empty or damaged file (any failure to
    parse it) raises one ValueError naming it."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{p}: is a directory, not a {what}")
    if not p.exists():
        raise ValueError(f"{p}: no such file (expected a {what})")
    try:
        with np.load(p, allow_pickle=False) as z:
            if not hasattr(z, "files"):
                raise ValueError("a single .npy array, not an .npz archive")
            return {k: z[k] for k in z.files}
    except Exception as exc:  # BadZipFile, EOFError, zlib.error, CRC errors, bad headers, ...
        raise ValueError(f"{p}: not a readable {what} ({_short(exc)})") from None


def load_json(path: str | Path, what: str = "JSON file"):
    """The content of a JSON file; a missing, unreadable or damaged one is one ValueError naming it."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{p}: is a directory, not a {what}")
    try:
        return json.loads(p.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{p}: no such file (expected a {what})") from None
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"{p}: not a readable {what} ({_short(exc)})") from None


def read_csv_rows(path: str | Path, what: str = "CSV file") -> list[dict]:
    """The rows of a CSV file with a header, as written by `csv.DictWriter`.

    An unreadable file, one cut short (its last line has no line end, or a row has fewer or more
    cells than the header) or one that is not UTF-8 is one ValueError naming it.
    """
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{p}: not a readable {what} ({_short(exc)})") from None
    if text and not text.endswith("\n"):
        raise ValueError(f"{p}: damaged {what} (cut short: the last line is incomplete)")
    try:
        rows = list(csv.DictReader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise ValueError(f"{p}: not a readable {what} ({_short(exc)})") from None
    for i, r in enumerate(rows, start=2):
        if None in r or None in r.values():
            raise ValueError(f"{p}: damaged {what} (line {i} has not as many cells as the header)")
    return rows


def check_out_dir(path: str | Path, overwrite: bool = False) -> None:
    """Refuse an output directory that is a file, or exists non-empty without ``overwrite``, or
    whose first existing ancestor is not a directory (checked before anything is written)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise RunDirError(f"output directory {path} exists and is not a directory")
    if path.exists() and any(path.iterdir()) and not overwrite:
        raise RunDirError(f"output directory {path} already exists and is not empty "
                          "(choose another --out, or pass --overwrite)")
    for parent in path.parents:  # the first existing ancestor must be a directory
        if parent.exists():
            if not parent.is_dir():
                raise RunDirError(f"cannot create {path}: {parent} is not a directory")
            break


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
        common = dict(P=P, alpha_mode=text("alpha_mode"), positive_actions=flag("positive_actions"),
                      certified=flag("certified", False), name=name)
        w = vector("weights", N_ACTION if param == "constant" else N_WEIGHTS)
        if param == "constant":
            return ConstantGains(params=w, **common)
        if param == "residual":
            return LBPolicy(weights=w, input_scaling=flag("input_scaling"), deterministic=True,
                            offset=vector("offset", N_ACTION),
                            offset_scale=vector("offset_scale", N_ACTION), **common)
        return LBPolicy(weights=w, input_scaling=flag("input_scaling"),
                        deterministic=deterministic, **common)
    except KeyError as exc:
        raise ValueError(f"{p}: not a uuvpid policy file (missing field {exc})") from None
    except (TypeError, ValueError, np.linalg.LinAlgError) as exc:
        raise ValueError(f"{p}: not a valid uuvpid policy file ({exc})") from None
