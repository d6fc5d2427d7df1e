"""A run's names are resolved once (issue 25, item 11): `uuvpid.resolved` parses each vehicle file
once and builds each variant's config once, and the stages of `reproduce` take those objects.

The parses are counted at `uuvpid.physics.vehicle._load` (the one function that reads and parses
a vehicle TOML).
"""

from __future__ import annotations

import collections
import shutil
import traceback
from pathlib import Path

import pytest

from uuvpid.config import load_config
from uuvpid.physics import vehicle as vehicle_module
from uuvpid.resolved import ResolvedRun, resolve

VEHICLES = Path(vehicle_module.__file__).resolve().parents[1] / "data" / "vehicles"

# learning/train.py and artifacts.py take the resolved run's vehicles (`train(..., resolved=)`,
# `save_policy(..., model=)`): a trained variant parses no vehicle file of its own
PARSES_PER_TRAINED_VARIANT = 0
_OWN_LOADS = ("learning/train.py", "uuvpid/artifacts.py")


@pytest.fixture
def parses(monkeypatch):
    """Counter of parses: {(file name, 'train' or 'run'): n}."""
    seen: collections.Counter = collections.Counter()
    load = vehicle_module._load

    def counting(name, check_control):
        stack = "".join(f.filename for f in traceback.extract_stack()[:-1])
        who = "train" if any(s in stack for s in _OWN_LOADS) else "run"
        seen[(Path(str(name)).name, who)] += 1
        return load(name, check_control)

    monkeypatch.setattr(vehicle_module, "_load", counting)
    return seen


def _vehicle_file(tmp_path: Path, name: str = "rexrov2") -> Path:
    p = tmp_path / f"my-{name}.toml"
    shutil.copy(VEHICLES / f"{name}.toml", p)
    return p


def test_resolve_parses_one_file_named_twice_once(tmp_path, parses):
    f = _vehicle_file(tmp_path)
    cfg = load_config("quick", {"vehicle": {"plant": str(f), "model": str(f)}})
    run = resolve(cfg)
    assert parses == {(f.name, "run"): 1}
    assert run.plant is run.model
    assert run.model.to_dict() == cfg.vehicle.load_model().to_dict()
    assert run.trained_variants() == cfg.trained_variants()
    for v in run.trained_variants():
        assert run.for_variant(v) == cfg.for_variant(v)
        assert run.for_variant(v) is run.for_variant(v)  # built once
    assert resolve(run) is run


def test_resolve_parses_plant_and_model_once_each(tmp_path, parses):
    p, m = _vehicle_file(tmp_path), _vehicle_file(tmp_path, "rexrov2-simple")
    run = resolve(load_config("quick", {"vehicle": {"plant": str(p), "model": str(m)}}))
    assert parses == {(p.name, "run"): 1, (m.name, "run"): 1}
    assert isinstance(run, ResolvedRun) and run.plant is not run.model


def test_the_baselines_validation_episodes_take_the_resolved_plant(tmp_path, parses):
    from uuvpid.study.baselines import validation_episodes

    f = _vehicle_file(tmp_path)
    cfg = load_config("quick", {"vehicle": {"plant": str(f), "model": str(f)}})
    run = resolve(cfg)
    a = validation_episodes(cfg, run.plant)
    assert parses[(f.name, "run")] == 1  # nothing parsed again
    b = validation_episodes(cfg)  # the public API without it: the config's plant, loaded
    assert parses[(f.name, "run")] == 2
    assert (a.eta0 == b.eta0).all()


@pytest.mark.slow  # an end-to-end study (~9 s on a warm cache)
def test_a_small_reproduce_parses_each_vehicle_file_once(tmp_path, parses):
    from uuvpid.study.pipeline import reproduce

    f = _vehicle_file(tmp_path)
    cfg = load_config(
        "quick",
        {
            "vehicle": {"plant": str(f), "model": str(f)},
            "train": {"epochs": 2, "validation_episodes": 2, "steps": 40},
            "evaluate": {
                "episodes": 2,
                "steps": 40,
                "controllers": ["naive", "lb", "lb_constrained"],
                "scenarios": ["nominal"],
                "floor": False,
            },
        },
    )
    trained = cfg.trained_variants()
    res = reproduce(cfg, tmp_path / "run")
    assert (tmp_path / "run" / "report.md").is_file() and res["metrics"]
    # the copy in run/vehicles/ has the file's name: one parse for the whole study
    assert parses[(f.name, "run")] == 1, dict(parses)
    assert parses[(f.name, "train")] == PARSES_PER_TRAINED_VARIANT * len(trained), dict(parses)
    assert set(parses) <= {(f.name, "run"), (f.name, "train")}
