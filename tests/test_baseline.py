"""DRL baseline smoke test: runs only with the optional extra 'rl' (stable-baselines3 + torch)."""

import json
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("stable_baselines3")

from uuvpid.cli import main  # noqa: E402
from uuvpid.config import load_config  # noqa: E402
from uuvpid.study.evaluate import evaluate, load_timeseries  # noqa: E402
from uuvpid.study.metrics import METRIC_KEYS  # noqa: E402


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_baseline_trains_and_is_evaluated_like_evaluate(tmp_path, algo):
    out = tmp_path / algo
    code = main(["baseline", algo, "--config", "quick", "--steps", "300", "--out", str(out),
                 "--episodes", "2", "--quiet"])
    assert code == 0
    assert (out / "agent" / f"{algo}_agent.zip").is_file()
    metrics = json.loads((out / "metrics.json").read_text())
    cfg = load_config("quick")
    assert set(metrics) == set(cfg.evaluate.scenarios)
    for s in metrics:
        m = metrics[s][f"drl_{algo}"]
        assert all(k in m and f"{k}_std" in m for k in METRIC_KEYS)
        assert m["episodes"] == 2 and m["steps"] == cfg.evaluate.steps
        assert np.isfinite(m["mse"])
    # the same episodes as `uuvpid evaluate`: identical initial states for every scenario
    ts = load_timeseries(out / "timeseries.npz")
    ref = evaluate(replace(cfg, evaluate=replace(cfg.evaluate, episodes=2)), controllers=["naive"])
    for s in metrics:
        np.testing.assert_array_equal(ts[f"{s}__drl_{algo}"]["eta"][:, 0],
                                      ref.timeseries[f"{s}__naive"]["eta"][:, 0])
    assert main(["plot", str(out), "--quiet"]) == 0


def test_baseline_refuses_an_existing_directory(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("x")
    assert main(["baseline", "ppo", "--steps", "10", "--out", str(tmp_path)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert (tmp_path / "keep.txt").read_text() == "x"
