"""The cell store of a sweep directory (docs/sweeps.md §4).

A finished cell is the directory ``OUT/cells/<id>/``, renamed into place when complete; a cell that
raised is retried, then recorded as failed. A re-run skips the finished cells, so an interrupted
sweep loses at most the cells that were running. Part of `uuvpid.study.sweep` (spec, executors,
store, run).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
from collections.abc import Mapping
from pathlib import Path

from .. import rundir
from ..fileio import LOCK_NAME, RunDirError, atomic_write_bytes, atomic_write_text, check_out_dir, load_json
from .sweep_executors import _strict
from .sweep_spec import FORMAT, Cell

__all__ = ["CellStore", "check_sweep_dir"]

# ---------------------------------------------------------------------------------------------
# The cell store (docs/sweeps.md §4)


class CellStore:
    """``OUT/cells/<id>/``: one directory per recorded cell, each renamed into place complete.

    A finished cell holds ``cell.json`` (status ``ok``, grid values, attempts, host, wall time),
    ``metrics.json``, ``policy.npz``, ``train_log.csv`` and ``config.toml`` (a residual's base in
    ``base/<variant>/``). A failed one holds ``cell.json`` with status ``failed`` and the error.
    """

    def __init__(self, out: str | Path):
        self.out = Path(out)
        self.root = self.out / "cells"

    def read(self, cid: str) -> dict | None:
        """The ``cell.json`` of a cell, or None (not recorded, or unreadable: run it again)."""
        p = self.root / cid / "cell.json"
        if not p.is_file():
            return None
        try:
            d = load_json(p, "cell record")
        except ValueError:
            return None
        if not isinstance(d, dict) or d.get("id") != cid or d.get("status") not in ("ok", "failed"):
            return None
        if d["status"] == "ok" and not (self.root / cid / rundir.METRICS).is_file():
            return None
        return d

    def status(self, cid: str) -> str:
        """``done``, ``failed`` or ``missing``."""
        d = self.read(cid)
        return "missing" if d is None else ("done" if d["status"] == "ok" else "failed")

    def metrics(self, cid: str) -> dict:
        return load_json(self.root / cid / rundir.METRICS, "cell metrics file")

    def clean(self) -> None:
        """Remove what an interrupted write left (``.tmp-*``, ``.old-*``); under the sweep lock."""
        if self.root.is_dir():
            for p in self.root.glob(".*-*"):
                if p.name.startswith((".tmp-", ".old-")):
                    shutil.rmtree(p, ignore_errors=True)

    def write(self, cell: Cell, outcome: Mapping, attempts: int) -> dict:
        """Record a cell: its files into a temporary directory, then one rename (atomic)."""
        self.root.mkdir(parents=True, exist_ok=True)
        tag = f"{os.getpid()}-{secrets.token_hex(4)}"
        tmp = self.root / f".tmp-{cell.id}-{tag}"
        tmp.mkdir()
        try:
            for name, data in (outcome.get("files") or {}).items():
                p = tmp / name
                p.parent.mkdir(parents=True, exist_ok=True)
                atomic_write_bytes(p, data)
            rec = {
                "id": cell.id,
                "status": outcome["status"],
                "values": cell.values,
                "variant": cell.variant,
                "seed": cell.seed,
                "evaluation_seed": cell.evaluation_seed,
                "config_hash": cell.config.hash(),
                "attempts": attempts,
                "format": FORMAT,
                "info": _strict(outcome.get("info") or {}),
            }
            if outcome["status"] != "ok":
                rec["error"] = outcome.get("error", "")
                rec["traceback"] = outcome.get("traceback", "")
            atomic_write_text(tmp / "cell.json", json.dumps(rec, indent=1) + "\n")
            final = self.root / cell.id
            if final.exists():  # a failed record (or a damaged one) is replaced
                old = self.root / f".old-{cell.id}-{tag}"
                os.rename(final, old)
                os.rename(tmp, final)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.rename(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return rec


def _Lock(out: Path):
    """The sweep directory's lock: the one run-directory lock of uuvpid (docs/file_safety.md §6)."""
    from ..locks import RunLock

    return RunLock(out, "uuvpid sweep")


def check_sweep_dir(out: str | Path) -> bool:
    """Refuse an output directory that is neither new, empty, nor a sweep directory (one with
    ``sweep.json``). Returns True when it is a sweep directory already (a re-run)."""
    out = Path(out)
    if (out / "sweep.json").is_file():
        try:
            d = load_json(out / "sweep.json", "sweep directory file")
        except ValueError as exc:
            raise RunDirError(str(exc)) from None
        if not isinstance(d, dict) or d.get("kind") != "uuvpid-sweep":
            raise RunDirError(f"{out}/sweep.json: not written by uuvpid sweep")
        if d.get("format") != FORMAT:
            raise RunDirError(
                f"{out}: a sweep directory of format {d.get('format')!r}; this uuvpid "
                f"writes format {FORMAT} (choose another --out)"
            )
        return True
    if out.is_dir() and any(p.name != LOCK_NAME for p in out.iterdir()):
        raise RunDirError(
            f"output directory {out} is not empty and not a sweep directory (no sweep.json); "
            "choose another --out (a sweep resumes only in a directory it wrote)"
        )
    check_out_dir(out, overwrite=False)  # a file, or a file on the way to it
    return False
