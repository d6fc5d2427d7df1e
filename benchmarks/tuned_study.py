"""Wall time of the tuned study (`uuvpid reproduce --config tuned`), per stage, and its headline
ratios: the tuned PID's MSE against the naive PID's and against the thrust-limited floor.

    python benchmarks/tuned_study.py [--json FILE] [--keep DIR]

The command runs in a fresh temporary run directory (compiled code comes from the numba cache, as
for a user's second command). The stages' wall times come from the run's own run.json, measured in
the same run as the total.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import machine, write_json


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE", help="write the figures to this JSON file")
    ap.add_argument("--keep", metavar="DIR", help="run into DIR (kept) instead of a temporary directory")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        out = Path(args.keep) if args.keep else Path(d) / "run"
        cmd = [sys.executable, "-m", "uuvpid", "reproduce", "--config", "tuned", "--out", str(out), "--quiet"]
        t = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t
        info = json.loads((out / "run.json").read_text())
        metrics = json.loads((out / "metrics.json").read_text())
    ratios = {
        s: {
            "tuned_over_naive": per["tuned"]["mse"] / per["naive"]["mse"],
            "tuned_over_floor": per["tuned"]["mse"] / per["floor"]["mse"],
            "naive_over_floor": per["naive"]["mse"] / per["floor"]["mse"],
            "rigorous_pct": per["tuned"]["param_stability_rigorous_pct"],
        }
        for s, per in metrics.items()
    }
    print(
        f"uuvpid reproduce --config tuned: {wall:.1f} s wall (limit 300 s); stages: "
        f"train {info['train_wall_s']}, evaluate {info['eval_wall_s']} s, figures "
        f"{info['plot_wall_s']} s; tuned = {info.get('tuned_variant')}"
    )
    for s, r in ratios.items():
        print(
            f"  {s:<24} tuned/naive {r['tuned_over_naive']:.3f}  tuned/floor {r['tuned_over_floor']:.2f}  "
            f"naive/floor {r['naive_over_floor']:.2f}  rigorous {r['rigorous_pct']:.1f} %"
        )
    write_json(args.json, {"machine": machine(), "wall_s": wall, "run": info, "ratios": ratios})
    return 0


if __name__ == "__main__":
    sys.exit(main())
