"""The training-seed study: per-seed results, across-seed statistics, files and CLI errors."""

import json

import numpy as np
import pytest

from uuvpid.cli import main
from uuvpid.study.seeds import summarize_seeds


def test_summarize_seeds_known_answer():
    per_seed = {"0": {"s": {"c": {"mse": 1.0, "final_mse": 0.0, "state_stability_pct": 10.0,
                                  "param_stability_paper_pct": 0.0, "param_stability_rigorous_pct": 0.0}}},
                "1": {"s": {"c": {"mse": 3.0, "final_mse": 0.0, "state_stability_pct": 30.0,
                                  "param_stability_paper_pct": 0.0, "param_stability_rigorous_pct": 0.0}}}}
    s = summarize_seeds(per_seed)["s"]["c"]
    assert s["mse"] == {"mean": 2.0, "std": pytest.approx(np.sqrt(2.0)), "min": 1.0, "max": 3.0, "n": 2}
    assert s["state_stability_pct"]["mean"] == 20.0


def test_seeds_cli_end_to_end(tmp_path, capsys):
    out = tmp_path / "seeds"
    cfg = tmp_path / "tiny.toml"
    cfg.write_text('preset = "quick"\n[train]\nepochs = 3\n[evaluate]\nepisodes = 2\nsteps = 100\n'
                   'controllers = ["naive", "lb"]\n')
    assert main(["seeds", "--config", str(cfg), "--seeds", "0,1", "--out", str(out), "--quiet"]) == 0
    res = json.loads((out / "seeds.json").read_text())
    assert res["seeds"] == [0, 1]
    per = res["per_seed"]
    for sc in ("nominal", "sensor_noise", "actuator_noise_current"):
        # naive needs no training: identical in every seed; lb is trained per seed and differs
        assert per["0"][sc]["naive"] == per["1"][sc]["naive"]
        assert per["0"][sc]["lb"]["mse"] != per["1"][sc]["lb"]["mse"]
        assert res["summary"][sc]["lb"]["mse"]["n"] == 2
        png = (out / "figures" / f"seeds_{sc}.png").read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert (out / "seed0" / "lb" / "policy.npz").is_file() and (out / "seed1" / "lb" / "policy.npz").is_file()
    assert "nominal" in (out / "seeds.md").read_text()
    capsys.readouterr()
    assert main(["seeds", "--config", str(cfg), "--seeds", "0,1", "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["seeds", "--seeds", "3", "--out", str(tmp_path / "x")]) == 2
    assert main(["seeds", "--seeds", "a,b", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
