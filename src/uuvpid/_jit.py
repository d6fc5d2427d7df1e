"""The one ``njit`` of the package: numba's on-disk cache, keyed on every kernel source.

numba invalidates a cached kernel when the file that defines it changes, but not when a kernel
it calls (in another file) changes, so an edited ``physics/dynamics.py`` could leave
``control/closed_loop.py`` running stale machine code. Every kernel is compiled through
:func:`njit` below, and importing this module first points numba's cache at a directory named
after a hash of all kernel sources (the ``physics`` and ``control`` subpackages, by glob, so a new
or moved kernel module is covered without editing a list). Any edit there compiles every kernel
afresh; editing plots or the CLI recompiles nothing. A ``NUMBA_CACHE_DIR`` set by the user is
respected.

It also sets the two threading rules of docs/architecture.md §7: a fork-safe threading layer
(``THREADING_LAYER``) and the batch sizes from which a kernel runs its parallel entry point
(`parallel_batch`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numba

_ROOT = Path(__file__).resolve().parent
# the files that define or feed compiled kernels
_KERNEL_GLOBS = ("physics/*.py", "control/*.py", "constants.py", "_jit.py")
_STALE_AFTER_S = 3600.0  # an older cache directory is removed an hour after its last use


def kernel_sources() -> list[Path]:
    """The source files whose hash keys the kernel cache, in a fixed order."""
    return sorted({p for g in _KERNEL_GLOBS for p in _ROOT.glob(g)})


def _source_hash() -> str:
    h = hashlib.sha256()
    for path in kernel_sources():
        h.update(path.relative_to(_ROOT).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _configure() -> None:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    base = _ROOT / "__pycache__"
    tag = f"numba-{_source_hash()}"
    target = base / tag
    try:
        target.mkdir(parents=True, exist_ok=True)
        os.utime(target)  # marks its last use
        for old in base.glob("numba-*"):  # caches of earlier sources are dead weight, once no
            # process started before the edit can still be reading them
            if old.name != tag and time.time() - old.stat().st_mtime > _STALE_AFTER_S:
                shutil.rmtree(old, ignore_errors=True)
    except OSError:  # a read-only install: a per-user cache instead
        target = Path.home() / ".cache" / "uuvpid" / tag
        target.mkdir(parents=True, exist_ok=True)
    numba.config.CACHE_DIR = str(target)  # type: ignore[attr-defined]  # set at runtime by numba


_configure()

# The threading layer (docs/architecture.md §7). numba's default picks GNU OpenMP on Linux when
# TBB is absent; a process that has run an OpenMP parallel region then aborts in any child it
# fork()s ("fork() called from a process already using GNU OpenMP"), which is how gymnasium's
# AsyncVectorEnv and SB3's SubprocVecEnv start their workers. "forksafe" is TBB when installed,
# else numba's own workqueue: both survive fork, and results do not depend on the layer (every
# vehicle of a batch is one independent iteration). It must be set before the first parallel
# kernel runs, i.e. here; the user's NUMBA_THREADING_LAYER wins.
THREADING_LAYER = os.environ.get("NUMBA_THREADING_LAYER") or "forksafe"
if not os.environ.get("NUMBA_THREADING_LAYER"):
    numba.config.THREADING_LAYER = THREADING_LAYER  # type: ignore[attr-defined]  # set at runtime

# Batch sizes from which the batched kernels run their parallel entry point; below, the same loop
# body runs on the calling thread (bit-identical: each vehicle is one independent iteration).
# A rollout is one parallel region over a whole episode, so two vehicles already pay; a single
# control step is a region of ~30 us per vehicle, which the thread hand-off costs about as much
# as it saves until several vehicles share a thread (measured: benchmarks/env_processes.py).
ROLLOUT_PARALLEL_MIN = 2
STEP_PARALLEL_MIN = 8


_POOL: tuple[int, int, ThreadPoolExecutor] | None = None  # (pid, threads, pool)
GUIDED_DIVISOR = 2  # a slice takes 1 / (GUIDED_DIVISOR x threads) of the rows still to hand out


def _thread_pool(threads: int) -> ThreadPoolExecutor:
    """The process's pool of ``threads`` workers (a new one after a fork or a change of count:
    a forked child inherits the pool object but not its threads)."""
    global _POOL
    if _POOL is None or _POOL[0] != os.getpid() or _POOL[1] != threads:
        _POOL = (os.getpid(), threads, ThreadPoolExecutor(threads, thread_name_prefix="uuvpid-kernel"))
    return _POOL[2]


def guided_slices(batch: int, threads: int) -> list[tuple[int, int]]:
    """Contiguous slices (lo, hi) covering range(batch), shrinking towards one row.

    Each takes ceil(remaining / (GUIDED_DIVISOR threads)) rows: the first slices are large (few
    calls), the last single rows, so the threads finish within about one row of each other even
    when rows cost unequal time (an episode that diverges stops early)."""
    out, lo = [], 0
    while lo < batch:
        n = max(1, -(-(batch - lo) // (GUIDED_DIVISOR * threads)))
        out.append((lo, lo + n))
        lo += n
    return out


def run_in_threads(run: Callable[[int, int], None], batch: int, minimum: int) -> None:
    """Call ``run(lo, hi)`` on contiguous slices covering range(batch), in threads.

    For kernels compiled with ``nogil=True`` that treat each row independently (the split
    changes no bit): from ``minimum`` rows on (`parallel_batch`), the calling thread and
    ``NUMBA_NUM_THREADS - 1`` pool threads take the `guided_slices` in order as they become free;
    below, one call on the calling thread. Exceptions propagate. Threads from Python rather than
    numba's ``prange`` spare the parallel compilation (about 10 s of a cold start) and numba's
    threading layer; the calling thread working too spares a thread wake-up per slice.
    """
    threads = min(int(numba.config.NUMBA_NUM_THREADS), batch)  # type: ignore[attr-defined]
    if batch < minimum or threads <= 1:
        run(0, batch)
        return
    slices = iter(guided_slices(batch, threads))
    lock = threading.Lock()
    failed: list[BaseException] = []

    def work() -> None:
        while not failed:
            with lock:
                s = next(slices, None)
            if s is None:
                return
            try:
                run(*s)
            except BaseException as exc:  # stop the others at their next slice, re-raise below
                failed.append(exc)
                raise

    pool = _thread_pool(int(numba.config.NUMBA_NUM_THREADS) - 1)  # type: ignore[attr-defined]
    helpers = [pool.submit(work) for _ in range(threads - 1)]
    try:
        work()
    except BaseException as exc:  # e.g. Ctrl-C between two slices: the helpers stop too
        failed.append(exc)
        raise
    finally:
        for f in helpers:
            f.exception()  # wait for every helper, even when this thread failed
    if failed:
        raise failed[0]


def parallel_batch(batch: int, minimum: int) -> bool:
    """Whether a kernel over ``batch`` vehicles should run parallel (batch >= ``minimum`` and more
    than one numba thread configured; reading the configuration does not start the threads)."""
    return batch >= minimum and int(numba.config.NUMBA_NUM_THREADS) > 1  # type: ignore[attr-defined]


def njit(func: Callable[..., Any] | None = None, *, nrt: bool = True, **options: Any) -> Any:
    """``numba.njit`` with the on-disk cache on; use as ``@njit`` or ``@njit(parallel=True)``.

    ``nrt=False`` compiles a kernel without numba's reference counting, for kernels that allocate
    nothing (they only read and write the arrays they are given, or views of them). Every array
    argument, attribute of a tuple argument and view of a reference-counted kernel costs a pair of
    out-of-line incref/decref calls per use; in the small 6x6 kernels of the closed loop these
    calls cost more than the arithmetic (docs/architecture.md §7). Such a kernel cannot create
    arrays (numba refuses to compile it) and must not return one.
    """
    if not nrt:
        options["_nrt"] = False
    options.setdefault("cache", True)
    options.setdefault("error_model", "numpy")
    if func is None:
        return numba.njit(**options)
    return numba.njit(**options)(func)
