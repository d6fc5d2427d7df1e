"""The end-to-end run: ``uuvpid reproduce`` writes every file of a run directory, consistent with
each other, and ``uuvpid plot`` regenerates its figures and report.

The quick run (``uuvpid reproduce --quick``, the ``quick_run`` fixture of conftest.py) is made once
per session and shared read-only; tests that change a run directory work on a copy.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from uuvpid.config import load_config
from uuvpid.learning.train import LOG_COLUMNS, load_policy
from uuvpid.study.evaluate import evaluate, load_timeseries
from uuvpid.study.metrics import controllers_of, episode_metrics
from uuvpid.study.plots import figure_names
from uuvpid.study.report import NOT_REPRODUCED, NOT_TESTABLE, REPRODUCED

pytestmark = pytest.mark.slow  # an end-to-end study (uuvpid reproduce --quick)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TS_FIELDS = {
    "eta",
    "V",
    "V_dot",
    "V_next",
    "lmin_PQ",
    "alpha",
    "margins",
    "paper_ok",
    "rigorous_ok",
    "state_ok",
    "thrust",
}


def _png_ok(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, f"{path.name} is not a PNG"
    assert data[12:16] == b"IHDR", f"{path.name}: no IHDR chunk"
    assert len(data) > 10_000, f"{path.name} is only {len(data)} bytes"
    w, h = struct.unpack(">II", data[16:24])
    assert w > 100 and h > 100, f"{path.name}: {w}x{h}"
    return w, h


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


def test_reproduce_metrics_json_has_every_key(quick_run, metric_keys):
    ALL_KEYS, DIAG_KEYS, EXTRA_KEYS = metric_keys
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
    # the baseline satisfies the constraints everywhere (naive gains are stable by design,
    # docs/lyapunov.md §8)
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
        assert d["thrust"].shape == (E, T, 6)  # the RexROV2's six force commands, for the animation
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
    expected = figure_names(cfg.evaluate.scenarios, cfg.evaluate.controllers, effort=True, robustness=True)
    expected = {n for names in expected.values() for n in names}
    # training curve; per scenario MSE, stability, errors per controller and thrust; robustness map
    assert len(expected) == 2 + len(cfg.evaluate.scenarios) * (3 + len(cfg.evaluate.controllers))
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
        assert all(
            float(r["best_cost"]) <= float(r["elite_mean_cost"]) <= float(r["population_mean_cost"])
            for r in rows
        )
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


def test_plot_regenerates_figures_and_report(quick_run, tmp_path, run_cli):
    run = tmp_path / "copy"
    shutil.copytree(quick_run["out"], run)
    report_before = (run / "report.md").read_bytes()
    names_before = sorted(p.name for p in (run / "figures").glob("*.png"))
    assert (run / "report.html").is_file()
    shutil.rmtree(run / "figures")
    (run / "report.md").unlink()
    (run / "report.html").unlink()  # plot draws both reports: either one left is refused
    rc, stdout, stderr = run_cli(["plot", run])
    assert rc == 0, stderr
    assert stderr == ""
    assert f"{len(names_before)} figures" in stdout and "report" in stdout
    assert sorted(p.name for p in (run / "figures").glob("*.png")) == names_before
    for n in names_before:
        _png_ok(run / "figures" / n)
    assert (run / "report.md").read_bytes() == report_before  # same facts (run.json) -> same report
    assert (run / "report.html").is_file()


def test_reproduce_refuses_existing_run_dir_and_keeps_its_bytes(quick_run, run_cli, snapshot):
    out = quick_run["out"]
    before = snapshot(out)
    rc, stdout, stderr = run_cli(["reproduce", "--quick", "--out", out, "--quiet"])
    assert rc == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "already exists" in lines[0] and "--overwrite" in lines[0], stderr
    assert snapshot(out) == before


def test_reproduce_honours_a_custom_config_and_seed(tmp_path, run_cli):
    cfg_file = tmp_path / "small.toml"
    cfg_file.write_text(
        'preset = "quick"\nname = "small"\n[train]\nepochs = 2\nvalidation_episodes = 2\n'
        '[evaluate]\nepisodes = 2\nsteps = 20\nscenarios = ["sensor_noise"]\n'
        'controllers = ["naive", "lb"]\n'
    )
    out = tmp_path / "run"
    rc, stdout, stderr = run_cli(["reproduce", "--config", cfg_file, "--seed", "7", "--out", out])
    assert rc == 0, stderr
    for word in ("[train] lb", "[evaluate]", "[report]", str(out / "report.md")):
        assert word in stdout, (word, stdout)
    cfg = load_config(out / "config.toml")
    assert (cfg.name, cfg.seed, cfg.train.epochs, cfg.evaluate.episodes, cfg.evaluate.steps) == (
        "small",
        7,
        2,
        2,
        20,
    )
    assert json.loads((out / "run.json").read_text())["seed"] == 7
    m = json.loads((out / "metrics.json").read_text())
    assert list(m) == ["sensor_noise"] and controllers_of(m["sensor_noise"]) == ["naive", "lb"]
    assert m["sensor_noise"]["lb"]["episodes"] == 2 and m["sensor_noise"]["lb"]["steps"] == 20
    assert sorted(p.name for p in (out / "train").iterdir()) == ["lb"]
    with open(out / "train" / "lb" / "train_log.csv") as f:
        assert len(f.read().strip().splitlines()) == 1 + 2
    assert {p.name for p in (out / "figures").glob("*.png")} == {
        "training_curve.png",
        "mse_sensor_noise.png",
        "stability_sensor_noise.png",
        "errors_sensor_noise_naive.png",
        "errors_sensor_noise_lb.png",
        "thrust_sensor_noise.png",
        "robustness.png",
    }
    text = (out / "report.md").read_text()
    assert "### Scenario `sensor_noise`" in text and "### Scenario `nominal`" not in text
    # another seed, other initial states
    ts = load_timeseries(out / "timeseries.npz")
    ref = evaluate(load_config(cfg_file, {"evaluate": {"controllers": ["naive"]}}))  # seed 0
    assert not np.array_equal(
        ts["sensor_noise__naive"]["eta"][:, 0], ref.timeseries["sensor_noise__naive"]["eta"][:, 0]
    )
    same = evaluate(load_config(cfg_file, {"seed": 7, "evaluate": {"controllers": ["naive"]}}))
    np.testing.assert_array_equal(
        ts["sensor_noise__naive"]["eta"], same.timeseries["sensor_noise__naive"]["eta"]
    )


def test_reproduce_writes_effort_margins_and_the_robustness_map(quick_run):
    """docs/effort_and_margins.md: effort per controller in every scenario, margins, robustness."""
    out, cfg = quick_run["out"], quick_run["cfg"]
    m = json.loads((out / "metrics.json").read_text())
    ts = np.load(out / "timeseries.npz")
    for s in cfg.evaluate.scenarios:
        for c in cfg.evaluate.controllers:
            e = m[s][c]["effort"]
            for k in ("saturated_pct", "steady_saturated_pct", "mean_abs_thrust_fraction", "thrust_rate_rms"):
                assert k in e, (s, c, k)
            # the metric is the time series' own saturation count
            f = ts[f"{s}__{c}__thrust"]
            sat = np.any(np.isclose(np.abs(f), 1540.0, rtol=1e-6), axis=-1)
            assert e["saturated_pct"] == pytest.approx(100 * sat.mean(), abs=1e-3)
            assert "gain_db" in m[s][c]["margins"] or "unavailable" in m[s][c]["margins"]
    rob = json.loads((out / "robustness.json").read_text())
    assert set(rob["factors"]) == {"mass", "added_mass", "damping", "rotor_time_constant"}
    for d in rob["factors"].values():
        assert set(d["controllers"]) == set(cfg.evaluate.controllers)
    report = (out / "report.md").read_text()
    for heading in ("### Control effort", "### Stability margins at rest", "### Robustness map"):
        assert heading in report
