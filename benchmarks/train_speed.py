"""Wall time of one paper-scale CEM training run (200 epochs x 25 candidates x 200 steps = 1e6
control steps, the LB policy, thrusters, RK4), and of the `uuvpid train` command itself.

    python benchmarks/train_speed.py [--json FILE] [--epochs N]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from _common import machine, write_json


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE", help="write the figures to this JSON file")
    ap.add_argument("--epochs", type=int, default=200, help="epochs (default 200, the paper's)")
    args = ap.parse_args(argv)

    from uuvpid.config import load_config
    from uuvpid.learning.train import train

    cfg = load_config("paper")
    cfg = replace(cfg, train=replace(cfg.train, epochs=args.epochs))
    train(replace(cfg, train=replace(cfg.train, epochs=1)))  # compile / load the cache
    t = time.perf_counter()
    res = train(cfg)
    wall = time.perf_counter() - t
    steps = args.epochs * cfg.cem.popsize * cfg.train.steps
    print(
        f"train() {args.epochs} epochs, {steps:,} control steps: {wall:.2f} s "
        f"({steps / wall:,.0f} control steps/s); final best cost {res.log[-1]['best_cost']:.4g}"
    )
    with tempfile.TemporaryDirectory() as d:
        cmd = [
            sys.executable,
            "-m",
            "uuvpid",
            "train",
            "--out",
            str(Path(d) / "run"),
            "--quiet",
            "--epochs",
            str(args.epochs),
        ]
        t = time.perf_counter()
        subprocess.run(cmd, check=True)
        cli = time.perf_counter() - t
    print(f"`uuvpid train` command (paper preset, compiled code cached): {cli:.2f} s")
    write_json(
        args.json,
        {
            "machine": machine(),
            "epochs": args.epochs,
            "control_steps": steps,
            "train_wall_s": wall,
            "control_steps_per_s": steps / wall,
            "cli_wall_s": cli,
            "paper_gazebo_hours": 14.0,
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
