"""The layout of a run directory: the one place that names its files (docs/training_and_evaluation.md §8).

A run directory (``uuvpid reproduce``, ``train``, ``evaluate``, ``seeds``) holds::

    config.toml            the resolved configuration             CONFIG
    run.json               run facts: wall times, tuned variant    RUN
    metrics.json           metrics per scenario and controller     METRICS
    timeseries.npz         the time series behind them             TIMESERIES
    robustness.json        the robustness map                      ROBUSTNESS
    report.md, report.html the report                              REPORT, REPORT_HTML
    figures/               the figures                             FIGURES
    vehicles/              the run's copies of its vehicle files   VEHICLES
    train/<variant>/       one training run each                   TRAIN
        config.toml, policy.npz, train_log.csv, checkpoint.npz,    POLICY, TRAIN_LOG, CHECKPOINT,
        reference.json                                             REFERENCE
    train/tuned/tuned.json which certified variant is ``tuned``    TUNED
    baseline/, agent/      what a DRL baseline trained             BASELINE, AGENT
        baseline.json      its facts                               BASELINE_FACTS
    seeds.json, seeds.md   a seed study's summary                  SEEDS, SEEDS_REPORT

`RunDir` gives the paths, and reads and writes the files that more than one module reads
(``metrics.json``, ``timeseries.npz``, ``run.json``, ``robustness.json``, ``tuned.json``, the
training references): the other modules build paths through it instead of spelling the file
names, so that a change of the layout is made here (tests/test_architecture.py checks it).
Every write goes through `uuvpid.fileio` (a complete file or none).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .fileio import (
    RunDirError,
    _has_content,
    atomic_savez,
    atomic_write_bytes,
    atomic_write_text,
    load_json,
    load_npz,
)

__all__ = [
    "AGENT",
    "BASELINE",
    "BASELINE_FACTS",
    "CHECKPOINT",
    "CONFIG",
    "FIGURES",
    "METRICS",
    "NON_CONTROLLER_KEYS",
    "POLICY",
    "REFERENCE",
    "REPORT",
    "REPORT_HTML",
    "ROBUSTNESS",
    "RUN",
    "SEEDS",
    "SEEDS_REPORT",
    "TIMESERIES",
    "TRAIN",
    "TRAINING_FILES",
    "TRAIN_LOG",
    "TUNED",
    "TrainDir",
    "VEHICLES",
    "RunDir",
    "json_text",
    "read_metrics",
    "read_references",
    "read_timeseries",
    "strict_json",
]

CONFIG = "config.toml"
RUN = "run.json"
METRICS = "metrics.json"
TIMESERIES = "timeseries.npz"
ROBUSTNESS = "robustness.json"
REPORT = "report.md"
REPORT_HTML = "report.html"
FIGURES = "figures"
VEHICLES = "vehicles"
TRAIN = "train"
BASELINE = "baseline"
AGENT = "agent"
BASELINE_FACTS = "baseline.json"
POLICY = "policy.npz"
TRAIN_LOG = "train_log.csv"
CHECKPOINT = "checkpoint.npz"
REFERENCE = "reference.json"
TUNED = "tuned.json"
SEEDS = "seeds.json"
SEEDS_REPORT = "seeds.md"
# entries of a scenario in metrics.json that are not controllers
NON_CONTROLLER_KEYS = frozenset({"floor", "floor_lag"})
# what one training run writes into its directory (`uuvpid train --overwrite` replaces them)
TRAINING_FILES = (CONFIG, TRAIN_LOG, CHECKPOINT, POLICY)

_SEP = "__"  # timeseries.npz arrays are named scenario__controller__field


def strict_json(x):
    """``x`` with every non-finite float replaced by None (strict JSON has no NaN or inf) and
    numpy scalars as Python ones."""
    if isinstance(x, Mapping):
        return {k: strict_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [strict_json(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def json_text(x, indent: int = 2) -> str:
    """The strict JSON text of ``x`` (`strict_json`), as every JSON file of a run is written."""
    return json.dumps(strict_json(x), indent=indent, allow_nan=False) + "\n"


def read_metrics(path: str | Path) -> dict:
    """``metrics.json``: {scenario: {controller: {metric: value}}}, checked.

    A damaged file, or one that is not a non-empty table of scenarios each naming at least one
    controller (``[]``, ``{}``), is one ValueError naming it.
    """
    m = load_json(path, "metrics file")
    if not isinstance(m, dict) or not m:
        raise ValueError(
            f"{path}: expected a non-empty table {{scenario: {{controller: metrics}}}}, "
            f"got {json.dumps(m)[:40]}"
        )
    for s, per in m.items():
        if not isinstance(per, dict) or not [c for c in per if c not in NON_CONTROLLER_KEYS]:
            raise ValueError(
                f"{path}: scenario {s!r}: expected a table of controllers, got {json.dumps(per)[:40]}"
            )
        for c, v in per.items():
            if not isinstance(v, dict):
                raise ValueError(f"{path}: {s}.{c}: expected a table of metrics, got {json.dumps(v)[:40]}")
    return m


def read_references(train_dir: str | Path) -> dict[str, float]:
    """The naive PID's validation cost of each variant's validation episodes
    (``train_dir/<variant>/reference.json``, written by `uuvpid.learning.train.train`)."""
    out: dict[str, float] = {}
    for p in sorted(Path(train_dir).glob(f"*/{REFERENCE}")):
        try:
            c = float(json.loads(p.read_text())["naive_validation_cost"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if np.isfinite(c) and c > 0:
            out[p.parent.name] = c
    return out


def read_timeseries(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """``timeseries.npz`` as {"scenario__controller": {field: array}}: the one reader of that
    file (`RunDir.read_timeseries`); a damaged file is a ValueError naming it."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for key, a in load_npz(path, "timeseries file").items():
        pair, sep, fld = key.rpartition(_SEP)
        if not sep or not pair or not fld:
            raise ValueError(
                f"{path}: not a uuvpid timeseries file (array {key!r} is not scenario__controller__field)"
            )
        out.setdefault(pair, {})[fld] = a
    for pair, d in out.items():
        if "eta" not in d or d["eta"].ndim != 3 or d["eta"].shape[-1] != 6:
            raise ValueError(f"{path}: {pair}: expected eta of shape (episodes, steps, 6)")
    return out


