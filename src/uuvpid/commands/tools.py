"""The commands around a trained controller and a vehicle: ``export``, ``simulate``, ``animate``,
``vehicle check`` and ``vehicle import``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from .. import rundir
from ..rundir import RunDir
from .support import (  # noqa: F401
    _COMMAND,
    ANIMATE_FPS,
    ANIMATE_FRAMES,
    ANIMATE_SIZE,
    UsageError,
    _check_flags,
    _check_out_dir,
    _check_out_file,
    _command_line,
    _config,
    _fresh_dir,
    _int_flag,
    _output_dir,
    _print_table,
    _progress,
    _remove_new,
    _say,
    _snapshot,
    _undo_on_error,
    _vehicle_overrides,
)


def cmd_export(args) -> int:
    from ..artifacts import find_policy, load_policy
    from ..control.controllers import LyapunovPID
    from ..fileio import atomic_write_text, write_target
    from ..interop.export import bundle_from_controller, bundle_of_policy, export_onnx, onnx_available

    # everything is checked, and the bundle built in memory, before a file is written
    out = _check_out_file(args.out, args.overwrite, "--out")
    onnx_path = _check_out_file(args.onnx, args.overwrite, "--onnx") if args.onnx is not None else None
    if onnx_path is not None:
        if write_target(onnx_path).resolve() == write_target(out).resolve():
            raise UsageError("--onnx and --out name the same file")
        if args.source == "naive":
            raise UsageError("--onnx needs a trained policy (the naive PID has no network)")
        if not onnx_available():
            raise UsageError("--onnx needs the optional extra: pip install 'uuvpid[export]'")
    if args.variant is None:  # a run with tuned controllers exports the recommended one
        from ..study.owner import recommend

        rec = recommend(args.source) if Path(args.source).is_dir() else None
        if rec is not None:
            args.variant = rec["variant"]
            _say(args, f"exporting {rec['reason']}; --variant picks another")
        else:
            args.variant = "tuned" if RunDir(args.source).train("tuned").is_dir() else "lb"
    if args.vehicle is not None and args.model is not None and args.vehicle != args.model:
        raise UsageError("--vehicle and --model name the controller's model twice, differently")
    model = args.vehicle or args.model
    if model is not None:
        from ..physics.vehicle import load_vehicle

        load_vehicle(model)  # a bad vehicle fails before anything is written
    if args.source == "naive":
        bundle = bundle_from_controller(LyapunovPID.naive(), model=model or "rexrov2")
    else:
        # deterministic gains unless --stochastic (docs/deployment.md §6)
        bundle = bundle_of_policy(args.source, variant=args.variant, deterministic=not args.stochastic)
        if model is not None and bundle["model"]["vehicle"] != load_vehicle(model).to_dict():
            raise UsageError(
                f"--vehicle {model}: the policy was trained with the model "
                f"{bundle['model']['name']!r}, which the bundle keeps (a trained policy "
                "names its own model)"
            )
    text = json.dumps(bundle, indent=1) + "\n"
    if onnx_path is not None:
        onnx_new = not onnx_path.exists()
        export_onnx(
            load_policy(find_policy(args.source, args.variant), variant=args.variant),
            onnx_path,
            bundle_sha256=bundle["sha256"],
            overwrite=args.overwrite,
        )
        try:
            atomic_write_text(out, text, overwrite=args.overwrite)
        except BaseException:
            if onnx_new:
                write_target(onnx_path).unlink(missing_ok=True)
            raise
    else:
        atomic_write_text(out, text, overwrite=args.overwrite)
    _say(args, f"controller bundle: {out}")
    if onnx_path is not None:
        _say(args, f"ONNX policy network: {onnx_path}")
    return 0


def cmd_simulate(args) -> int:
    from ..control.resolve import FIXED_CONTROLLERS, resolve_controller
    from ..control.simulate import simulate_closed_loop
    from ..fileio import npz_path
    from ..physics.kinematics import check_pose
    from ..physics.scenarios import get_scenario
    from ..physics.vehicle import load_vehicle
    from ..study.metrics import squared_error

    _check_flags(args)
    eta0 = None
    if args.eta0 is not None:  # given, even if empty: never silently a random pose
        try:
            eta0 = np.array([float(x) for x in args.eta0.split(",")])
        except ValueError:
            eta0 = np.zeros(0)
        if eta0.shape != (6,) or not np.all(np.isfinite(eta0)):
            raise UsageError(
                f"--eta0: expected 6 comma-separated finite numbers (x,y,z,phi,theta,psi), got {args.eta0!r}"
            )
        try:
            check_pose(eta0, "--eta0")
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    out = None
    if args.out is not None:
        _check_out_file(args.out, True, "--out")  # the root, a directory, a missing folder ...
        out = npz_path(args.out)  # the name np.savez would write: FILE -> FILE.npz
        _check_out_file(out, args.overwrite, "--out")
    ctrl = args.controller
    if ctrl not in FIXED_CONTROLLERS and not Path(ctrl).exists():  # before the vehicle is read
        resolve_controller(ctrl, argument="--controller")  # raises, naming the option
    cfg = None
    if args.config is not None:  # its [vehicle] and its (vehicle-sized) scenarios
        from ..config import load_config

        cfg = load_config(args.config)
    if args.vehicle is None:
        args.vehicle = cfg.vehicle.plant if cfg is not None else "rexrov2"
        if args.model is None and cfg is not None:
            args.model = cfg.vehicle.model
    plant = load_vehicle(args.vehicle)
    if args.model is not None:
        load_vehicle(args.model)
    sc = cfg.scenario(args.scenario) if cfg is not None else get_scenario(args.scenario)
    ctrl = resolve_controller(ctrl, argument="--controller")
    if eta0 is None:  # the scenario's initial-state ranges (sized for the vehicle by a preset)
        rng = np.random.default_rng(args.seed)
        eta0 = rng.uniform(-1, 1, 6) * np.array(
            [sc.init_position] * 3 + [sc.init_roll_pitch] * 2 + [sc.init_yaw]
        )
    # actuator noise relative to the thruster limits, in newtons for this plant
    tr = simulate_closed_loop(
        plant,
        eta0,
        steps=args.steps,
        controller=ctrl,
        scenario=sc.for_vehicle(plant),
        seed=args.seed,
        model=args.model,
    )
    e2 = squared_error(tr.eta)
    _say(
        args,
        f"{args.steps} steps ({args.steps * 0.05:.1f} s) of {args.controller} on {args.vehicle}, "
        f"scenario {args.scenario if isinstance(args.scenario, str) else args.scenario.name}",
    )
    k_div = int(tr.diverged_step)
    if k_div >= 0:  # a result, not a crash: say where it stopped
        _say(
            args,
            f"  diverged at step {k_div} ({k_div * 0.05:.2f} s): the state left the bounds of "
            "uuvpid.control.closed_loop (or became NaN); the trajectory stops there",
        )
        if out is not None:
            written = tr.save(out, overwrite=args.overwrite)
            _say(args, f"  trajectory: {written}")
        return 0
    _say(
        args,
        f"  MSE {e2[1:].mean():.4g}, final MSE {e2[-max(1, args.steps // 10) :].mean():.4g}, "
        f"state stability {100 * np.mean((tr.V > 0) & (tr.V_dot < 0)):.1f} %",
    )
    _say(args, "  final eta: " + ", ".join(f"{x:+.4f}" for x in tr.eta[-1]))
    if out is not None:
        written = tr.save(out, overwrite=args.overwrite)
        _say(args, f"  trajectory: {written}")
    return 0


def cmd_animate(args) -> int:
    from ..fileio import check_in_dir
    from ..study.animate import animate

    run = check_in_dir(args.run_dir, "RUN_DIR", "run directory")
    if not RunDir(run).timeseries.is_file():
        raise UsageError(f"{run} is not an evaluated run directory (no {rundir.TIMESERIES})")
    if Path(args.out).suffix.lower() not in (".gif", ".mp4"):
        raise UsageError(f"--out: expected a .gif or .mp4 file, got {Path(args.out).name!r}")
    _check_out_file(args.out, args.overwrite, "--out")
    m = re.fullmatch(r"(\d+)x(\d+)", args.size)
    if not m or min(int(m[1]), int(m[2])) < 100 or max(int(m[1]), int(m[2])) > 7680:
        raise UsageError(f"--size: expected WxH in pixels (each from 100 to 7680), got {args.size!r}")
    for flag in ("speed", "fps"):
        if getattr(args, flag) is not None and not getattr(args, flag) > 0:
            raise UsageError(f"--{flag}: expected a number > 0, got {getattr(args, flag)}")
    a = animate(
        run,
        args.out,
        controller=args.controller,
        scenario=args.scenario,
        episode=args.episode,
        compare=args.compare,
        speed=args.speed,
        max_frames=ANIMATE_FRAMES,
        fps=args.fps,
        steps=args.steps,
        layout=args.layout,
        size=(int(m[1]), int(m[2])),
        progress=_progress(args),
        overwrite=args.overwrite,
    )
    kb = a.path.stat().st_size / 1024
    _say(args, f"{a.path}: {a.frames} frames, {a.width}x{a.height}, {a.fps:g} fps, {kb:.0f} kB")
    return 0


def cmd_vehicle(args) -> int:
    """``uuvpid vehicle check FILE``: what the file describes, and what its thrusters can do;
    ``uuvpid vehicle import``: a UUV Simulator description to a vehicle file."""
    if args.vehicle_command == "import":
        return _cmd_vehicle_import(args)
    from ..physics.actuation import DOFS
    from ..physics.capacity import AXES, stability_at_rest, wrench_capacity
    from ..physics.vehicle import load_vehicle

    v = load_vehicle(args.file, check_control=False)  # described first, judged at the end
    net = v.buoyancy - v.weight
    kind = "neutral" if abs(net) <= 1e-9 * v.weight else "positively buoyant" if net > 0 else "heavy"
    print(f"vehicle {v.name!r} ({args.file})")
    print(
        f"  mass {v.mass:g} kg; weight {v.weight:.4g} N, buoyancy {v.buoyancy:.4g} N: "
        f"net buoyancy {net:+.3g} N ({kind})"
    )
    names = lambda ix: ", ".join(DOFS[i] for i in ix) or "none"  # noqa: E731
    if v.n_thrusters == 0:
        print("  no thrusters: it can be simulated under a given body wrench only")
    else:
        rank = int(np.linalg.matrix_rank(v.allocation))
        fwd, rev = v.max_thrust, v.max_thrust_reverse
        span = lambda a: f"{a.min():g}" if a.min() == a.max() else f"{a.min():g}-{a.max():g}"  # noqa: E731
        sym = "symmetric" if np.array_equal(fwd, rev) else "asymmetric"
        print(
            f"  {v.n_thrusters} thrusters, allocation rank {rank}"
            f"{' (fully actuated)' if rank == 6 else ' (under-actuated)'}; limits +{span(fwd)} N "
            f"forward, -{span(rev)} N reverse ({sym})"
        )
        act = v.actuated_dofs
        print(
            f"  actuated directions ({len(act)}): {names(act)}; unactuated: "
            f"{names([i for i in range(6) if i not in act])}"
        )
        print(
            "    (a set of DOFs is actuated when the allocation's rows of those wrench components have "
            "full rank: the thrusters set them, whatever the others do; docs/vehicle_model.md §15)"
        )
        cap = wrench_capacity(v)
        print("  wrench capacity (pure axis, the other five components zero; FRD: +Z down):")
        free = v.passive_dofs if len(v.controlled_dofs) < 6 else ()
        capf = wrench_capacity(v, free=free) if free else None
        if capf is not None:
            print(f"    (and, after ';', with the passive components ({names(free)}) left free)")
        for j, name in enumerate(AXES):
            unit = "N" if j < 3 else "N m"
            more = ""
            if capf is not None and j in v.controlled_dofs:
                more = f"; +{capf[j, 0]:.4g} / -{capf[j, 1]:.4g} {unit}"
            print(f"    {name:<8} +{cap[j, 0]:.4g} / -{cap[j, 1]:.4g} {unit}{more}")
    decl = "declared in the file" if v.declared_dofs is not None else "default: every actuated DOF"
    print(f"  controlled DOFs ({decl}): {names(v.controlled_dofs)}")
    if v.passive_dofs:
        verdict, mr, per = v.passive_stability()
        print(
            f"  passive DOFs, left to the restoring forces (linearised at rest, controlled DOFs "
            f"held): {verdict}, largest real part {mr:.3g} 1/s"
        )
        for p in per:
            unit = "N/m" if p.dof in ("x", "y", "z") else "N m/rad"
            print(f"    {p.dof:<6} stiffness {p.stiffness:+.4g} {unit}: {p.verdict}")
    st = stability_at_rest(v)
    und = f"; undamped at rest (no linear damping): {', '.join(st.undamped)}" if st.undamped else ""
    print(
        f"  open loop at rest (linearised; x, y, z, yaw drift freely): {st.verdict}, "
        f"largest real part {st.max_real:.3g} 1/s{und}"
    )
    v.check_controllable(f"{args.file}: ")  # a ValueError: exit 2, one line naming the field
    return 0


def _cmd_vehicle_import(args) -> int:
    from ..fileio import atomic_write_text
    from ..interop.uuvsim import import_uuv_simulator

    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"--out: {out} is a directory, not a file name")
    if out.exists() and not args.overwrite:
        raise UsageError(f"{out} already exists (pass --overwrite to replace it)")
    if not out.parent.is_dir():
        raise UsageError(f"--out: cannot write {out}: directory {out.parent} does not exist")
    text = import_uuv_simulator(
        args.source,
        name=args.name,
        max_thrust=args.max_thrust,
        gravity=args.gravity,
        xacro_args=args.xacro_arg or [],
    )
    atomic_write_text(out, text)
    _say(args, f"vehicle file: {out} (check it: uuvpid vehicle check {out})")
    return 0
