"""The first compilation on two cores (docs/architecture.md §8).

numba compiles one function after another on one core. The first closed-loop rollout on an empty
cache compiles about 60 kernels (20-30 s); the other core idles. `compile_closed_loop` splits
that work: a helper process compiles the Lyapunov metrics' kernels (`_metrics_now`, `_V_next` and
what they call) and the episode loop's `_fill_diverged`, while this process compiles the control
law (`_control`), the bounded allocation (`_bounded_ls`) and the plant's period
(`_thruster_period`); both write numba's on-disk cache.
Then this process waits for the helper and compiles the episode loop, which finds its callees in
the cache. The result is the same machine code as a one-process compilation (the same
signatures, the same cache entries).

It runs once, at the first `rollout` of a process that finds no compiled episode loop in the
cache; ``UUVPID_PARALLEL_COMPILE=0`` turns it off.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np

_DONE = False
HELPER_TIMEOUT_S = 600.0


def _loop_arrays(n_thr: int) -> tuple:
    """A `loop_kernels.Scratch` and the other arrays of the types `_rollout` passes to its callees
    (1-D and 2-D C arrays and views), made with numpy: a compiled allocator called here would be
    a kernel the loop itself never compiles."""
    from ..constants import N_ACTION
    from .loop_kernels import _make_scratch

    s = _make_scratch(n_thr)
    episode = dict(
        sensor_next=np.zeros((1, 2, 6))[0, 1],
        actuator=np.zeros((1, 1, n_thr))[0, 0],
        current=np.zeros((1, 1, 3))[0, 0],
        xi=np.zeros((1, 1, N_ACTION))[0, 0],
        decays=np.zeros((2, 6, n_thr))[0],
    )
    return s, episode


def compile_metrics() -> None:
    """Compile the Lyapunov metrics' kernels for the closed loop's signatures, and the episode
    loop's filler of diverged episodes (the helper's half)."""
    from ..physics.vehicle import load_vehicle
    from .loop_kernels import _fill_diverged, _make_logs
    from .step_metrics import _metrics_now, _V_next

    vk = load_vehicle("rexrov2").kernel()
    n = vk.allocation.shape[1]
    s, a = _loop_arrays(n)
    _metrics_now(vk, vk, s, 0.5, a["current"])
    _V_next(vk, s.eta, s.nu, s.integral, a["sensor_next"], 0.05, s.gw, 0.5, s.v6, s.z)
    _fill_diverged(0, 0, _make_logs(1, 1, n, 2), 0)  # the logs' types, as `rollout` makes them


def _compile_control_and_plant() -> None:
    """Compile the control law, the bounded allocation and the plant's period for the closed
    loop's signatures (this process's half)."""
    from ..physics.kernels import bounded_ls, period_decays, thruster_period
    from ..physics.vehicle import load_vehicle
    from .controllers import LyapunovPID, _control

    vk = load_vehicle("rexrov2").kernel()
    s, a = _loop_arrays(vk.allocation.shape[1])
    ck = LyapunovPID.naive().kernel(1)
    _control(
        ck,
        vk,
        0,
        s.eta_m,
        s.nu_m,
        s.integral,
        a["xi"],
        0.05,
        s.gw,
        s.dJi,
        s.cw,
        s.action,
        s.tau,
    )
    bounded_ls(vk, s.tau, s.f, s.aw)
    period_decays(vk, 0.05, 2, a["decays"])
    thruster_period(
        vk, s.eta, s.nu, s.omega, s.omega_cmd, a["current"], 0.05, 2, s.ws, s.J, s.R, a["decays"]
    )  # fmt: skip
    # the plant's state derivative on a batch, as the floor calls it (one nu and tau broadcast
    # over the batch: read-only arrays, which numba compiles separately)
    from ..physics.dynamics import state_derivative

    state_derivative(
        load_vehicle("rexrov2"),
        np.zeros((2, 6)),
        np.zeros(6),
        np.zeros(6),
        current=np.zeros((2, 3)),
    )


def _cache_is_warm() -> bool:
    cache = Path(str(numba.config.CACHE_DIR or ""))  # type: ignore[attr-defined]
    return not cache.name or any(cache.glob("**/loop_kernels._rollout-*.nbi"))


def compile_closed_loop() -> None:
    """On a cold cache, compile the closed loop's kernels on two cores (module docstring); else
    nothing. Called by `uuvpid.control.closed_loop.rollout` before its first kernel call."""
    global _DONE
    if _DONE:
        return
    _DONE = True
    if (
        os.environ.get("UUVPID_PARALLEL_COMPILE", "1") == "0"
        or os.environ.get("NUMBA_DISABLE_JIT", "0") == "1"
        or int(numba.config.NUMBA_NUM_THREADS) < 2  # type: ignore[attr-defined]
        or _cache_is_warm()
    ):
        return
    helper = subprocess.Popen(
        [sys.executable, "-m", "uuvpid.control.warmup"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=dict(os.environ, NUMBA_CACHE_DIR=str(numba.config.CACHE_DIR)),  # type: ignore[attr-defined]
    )
    print(
        "uuvpid: compiling the closed-loop kernels on two cores (first run only)",
        file=sys.stderr,
    )
    try:
        _compile_control_and_plant()
    finally:
        try:
            helper.wait(timeout=HELPER_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            helper.kill()


if __name__ == "__main__":
    compile_metrics()
