"""Cells per minute of `uuvpid sweep`: the serial executor, Ray on 2 local CPUs, and Ray on a
two-node cluster on this machine (1 CPU per node, bound to 127.0.0.1), side by side in one run.

    python benchmarks/sweep_scaling.py [--json FILE] [--seeds N] [--preset quick] [--epochs N]

A sweep is the preset's trained variants x N training seeds, evaluated on the nominal scenario
(the quick preset: 2 variants, under a second per cell in-process). Each executor is started
once and runs two sweeps of the same size: "cold" (the first: Ray's workers start and import
uuvpid and its compiled kernels) and "warm" (new seeds, on the same workers). A figure is the
cells divided by the wall time of `run_sweep`; starting Ray is timed apart. The three executors
must give the same bytes (metrics and policies), which the script checks.
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from _common import machine, write_json

# before ray is imported: every Ray process of this script binds the loopback address, keeps its
# files in a temporary directory, and reports nothing anywhere
_RAY_TMP = tempfile.mkdtemp(prefix="uuvpid-rb-", dir="/tmp" if Path("/tmp").is_dir() else None)
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
os.environ.setdefault("RAY_TMPDIR", _RAY_TMP)
os.environ.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(32))


def _run(sweeps, out: Path, executor) -> dict:
    """Run the cold sweep, then the warm one (new seeds: the same workers, their imports done)."""
    from uuvpid.study.sweep import run_sweep

    t = time.perf_counter()
    executor.start()
    res = {"start_s": round(time.perf_counter() - t, 2)}
    try:
        for name, sw in zip(("cold", "warm"), sweeps):
            t = time.perf_counter()
            r = run_sweep(sw, out / name, executor, write_results=False)
            wall = time.perf_counter() - t
            assert not r.failed and len(r.ran) == len(sw.cells), (r.failed, r.ran)
            res[name] = {
                "cells": len(r.ran),
                "wall_s": round(wall, 2),
                "cells_per_min": round(60 * len(r.ran) / wall, 2),
            }
    finally:
        executor.close()
    return res


def _same(a: Path, b: Path, sweeps) -> bool:
    return all(
        (a / name / "cells" / c.id / n).read_bytes() == (b / name / "cells" / c.id / n).read_bytes()
        for name, sw in zip(("cold", "warm"), sweeps)
        for c in sw.cells
        for n in ("metrics.json", "policy.npz")
    )


def _line(label: str, r: dict, extra: str = "") -> str:
    return (
        f"  {label:<26} {r['cold']['cells_per_min']:6.1f} cells/min cold ({r['cold']['wall_s']:.1f} s), "
        f"{r['warm']['cells_per_min']:6.1f} warm ({r['warm']['wall_s']:.1f} s){extra}"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE", help="write the figures to this JSON file")
    ap.add_argument("--seeds", type=int, default=4, help="training seeds (default 4)")
    ap.add_argument("--preset", default="quick", help="base config (default quick)")
    ap.add_argument("--epochs", type=int, default=None, help="override train.epochs (larger cells)")
    args = ap.parse_args(argv)

    import numba

    from uuvpid.config import load_config
    from uuvpid.learning.train import train
    from uuvpid.study.sweep import RayExecutor, SerialExecutor, make_sweep

    ov = {"train": {"epochs": args.epochs}} if args.epochs else None
    base = load_config(args.preset, ov)
    n = args.seeds
    sweeps = [
        make_sweep(base, {"seed": list(range(k * n, (k + 1) * n))}, scenarios=["nominal"]) for k in range(2)
    ]
    cells = len(sweeps[0].cells)
    print(
        f"{cells} cells per sweep: {args.preset} preset ({base.train.epochs} epochs), variants "
        f"{', '.join(base.trained_variants())} x {n} seeds, nominal; {os.cpu_count()} CPUs, Numba "
        f"threads {numba.get_num_threads()} (serial) / 1 per cell (Ray); cold: fresh workers, warm: "
        "the same executor again on new seeds"
    )
    work = Path(tempfile.mkdtemp(prefix="uuvpid-sweep-bench-"))
    res: dict = {}
    try:
        # load the compiled kernels in this process first: the serial run is not charged for it
        train(base.replace(train=replace(base.train, epochs=1)))
        res["serial"] = _run(sweeps, work / "serial", SerialExecutor())
        print(_line("serial executor", res["serial"]))
        res["ray_local_2cpu"] = _run(sweeps, work / "local", RayExecutor(num_cpus=2))
        print(
            _line(
                "Ray, local, 2 CPUs",
                res["ray_local_2cpu"],
                f"; Ray start {res['ray_local_2cpu']['start_s']:.1f} s",
            )
        )
        from ray.cluster_utils import Cluster

        t = time.perf_counter()
        cluster = Cluster(
            initialize_head=True,
            head_node_args={"num_cpus": 1, "include_dashboard": False, "node_ip_address": "127.0.0.1"},
        )
        try:
            cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
            up = time.perf_counter() - t
            res["ray_two_nodes"] = _run(sweeps, work / "cluster", RayExecutor(cluster.address))
            res["ray_two_nodes"]["cluster_start_s"] = round(up, 2)
        finally:
            cluster.shutdown()
        print(_line("Ray, 2 nodes x 1 CPU", res["ray_two_nodes"], f"; cluster start {up:.1f} s"))
        same = all(_same(work / "serial", work / d, sweeps) for d in ("local", "cluster"))
        print(f"  the three executors give the same metrics and policies, byte for byte: {same}")
        if not same:
            return 1
    finally:
        shutil.rmtree(work, ignore_errors=True)
        shutil.rmtree(_RAY_TMP, ignore_errors=True)
    write_json(
        args.json,
        {
            "machine": machine(),
            "cpus": os.cpu_count(),
            "preset": args.preset,
            "epochs": base.train.epochs,
            "seeds": n,
            "cells_per_sweep": cells,
            "identical": True,
            **res,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
