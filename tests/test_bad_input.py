"""Bad input: exit code 2 (or a ValueError), one line naming the file or field, nothing changed on disk.

Every command-line case runs ``uuvpid.cli.main`` in a temporary directory holding copies of a
trained run and an evaluated run, and compares the directory's file list and modification times
before and after. The property tests feed random edits of the shipped vehicle and preset TOML
files to the loaders: they must load or raise ValueError, never anything else.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import math
import shutil
import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import uuvpid
from uuvpid.cli import main
from uuvpid.config import MAX_STEPS, load_config

# ---------------------------------------------------------------------------------------------
# Fixtures: one trained run (1 epoch) and one evaluated run (2 short episodes), made once


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    from uuvpid.learning.train import train
    from uuvpid.study.evaluate import evaluate

    root = tmp_path_factory.mktemp("made")
    cfg = load_config("quick", {"train": {"epochs": 2}})
    train(cfg, "lb", root / "run", stop_after=1)  # 1 of 2 epochs: a resumable run
    ecfg = load_config("quick", {"evaluate": {"episodes": 2, "steps": 20, "floor": False}})
    pol = uuvpid.learning.train.load_policy(root / "run")
    evaluate(ecfg, {"lb": pol}, root / "ev", controllers=["naive", "lb"], scenarios=["nominal"])
    (root / "ev" / "train" / "lb").mkdir(parents=True)
    shutil.copy(root / "run" / "train_log.csv", root / "ev" / "train" / "lb" / "train_log.csv")
    return root


@pytest.fixture
def work(made, tmp_path, monkeypatch):
    """tmp_path with copies of the trained run (``run``) and the evaluated run (``ev``); cwd."""
    shutil.copytree(made / "run", tmp_path / "run")
    shutil.copytree(made / "ev", tmp_path / "ev")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _state(root: Path) -> dict:
    """{relative path: (size, mtime)} of everything under root (directories too)."""
    out = {}
    for p in sorted(root.rglob("*")):
        st_ = p.stat()
        out[str(p.relative_to(root))] = (p.is_dir(), 0 if p.is_dir() else st_.st_size, st_.st_mtime_ns)
    return out


def _bad(capsys, root: Path, argv, *needles) -> str:
    """Run the command: exit 2, one stderr line naming ``needles``, no traceback, no change on disk."""
    before = _state(root)
    rc = main([str(a) for a in argv] + ["--quiet"])
    out, err = capsys.readouterr()
    assert rc == 2, (rc, out, err)
    assert "Traceback" not in out + err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    line = lines[0]
    assert line.startswith(f"uuvpid {argv[0]}: error: "), line
    for n in needles:
        assert n in line, (n, line)
    assert _state(root) == before, "the failed command changed files on disk"
    return line


def _toml(root: Path, name: str, text: str) -> Path:
    p = root / name
    p.write_text(text)
    return p


def _damage(path: Path, how: str) -> None:
    b = bytearray(path.read_bytes())
    if how == "truncated":
        b = b[: len(b) // 2]
    elif how == "empty":
        b = bytearray()
    elif how == "bitflip":
        b[len(b) // 3] ^= 0x20
    path.write_bytes(bytes(b))


# ---------------------------------------------------------------------------------------------
# 1. every candidate failing, non-finite config values


@pytest.mark.parametrize(
    "text,field",
    [
        ('preset = "quick"\n[sim]\ndt = inf\n', "sim.dt"),
        ('preset = "quick"\n[sim]\ndt = nan\n', "sim.dt"),
        ('preset = "quick"\n[scenarios.nominal.current_speed]\nmean = inf\n', "current_speed.mean"),
        ('preset = "quick"\n[scenarios.nominal.current_speed]\nsigma = inf\n', "current_speed.sigma"),
        ('preset = "quick"\n[policy]\nstart_omega = inf\n', "policy.start_omega"),
        ('preset = "quick"\n[policy]\nP_max_cond = inf\n', "policy.P_max_cond"),
    ],
)
def test_non_finite_config_values_are_refused(work, capsys, text, field):
    _bad(
        capsys, work, ["train", "--config", _toml(work, "c.toml", text), "--out", work / "t"], field, "c.toml"
    )


def test_training_where_every_candidate_fails_is_an_error_and_leaves_nothing(work, capsys):
    cfg = _toml(
        work,
        "c.toml",
        'preset = "quick"\n[train]\nepochs = 2\nvalidation_episodes = 2\n'
        "[scenarios.nominal]\ninit_position = 1e200\n",
    )
    line = _bad(capsys, work, ["train", "--config", cfg, "--out", work / "t"], "every candidate", "epoch 1")
    assert "removed" in line and not (work / "t").exists()


def test_train_api_raises_when_every_candidate_fails():
    from uuvpid.learning.train import train

    cfg = load_config(
        "quick",
        {
            "train": {"epochs": 1, "validation_episodes": 2, "steps": 20},
            "scenarios": {"nominal": {"init_position": 1e200}},
        },
    )
    with pytest.raises(ValueError, match="every candidate of epoch 1 failed"):
        train(cfg, "lb")


# ---------------------------------------------------------------------------------------------
# 2. damaged files


@pytest.mark.parametrize("how", ["truncated", "empty", "bitflip"])
def test_resume_from_a_damaged_checkpoint(work, capsys, how):
    _damage(work / "run" / "checkpoint.npz", how)
    _bad(capsys, work, ["train", "--out", work / "run", "--resume"], "checkpoint.npz")


@pytest.mark.parametrize("how", ["truncated", "empty", "bitflip"])
def test_commands_reading_a_damaged_policy(work, capsys, how):
    pol = work / "run" / "policy.npz"
    _damage(pol, how)
    _bad(
        capsys,
        work,
        ["evaluate", "--config", "quick", "--policy", f"lb={pol}", "--out", work / "e"],
        "policy.npz",
    )
    _bad(capsys, work, ["simulate", "--controller", pol, "--steps", "5"], "policy.npz")
    _bad(capsys, work, ["export", pol, "--out", work / "b.json"], "policy.npz")


@pytest.mark.parametrize(
    "name,how",
    [
        ("timeseries.npz", "truncated"),
        ("timeseries.npz", "empty"),
        ("timeseries.npz", "bitflip"),
        ("train/lb/train_log.csv", "truncated"),
        ("metrics.json", "truncated"),
        ("metrics.json", "empty"),
    ],
)
def test_plot_of_damaged_files(work, capsys, name, how):
    _damage(work / "ev" / name, how)
    _bad(capsys, work, ["plot", work / "ev"], Path(name).name)


@pytest.mark.parametrize("content", ["[]", "{}", '{"nominal": {}}', '{"nominal": [1]}', "null", '"x"'])
def test_plot_refuses_metrics_that_are_not_a_table_of_scenarios(work, capsys, content):
    (work / "ev" / "metrics.json").write_text(content)
    _bad(capsys, work, ["plot", work / "ev"], "metrics.json")
    assert not (work / "ev" / "report.md").exists()


def test_plot_of_a_good_run_writes_complete_figures_and_no_temporary_files(work, capsys):
    assert main(["plot", str(work / "ev"), "--quiet"]) == 0
    figs = sorted((work / "ev" / "figures").iterdir())
    assert figs and all(p.suffix == ".png" and p.read_bytes()[:4] == b"\x89PNG" for p in figs)
    assert not [p for p in (work / "ev").rglob(".*")]


# ---------------------------------------------------------------------------------------------
# 3. simulate --out without .npz


def test_simulate_out_resolves_the_npz_name_and_never_overwrites(work, capsys):
    assert main(["simulate", "--steps", "5", "--out", "traj"]) == 0
    out = capsys.readouterr().out
    assert (work / "traj.npz").is_file() and not (work / "traj").exists()
    assert f"trajectory: {Path('traj.npz')}" in out
    _bad(capsys, work, ["simulate", "--steps", "5", "--out", "traj"], "traj.npz", "--overwrite")
    _bad(capsys, work, ["simulate", "--steps", "5", "--out", "traj.npz"], "traj.npz")
    assert main(["simulate", "--steps", "5", "--out", "traj", "--overwrite", "--quiet"]) == 0
    tr = uuvpid.Trajectory.load_npz(work / "traj.npz")
    assert tr.eta.shape == (6, 6)


# ---------------------------------------------------------------------------------------------
# 4. config strictness


@pytest.mark.parametrize(
    "text,needles",
    [
        ("[train]\nepochs = true\n", ["train.epochs", "integer", "true"]),
        ('[train]\nepochs = "10"\n', ["train.epochs", "integer", '"10"']),
        ("[train]\nepochs = 0\n", ["train.epochs"]),
        ("[train]\nsteps = true\n", ["train.steps"]),
        ("[train]\nsteps = 1e8\n", ["train.steps"]),
        (f"[train]\nsteps = {10 * MAX_STEPS}\n", ["train.steps", str(MAX_STEPS)]),
        ("[train]\nvalidation_episodes = 2.5\n", ["train.validation_episodes"]),
        ('[train]\nscenarios = "nominal"\n', ["train.scenarios", "list"]),
        ("[train]\ncommon_random_numbers = 1\n", ["train.common_random_numbers"]),
        ('[evaluate]\ncontrollers = "naive"\n', ["evaluate.controllers", "list"]),
        ('[evaluate]\nscenarios = "nominal"\n', ["evaluate.scenarios", "list"]),
        ("[evaluate]\nepisodes = true\n", ["evaluate.episodes"]),
        ('[sim]\ndt = "0.05"\n', ["sim.dt", '"0.05"']),
        ("[sim]\ndt = -0.05\n", ["sim.dt"]),
        ("[sim]\nsubsteps = 2.0\n", ["sim.substeps"]),
        ('[policy]\nP_seed = "a"\n', ["policy.P_seed"]),
        ("[policy]\nP_seed = -1\n", ["policy.P_seed"]),
        ("[policy]\nP_seed = true\n", ["policy.P_seed"]),
        ("[policy]\nalpha_mode = [1]\n", ["policy.alpha_mode"]),
        ('[cem]\npopsize = "x"\n', ["cem.popsize"]),
        ("[cem]\nbogus = 1\n", ["cem", "bogus"]),
        ('[optimizer]\nname = "cmaes"\n[cmaes]\nsigma0 = -1\n', ["cmaes.sigma0"]),
        ("[vehicle]\nplant = 3\n", ["vehicle.plant"]),
        ("seed = 1.5\n", ["seed"]),
        ("name = 3\n", ["name"]),
        ("scenarios = 3\n", ["scenarios"]),
        ("preset = 3\n", ["preset"]),
        ("[scenarios.nominal]\ninit_roll_pitch = 1.6\n", ["init_roll_pitch"]),
        ("[scenarios.nominal.current_speed]\ninit_range = 5\n", ["current_speed.init_range"]),
        ("[variants.lb.train]\nepochs = true\n", ["variant lb", "train.epochs"]),
    ],
)
def test_config_values_are_strict(work, capsys, text, needles):
    cfg = _toml(work, "c.toml", text)
    _bad(capsys, work, ["train", "--config", cfg, "--out", work / "t"], "c.toml", *needles)
    with pytest.raises(ValueError) as exc:
        load_config(cfg)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["train", "--config", "quick", "--seed", "-1"], "--seed"),
        (["train", "--config", "quick", "--epochs", "0"], "--epochs"),
        (["evaluate", "--config", "quick", "--episodes", "0"], "--episodes"),
        (["evaluate", "--config", "quick", "--steps", str(MAX_STEPS + 1)], "--steps"),
        (["simulate", "--seed", "-1"], "--seed"),
        (["simulate", "--steps", "0"], "--steps"),
        (["reproduce", "--quick", "--baseline-steps", "0"], "--baseline-steps"),
    ],
)
def test_command_line_numbers_name_the_option(work, capsys, argv, needle):
    if argv[0] != "simulate":
        argv = [*argv, "--out", work / "o"]
    _bad(capsys, work, argv, needle)


def test_optimizer_errors_carry_the_table_name():
    with pytest.raises(ValueError, match=r"^cem\.popsize"):
        load_config("quick", {"cem": {"popsize": 1}})
    with pytest.raises(ValueError, match=r"^cmaes\.sigma0"):
        load_config("quick", {"optimizer": {"name": "cmaes"}, "cmaes": {"sigma0": math.inf}})


def test_api_config_objects_check_their_fields():
    cfg = load_config("quick")
    with pytest.raises(ValueError, match="train.epochs"):
        replace(cfg.train, epochs=True)
    with pytest.raises(ValueError, match="sim.dt"):
        replace(cfg.sim, dt=math.inf)
    assert replace(cfg.train, epochs=np.int64(3)).epochs == 3


def test_the_resolved_config_round_trips_through_toml(tmp_path):
    for name in ("paper", "quick", "tuned", "improved"):
        cfg = load_config(name)
        for v in cfg.trained_variants():
            vc = cfg.for_variant(v)
            p = tmp_path / f"{name}-{v}.toml"
            p.write_text(vc.to_toml())
            assert load_config(p, check_variants=False).hash() == vc.hash(), (name, v)


# ---------------------------------------------------------------------------------------------
# 5. --resume continues the run as configured


@pytest.mark.parametrize("config", [[], ["--config", "quick"]])
def test_resume_without_epochs_takes_the_runs_own_budget(work, capsys, config):
    # the fixture's run was made with epochs = 2 and stopped after 1 (the quick preset says 8)
    rc = main(["train", "--out", str(work / "run"), "--resume", "--quiet", *config])
    assert rc == 0, capsys.readouterr().err
    rows = (work / "run" / "train_log.csv").read_text().splitlines()
    assert len(rows) == 1 + 2


def test_resume_of_a_directory_without_a_checkpoint(work, capsys):
    (work / "run" / "checkpoint.npz").unlink()
    _bad(capsys, work, ["train", "--out", work / "run", "--resume"], "checkpoint.npz")


# ---------------------------------------------------------------------------------------------
# 6. failed commands leave nothing behind


def test_evaluate_with_a_population_policy_leaves_nothing(work, capsys):
    z = dict(np.load(work / "run" / "policy.npz"))
    z["weights"] = np.zeros((3, 2918))
    np.savez(work / "pop.npz", **z)
    _bad(
        capsys,
        work,
        ["evaluate", "--config", "quick", "--policy", f"lb={work / 'pop.npz'}", "--out", work / "e"],
        "pop.npz",
        "weights",
        "(2918,)",
    )
    _bad(capsys, work, ["export", work / "pop.npz", "--out", work / "b.json"], "pop.npz")


def test_policy_with_nan_weights_is_refused(work, capsys):
    z = dict(np.load(work / "run" / "policy.npz"))
    z["weights"] = np.full(2918, np.nan)
    np.savez(work / "nan.npz", **z)
    _bad(capsys, work, ["export", work / "nan.npz", "--out", work / "b.json"], "nan.npz", "NaN")
    from uuvpid.control.controllers import LBPolicy
    from uuvpid.interop.export import bundle_from_controller

    with pytest.raises(ValueError, match="NaN"):
        bundle_from_controller(LBPolicy(weights=np.full(2918, np.nan), P=np.eye(6)))


def test_baseline_with_bad_steps_leaves_nothing(work, capsys):
    _bad(
        capsys,
        work,
        ["baseline", "sac", "--config", "quick", "--steps", "-5", "--out", work / "b"],
        "--steps",
    )


@pytest.mark.skipif(
    importlib.util.find_spec("stable_baselines3") is not None, reason="the rl extra is installed"
)
def test_baseline_without_the_rl_extra_leaves_nothing(work, capsys):
    _bad(capsys, work, ["baseline", "sac", "--config", "quick", "--out", work / "b"], "rl")
    _bad(capsys, work, ["reproduce", "--quick", "--baseline", "sac", "--out", work / "r"], "rl")


@pytest.mark.skipif(importlib.util.find_spec("onnx") is not None, reason="the export extra is installed")
def test_export_onnx_without_the_extra_writes_nothing(work, capsys):
    _bad(
        capsys, work, ["export", work / "run", "--out", work / "b.json", "--onnx", work / "p.onnx"], "export"
    )


def test_export_refuses_existing_files_before_writing(work, capsys):
    (work / "b.json").write_text("mine")
    _bad(capsys, work, ["export", work / "run", "--out", work / "b.json"], "b.json", "--overwrite")
    _bad(capsys, work, ["export", "naive", "--out", work / "x.json", "--onnx", work / "p.onnx"], "--onnx")


def test_evaluate_into_an_existing_run_is_refused(work, capsys):
    _bad(capsys, work, ["evaluate", "--config", "quick", "--out", work / "ev"], "ev", "--overwrite")


# ---------------------------------------------------------------------------------------------
# 7. the pose guard


def test_pose_guard():
    from uuvpid.physics.kinematics import check_pose

    e, lead = check_pose(np.zeros((2, 3, 6)))
    assert e.shape == (6, 6) and lead == (2, 3)
    check_pose([0, 0, 0, 0, np.deg2rad(89.9), 0])
    for bad, match in (
        ([0, 0, 0, 0, np.pi / 2, 0], "pitch"),
        ([0, 0, 0, 0, -np.pi / 2 + 1e-4, 0], "pitch"),
        ([0, 0, 0, 0, 3 * np.pi / 2, 0], "pitch"),
        ([np.nan] * 6, "NaN"),
        ([0] * 5, "shape"),
        ("abc", "eta0"),
        ([[0] * 6, [0] * 5], "eta0"),
    ):
        with pytest.raises(ValueError, match=match):
            check_pose(bad)


def test_pose_guard_is_used_everywhere(work, capsys):
    up = [0, 0, 0, 0, np.pi / 2, 0]
    with pytest.raises(ValueError, match="pitch"):
        uuvpid.simulate_open_loop("rexrov2", up, np.zeros(6), np.zeros(6), 1.0, 0.1)
    with pytest.raises(ValueError, match="pitch"):
        uuvpid.BatchSimulator("rexrov2", 2).reset(0, eta0=up)
    with pytest.raises(ValueError, match="pitch"):
        uuvpid.simulate_closed_loop("rexrov2", up, steps=5)
    _bad(capsys, work, ["simulate", "--eta0", "0,0,0,0,1.5708,0", "--steps", "5"], "--eta0", "pitch")
    _bad(capsys, work, ["simulate", "--eta0", "", "--steps", "5"], "--eta0")
    _bad(capsys, work, ["simulate", "--eta0", "0,0,0,0,nan,0", "--steps", "5"], "--eta0")


# ---------------------------------------------------------------------------------------------
# 8. Python API checks


def test_batch_simulator_checks_its_arguments():
    for kw, match in (
        (dict(batch_size=2.5), "batch_size"),
        (dict(batch_size=True), "batch_size"),
        (dict(batch_size=0), "batch_size"),
        (dict(dt=math.inf), "dt"),
        (dict(substeps=1.5), "substeps"),
    ):
        with pytest.raises(ValueError, match=match):
            uuvpid.BatchSimulator("rexrov2", **{"batch_size": 2, **kw})
    sim = uuvpid.BatchSimulator("rexrov2", 2)
    for kw, match in (
        (dict(eta0=[np.nan] * 6), "eta0"),
        (dict(steps=True), "steps"),
        (dict(steps=2.5), "steps"),
        (dict(nu0=[1, 2, 3]), "nu0"),
        (dict(nu0=[np.inf] * 6), "nu0"),
        (dict(eta0=np.zeros((3, 6))), "eta0"),
        (dict(rng=-1), "rng"),
    ):
        with pytest.raises(ValueError, match=match):
            sim.reset(**kw)
    m, _ = sim.reset(0, steps=3, eta0=np.ones(6) * 0.1)
    assert m.shape == (2, 6)
    with pytest.raises(ValueError, match="steps"):
        sim.run(lambda e, n: np.zeros((2, 6)), steps=10)


def test_open_loop_checks_its_arguments():
    z = np.zeros(6)
    for args, match in (
        ((z, z, z, 1.0, math.inf), "dt"),
        ((z, z, z, 1.0, math.nan), "dt"),
        ((z, z, z, math.inf, 0.1), "duration"),
        ((z, np.zeros(3), z, 1.0, 0.1), "nu0"),
        ((z, z, np.zeros(4), 1.0, 0.1), "wrench"),
        (("abc", z, z, 1.0, 0.1), "eta0"),
    ):
        with pytest.raises(ValueError, match=match):
            uuvpid.simulate_open_loop("rexrov2", *args)


def test_open_loop_reads_like_the_closed_loop():
    # nu0 and wrench default to zero, dt to the closed loop's RK4 step, the length is steps or duration
    eta0 = np.array([0.0, 0.0, 1.0, 0.1, 0.0, 0.2])
    full = uuvpid.simulate_open_loop("rexrov2", eta0, np.zeros(6), np.zeros(6), 1.0, 0.025)
    short = uuvpid.simulate_open_loop("rexrov2", eta0, steps=40)
    np.testing.assert_array_equal(short.eta, full.eta)
    np.testing.assert_array_equal(short.t, full.t)
    for kw in ({}, {"steps": 4, "duration": 0.1}):
        with pytest.raises(ValueError, match="duration .* or steps"):
            uuvpid.simulate_open_loop("rexrov2", eta0, **kw)
    with pytest.raises(ValueError, match="steps"):
        uuvpid.simulate_open_loop("rexrov2", eta0, steps=-1)


def test_undecodable_and_directory_paths_name_the_file(tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b'name = "\xe9"\n')
    with pytest.raises(ValueError, match="latin1.toml"):
        load_config(bad)
    with pytest.raises(ValueError, match="latin1.toml"):
        uuvpid.load_vehicle(bad)
    (tmp_path / "d").mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        load_config(tmp_path / "d")
    with pytest.raises(ValueError, match="is a directory"):
        uuvpid.load_vehicle(tmp_path / "d")


def test_bundle_without_sha256_is_refused(tmp_path):
    from uuvpid.control.controllers import LyapunovPID
    from uuvpid.interop.export import bundle_from_controller
    from uuvpid.interop.runtime import Controller

    b = bundle_from_controller(LyapunovPID.naive())
    Controller(b)
    b.pop("sha256")
    with pytest.raises(ValueError, match="sha256"):
        Controller(b)
    p = tmp_path / "b.json"
    p.write_text(json.dumps(b))
    with pytest.raises(ValueError, match="b.json"):
        Controller.from_bundle(p)
    p.write_text(json.dumps(bundle_from_controller(LyapunovPID.naive()))[:100])
    with pytest.raises(ValueError, match="b.json"):
        Controller.from_bundle(p)


def test_indefinite_linear_damping_is_refused():
    from uuvpid.physics.vehicle import vehicle_from_dict

    d = uuvpid.load_vehicle("rexrov2").to_dict()
    D = np.array(d["linear_damping"], dtype=float)
    D[0, 1] = D[1, 0] = -10.0  # still dissipative: accepted
    vehicle_from_dict({**d, "linear_damping": D.tolist()})
    D[0, 1] = D[1, 0] = -500.0  # sym part indefinite: it would pump energy in
    with pytest.raises(ValueError, match="linear_damping"):
        vehicle_from_dict({**d, "linear_damping": D.tolist()})


# ---------------------------------------------------------------------------------------------
# 9. property tests: random edits of the shipped TOML files load or raise ValueError


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def _dump(d: dict) -> str:
    """TOML text of a dict, every value inline (so any mix of types is expressible)."""
    return "".join(f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in d.items())


def _paths(d, prefix=()):
    """Every (container path, key) in a nested dict/list."""
    out = []
    items = d.items() if isinstance(d, dict) else enumerate(d)
    for k, v in items:
        out.append((prefix, k))
        if isinstance(v, (dict, list)):
            out += _paths(v, prefix + (k,))
    return out


def _get(d, path):
    for k in path:
        d = d[k]
    return d


_REPLACEMENTS = st.sampled_from(
    [
        "x",
        "",
        True,
        False,
        0,
        -1,
        7,
        10**18,
        -(10**18),
        2.5,
        -3.7,
        1e308,
        -1e308,
        1e-300,
        math.nan,
        math.inf,
        -math.inf,
        [],
        [1, 2],
        ["nominal"],
        [[1.0, 2.0]],
        {},
        {"a": 1},
    ]
).map(copy.deepcopy)


@st.composite
def _edited(draw, base: dict):
    d = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(d)
        op = draw(st.sampled_from(["delete", "replace", "negate", "scale", "unknown", "nan_in_array"]))
        if not paths:
            op = "unknown"
        if op == "unknown":
            tables = [()] + [p + (k,) for p, k in paths if isinstance(_get(d, p + (k,)), dict)]
            t = _get(d, draw(st.sampled_from(tables)))
            t[draw(st.sampled_from(["bogus", "epoch", "massx", "Name"]))] = draw(_REPLACEMENTS)
            continue
        parent, key = draw(st.sampled_from(paths))
        c = _get(d, parent)
        v = c[key]
        if op == "delete":
            if isinstance(c, dict):
                del c[key]
            else:
                c.pop(key)
        elif op == "replace":
            c[key] = draw(_REPLACEMENTS)
        elif op in ("negate", "scale") and isinstance(v, (int, float)) and not isinstance(v, bool):
            c[key] = -v if op == "negate" else v * draw(st.sampled_from([1e6, 1e300, 1e-300, 0.5, 3]))
        elif op == "nan_in_array" and isinstance(v, list) and v and isinstance(v[0], (int, float)):
            c[key] = [draw(st.sampled_from([math.nan, math.inf, -1e300])), *v[1:]]
    return d


def _must_load_or_value_error(load, *args) -> None:
    try:
        load(*args)
    except ValueError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg and "Traceback" not in msg, msg


_VEHICLE = tomllib.loads((resources.files("uuvpid") / "data" / "vehicles" / "rexrov2.toml").read_text())
_PRESETS = {
    p.name[:-5]: tomllib.loads(p.read_text())
    for p in (resources.files("uuvpid") / "presets").iterdir()
    if p.name.endswith(".toml")
}
_SETTINGS = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@_SETTINGS
@given(data=st.data())
def test_random_edits_of_the_vehicle_file_load_or_raise_value_error(tmp_path, data):
    d = data.draw(_edited(_VEHICLE))
    from uuvpid.physics.vehicle import vehicle_from_dict

    _must_load_or_value_error(vehicle_from_dict, d)
    p = tmp_path / "v.toml"
    p.write_text(_dump(d))
    _must_load_or_value_error(uuvpid.load_vehicle, p)


def _presets_load_or_raise_value_error(tmp_path, preset, data):
    d = data.draw(_edited(_PRESETS[preset]))
    p = tmp_path / f"{preset}-edited.toml"
    p.write_text(_dump(d))
    _must_load_or_value_error(load_config, p)


def _preset_settings(n: int):
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )


@pytest.mark.parametrize("preset", sorted(_PRESETS))
@_preset_settings(10)
@given(data=st.data())
def test_random_edits_of_the_presets_load_or_raise_value_error(tmp_path, preset, data):
    """10 edits of each preset here; 100 in the slow twin below."""
    _presets_load_or_raise_value_error(tmp_path, preset, data)


@pytest.mark.slow  # 100 edits of each of the presets (loading a preset resolves its vehicles)
@pytest.mark.parametrize("preset", sorted(_PRESETS))
@_preset_settings(100)
@given(data=st.data())
def test_many_random_edits_of_the_presets_load_or_raise_value_error(tmp_path, preset, data):
    _presets_load_or_raise_value_error(tmp_path, preset, data)


def test_eta0_accepts_a_negative_first_value_without_equals(tmp_path, capsys):
    from uuvpid.cli import main

    assert main(["simulate", "--eta0", "-1,0,0,0,0,0", "--steps", "20", "--quiet"]) == 0
