"""Evaluation, metrics, common random numbers and the command line (``uuvpid reproduce`` and friends).

The end-to-end run (``uuvpid reproduce --quick``, ~10 s once Numba's cache is warm) is made once per
module and shared read-only; tests that change a run directory work on a copy.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import re
import shutil
import struct
import subprocess
import sys
import time
import traceback
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

import uuvpid
from uuvpid.cli import main
from uuvpid.config import load_config
from uuvpid.study.evaluate import evaluate, load_timeseries
from uuvpid.study.metrics import METRIC_KEYS, episode_metrics, running_pct, squared_error, summarize, controllers_of
from uuvpid.study.plots import figure_names
from uuvpid.study.report import NOT_REPRODUCED, NOT_TESTABLE, REPRODUCED
from uuvpid.physics.scenarios import SCENARIOS, sample_episodes
from uuvpid.learning.train import LOG_COLUMNS, load_policy

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ALL_KEYS = {*METRIC_KEYS, *(f"{k}_std" for k in METRIC_KEYS), "episodes", "steps", "mse_per_episode"}
TS_FIELDS = {"eta", "V", "V_dot", "V_next", "lmin_PQ", "alpha", "margins", "paper_ok", "rigorous_ok",
             "state_ok"}
N_THRUSTERS = uuvpid.load_vehicle("rexrov2").n_thrusters


def _run(argv):
    """main(argv) with stdout/stderr captured: (exit code, stdout, stderr). SystemExit -> its code."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:
            rc = exc.code
        except Exception:  # what the console would show: a traceback and exit code 1
            rc = 1
            err.write(traceback.format_exc())
    return rc, out.getvalue(), err.getvalue()


