"""Closed-loop throughput: control steps per second at batch 1, 25 and 1000.

The loop is the full one (PD controller -> pinv allocation -> saturation -> rotor lag -> RK4 with
the default physics step), compiled; the same loop is also run through the slow scalar reference
of the tests (tests/reference_scalar.py) in the same process, so the speed-up is a ratio measured
under the same machine load. The naive Lyapunov PID (gain map every step) and the LB policy
(network + gain map every step, as in training) are reported too, at log level 0 (training), and
the evaluation path: the LB policy at log level 2 (V, V_dot, margins, lmin P and Q every step).

    python benchmarks/throughput.py [--json FILE] [--steps N]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from _common import best_of, machine, write_json

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE", help="write the figures to this JSON file")
    ap.add_argument("--steps", type=int, default=200, help="control steps per episode (default 200)")
    args = ap.parse_args(argv)

    import reference_scalar as ref
    from uuvpid import load_vehicle
    from uuvpid.control.closed_loop import rollout
    from uuvpid.control.controllers import PD, LBPolicy, LyapunovPID
    from uuvpid.control.lyapunov import make_P
    from uuvpid.control.policy import N_WEIGHTS
    from uuvpid.physics.dynamics import restoring_forces
    from uuvpid.physics.kinematics import jacobian, wrap
    from uuvpid.physics.scenarios import sample_episodes
    from uuvpid.physics.simulator import DEFAULT_SUBSTEPS

    v = load_vehicle("rexrov2")
    pd = PD()
    rng = np.random.default_rng(0)
    out = {"machine": machine(), "steps_per_episode": args.steps, "substeps": DEFAULT_SUBSTEPS}

    # scalar reference: the same PD law in numpy per vehicle, the plant through reference_scalar
    ep1 = sample_episodes("nominal", 1, args.steps, v.n_thrusters, rng)
    kp, kd = np.array(pd.kp), np.array(pd.kd)

    def scalar_run(n_steps):
        eta, nu, omega = ep1.eta0[0].copy(), np.zeros(6), np.zeros(v.n_thrusters)
        for _ in range(n_steps):
            e = -np.concatenate([eta[:3], wrap(eta[3:])])
            J = jacobian(eta)
            tau = restoring_forces(v, eta) + J.T @ (kp * e - kd * (J @ nu))
            eta, nu, omega = ref.control_period(
                v, eta, nu, omega, tau, np.zeros(6), (0.0, 0.0, 0.0), 0.05, DEFAULT_SUBSTEPS
            )
            eta, nu, omega = np.array(eta), np.array(nu), np.array(omega)

    n_ref = 40
    t_ref = best_of(lambda: scalar_run(n_ref), 2) / n_ref
    out["scalar_reference"] = {"control_steps_per_s": 1.0 / t_ref}
    print(f"scalar reference (python loops): {1.0 / t_ref:12,.0f} control steps/s")

    # the paper's LB policy: random weights of the CEM's initial spread, one policy per vehicle
    lb = LBPolicy(weights=rng.standard_normal((1000, N_WEIGHTS)), P=make_P())
    cases = [
        ("pd", pd, 0, (1, 25, 1000)),
        ("naive", LyapunovPID.naive(), 0, (1, 25, 1000)),
        ("lb", lb, 0, (25, 1000)),
        ("lb_eval", lb, 2, (25, 1000)),
    ]
    for ctrl_name, ctrl, log, batches in cases:
        for B in batches:
            ep = sample_episodes("nominal", B, args.steps, v.n_thrusters, rng)
            k = ctrl.kernel(B, np.arange(B)) if isinstance(ctrl, LBPolicy) else ctrl.kernel(B)
            rollout(v, k, ep, log=log)  # compile / warm up
            t = best_of(lambda k=k, ep=ep, log=log: rollout(v, k, ep, log=log), 3 if B < 1000 else 2)
            sps = B * args.steps / t
            key = f"batch_{B}" if ctrl_name == "pd" else f"{ctrl_name}_batch_{B}"
            out[key] = {
                "control_steps_per_s": sps,
                "speedup_vs_scalar": sps * t_ref,
                "wall_s": t,
                "controller": ctrl_name,
                "log": log,
            }
            print(
                f"{ctrl_name:>7} batch {B:>5} (log {log}): {sps:12,.0f} control steps/s  "
                f"({sps * t_ref:8,.0f} x the scalar reference)"
            )
    write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