@dataclass(frozen=True)
class TrainDir:
    """One training run's directory (``uuvpid train --out``, or ``train/<variant>/`` of a study):
    ``config.toml``, ``policy.npz``, ``train_log.csv``, ``checkpoint.npz``, ``reference.json``."""

    root: Path

    def __init__(self, root: str | Path):
        object.__setattr__(self, "root", Path(root))

    config = property(lambda self: self.root / CONFIG)
    policy = property(lambda self: self.root / POLICY)
    log = property(lambda self: self.root / TRAIN_LOG)
    checkpoint = property(lambda self: self.root / CHECKPOINT)
    reference = property(lambda self: self.root / REFERENCE)

    def files(self) -> list[Path]:
        """What one training run writes (`TRAINING_FILES`), existing or not."""
        return [self.root / n for n in TRAINING_FILES]

    def prepare(self, overwrite: bool = False, resume: bool = False) -> None:
        """Create the directory; refuse an existing non-empty one unless overwrite/resume says
        otherwise (with overwrite, a former run's `files` are removed first)."""
        out = self.root
        if out.exists() and not out.is_dir():
            raise RunDirError(f"{out} exists and is not a directory")
        if out.exists() and _has_content(out) and not (overwrite or resume):
            raise RunDirError(f"{out} already exists and is not empty (use --overwrite, or --resume)")
        if resume and not self.checkpoint.is_file():
            raise RunDirError(f"{out}: nothing to resume (no {CHECKPOINT})")
        if overwrite and not resume and out.exists():
            for p in self.files():
                p.unlink(missing_ok=True)
        out.mkdir(parents=True, exist_ok=True)