def _snapshot(root: Path) -> dict:
    """{relative path: bytes} of every file under root."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _png_ok(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR", f"{path.name}: no IHDR chunk"
    assert len(data) > 10_000, f"{path.name} is only {len(data)} bytes"
    w, h = struct.unpack(">II", data[16:24])
    assert w > 100 and h > 100, f"{path.name}: {w}x{h}"
    return w, h


# ============================================================================ the end-to-end run


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce") / "run"
    t0 = time.perf_counter()
    rc, stdout, stderr = _run(["reproduce", "--quick", "--out", out, "--quiet"])
    return {"out": out, "rc": rc, "stdout": stdout, "stderr": stderr,
            "wall": time.perf_counter() - t0, "cfg": load_config("quick")}


def test_reproduce_quick_exits_0_quietly_and_writes_every_file(quick_run):
    out, cfg = quick_run["out"], quick_run["cfg"]
    assert quick_run["rc"] == 0, quick_run["stderr"]
    assert quick_run["stdout"] == "", "--quiet must print nothing"
    assert "Traceback" not in quick_run["stderr"]
    for name in ("config.toml", "metrics.json", "timeseries.npz", "run.json", "report.md"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    for v in ("lb", "lb_constrained"):
        for name in ("train_log.csv", "policy.npz", "config.toml"):
            assert (out / "train" / v / name).is_file(), f"train/{v}/{name}"
    # the written config is the quick preset, and run.json says so
    written = load_config(out / "config.toml")
    assert written.hash() == cfg.hash()
    info = json.loads((out / "run.json").read_text())
    assert info["config"] == "quick" and info["config_hash"] == cfg.hash() and info["seed"] == 0
    for k in ("train_wall_s", "eval_wall_s", "plot_wall_s", "total_wall_s"):
        assert k in info, k
    assert set(info["train_wall_s"]) == {"lb", "lb_constrained"}
    assert 0 < info["total_wall_s"] <= quick_run["wall"] + 1


DIAG_KEYS = {"P_posdef_pct", "Q_posdef_pct", "fd_sign_agreement_pct"}
# per-controller keys beside the summary: per-DOF final errors, the smallest margin, the ratio to
# the floor, and the paired comparison (every controller but the naive PID itself)
EXTRA_KEYS = {"final_abs_error_per_dof", "min_margin", "mse_over_floor"}


def test_reproduce_metrics_json_has_every_key(quick_run):
    out, cfg = quick_run["out"], quick_run["cfg"]
    m = json.loads((out / "metrics.json").read_text())
    assert list(m) == list(cfg.evaluate.scenarios)
    for s, per in m.items():
        assert controllers_of(per) == list(cfg.evaluate.controllers), s
        assert per["floor"]["mse"] > 0 and len(per["floor"]["mse_per_episode"]) == cfg.evaluate.episodes
        for c in controllers_of(per):
            d = per[c]
            # the documented keys, plus the Lyapunov diagnostics of evaluate and nothing else
            extra = EXTRA_KEYS | ({"paired_vs_naive"} if c != "naive" else set())
            assert set(d) - DIAG_KEYS - extra == ALL_KEYS, (s, c, (set(d) - DIAG_KEYS - extra) ^ ALL_KEYS)
            assert set(d) >= extra, (s, c)
            assert set(d) >= DIAG_KEYS, (s, c)
            for k in DIAG_KEYS:
                assert 0 <= d[k] <= 100, (s, c, k)
            assert d["episodes"] == cfg.evaluate.episodes and d["steps"] == cfg.evaluate.steps
            assert isinstance(d["episodes"], int) and isinstance(d["steps"], int)
            for k in ALL_KEYS - {"episodes", "steps", "mse_per_episode"}:
                assert math.isfinite(d[k]) and d[k] >= 0, (s, c, k, d[k])
            assert np.all(np.isfinite(d["mse_per_episode"])) and len(d["mse_per_episode"]) == d["episodes"]
            for k in ("state_stability_pct", "param_stability_paper_pct", "param_stability_rigorous_pct"):
                assert 0 <= d[k] <= 100, (s, c, k)
            assert d["mse"] > 0
    # the baseline satisfies the constraints everywhere (naive gains are stable by design, docs/lyapunov.md §8)
    for s in m:
        assert m[s]["naive"]["param_stability_paper_pct"] == 100.0
        assert m[s]["naive"]["param_stability_rigorous_pct"] == 100.0


def test_reproduce_timeseries_match_metrics(quick_run):
    out, cfg = quick_run["out"], quick_run["cfg"]
    E, T = cfg.evaluate.episodes, cfg.evaluate.steps
    m = json.loads((out / "metrics.json").read_text())
    ts = load_timeseries(out / "timeseries.npz")
    assert set(ts) == {f"{s}__{c}" for s in cfg.evaluate.scenarios for c in cfg.evaluate.controllers}
    for key, d in ts.items():
        assert set(d) == TS_FIELDS, key
        assert d["eta"].shape == (E, T + 1, 6)
        assert d["V_next"].shape == (E, T) and d["lmin_PQ"].shape == (E, T, 2)
        for f in ("V", "V_dot", "alpha", "paper_ok", "rigorous_ok", "state_ok"):
            assert d[f].shape == (E, T), (key, f)
        assert d["margins"].shape == (E, T, 5)
        assert d["paper_ok"].dtype == bool and d["state_ok"].dtype == bool
        s, c = key.split("__")
        per = episode_metrics(d["eta"].astype(float))
        np.testing.assert_allclose(m[s][c]["mse"], per["mse"].mean(), rtol=1e-4)
        np.testing.assert_allclose(m[s][c]["final_mse"], per["final_mse"].mean(), rtol=1e-3)
        np.testing.assert_allclose(m[s][c]["mse_std"], per["mse"].std(), rtol=1e-3, atol=1e-12)
        assert m[s][c]["state_stability_pct"] == pytest.approx(100 * d["state_ok"].mean())
        assert m[s][c]["param_stability_paper_pct"] == pytest.approx(100 * d["paper_ok"].mean())
        assert m[s][c]["param_stability_rigorous_pct"] == pytest.approx(100 * d["rigorous_ok"].mean())


def test_reproduce_figures_are_valid_pngs(quick_run):
    out, cfg = quick_run["out"], quick_run["cfg"]
    expected = figure_names(cfg.evaluate.scenarios, cfg.evaluate.controllers)
    expected = {n for names in expected.values() for n in names}
    assert len(expected) == 1 + len(cfg.evaluate.scenarios) * (2 + len(cfg.evaluate.controllers))
    got = {p.name for p in (out / "figures").glob("*.png")}
    assert got == expected
    for name in sorted(got):
        _png_ok(out / "figures" / name)


def test_reproduce_training_outputs(quick_run):
    out, cfg = quick_run["out"], quick_run["cfg"]
    for v, positive in (("lb", False), ("lb_constrained", True)):
        with open(out / "train" / v / "train_log.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        assert tuple(rows[0]) == LOG_COLUMNS
        assert [int(r["epoch"]) for r in rows] == list(range(1, cfg.train.epochs + 1))
        assert all(float(r["best_cost"]) <= float(r["elite_mean_cost"]) <= float(r["population_mean_cost"])
                   for r in rows)
        pol = load_policy(out / "train" / v / "policy.npz")
        assert pol.name == v and pol.positive_actions is positive
        # the policy records the config it was trained with: the run's, with the variant's switches
        with np.load(out / "train" / v / "policy.npz") as z:
            assert str(z["config_hash"]) == cfg.for_variant(v).hash()
    # the paper's variant changes nothing but the mark of the variant it was resolved for
    assert cfg.for_variant("lb").replace(variant="").hash() == cfg.hash()


def test_reproduce_report_names_everything_and_links_existing_figures(quick_run):
    out, cfg = quick_run["out"], quick_run["cfg"]
    text = (out / "report.md").read_text()
    for s in cfg.evaluate.scenarios:
        assert f"`{s}`" in text, s
        assert f"### Scenario `{s}`" in text, s
    for c in cfg.evaluate.controllers:
        assert f"`{c}`" in text, c
    verdicts = re.findall(r"^\*\*\(([a-e])\) .*\*\* — \*(.+?)\*\.$", text, flags=re.M)
    assert [k for k, _ in verdicts] == list("abcde"), verdicts
    assert all(v in (REPRODUCED, NOT_REPRODUCED, NOT_TESTABLE) for _, v in verdicts), verdicts
    assert any(v == REPRODUCED for _, v in verdicts)
    # a quick run must say it is a smoke test
    assert "smoke test" in text
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    assert links, "no figure links"
    for link in links:
        assert (out / link).is_file(), f"report links missing {link}"
    assert {Path(link).name for link in links} == {p.name for p in (out / "figures").glob("*.png")}


def test_plot_regenerates_figures_and_report(quick_run, tmp_path):
    run = tmp_path / "copy"
    shutil.copytree(quick_run["out"], run)
    report_before = (run / "report.md").read_bytes()
    names_before = sorted(p.name for p in (run / "figures").glob("*.png"))
    shutil.rmtree(run / "figures")
    (run / "report.md").unlink()
    rc, stdout, stderr = _run(["plot", run])
    assert rc == 0, stderr
    assert stderr == ""
    assert f"{len(names_before)} figures" in stdout and "report" in stdout
    assert sorted(p.name for p in (run / "figures").glob("*.png")) == names_before
    for n in names_before:
        _png_ok(run / "figures" / n)
    assert (run / "report.md").read_bytes() == report_before  # same facts (run.json) -> same report


def test_reproduce_refuses_existing_run_dir_and_keeps_its_bytes(quick_run):
    out = quick_run["out"]
    before = _snapshot(out)
    rc, stdout, stderr = _run(["reproduce", "--quick", "--out", out, "--quiet"])
    assert rc == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "already exists" in lines[0] and "--overwrite" in lines[0], stderr
    assert _snapshot(out) == before


def test_reproduce_honours_a_custom_config_and_seed(tmp_path):
    cfg_file = tmp_path / "small.toml"
    cfg_file.write_text('preset = "quick"\nname = "small"\n[train]\nepochs = 2\nvalidation_episodes = 2\n'
                        '[evaluate]\nepisodes = 2\nsteps = 20\nscenarios = ["sensor_noise"]\n'
                        'controllers = ["naive", "lb"]\n')
    out = tmp_path / "run"
    rc, stdout, stderr = _run(["reproduce", "--config", cfg_file, "--seed", "7", "--out", out])
    assert rc == 0, stderr
    for word in ("[train] lb", "[evaluate]", "[report]", str(out / "report.md")):
        assert word in stdout, (word, stdout)
    cfg = load_config(out / "config.toml")
    assert (cfg.name, cfg.seed, cfg.train.epochs, cfg.evaluate.episodes, cfg.evaluate.steps) == ("small", 7, 2, 2, 20)
    assert json.loads((out / "run.json").read_text())["seed"] == 7
    m = json.loads((out / "metrics.json").read_text())
    assert list(m) == ["sensor_noise"] and controllers_of(m["sensor_noise"]) == ["naive", "lb"]
    assert m["sensor_noise"]["lb"]["episodes"] == 2 and m["sensor_noise"]["lb"]["steps"] == 20
    assert sorted(p.name for p in (out / "train").iterdir()) == ["lb"]
    with open(out / "train" / "lb" / "train_log.csv") as f:
        assert len(f.read().strip().splitlines()) == 1 + 2
    assert {p.name for p in (out / "figures").glob("*.png")} == {
        "training_curve.png", "mse_sensor_noise.png", "stability_sensor_noise.png",
        "errors_sensor_noise_naive.png", "errors_sensor_noise_lb.png"}
    text = (out / "report.md").read_text()
    assert "### Scenario `sensor_noise`" in text and "### Scenario `nominal`" not in text
    # another seed, other initial states
    ts = load_timeseries(out / "timeseries.npz")
    ref = evaluate(load_config(cfg_file, {"evaluate": {"controllers": ["naive"]}}))  # seed 0
    assert not np.array_equal(ts["sensor_noise__naive"]["eta"][:, 0], ref.timeseries["sensor_noise__naive"]["eta"][:, 0])
    same = evaluate(load_config(cfg_file, {"seed": 7, "evaluate": {"controllers": ["naive"]}}))
    np.testing.assert_array_equal(ts["sensor_noise__naive"]["eta"], same.timeseries["sensor_noise__naive"]["eta"])


# ====================================================================== common random numbers


def _small_config(**evaluate):
    return load_config("quick", {"evaluate": {"episodes": 3, "steps": 20, **evaluate}})


def test_evaluate_controllers_share_initial_states_and_noise(quick_run, monkeypatch):
    import uuvpid.study.evaluate as ev

    seen = []
    real = ev.rollout

    def spy(plant, kernel, episodes, **kw):
        seen.append(episodes)
        return real(plant, kernel, episodes, **kw)

    monkeypatch.setattr(ev, "rollout", spy)
    ctrls = ["naive", "lb", "naive_alpha_paper"]
    cfg = _small_config(controllers=ctrls)
    pol = load_policy(quick_run["out"] / "train" / "lb" / "policy.npz")
    res = evaluate(cfg, {"lb": pol})
    scen = cfg.evaluate.scenarios
    assert len(seen) == len(scen) * len(ctrls)
    fields = ("eta0", "nu0", "sensor", "sensor_nu", "actuator", "current", "action_noise")
    for i, s in enumerate(scen):
        group = seen[i * len(ctrls):(i + 1) * len(ctrls)]
        for ep in group[1:]:
            for f in fields:
                np.testing.assert_array_equal(getattr(ep, f), getattr(group[0], f), err_msg=f"{s} {f}")
        eta = {c: res.timeseries[f"{s}__{c}"]["eta"] for c in ctrls}
        for c in ctrls:
            np.testing.assert_array_equal(eta[c][:, 0], eta["naive"][:, 0], err_msg=f"{s} {c}")
        np.testing.assert_allclose(eta["naive"][:, 0], group[0].eta0, rtol=1e-6)
        # the controllers really differ after t0 (not one trajectory copied), and episodes differ
        assert not np.array_equal(eta["naive"][:, -1], eta["lb"][:, -1])
        assert len({tuple(r) for r in eta["naive"][:, 0]}) == 3
    # what each scenario promises is actually in the draws evaluate used
    by = {s: seen[i * len(ctrls)] for i, s in enumerate(scen)}
    assert not by["nominal"].sensor.any() and not by["nominal"].actuator.any()
    assert not by["nominal"].current.any()
    assert by["sensor_noise"].sensor.std() > 0.01 and not by["sensor_noise"].actuator.any()
    assert by["actuator_noise_current"].actuator.std() > 10 and np.abs(by["actuator_noise_current"].current).max() > 0.1


def test_evaluate_draws_do_not_depend_on_controller_set_or_episode_count():
    a = evaluate(_small_config(controllers=["naive"]))
    b = evaluate(_small_config(controllers=["naive", "naive_alpha_paper"]))
    c = evaluate(_small_config(controllers=["naive"], episodes=5))
    for s in a.metrics:
        ea = a.timeseries[f"{s}__naive"]["eta"]
        np.testing.assert_array_equal(ea, b.timeseries[f"{s}__naive"]["eta"], err_msg=s)
        ec = c.timeseries[f"{s}__naive"]["eta"]
        assert ec.shape[0] == 5
        np.testing.assert_array_equal(ea, ec[:3], err_msg=s)
        assert a.metrics[s]["naive"] == b.metrics[s]["naive"]
    # another seed gives other episodes
    d = evaluate(load_config("quick", {"seed": 1, "evaluate": {"episodes": 3, "steps": 20,
                                                               "controllers": ["naive"]}}))
    assert not np.array_equal(d.timeseries["nominal__naive"]["eta"][:, 0],
                              a.timeseries["nominal__naive"]["eta"][:, 0])


FIELDS = ("eta0", "nu0", "sensor", "sensor_nu", "actuator", "current", "action_noise")


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_sample_episodes_reproducible_and_batch_independent(scenario):
    e1 = sample_episodes(scenario, 3, 50, N_THRUSTERS, np.random.default_rng(123))
    e2 = sample_episodes(scenario, 3, 50, N_THRUSTERS, np.random.default_rng(123))
    e5 = sample_episodes(scenario, 5, 50, N_THRUSTERS, np.random.default_rng(123))
    other = sample_episodes(scenario, 3, 50, N_THRUSTERS, np.random.default_rng(124))
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(e1, f), getattr(e2, f), err_msg=f)
        np.testing.assert_array_equal(getattr(e1, f), getattr(e5, f)[:3], err_msg=f)
    assert not np.array_equal(e1.eta0, other.eta0)
    assert e1.batch == 3 and e1.steps == 50
    assert e1.sensor.shape == (3, 51, 6) and e1.actuator.shape == (3, 50, N_THRUSTERS)
    assert e1.current.shape == (3, 50, 3) and e1.action_noise.shape == (3, 50, 19)


def test_sample_episodes_initial_state_distribution():
    ep = sample_episodes("nominal", 400, 10, N_THRUSTERS, np.random.default_rng(0))
    lim = np.array([1, 1, 1, 0.1, 0.1, 0.5])
    assert np.all(np.abs(ep.eta0) <= lim)
    # spread over the whole box (U(-lim, lim) has max |x| close to lim for 400 draws)
    assert np.all(np.abs(ep.eta0).max(axis=0) > 0.95 * lim)
    np.testing.assert_allclose(ep.eta0.std(axis=0), lim / np.sqrt(3), rtol=0.1)
    assert not ep.nu0.any()


def test_sample_episodes_noise_where_the_scenario_says():
    n, T = 40, 400
    nom = sample_episodes("nominal", n, T, N_THRUSTERS, np.random.default_rng(1))
    for f in ("sensor", "sensor_nu", "actuator", "current"):
        assert not getattr(nom, f).any(), f"nominal {f} must be zero"
    sn = sample_episodes("sensor_noise", n, T, N_THRUSTERS, np.random.default_rng(1))
    np.testing.assert_allclose(sn.sensor[..., :3].std(), 0.05, rtol=0.05)
    np.testing.assert_allclose(sn.sensor[..., 3:].std(), 0.05, rtol=0.05)
    assert abs(sn.sensor.mean()) < 0.002
    assert not np.array_equal(sn.sensor[0], sn.sensor[1])  # each episode its own noise
    assert not sn.actuator.any() and not sn.current.any() and not sn.sensor_nu.any()
    ac = sample_episodes("actuator_noise_current", n, T, N_THRUSTERS, np.random.default_rng(1))
    assert not ac.sensor.any()
    np.testing.assert_allclose(ac.actuator.std(), 77.0, rtol=0.05)
    assert not np.array_equal(ac.actuator[0], ac.actuator[1])
    speed = np.linalg.norm(ac.current, axis=-1)
    np.testing.assert_allclose(speed[:, 0], 0.3)  # starts at its mean
    assert np.all((speed >= 0) & (speed <= 1))
    assert np.all(speed.std(axis=1) > 0)  # a Gauss-Markov process, not a constant
    np.testing.assert_allclose(ac.current[..., 2], 0.0, atol=1e-12)  # vertical angle 0
    heading = np.arctan2(ac.current[..., 1], ac.current[..., 0])
    np.testing.assert_allclose(heading, heading[:, :1] * np.ones((1, T)), atol=1e-9)  # held per episode
    assert np.unique(np.round(heading[:, 0], 6)).size == n  # drawn per episode
    assert heading[:, 0].min() < -1.5 and heading[:, 0].max() > 1.5  # U(-pi, pi)


@pytest.mark.parametrize("scenario", ["sensor_noise", "actuator_noise_current"])
def test_disturbances_reach_the_closed_loop(scenario):
    eta0 = [0.5, -0.3, 0.2, 0.05, -0.05, 0.2]
    clean = uuvpid.simulate_closed_loop("rexrov2", eta0, steps=400, scenario="nominal", seed=3)
    noisy = uuvpid.simulate_closed_loop("rexrov2", eta0, steps=400, scenario=scenario, seed=3)
    again = uuvpid.simulate_closed_loop("rexrov2", eta0, steps=400, scenario=scenario, seed=3)
    np.testing.assert_array_equal(noisy.eta, again.eta)
    np.testing.assert_array_equal(clean.eta[0], noisy.eta[0])
    final_clean = squared_error(clean.eta)[-40:].mean()
    final_noisy = squared_error(noisy.eta)[-40:].mean()
    assert final_noisy > 100 * final_clean, (final_clean, final_noisy)


# ============================================================================ metrics, known answers


def test_squared_error_and_mse_of_exponential_decay():
    dt, tau, e0, T = 0.05, 2.0, 0.8, 200
    t = np.arange(T + 1) * dt
    eta = np.zeros((2, T + 1, 6))
    eta[0, :, 0] = e0 * np.exp(-t / tau)  # surge error
    eta[1, :, 5] = e0 * np.exp(-t / tau)  # yaw error (small, no wrapping involved)
    e2 = squared_error(eta)
    np.testing.assert_allclose(e2[0], e0 ** 2 * np.exp(-2 * t / tau) / 6, rtol=1e-12)
    np.testing.assert_allclose(e2[1], e2[0], rtol=1e-12)
    m = episode_metrics(eta)
    q = math.exp(-2 * dt / tau)
    mse = e0 ** 2 / 6 * q * (1 - q ** T) / (1 - q) / T  # mean over steps 1..T (t0 excluded)
    n = 20  # last 10 % of 200 steps
    final = e0 ** 2 / 6 * q ** (T - n + 1) * (1 - q ** n) / (1 - q) / n
    np.testing.assert_allclose(m["mse"], [mse, mse], rtol=1e-10)
    np.testing.assert_allclose(m["final_mse"], [final, final], rtol=1e-10)
    assert m["final_mse"][0] < m["mse"][0] / 10
    for k in ("state_stability_pct", "param_stability_paper_pct", "param_stability_rigorous_pct"):
        assert np.all(np.isnan(m[k])), k  # not given -> NaN


def test_squared_error_mixes_dofs_with_one_sixth():
    eta = np.array([[0.1, -0.2, 0.3, 0.01, -0.02, 0.4]])
    np.testing.assert_allclose(squared_error(eta), [np.sum(eta ** 2) / 6])
    assert squared_error(np.zeros((4, 6))).shape == (4,)


@pytest.mark.parametrize("angle, expected", [
    (2 * np.pi + 0.1, 0.1), (-2 * np.pi - 0.1, -0.1), (4 * np.pi + 0.25, 0.25),
    (np.pi + 0.1, -(np.pi - 0.1)), (-np.pi - 0.1, np.pi - 0.1)])
@pytest.mark.parametrize("dof", [3, 4, 5])
def test_angle_errors_are_wrapped(angle, expected, dof):
    eta = np.zeros((1, 6))
    eta[0, dof] = angle
    np.testing.assert_allclose(squared_error(eta), [expected ** 2 / 6], rtol=1e-9)


def test_positions_are_not_wrapped():
    eta = np.zeros((1, 6))
    eta[0, 0] = 2 * np.pi + 0.1
    np.testing.assert_allclose(squared_error(eta), [(2 * np.pi + 0.1) ** 2 / 6])


def test_state_stability_pct_counts_v_positive_and_decreasing():
    E, T = 2, 40
    eta = np.zeros((E, T + 1, 6))
    V = np.ones((E, T))
    V_dot = -np.ones((E, T))
    V_dot[0, [3, 7, 11, 30]] = 0.5  # V rises at 4 steps
    V_dot[1, 5] = 0.0  # not strictly decreasing
    V[1, 9] = 0.0  # V not positive
    V[1, 10] = -1.0
    m = episode_metrics(eta, V, V_dot)
    np.testing.assert_allclose(m["state_stability_pct"], [100 * 36 / 40, 100 * 37 / 40])


def test_running_pct_of_a_known_sequence():
    f = np.array([True, False, True, True, False, False, True, True])
    np.testing.assert_allclose(running_pct(f),
                               100 * np.array([1, 1 / 2, 2 / 3, 3 / 4, 3 / 5, 3 / 6, 4 / 7, 5 / 8]))
    both = running_pct(np.stack([f, ~f]))
    assert both.shape == (2, 8)
    np.testing.assert_allclose(both[0] + both[1], 100.0)
    assert running_pct(np.ones(5, bool))[-1] == 100.0 and running_pct(np.zeros(5, bool))[-1] == 0.0


def test_parameter_stability_percentages():
    E, T = 2, 10
    eta = np.zeros((E, T + 1, 6))
    paper_ok = np.ones((E, T), bool)
    paper_ok[0, :3] = False
    paper_ok[1, :] = False
    margins = np.ones((E, T, 5))
    margins[0, 2, 4] = -1e-3  # one constraint violated at one step
    margins[0, 5, 0] = 0.0  # a zero margin is not > 0
    margins[1, :5, 1] = -1.0
    margins[1, 6, :] = -1.0  # several at once still counts once
    m = episode_metrics(eta, paper_ok=paper_ok, margins=margins)
    np.testing.assert_allclose(m["param_stability_paper_pct"], [70.0, 0.0])
    np.testing.assert_allclose(m["param_stability_rigorous_pct"], [80.0, 40.0])


def test_summarize_mean_std_and_counts():
    per = {"mse": np.array([1.0, 2.0, 3.0, 4.0]), "final_mse": np.array([0.1, 0.1, 0.1, 0.5]),
           "state_stability_pct": np.array([90.0, 100.0, 80.0, 70.0]),
           "param_stability_paper_pct": np.full(4, 100.0),
           "param_stability_rigorous_pct": np.array([0.0, 0.0, 50.0, 50.0])}
    s = summarize(per, steps=300)
    assert set(s) == ALL_KEYS
    assert s["episodes"] == 4 and s["steps"] == 300
    assert s["mse"] == pytest.approx(2.5) and s["mse_std"] == pytest.approx(math.sqrt(1.25))  # ddof 0
    assert s["final_mse"] == pytest.approx(0.2) and s["final_mse_std"] == pytest.approx(np.std(per["final_mse"]))
    assert s["state_stability_pct"] == pytest.approx(85.0)
    assert s["state_stability_pct_std"] == pytest.approx(math.sqrt(125.0))
    assert s["param_stability_paper_pct_std"] == 0.0
    assert s["param_stability_rigorous_pct"] == pytest.approx(25.0)
    assert all(isinstance(s[k], float) for k in ALL_KEYS - {"episodes", "steps", "mse_per_episode"})
    assert s["mse_per_episode"] == [1.0, 2.0, 3.0, 4.0]
    json.dumps(s)  # JSON-able


# ===================================================================================== the CLI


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
        "unknown-scenario": (["evaluate", "--config", "quick", "--scenario", "bogus"], "evaluate", ["'bogus'", "nominal"]),
        "unknown-controller": (["evaluate", "--config", "quick", "--controllers", "naive", "foo"], "evaluate", ["'foo'"]),
        "missing-policy": (["evaluate", "--config", "quick", "--policy", tmp / "nope" / "policy.npz"], "evaluate",
                           ["not found"]),
        "lb-without-policy": (["evaluate", "--config", "quick", "--controllers", "naive", "lb"], "evaluate",
                              ["'lb'", "--policy"]),
        "bad-config-key": (["reproduce", "--config", bad], "reproduce", ["epochz"]),
        "bad-config-type": (["reproduce", "--config", badtype], "reproduce", ["evaluate.episodes"]),
        "unknown-preset": (["reproduce", "--config", "no_such_preset"], "reproduce", ["no_such_preset"]),
        "negative-seed": (["reproduce", "--quick", "--seed", "-1"], "reproduce", ["seed"]),
        "train-bad-key": (["train", "--config", bad], "train", ["epochz"]),
    }


CASES = ["unknown-scenario", "unknown-controller", "missing-policy", "lb-without-policy", "bad-config-key",
         "bad-config-type", "unknown-preset", "negative-seed", "train-bad-key"]


@pytest.mark.parametrize("case", CASES)
def test_cli_input_errors_exit_2_and_create_nothing(case, tmp_path):
    argv, command, needles = _bad_cases(tmp_path)[case]
    out = tmp_path / "out"
    rc, stdout, stderr = _run([*argv, "--out", out, "--quiet"])
    assert rc == 2
    _one_error_line(stderr, command, *needles)
    assert not out.exists(), f"{case}: an input error left {sorted(p.name for p in out.rglob('*'))}"


@pytest.mark.parametrize("case", CASES)
def test_cli_input_errors_keep_an_existing_out_dir(case, tmp_path):
    argv, command, needles = _bad_cases(tmp_path)[case]
    out = tmp_path / "out"
    (out / "figures").mkdir(parents=True)
    (out / "metrics.json").write_text('{"mine": 1}\n')
    (out / "figures" / "x.png").write_bytes(b"\x00\x01keep")
    before = _snapshot(out)
    rc, _, stderr = _run([*argv, "--out", out, "--quiet", "--overwrite"])
    assert rc == 2
    _one_error_line(stderr, command, *needles)
    assert _snapshot(out) == before


@pytest.mark.parametrize("command", ["reproduce", "evaluate", "train"])
def test_cli_existing_out_dir_refused_without_overwrite(command, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text('{"mine": 1}\n')
    (out / "policy.npz").write_bytes(b"not mine to overwrite")
    before = _snapshot(out)
    argv = {"reproduce": ["reproduce", "--quick"], "evaluate": ["evaluate", "--config", "quick"],
            "train": ["train", "--config", "quick"]}[command]
    rc, _, stderr = _run([*argv, "--out", out, "--quiet"])
    assert rc == 2
    _one_error_line(stderr, command, str(out), "--overwrite")
    assert _snapshot(out) == before


def test_cli_out_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("keep")
    rc, _, stderr = _run(["evaluate", "--config", "quick", "--out", f, "--quiet"])
    assert rc == 2
    _one_error_line(stderr, "evaluate", str(f))
    assert f.read_text() == "keep"


@pytest.mark.parametrize("argv, option", [
    (["train", "--epochs", "abc"], "--epochs"),
    (["reproduce", "--seed", "x"], "--seed"),
    (["simulate", "--steps", "1.5"], "--steps"),
    (["train", "--variant", "nope"], "--variant"),
    (["reproduce", "--no-such-flag"], "--no-such-flag"),
    (["frobnicate"], "frobnicate"),
])
def test_cli_argparse_errors_exit_2_without_traceback(argv, option, tmp_path):
    rc, stdout, stderr = _run([*argv, "--out", tmp_path / "o"] if argv[0] == "train" else argv)
    assert rc == 2
    assert "Traceback" not in stderr
    errors = [ln for ln in stderr.splitlines() if "error:" in ln]
    assert len(errors) == 1, stderr  # argparse puts its usage lines before the one error line
    assert errors[0] == stderr.strip().splitlines()[-1]
    assert option in errors[0]
    assert not (tmp_path / "o").exists()


def test_cli_plot_non_run_directory(tmp_path):
    (tmp_path / "empty").mkdir()
    for d in (tmp_path / "empty", tmp_path / "missing"):
        rc, _, stderr = _run(["plot", d])
        assert rc == 2
        _one_error_line(stderr, "plot", str(d), "metrics.json")
    assert not (tmp_path / "empty" / "figures").exists() and not (tmp_path / "missing").exists()


@pytest.fixture(scope="module")
def trained_policy(tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "lb"
    rc, stdout, stderr = _run(["train", "--config", "quick", "--epochs", "2", "--out", out, "--quiet"])
    assert rc == 0, stderr
    assert stdout == ""
    return out / "policy.npz"


def test_cli_evaluate_with_a_trained_policy(trained_policy, tmp_path):
    out = tmp_path / "eval"
    rc, stdout, stderr = _run(["evaluate", "--config", "quick", "--out", out, "--policy", trained_policy])
    assert rc == 0, stderr
    cfg = load_config("quick")
    m = json.loads((out / "metrics.json").read_text())
    assert list(m) == list(cfg.evaluate.scenarios)
    for s, per in m.items():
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
    rc, stdout, stderr = _run(["evaluate", "--config", "quick", "--out", out2, "--quiet", "--scenario", "nominal",
                               "--episodes", "2", "--steps", "20", "--policy", f"lb={trained_policy.parent}"])
    assert rc == 0, stderr
    assert stdout == ""
    m2 = json.loads((out2 / "metrics.json").read_text())
    assert list(m2) == ["nominal"] and m2["nominal"]["lb"]["episodes"] == 2 and m2["nominal"]["lb"]["steps"] == 20
    # --overwrite reuses the directory, and plot works on an evaluate-only run (no training curve)
    rc, _, stderr = _run(["evaluate", "--config", "quick", "--out", out2, "--quiet", "--scenario", "nominal",
                          "--episodes", "2", "--steps", "20", "--controllers", "naive", "--overwrite"])
    assert rc == 0, stderr
    assert controllers_of(json.loads((out2 / "metrics.json").read_text())["nominal"]) == ["naive"]
    rc, _, stderr = _run(["plot", out2, "--quiet"])
    assert rc == 0, stderr
    assert {p.name for p in (out2 / "figures").glob("*.png")} == {
        "mse_nominal.png", "stability_nominal.png", "errors_nominal_naive.png"}
    assert "`nominal`" in (out2 / "report.md").read_text()


def test_cli_simulate(tmp_path):
    rc, stdout, stderr = _run(["simulate", "--steps", "50", "--quiet"])
    assert (rc, stdout, stderr) == (0, "", "")
    f = tmp_path / "traj.npz"
    rc, stdout, stderr = _run(["simulate", "--steps", "50", "--eta0", "0.5,0,0,0,0,0.1", "--out", f])
    assert rc == 0, stderr
    assert "50 steps" in stdout and "MSE" in stdout
    tr = uuvpid.Trajectory.load_npz(f)
    assert tr.eta.shape == (51, 6)
    np.testing.assert_allclose(tr.eta[0], [0.5, 0, 0, 0, 0, 0.1])
    assert np.abs(tr.eta[-1, 0]) < 0.5  # the naive PID pulls towards the origin


def test_cli_simulate_eta0_wrong_length():
    rc, stdout, stderr = _run(["simulate", "--eta0", "1,2", "--steps", "5"])
    assert rc == 2
    _one_error_line(stderr, "simulate", "--eta0", "6")


def test_cli_simulate_eta0_not_numbers():
    rc, _, stderr = _run(["simulate", "--eta0", "a,b,c,d,e,f", "--steps", "5"])
    assert rc == 2
    _one_error_line(stderr, "simulate", "--eta0")  # the message must say which option is wrong


@pytest.mark.parametrize("argv, needle", [
    (["--scenario", "bogus"], "bogus"), (["--vehicle", "nope"], "nope"), (["--steps", "0"], "steps")])
def test_cli_simulate_bad_inputs(argv, needle):
    rc, _, stderr = _run(["simulate", "--steps", "5", *argv] if "--steps" not in argv else ["simulate", *argv])
    assert rc == 2
    _one_error_line(stderr, "simulate", needle)


def test_cli_simulate_out_in_missing_directory(tmp_path):
    target = tmp_path / "no_dir" / "x.npz"
    rc, _, stderr = _run(["simulate", "--steps", "5", "--quiet", "--out", target])
    assert rc == 2, f"exit {rc}, expected 2 with one error line; stderr:\n{stderr[-500:]}"
    _one_error_line(stderr, "simulate", str(target))


def test_cli_simulate_does_not_overwrite_an_existing_file(tmp_path):
    target = tmp_path / "mine.npz"
    target.write_bytes(b"precious")
    rc, _, stderr = _run(["simulate", "--steps", "5", "--quiet", "--out", target])
    assert target.read_bytes() == b"precious", "simulate --out silently overwrote an existing file"
    assert rc == 2


def test_python_m_uuvpid_help_and_version():
    r = subprocess.run([sys.executable, "-m", "uuvpid", "--help"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    for cmd in ("reproduce", "train", "evaluate", "plot", "simulate"):
        assert cmd in r.stdout, cmd
    r = subprocess.run([sys.executable, "-m", "uuvpid", "--version"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0
    assert r.stdout.strip() == f"uuvpid {uuvpid.__version__}"
    assert uuvpid.__version__ == metadata.version("uuvpid")
    r = subprocess.run([sys.executable, "-m", "uuvpid", "reproduce", "--help"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0 and "--quick" in r.stdout and "--out" in r.stdout
    r = subprocess.run([sys.executable, "-m", "uuvpid"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_console_script_is_installed():
    exe = Path(sys.executable).parent / "uuvpid"
    if not exe.exists():
        pytest.skip("no console script next to this interpreter")
    r = subprocess.run([str(exe), "--version"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == f"uuvpid {uuvpid.__version__}"
