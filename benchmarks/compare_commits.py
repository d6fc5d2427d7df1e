"""This tree against an earlier commit, side by side: training, evaluation and rollout speed.

The earlier commit (default: the last one before the speed work of docs/architecture.md §6) is
checked out into a temporary git worktree; each measurement runs in a fresh interpreter on one
tree, then on the other, alternately (A B A B ...), so that the slow drift of a shared machine
cancels in the ratios. Each tree compiles into its own numba cache first (not timed).

    python benchmarks/compare_commits.py [--ref COMMIT] [--repeats N] [--json FILE]

Figures (best of the repeats, per tree): paper-preset training (``train()``, 200 epochs x 25
candidates x 200 steps = 1e6 LB control steps) in control steps/s; the evaluation path (the LB
policy at log level 2: V, V_dot, margins, lmin P and Q every step; 20 episodes x 2000 steps) and
the naive PID at log level 0 (batch 1000 x 200 steps), in control steps/s.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import machine, write_json

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_REF = "9d0ae93"  # main before the speed work

# One measurement in a fresh interpreter; uses only APIs both trees have.
PROBE = r"""
import json, sys, time
from dataclasses import replace
import numpy as np
what = sys.argv[1]
from uuvpid.config import load_config
from uuvpid.physics.vehicle import load_vehicle
from uuvpid.physics.scenarios import sample_episodes
from uuvpid.control.closed_loop import rollout
from uuvpid.control.controllers import LBPolicy, LyapunovPID
from uuvpid.control.lyapunov import make_P
v = load_vehicle("rexrov2")
rng = np.random.default_rng(0)
if what == "train":
    from uuvpid.learning.train import train
    cfg = load_config("paper")
    train(replace(cfg, train=replace(cfg.train, epochs=1)))
    t = time.perf_counter(); train(cfg); wall = time.perf_counter() - t
    print(json.dumps({"steps_per_s": 1e6 / wall, "wall_s": wall}))
else:
    if what == "eval":
        B, T, log = 20, 2000, 2
        ctrl = LBPolicy(weights=rng.normal(0, 0.1, 2918), P=make_P())
    else:
        B, T, log = 1000, 200, 0
        ctrl = LyapunovPID.naive()
    ep = sample_episodes("sensor_noise", B, T, v.n_thrusters, rng)
    k = ctrl.kernel(B)
    rollout(v, k, sample_episodes("sensor_noise", B, 5, v.n_thrusters, rng), log=log)
    best = 1e9
    for _ in range(3):
        t = time.perf_counter(); rollout(v, k, ep, log=log); best = min(best, time.perf_counter() - t)
    print(json.dumps({"steps_per_s": B * T / best, "wall_s": best}))
"""

CASES = ("train", "eval", "naive")


def _run(src: Path, what: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src))
    env.pop("NUMBA_CACHE_DIR", None)  # each tree uses its own cache (src/uuvpid/__pycache__)
    out = subprocess.run(
        [sys.executable, "-c", PROBE, what], env=env, check=True, capture_output=True, text=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ref", default=DEFAULT_REF, help=f"the earlier commit (default {DEFAULT_REF})")
    ap.add_argument("--repeats", type=int, default=3, help="alternating runs per tree and case")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated subset of {CASES}")
    ap.add_argument("--json", metavar="FILE", help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    cases = [c for c in args.cases.split(",") if c]
    if not set(cases) <= set(CASES):
        ap.error(f"--cases: expected a subset of {','.join(CASES)}, got {args.cases!r}")
    with tempfile.TemporaryDirectory(prefix="uuvpid-ref-") as d:
        ref_tree = Path(d) / "ref"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(ref_tree), args.ref],
            check=True,
            capture_output=True,
        )
        try:
            trees = {"ref": ref_tree / "src", "this": ROOT / "src"}
            for name, src in trees.items():  # compile both (untimed)
                print(f"compiling {name} ...", flush=True)
                for c in cases:
                    _run(src, c if c != "train" else "naive")
            results: dict = {c: {"ref": [], "this": []} for c in cases}
            for c in cases:
                for r in range(args.repeats):
                    for name in ("ref", "this"):
                        results[c][name].append(_run(trees[name], c)["steps_per_s"])
                    print(
                        f"{c} run {r + 1}: ref {results[c]['ref'][-1]:,.0f}, "
                        f"this {results[c]['this'][-1]:,.0f} control steps/s",
                        flush=True,
                    )
        finally:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(ref_tree)],
                capture_output=True,
            )
    summary = {}
    for c in cases:
        ref, this = max(results[c]["ref"]), max(results[c]["this"])
        summary[c] = {"ref_steps_per_s": ref, "this_steps_per_s": this, "speedup": this / ref}
        print(f"{c:6s}: {ref:>10,.0f} -> {this:>10,.0f} control steps/s  x{this / ref:.2f}")
    write_json(args.json, {"machine": machine(), "ref": args.ref, "cases": summary, "runs": results})
    return 0


if __name__ == "__main__":
    sys.exit(main())
