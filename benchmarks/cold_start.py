"""Cold and warm wall time of `uuvpid reproduce --quick`, side by side in one run.

The cold run starts with an empty numba cache (a fresh NUMBA_CACHE_DIR, which src/uuvpid/_jit.py
respects), so numba compiles every kernel the command needs, as on a fresh clone; the warm run
repeats the command on the cache the cold run filled. Each run writes into its own temporary
directory. The figure of merit is cold - warm, the compile time a first user pays.

    python benchmarks/cold_start.py [--json FILE] [--repeats N]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import machine, write_json


def _run(cache: Path, out: Path) -> float:
    """Wall time [s] of one `uuvpid reproduce --quick` into ``out`` with numba's cache in ``cache``."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    cmd = [sys.executable, "-m", "uuvpid", "reproduce", "--quick", "--out", str(out), "--quiet"]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE", help="write the figures to this JSON file")
    ap.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="cold/warm pairs, each in a fresh cache; the smallest of each is kept",
    )
    args = ap.parse_args(argv)
    colds, warms = [], []
    for r in range(args.repeats):
        with tempfile.TemporaryDirectory(prefix="uuvpid-cold-") as d:
            cache = Path(d) / "numba"
            cache.mkdir()
            colds.append(_run(cache, Path(d) / "cold"))
            warms.append(_run(cache, Path(d) / "warm"))
            n_files = sum(1 for p in cache.rglob("*.nbc"))
        print(
            f"pair {r + 1}: cold {colds[-1]:.1f} s, warm {warms[-1]:.1f} s, "
            f"cold - warm {colds[-1] - warms[-1]:.1f} s ({n_files} compiled specialisations)"
        )
    cold, warm = min(colds), min(warms)
    print(
        f"`uuvpid reproduce --quick`: cold {cold:.1f} s, warm {warm:.1f} s, "
        f"cold - warm {cold - warm:.1f} s (goal < 20 s)"
    )
    write_json(
        args.json,
        {
            "machine": machine(),
            "cold_wall_s": cold,
            "warm_wall_s": warm,
            "cold_minus_warm_s": cold - warm,
            "compiled_specialisations": n_files,
            "cold_runs_s": colds,
            "warm_runs_s": warms,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
