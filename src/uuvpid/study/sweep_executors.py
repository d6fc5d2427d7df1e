"""Running sweep cells: the unit of work and the executors (docs/sweeps.md §2, §3).

A cell trains one variant (and the base a residual variant corrects) with one training seed, then
evaluates it beside the naive PID on the sweep's common evaluation episodes. `run_cell` is the
unit of work; it returns the cell's files as bytes, and the driver writes them, so workers need no
shared file system.

`SerialExecutor` runs the cells one after another in this process; `RayExecutor` runs one Ray task
per cell, on a local Ray instance that it starts and stops, or on a cluster (``address``). Both run
the same `run_cell`, so they give bit-identical numbers. Ray is an optional extra
(``pip install 'uuvpid[distributed]'``); it is imported only by `RayExecutor`. Part of
`uuvpid.study.sweep` (spec, executors, store, run).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import secrets
import shutil
import socket
import sys
import tempfile
import time
import traceback
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from .. import rundir
from ..config import (
    config_from_dict,
)
from .sweep_spec import FORMAT, cell_id

__all__ = ["RayExecutor", "RayMissing", "SerialExecutor", "make_executor", "run_cell"]


class RayMissing(ValueError):
    """The Ray executor was asked for and Ray is not installed."""


# ---------------------------------------------------------------------------------------------
# The unit of work


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _ray_node() -> dict:
    """The Ray node running this task ({} outside Ray)."""
    ray = sys.modules.get("ray")
    if ray is None or not ray.is_initialized():
        return {}
    try:
        ctx = ray.get_runtime_context()
        return {"node_id": ctx.get_node_id(), "node_ip": ray.util.get_node_ip_address()}
    except Exception:  # a worker without a runtime context: the host name is still recorded
        return {}


def run_cell(spec: Mapping) -> dict:
    """Train a cell's variants and evaluate the last beside the naive PID (docs/sweeps.md §2).

    ``spec`` is `Cell.spec`. Returns ``{"status": "ok", "files": {name: bytes}, "info": {...}}``
    (the files of the cell directory) or, if anything raised, ``{"status": "failed", "error",
    "traceback", "info"}``: a failure is data, so that the driver retries it and goes on.
    ``info`` says where and how long it ran (host, pid, Ray node, wall times [s]).
    """
    t0 = time.perf_counter()
    info: dict = {"host": socket.gethostname(), "pid": os.getpid(), "started": _now()}
    try:
        files = _run_cell(spec, info)
    except Exception as exc:  # any failure of one cell is recorded; the sweep goes on
        info.update(_ray_node(), wall_s=round(time.perf_counter() - t0, 3), finished=_now())
        return {
            "status": "failed",
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(limit=20),
            "info": info,
        }
    info.update(_ray_node(), wall_s=round(time.perf_counter() - t0, 3), finished=_now())
    return {"status": "ok", "files": files, "info": info}


def _run_cell(spec: Mapping, info: dict) -> dict:
    from ..artifacts import save_policy
    from ..learning.train import LOG_COLUMNS, train
    from .evaluate import evaluate

    if spec.get("format") != FORMAT:
        raise ValueError(f"cell format {spec.get('format')!r}, this uuvpid reads {FORMAT}")
    threads = spec.get("threads")
    if threads:
        import numba

        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))  # type: ignore[attr-defined]
    configs = {v: config_from_dict(d, check_variants=False) for v, d in spec["configs"].items()}
    # a worker with another uuvpid would resolve the same file differently: refuse, do not mix
    got = cell_id({v: c.to_dict() for v, c in configs.items()}, spec["evaluation_seed"], spec["files"])
    if got != spec["id"]:
        raise ValueError(
            f"cell {spec['id']}: this worker resolves its config to {got} (another uuvpid "
            "version on this node?)"
        )
    for path, sha in spec["files"].items():
        p = Path(path)
        if not p.is_file() or hashlib.sha256(p.read_bytes()).hexdigest() != sha:
            raise ValueError(
                f"vehicle file {path}: missing or different on host {info['host']} "
                "(a sweep needs the same vehicle files at the same paths on every node)"
            )
    out: dict = {}
    runs: dict = {}
    variants = list(configs)
    t = time.perf_counter()
    for v in variants:  # in memory: a killed worker leaves no files behind
        base = configs[v].policy.residual_base
        runs[v] = train(configs[v], v, base=runs[base].policy if base else None)
    info["train_wall_s"] = round(time.perf_counter() - t, 3)
    with tempfile.TemporaryDirectory(prefix="uuvpid-cell-") as tmp:  # save_policy writes a file
        for v, r in runs.items():
            pre = "" if v == variants[-1] else f"base/{v}/"
            pol = Path(tmp) / f"{v}.npz"
            save_policy(pol, r.policy, configs[v], v, r.selected, r.validation_cost)
            out[pre + rundir.POLICY] = pol.read_bytes()
            out[pre + rundir.TRAIN_LOG] = _csv_bytes(LOG_COLUMNS, r.log)
            out[pre + rundir.CONFIG] = configs[v].to_toml().encode()
            info.setdefault("validation_cost", {})[v] = r.validation_cost
            info.setdefault("selected", {})[v] = r.selected
    variant = variants[-1]
    t = time.perf_counter()
    cfg = configs[variant]
    ev = evaluate(
        cfg.replace(seed=spec["evaluation_seed"]),
        {variant: runs[variant].policy},
        controllers=list(cfg.evaluate.controllers),
    )
    info["eval_wall_s"] = round(time.perf_counter() - t, 3)
    out[rundir.METRICS] = (json.dumps(_strict(ev.metrics), indent=1, allow_nan=False) + "\n").encode()
    return out


def _csv_bytes(columns, rows) -> bytes:
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue().encode()


def _strict(x):
    """``x`` with non-finite floats as None (strict JSON) and numpy scalars as Python ones."""
    if isinstance(x, Mapping):
        return {k: _strict(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_strict(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


# ---------------------------------------------------------------------------------------------
# Executors (docs/sweeps.md §3)


class SerialExecutor:
    """Runs the cells one after another in this process (for debugging; same numbers as Ray)."""

    name = "serial"

    def __init__(self, cpus_per_cell: int | None = None):
        self.threads = cpus_per_cell
        self._queue: dict = {}
        self._next = 0

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def started(self) -> bool:
        return True  # nothing to start

    def start(self) -> None:
        pass

    def describe(self) -> str:
        return "serial executor (this process)"

    def capacity(self) -> int:
        return 1

    def submit(self, spec: dict):
        self._next += 1
        self._queue[self._next] = spec
        return self._next

    def wait(self, handles: Sequence, timeout: float | None = None) -> list:
        """Run the first pending cell now: [(handle, outcome)]."""
        h = handles[0]
        return [(h, run_cell(self._queue.pop(h)))]

    def cancel(self, handles: Sequence) -> None:
        for h in handles:
            self._queue.pop(h, None)

    def close(self) -> None:
        self._queue.clear()


def _import_ray():
    try:
        import ray
    except ImportError:
        raise RayMissing(
            "the Ray executor needs Ray, an optional extra: pip install 'uuvpid[distributed]' "
            "(or run the cells in this process with --executor serial)"
        ) from None
    return ray


class RayExecutor:
    """One Ray task per cell, on a local Ray instance or on a cluster (docs/sweeps.md §3).

    Parameters
    ----------
    address : str, optional
        ``"auto"`` or ``host:port`` of a running cluster. None starts a local instance on this
        machine's cores, bound to the loopback address (its files in a temporary directory,
        removed at the end), and stops it in `close`. When this process is already connected
        to Ray (``ray.init`` was called), that connection is used and left open.
    cpus_per_cell : int
        CPUs reserved for each cell (its Numba threads).
    num_cpus : int, optional
        CPUs of the local instance (default: all of this machine's).
    init_kwargs : dict, optional
        More arguments to ``ray.init``.
    """

    name = "ray"

    def __init__(
        self,
        address: str | None = None,
        *,
        cpus_per_cell: int = 1,
        num_cpus: int | None = None,
        init_kwargs: dict | None = None,
    ):
        if not isinstance(cpus_per_cell, int) or isinstance(cpus_per_cell, bool) or cpus_per_cell < 1:
            raise ValueError(f"--cpus-per-cell: expected an integer >= 1, got {cpus_per_cell!r}")
        self.address = address
        self.cpus_per_cell = cpus_per_cell
        self.num_cpus = num_cpus
        self.init_kwargs = dict(init_kwargs or {})
        self._ray: Any = None
        self._owns = False
        self._tmp: str | None = None
        self._env: dict = {}
        self._remote: Any = None
        self._cpus = 0.0
        self._checked = 0.0

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def started(self) -> bool:
        return self._remote is not None

    def start(self) -> None:
        """Connect to Ray (or start the local instance); idempotent. `run_sweep` starts an
        executor that is not started and closes it at the end; one started by the caller (``with
        RayExecutor(...) as ex:``) stays open for more sweeps, its workers warm."""
        if self._remote is not None:
            return
        if self.address is None and "ray" not in sys.modules:
            # a local instance binds the loopback address: Ray would otherwise resolve 127.0.0.1 to
            # this machine's network address (its constant is read when ray is imported)
            self._setenv("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        ray = _import_ray()
        self._ray = ray
        quiet = {"log_to_driver": False, "logging_level": "WARNING"}
        if ray.is_initialized():
            self._owns = False
        elif self.address is None:
            self._setenv("RAY_USAGE_STATS_ENABLED", "0")
            if os.environ.get("RAY_AUTH_MODE", "") != "disabled" and not (
                os.environ.get("RAY_AUTH_TOKEN") or os.environ.get("RAY_AUTH_TOKEN_PATH")
            ):
                # a throwaway instance gets a throwaway token, rather than one written to ~/.ray
                self._setenv("RAY_AUTH_TOKEN", _process_token())
            self._tmp = tempfile.mkdtemp(prefix="uuvpid-ray-")
            try:
                ray.init(
                    num_cpus=self.num_cpus,
                    include_dashboard=False,
                    _node_ip_address="127.0.0.1",
                    _temp_dir=self._tmp,
                    **{**quiet, **self.init_kwargs},
                )
            except Exception as exc:
                self.close()
                raise ValueError(f"cannot start a local Ray instance: {type(exc).__name__}: {exc}") from None
            self._owns = True
        else:
            try:
                ray.init(address=self.address, **{**quiet, **self.init_kwargs})
            except Exception as exc:
                raise ValueError(
                    f"--address {self.address}: cannot connect to the Ray cluster "
                    f"({type(exc).__name__}: {exc})"
                ) from None
            self._owns = True
        biggest = max(
            (n.get("Resources", {}).get("CPU", 0.0) for n in ray.nodes() if n.get("Alive")), default=0.0
        )
        if biggest < self.cpus_per_cell:
            self.close()
            raise ValueError(
                f"--cpus-per-cell {self.cpus_per_cell}: no Ray node has that many CPUs "
                f"(the largest has {biggest:g})"
            )
        # retries are the driver's (run_sweep), so that a crash and an exception count alike
        self._remote = ray.remote(run_cell).options(
            num_cpus=self.cpus_per_cell, max_retries=0, scheduling_strategy="SPREAD"
        )

    def _setenv(self, key: str, value: str) -> None:
        if key not in os.environ:
            self._env[key] = None
            os.environ[key] = value

    def describe(self) -> str:
        ray = self._ray
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        cpus = ray.cluster_resources().get("CPU", 0.0)
        where = (
            f"Ray at {self.address}"
            if self.address is not None
            else "a local Ray instance"
            if self._owns
            else "the connected Ray cluster"
        )
        return f"{where}: {len(nodes)} node(s), {cpus:g} CPUs, {self.cpus_per_cell} per cell"

    def capacity(self) -> int:
        """Cells to keep in flight: the cluster's CPUs / CPUs per cell (re-read every 5 s, so
        nodes that join are used)."""
        now = time.monotonic()
        if now - self._checked > 5.0:
            self._cpus = float(self._ray.cluster_resources().get("CPU", 0.0))
            self._checked = now
        return max(1, int(self._cpus // self.cpus_per_cell))

    def submit(self, spec: dict):
        return self._remote.remote({**spec, "threads": self.cpus_per_cell})

    def wait(self, handles: Sequence, timeout: float | None = 1.0) -> list:
        """The finished cells among ``handles`` [(handle, outcome)], waiting at most ``timeout`` s."""
        ray = self._ray
        ready, rest = ray.wait(list(handles), num_returns=1, timeout=timeout)
        if ready and rest:
            more, _ = ray.wait(rest, num_returns=len(rest), timeout=0)
            ready += more
        out = []
        for h in ready:
            try:
                out.append((h, ray.get(h)))
            except Exception as exc:  # the worker or its node died, the task was cancelled, ...
                out.append(
                    (
                        h,
                        {
                            "status": "failed",
                            "error": f"{type(exc).__name__}: {_first_line(exc)}",
                            "traceback": "",
                            "info": {},
                        },
                    )
                )
        return out

    def cancel(self, handles: Sequence) -> None:
        for h in handles:
            try:
                self._ray.cancel(h, force=True)
            except Exception:  # already finished, or the connection is gone
                pass

    def close(self) -> None:
        """Disconnect (and stop a local instance this executor started); restore the environment."""
        ray = self._ray
        if ray is not None and self._owns and ray.is_initialized():
            ray.shutdown()
        self._owns = False
        self._remote = None
        for k, v in self._env.items():
            if v is None:
                os.environ.pop(k, None)
        self._env = {}
        if self._tmp:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None


_TOKEN: list = []


def _process_token() -> str:
    """One random token per process for the local instances it starts (Ray caches the first)."""
    if not _TOKEN:
        _TOKEN.append(secrets.token_hex(32))
    return _TOKEN[0]


def _first_line(exc: BaseException) -> str:
    lines = [ln for ln in str(exc).splitlines() if ln.strip()]
    return lines[0][:300] if lines else ""


def make_executor(
    kind: str = "ray", *, address: str | None = None, cpus_per_cell: int = 1, num_cpus: int | None = None
):
    """``"serial"`` or ``"ray"`` (checks that Ray is installed; connects in `run_sweep`)."""
    if kind == "serial":
        if address is not None:
            raise ValueError("--address: only for --executor ray")
        return SerialExecutor(cpus_per_cell)
    if kind == "ray":
        import importlib.util

        try:
            found = importlib.util.find_spec("ray") is not None
        except (ImportError, ValueError):
            found = False
        if not found:  # before anything is written
            _import_ray()
        return RayExecutor(address, cpus_per_cell=cpus_per_cell, num_cpus=num_cpus)
    raise ValueError(f"--executor: expected serial or ray, got {kind!r}")