@dataclass(frozen=True)
class RunDir:
    """The run directory ``root``: its paths (nothing is created or read by them) and the
    readers and writers of its shared files."""

    root: Path

    def __init__(self, root: str | Path):
        object.__setattr__(self, "root", Path(root))

    config = property(lambda self: self.root / CONFIG)
    run = property(lambda self: self.root / RUN)
    metrics = property(lambda self: self.root / METRICS)
    timeseries = property(lambda self: self.root / TIMESERIES)
    robustness = property(lambda self: self.root / ROBUSTNESS)
    report = property(lambda self: self.root / REPORT)
    report_html = property(lambda self: self.root / REPORT_HTML)
    figures = property(lambda self: self.root / FIGURES)
    vehicles = property(lambda self: self.root / VEHICLES)
    baseline = property(lambda self: self.root / BASELINE)
    agent = property(lambda self: self.root / AGENT)
    seeds = property(lambda self: self.root / SEEDS)
    seeds_report = property(lambda self: self.root / SEEDS_REPORT)

    def figure(self, name: str) -> Path:
        return self.root / FIGURES / name

    def train(self, variant: str | None = None) -> Path:
        """``train/`` or ``train/<variant>/``."""
        return self.root / TRAIN if variant is None else self.root / TRAIN / variant

    def training(self, variant: str) -> TrainDir:
        """``train/<variant>/`` as a `TrainDir`."""
        return TrainDir(self.train(variant))

    def policy(self, variant: str) -> Path:
        return self.train(variant) / POLICY

    def train_log(self, variant: str) -> Path:
        return self.train(variant) / TRAIN_LOG

    def train_config(self, variant: str) -> Path:
        return self.train(variant) / CONFIG

    def checkpoint(self, variant: str) -> Path:
        return self.train(variant) / CHECKPOINT

    def reference(self, variant: str) -> Path:
        return self.train(variant) / REFERENCE

    @property
    def tuned(self) -> Path:
        """``train/tuned/tuned.json``."""
        return self.train("tuned") / TUNED

    def train_logs(self) -> list[Path]:
        """Every ``train/<variant>/train_log.csv``, sorted."""
        return sorted(self.train().glob(f"*/{TRAIN_LOG}"))

    def train_configs(self) -> list[Path]:
        """Every ``train/<variant>/config.toml``, sorted."""
        return sorted(self.train().glob(f"*/{CONFIG}"))

    def baseline_facts(self, folder: str | Path | None = None) -> Path:
        """``baseline.json`` of an agent folder (default ``agent/``)."""
        return (self.agent if folder is None else Path(folder)) / BASELINE_FACTS

    # -- config.toml ------------------------------------------------------------------------

    def write_config(self, config: Any, path: Path | None = None) -> Path:
        """``config.toml`` (or ``path``) from ``config.to_toml(base=...)``: vehicle paths relative to
        the folder written to. A `uuvpid.config.Config`; read it back with `uuvpid.config.load_config`."""
        p = self.config if path is None else path
        return atomic_write_text(p, config.to_toml(base=p.parent))

    # -- metrics.json, timeseries.npz -------------------------------------------------------

    def read_metrics(self) -> dict:
        """``metrics.json``: {scenario: {controller: {metric: value}}}, checked (`read_metrics`)."""
        return read_metrics(self.metrics)

    def write_metrics(self, metrics: dict) -> Path:
        return atomic_write_text(self.metrics, json_text(metrics))

    def read_timeseries(self) -> dict[str, dict[str, np.ndarray]]:
        """``timeseries.npz`` as {"scenario__controller": {field: array}} (`read_timeseries`)."""
        return read_timeseries(self.timeseries)

    def write_timeseries(self, series: Mapping[str, Mapping[str, np.ndarray]]) -> Path:
        arrays: dict[str, Any] = {f"{k}{_SEP}{f}": v for k, d in series.items() for f, v in d.items()}
        return atomic_savez(self.timeseries, compressed=True, **arrays)

    # -- run.json, robustness.json, tuned.json, reference.json ------------------------------

    def read_run(self) -> dict | None:
        """``run.json`` (None if absent; damaged or not a table: ValueError)."""
        if not self.run.exists():
            return None
        info = load_json(self.run, "run facts file")
        if not isinstance(info, dict):
            raise ValueError(f"{self.run}: expected a table of run facts")
        return info

    def write_run(self, info: dict) -> Path:
        return atomic_write_text(self.run, json.dumps(info, indent=2) + "\n")

    def read_robustness(self) -> dict | None:
        """``robustness.json`` (None if absent)."""
        return load_json(self.robustness, "robustness file") if self.robustness.is_file() else None

    def write_robustness(self, result: dict) -> Path:
        """Strict JSON: an MSE over no episode is null."""
        return atomic_write_text(self.robustness, json_text(result))

    def read_tuned(self) -> dict:
        """``train/tuned/tuned.json`` ({} if absent or unreadable)."""
        try:
            d = json.loads(self.tuned.read_text())
        except (OSError, json.JSONDecodeError):
            return {}
        return d if isinstance(d, dict) else {}

    def write_tuned(self, variant: str, policy: Path, info: dict) -> Path:
        """``train/tuned/``: a copy of ``policy`` and ``tuned.json``."""
        self.train("tuned").mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(self.policy("tuned"), Path(policy).read_bytes())
        return atomic_write_text(self.tuned, json.dumps({"variant": variant, **info}, indent=2) + "\n")

    def read_references(self) -> dict[str, float]:
        """The training references of ``train/`` (`read_references`)."""
        return read_references(self.train())

    def read_baseline_facts(self) -> dict:
        """``agent/baseline.json`` ({} if absent or unreadable)."""
        try:
            d = json.loads(self.baseline_facts().read_text())
        except (OSError, json.JSONDecodeError):
            return {}
        return d if isinstance(d, dict) else {}
