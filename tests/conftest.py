"""Fixtures shared by several test files: the vehicles, a command-line runner, directory snapshots,
the metric keys of a run, and the runs that are expensive enough to make once per session.

The session-scoped runs are shared read-only; a test that changes one works on a copy.
"""

from __future__ import annotations

import contextlib
import io
import os
import time
import traceback
from pathlib import Path
from typing import NamedTuple

import pytest

# The package is imported inside the fixtures, not here: a test file that needs none of them
# (test_architecture.py reads the source only) still runs while a module of the package is broken.

# ------------------------------------------------------------------------------------ compiling once


@pytest.fixture(scope="session", autouse=True)
def _closed_loop_compiled_once(tmp_path_factory):
    """Under pytest-xdist (``make test``: two workers), the closed loop's kernels are compiled by
    the two workers together, once, instead of by each on its own.

    On an empty cache nearly every test file needs the closed loop, so both workers would compile
    its ~60 kernels at the same time. As `uuvpid.control.warmup` splits that compilation between
    a process and a helper (docs/architecture.md §8), worker gw0 compiles the control law and the
    plant then the episode loop, holding a lock, while the other worker compiles the Lyapunov
    metrics' kernels and then waits for the lock: its rollout then loads everything from numba's
    cache. On a warm cache this takes a second. Without xdist it does nothing (the package's own
    two-core compilation applies)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER")
    if worker is None or os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return
    import fcntl

    import numpy as np

    try:
        from uuvpid.control import warmup
        from uuvpid.control.closed_loop import rollout
        from uuvpid.control.controllers import LyapunovPID
        from uuvpid.physics.scenarios import sample_episodes
        from uuvpid.physics.vehicle import load_vehicle
    except Exception:  # a broken package: the tests say what is wrong, not this fixture
        return
    lock = tmp_path_factory.getbasetemp().parent / "closed-loop-compile.lock"
    with contextlib.suppress(Exception), open(lock, "a") as f:  # only an optimisation
        if worker != "gw0":
            warmup.compile_metrics()
            _compile_steppers()  # while gw0 compiles the episode loop: the other half of the work
        fcntl.flock(f, fcntl.LOCK_EX)  # released when the file closes (or the worker dies)
        if worker == "gw0":
            warmup._compile_control_and_plant()
        plant = load_vehicle("rexrov2")
        ep = sample_episodes("nominal", 1, 2, plant, np.random.default_rng(0))
        rollout(plant, LyapunovPID.naive().kernel(1), ep, log=0)  # the one episode-loop signature


def _compile_steppers() -> None:
    """One step of the two steppers (the gymnasium environments' `LoopStepper`, the wrench-level
    controllers' `WrenchStepper`): each compiles its own copy of the control step, which the
    fast suite would otherwise pay for in the middle of its tests."""
    import numpy as np

    from uuvpid.control.closed_loop import LoopStepper, WrenchStepper
    from uuvpid.control.controllers import ActionPID
    from uuvpid.physics.scenarios import sample_episodes
    from uuvpid.physics.vehicle import load_vehicle

    plant = load_vehicle("rexrov2")
    ep = sample_episodes("nominal", 1, 3, plant, np.random.default_rng(0))
    ls = LoopStepper(plant, ActionPID(np.eye(6)), 1)
    ls.reset(ep)
    ls.step(np.full((1, 19), 0.5))
    ws = WrenchStepper(plant, 1)
    ws.reset(ep)
    ws.step(np.zeros((1, 6)))


# ------------------------------------------------------------------------------------ vehicles


@pytest.fixture(scope="session")
def rexrov2():
    from uuvpid.physics.vehicle import load_vehicle

    return load_vehicle("rexrov2")  # shared by the session: tests only read it


@pytest.fixture(scope="session")
def simple():
    from uuvpid.physics.vehicle import load_vehicle

    return load_vehicle("rexrov2-simple")


# ------------------------------------------------------------------------------------ the CLI


def _run_cli(argv) -> tuple[int, str, str]:
    """main(argv) with stdout/stderr captured: (exit code, stdout, stderr). SystemExit -> its code."""
    from uuvpid.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:
            rc = exc.code
        except Exception:  # what the console would show: a traceback and exit code 1
            rc = 1
            err.write(traceback.format_exc())
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture
def run_cli():
    """``run_cli(argv) -> (exit code, stdout, stderr)``: the command line, in this process."""
    return _run_cli


def _snapshot(root: Path) -> dict:
    """{relative path: (bytes, mtime)} of every file under root: a file rewritten unchanged counts."""
    return {
        str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture
def snapshot():
    """``snapshot(root) -> {relative path: (bytes, mtime)}``: compare before and after a command."""
    return _snapshot


# ------------------------------------------------------------------------------------ metrics.json


class MetricKeys(NamedTuple):
    summary: frozenset  # what `summarize` gives for every controller
    diagnostics: frozenset  # the Lyapunov diagnostics evaluate adds
    extra: frozenset  # per-DOF final errors, the smallest margin, the ratios to the floors, ...


@pytest.fixture(scope="session")
def metric_keys() -> MetricKeys:
    """The keys of one controller's entry in metrics.json (a paired comparison comes on top for
    every controller but the naive PID itself)."""
    from uuvpid.study.metrics import METRIC_KEYS

    return MetricKeys(
        frozenset({*METRIC_KEYS, *(f"{k}_std" for k in METRIC_KEYS), "episodes", "steps", "mse_per_episode"}),
        frozenset({"P_posdef_pct", "Q_posdef_pct", "fd_sign_agreement_pct"}),
        # effort and disk margins: docs/effort_and_margins.md; the ratio to the floor with the rotor
        # lag when the run has that floor; the measured compute time per step (a wall time)
        frozenset(
            {
                "final_abs_error_per_dof",
                "min_margin",
                "mse_over_floor",
                "mse_over_floor_lag",
                "effort",
                "margins",
                "compute",
            }
        ),
    )


# ------------------------------------------------------------------------------------ runs made once


@pytest.fixture(scope="session")
def quick_run(tmp_path_factory):
    """``uuvpid reproduce --quick`` (~10 s once Numba's cache is warm), made once per session."""
    from uuvpid.config import load_config

    out = tmp_path_factory.mktemp("reproduce") / "run"
    t0 = time.perf_counter()
    rc, stdout, stderr = _run_cli(["reproduce", "--quick", "--out", out, "--quiet"])
    return {
        "out": out,
        "rc": rc,
        "stdout": stdout,
        "stderr": stderr,
        "wall": time.perf_counter() - t0,
        "cfg": load_config("quick"),
    }


@pytest.fixture(scope="session")
def trained_policy(tmp_path_factory):
    """policy.npz of ``uuvpid train --config quick --epochs 2 --quiet`` (its directory is a run)."""
    out = tmp_path_factory.mktemp("train") / "lb"
    rc, stdout, stderr = _run_cli(["train", "--config", "quick", "--epochs", "2", "--out", out, "--quiet"])
    assert rc == 0, stderr
    assert stdout == ""
    return out / "policy.npz"
