"""Files written atomically, and read back with errors that name the file.

Every file is written to a temporary name in the same folder and then renamed
(`atomic_write_bytes`, `atomic_savez`): a run killed at any point leaves either the complete file
or the previous one, never a truncated file. The readers turn a missing or damaged file into a
ValueError naming it. The output-directory guards refuse to write into a directory that holds
something, unless told to. numpy only: the physics layer saves trajectories with it.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import tempfile
from pathlib import Path

import numpy as np

__all__ = [
    "RunDirError",
    "atomic_savefig",
    "atomic_savez",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_out_dir",
    "load_json",
    "load_npz",
    "npz_path",
    "prepare_run_dir",
    "read_csv_rows",
]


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
        raise RunDirError(
            f"output directory {path} already exists and is not empty "
            "(choose another --out, or pass --overwrite)"
        )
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
