"""The command line: input errors exit 2 with one line and leave the disk as it was, an existing
output directory is refused without --overwrite, and the commands evaluate, plot and simulate
work (``uuvpid reproduce`` end to end: test_reproduce.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

import uuvpid
from uuvpid.config import load_config
from uuvpid.study.metrics import controllers_of


def _one_error_line(stderr: str, command: str, *needles: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, f"expected one line on stderr, got:\n{stderr}"
    assert lines[0].startswith(f"uuvpid {command}: error: "), lines[0]
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


BAD_TOML = 'preset = "quick"\n[train]\nepochz = 3\n'


def _bad_cases(tmp: Path):
    bad = tmp / "bad.toml"
    bad.write_text(BAD_TOML)
    badtype = tmp / "badtype.toml"
    badtype.write_text('preset = "quick"\n[evaluate]\nepisodes = "many"\n')
    return {
        "unknown-scenario": (
            ["evaluate", "--config", "quick", "--scenario", "bogus"],
            "evaluate",
            ["'bogus'", "nominal"],
        ),
        "unknown-controller": (
            ["evaluate", "--config", "quick", "--controllers", "naive", "foo"],
            "evaluate",
            ["'foo'"],
        ),
        "missing-policy": (
            ["evaluate", "--config", "quick", "--policy", tmp / "nope" / "policy.npz"],
            "evaluate",
            ["not found"],
        ),
        "lb-without-policy": (
            ["evaluate", "--config", "quick", "--controllers", "naive", "lb"],
            "evaluate",
            ["'lb'", "--policy"],
        ),
        "bad-config-key": (["reproduce", "--config", bad], "reproduce", ["epochz"]),
        "bad-config-type": (["reproduce", "--config", badtype], "reproduce", ["evaluate.episodes"]),
        "unknown-preset": (["reproduce", "--config", "no_such_preset"], "reproduce", ["no_such_preset"]),
        "negative-seed": (["reproduce", "--quick", "--seed", "-1"], "reproduce", ["seed"]),
        "train-bad-key": (["train", "--config", bad], "train", ["epochz"]),
    }


CASES = [
    "unknown-scenario",
    "unknown-controller",
    "missing-policy",
    "lb-without-policy",
    "bad-config-key",
    "bad-config-type",
    "unknown-preset",
    "negative-seed",
    "train-bad-key",
]


@pytest.mark.parametrize("case", CASES)
def test_cli_input_errors_exit_2_and_create_nothing(case, tmp_path, run_cli):
    argv, command, needles = _bad_cases(tmp_path)[case]
    out = tmp_path / "out"
    rc, stdout, stderr = run_cli([*argv, "--out", out, "--quiet"])
    assert rc == 2
    _one_error_line(stderr, command, *needles)
    assert not out.exists(), f"{case}: an input error left {sorted(p.name for p in out.rglob('*'))}"


@pytest.mark.parametrize("case", CASES)
def test_cli_input_errors_keep_an_existing_out_dir(case, tmp_path, run_cli, snapshot):
    argv, command, needles = _bad_cases(tmp_path)[case]
    out = tmp_path / "out"
    (out / "figures").mkdir(parents=True)
    (out / "metrics.json").write_text('{"mine": 1}\n')
    (out / "figures" / "x.png").write_bytes(b"\x00\x01keep")
    before = snapshot(out)
    rc, _, stderr = run_cli([*argv, "--out", out, "--quiet", "--overwrite"])
    assert rc == 2
    _one_error_line(stderr, command, *needles)
    assert snapshot(out) == before


@pytest.mark.parametrize("command", ["reproduce", "evaluate", "train"])
def test_cli_existing_out_dir_refused_without_overwrite(command, tmp_path, run_cli, snapshot):
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text('{"mine": 1}\n')
    (out / "policy.npz").write_bytes(b"not mine to overwrite")
    before = snapshot(out)
    argv = {
        "reproduce": ["reproduce", "--quick"],
        "evaluate": ["evaluate", "--config", "quick"],
        "train": ["train", "--config", "quick"],
    }[command]
    rc, _, stderr = run_cli([*argv, "--out", out, "--quiet"])
    assert rc == 2
    _one_error_line(stderr, command, str(out), "--overwrite")
    assert snapshot(out) == before


def test_cli_out_is_a_file(tmp_path, run_cli):
    f = tmp_path / "file"
    f.write_text("keep")
    rc, _, stderr = run_cli(["evaluate", "--config", "quick", "--out", f, "--quiet"])
    assert rc == 2
    _one_error_line(stderr, "evaluate", str(f))
    assert f.read_text() == "keep"


@pytest.mark.parametrize(
    "argv, option",
    [
        (["train", "--epochs", "abc"], "--epochs"),
        (["reproduce", "--seed", "x"], "--seed"),
        (["simulate", "--steps", "1.5"], "--steps"),
        (["train", "--variant", "nope"], "--variant"),
        (["reproduce", "--no-such-flag"], "--no-such-flag"),
        (["frobnicate"], "frobnicate"),
    ],
)
def test_cli_argparse_errors_exit_2_without_traceback(argv, option, tmp_path, run_cli):
    rc, stdout, stderr = run_cli([*argv, "--out", tmp_path / "o"] if argv[0] == "train" else argv)
    assert rc == 2
    assert "Traceback" not in stderr
    errors = [ln for ln in stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1, stderr  # argparse puts its usage lines before the one error line
    assert errors[0] == stderr.strip().splitlines()[-1]
    assert option in errors[0]
    assert not (tmp_path / "o").exists()


def test_cli_plot_non_run_directory(tmp_path, run_cli):
    (tmp_path / "empty").mkdir()
    for d in (tmp_path / "empty", tmp_path / "missing"):
        rc, _, stderr = run_cli(["plot", d])
        assert rc == 2
        _one_error_line(stderr, "plot", str(d), "metrics.json")
    assert not (tmp_path / "empty" / "figures").exists() and not (tmp_path / "missing").exists()


@pytest.mark.slow  # subprocesses / a training run
def test_cli_evaluate_with_a_trained_policy(trained_policy, tmp_path, run_cli, metric_keys):
    ALL_KEYS, DIAG_KEYS, EXTRA_KEYS = metric_keys
    out = tmp_path / "eval"
    rc, stdout, stderr = run_cli(["evaluate", "--config", "quick", "--out", out, "--policy", trained_policy])
    assert rc == 0, stderr
    cfg = load_config("quick")
    m = json.loads((out / "metrics.json").read_text())
    assert list(m) == list(cfg.evaluate.scenarios)
    for per in m.values():
        assert controllers_of(per) == ["naive", "lb", "naive_alpha_paper"], per.keys()
        for c in controllers_of(per):
            d = per[c]
            assert set(d) - DIAG_KEYS - EXTRA_KEYS - {"paired_vs_naive"} == ALL_KEYS
            assert d["episodes"] == 3 and d["steps"] == 300
    assert (out / "timeseries.npz").is_file() and (out / "config.toml").is_file()
    assert load_config(out / "config.toml").hash() == cfg.hash()
    # the table printed without --quiet names each scenario and controller
    for s in m:
        assert s in stdout
    assert "lb" in stdout and str(out / "metrics.json") in stdout
    # the same policy given as NAME=DIR, with --scenario/--episodes/--steps overrides
    out2 = tmp_path / "eval2"
    rc, stdout, stderr = run_cli(
        [
            "evaluate",
            "--config",
            "quick",
            "--out",
            out2,
            "--quiet",
            "--scenario",
            "nominal",
            "--episodes",
            "2",
            "--steps",
            "20",
            "--policy",
            f"lb={trained_policy.parent}",
        ]
    )
    assert rc == 0, stderr
    assert stdout == ""
    m2 = json.loads((out2 / "metrics.json").read_text())
    assert list(m2) == ["nominal"]
    assert m2["nominal"]["lb"]["episodes"] == 2 and m2["nominal"]["lb"]["steps"] == 20
    # --overwrite reuses the directory, and plot works on an evaluate-only run (no training curve)
    rc, _, stderr = run_cli(
        [
            "evaluate",
            "--config",
            "quick",
            "--out",
            out2,
            "--quiet",
            "--scenario",
            "nominal",
            "--episodes",
            "2",
            "--steps",
            "20",
            "--controllers",
            "naive",
            "--overwrite",
        ]
    )
    assert rc == 0, stderr
    assert controllers_of(json.loads((out2 / "metrics.json").read_text())["nominal"]) == ["naive"]
    rc, _, stderr = run_cli(["plot", out2, "--quiet"])
    assert rc == 0, stderr
    assert {p.name for p in (out2 / "figures").glob("*.png")} == {
        "mse_nominal.png",
        "stability_nominal.png",
        "errors_nominal_naive.png",
        "thrust_nominal.png",
    }
    assert "`nominal`" in (out2 / "report.md").read_text()


def test_cli_simulate(tmp_path, run_cli):
    rc, stdout, stderr = run_cli(["simulate", "--steps", "50", "--quiet"])
    assert (rc, stdout, stderr) == (0, "", "")
    f = tmp_path / "traj.npz"
    rc, stdout, stderr = run_cli(["simulate", "--steps", "50", "--eta0", "0.5,0,0,0,0,0.1", "--out", f])
    assert rc == 0, stderr
    assert "50 steps" in stdout and "MSE" in stdout
    tr = uuvpid.Trajectory.load_npz(f)
    assert tr.eta.shape == (51, 6)
    np.testing.assert_allclose(tr.eta[0], [0.5, 0, 0, 0, 0, 0.1])
    assert np.abs(tr.eta[-1, 0]) < 0.5  # the naive PID pulls towards the origin


def test_cli_simulate_eta0_wrong_length(run_cli):
    rc, stdout, stderr = run_cli(["simulate", "--eta0", "1,2", "--steps", "5"])
    assert rc == 2
    _one_error_line(stderr, "simulate", "--eta0", "6")


def test_cli_simulate_eta0_not_numbers(run_cli):
    rc, _, stderr = run_cli(["simulate", "--eta0", "a,b,c,d,e,f", "--steps", "5"])
    assert rc == 2
    _one_error_line(stderr, "simulate", "--eta0")  # the message must say which option is wrong


@pytest.mark.parametrize(
    "argv, needle",
    [(["--scenario", "bogus"], "bogus"), (["--vehicle", "nope"], "nope"), (["--steps", "0"], "steps")],
)
def test_cli_simulate_bad_inputs(argv, needle, run_cli):
    rc, _, stderr = run_cli(
        ["simulate", "--steps", "5", *argv] if "--steps" not in argv else ["simulate", *argv]
    )
    assert rc == 2
    _one_error_line(stderr, "simulate", needle)


def test_cli_simulate_out_in_missing_directory(tmp_path, run_cli):
    target = tmp_path / "no_dir" / "x.npz"
    rc, _, stderr = run_cli(["simulate", "--steps", "5", "--quiet", "--out", target])
    assert rc == 2, f"exit {rc}, expected 2 with one error line; stderr:\n{stderr[-500:]}"
    _one_error_line(stderr, "simulate", str(target))


def test_cli_simulate_does_not_overwrite_an_existing_file(tmp_path, run_cli):
    target = tmp_path / "mine.npz"
    target.write_bytes(b"precious")
    rc, _, stderr = run_cli(["simulate", "--steps", "5", "--quiet", "--out", target])
    assert target.read_bytes() == b"precious", "simulate --out silently overwrote an existing file"
    assert rc == 2


@pytest.mark.slow  # subprocesses / a training run
def test_python_m_uuvpid_help_and_version():
    r = subprocess.run(
        [sys.executable, "-m", "uuvpid", "--help"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    for cmd in ("reproduce", "train", "evaluate", "plot", "simulate"):
        assert cmd in r.stdout, cmd
    r = subprocess.run(
        [sys.executable, "-m", "uuvpid", "--version"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0
    assert r.stdout.strip() == f"uuvpid {uuvpid.__version__}"
    assert uuvpid.__version__ == metadata.version("uuvpid")
    r = subprocess.run(
        [sys.executable, "-m", "uuvpid", "reproduce", "--help"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and "--quick" in r.stdout and "--out" in r.stdout
    r = subprocess.run([sys.executable, "-m", "uuvpid"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr


@pytest.mark.slow  # subprocesses / a training run
def test_console_script_is_installed():
    exe = Path(sys.executable).parent / "uuvpid"
    if not exe.exists():
        pytest.skip("no console script next to this interpreter")
    r = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == f"uuvpid {uuvpid.__version__}"
