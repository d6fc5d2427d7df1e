"""Study configuration: frozen dataclasses loaded from TOML presets and files (unknown keys rejected).

A config file has the tables ``[vehicle]``, ``[sim]``, ``[policy]``, ``[cem]``, ``[train]``,
``[evaluate]`` and ``[scenarios.NAME]`` (overrides of a built-in scenario or a new one), plus a
top-level ``seed``. A file may start from a preset with ``preset = "paper"``; the keys it gives
replace the preset's. Presets shipped: ``paper`` (the default: the paper's set-up), ``quick``
(a smoke-test budget) and ``improved`` (our improvements switched on).
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path

from .lyapunov import ALPHA_MODES
from .optim.cem import CEMConfig
from .scenarios import SCENARIOS, Scenario

__all__ = ["Config", "EvalConfig", "PolicyConfig", "SimConfig", "TrainConfig", "VehicleConfig",
           "CONTROLLERS", "load_config", "presets"]

# Trained LB-PID variants: the paper's (`lb`) and one switch each (config overrides), all trained
# by the same pipeline with the same budget.
VARIANTS = {
    "lb": {},
    "lb_constrained": {"policy": {"positive_actions": True}},
    "lb_constrained_orth": {"policy": {"positive_actions": True, "P_kind": "orthogonal"}},
    "lb_scaled": {"policy": {"input_scaling": True}},
    "lb_alpha_paper": {"policy": {"alpha_mode": "paper"}},
    "lb_crn": {"train": {"common_random_numbers": True}},
    "lb_improved": {"policy": {"input_scaling": True, "positive_actions": True, "P_kind": "orthogonal"},
                    "train": {"common_random_numbers": True}},
}
# Controllers the evaluation knows: the naive baseline, its alpha ablation, the variants, and
# `lb_deterministic` (the trained `lb` policy evaluated with its mean action: is the paper's
# explanation, the stochastic adaptation, behind the LB PID's lower stability?).
CONTROLLERS = ("naive", "naive_alpha_paper") + tuple(VARIANTS) + ("lb_deterministic",)


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


@dataclass(frozen=True)
class VehicleConfig:
    """The plant and the controller's internal model (built-in name or TOML path)."""

    plant: str = "rexrov2"
    model: str = "rexrov2"


@dataclass(frozen=True)
class SimConfig:
    """Control period and RK4 substeps per period."""

    dt: float = 0.05
    substeps: int = 2

    def __post_init__(self):
        _check(self.dt > 0, f"sim.dt must be > 0, got {self.dt}")
        _check(isinstance(self.substeps, int) and self.substeps >= 1,
               f"sim.substeps must be an integer >= 1, got {self.substeps!r}")


@dataclass(frozen=True)
class PolicyConfig:
    """LB-PID policy options (all off in the `paper` preset)."""

    alpha_mode: str = "corrected"
    input_scaling: bool = False
    positive_actions: bool = False
    deterministic: bool = False  # use the mean action at evaluation
    P_seed: int = 0
    P_max_cond: float = 1e3
    P_kind: str = "uniform"  # "uniform" (the paper: U(0, 1) entries) or "orthogonal" (ablation)

    def __post_init__(self):
        _check(self.P_kind in ("uniform", "orthogonal"),
               f"policy.P_kind must be 'uniform' or 'orthogonal', got {self.P_kind!r}")
        _check(self.alpha_mode in ALPHA_MODES,
               f"policy.alpha_mode must be one of {sorted(ALPHA_MODES)}, got {self.alpha_mode!r}")
        for k in ("input_scaling", "positive_actions", "deterministic"):
            _check(isinstance(getattr(self, k), bool), f"policy.{k} must be true or false")
        _check(self.P_max_cond >= 1, f"policy.P_max_cond must be >= 1, got {self.P_max_cond}")


@dataclass(frozen=True)
class TrainConfig:
    """CEM training: epochs of one episode per candidate."""

    epochs: int = 200
    steps: int = 200
    scenario: str = "nominal"
    validation_episodes: int = 25  # the final mean and the best candidate are compared on these
    common_random_numbers: bool = False  # all candidates of an epoch share their episodes

    def __post_init__(self):
        _check(isinstance(self.epochs, int) and self.epochs >= 1, f"train.epochs must be >= 1, got {self.epochs!r}")
        _check(isinstance(self.steps, int) and self.steps >= 1, f"train.steps must be >= 1, got {self.steps!r}")
        _check(self.validation_episodes >= 1, "train.validation_episodes must be >= 1")


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation: episodes per scenario, their length, and what is compared."""

    episodes: int = 20
    steps: int = 2000
    scenarios: tuple = ("nominal", "sensor_noise", "actuator_noise_current")
    controllers: tuple = ("naive", "lb", "lb_constrained", "naive_alpha_paper", "lb_deterministic")

    def __post_init__(self):
        object.__setattr__(self, "scenarios", tuple(self.scenarios))
        object.__setattr__(self, "controllers", tuple(self.controllers))
        _check(isinstance(self.episodes, int) and self.episodes >= 1, f"evaluate.episodes must be >= 1, got {self.episodes!r}")
        _check(isinstance(self.steps, int) and self.steps >= 10, f"evaluate.steps must be >= 10, got {self.steps!r}")
        _check(len(self.scenarios) >= 1, "evaluate.scenarios must not be empty")
        bad = [c for c in self.controllers if c not in CONTROLLERS]
        _check(not bad, f"evaluate.controllers: unknown controller(s) {bad}; choose from {list(CONTROLLERS)}")
        _check("naive" in self.controllers, "evaluate.controllers must include 'naive' (the baseline)")


@dataclass(frozen=True)
class Config:
    """The resolved configuration of a study."""

    name: str = "paper"
    seed: int = 0
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    cem: CEMConfig = field(default_factory=CEMConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    evaluate: EvalConfig = field(default_factory=EvalConfig)
    scenarios: dict = field(default_factory=lambda: dict(SCENARIOS))

    def __post_init__(self):
        _check(isinstance(self.seed, int) and self.seed >= 0, f"seed must be an integer >= 0, got {self.seed!r}")
        for s in (self.train.scenario, *self.evaluate.scenarios):
            _check(s in self.scenarios, f"unknown scenario {s!r}; defined: {', '.join(self.scenarios)}")

    def scenario(self, name: str) -> Scenario:
        """The (possibly overridden) scenario of that name."""
        try:
            return self.scenarios[name]
        except KeyError:
            raise ValueError(f"unknown scenario {name!r}; defined: {', '.join(self.scenarios)}") from None

    def to_dict(self) -> dict:
        """Plain nested dict (TOML/JSON-able)."""
        d = {"name": self.name, "seed": self.seed}
        for f in ("vehicle", "sim", "policy", "train", "evaluate"):
            d[f] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(getattr(self, f)).items()}
        d["cem"] = {k: v for k, v in self.cem.to_dict().items() if v is not None}
        d["scenarios"] = {k: v.to_dict() for k, v in self.scenarios.items()}
        return d

    def to_toml(self) -> str:
        """The resolved config as TOML text (loadable by `load_config`)."""
        return _to_toml(self.to_dict())

    def hash(self) -> str:
        """SHA-256 (16 hex digits) of the canonical JSON of the resolved config."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    def replace(self, **kw) -> "Config":
        """A copy with top-level fields replaced."""
        return replace(self, **kw)

    def for_variant(self, variant: str) -> "Config":
        """The config a trained variant uses: this one with the variant's switches applied."""
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; choose from {', '.join(VARIANTS)}")
        kw = {k: replace(getattr(self, k), **v) for k, v in VARIANTS[variant].items()}
        return replace(self, **kw)


def _sub(cls, d, table: str):
    if not isinstance(d, dict):
        raise ValueError(f"[{table}] must be a table")
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"[{table}]: unknown key(s): {', '.join(unknown)}")
    try:
        return cls(**d)
    except TypeError as exc:
        raise ValueError(f"[{table}]: {exc}") from None


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def presets() -> list[str]:
    """Names of the shipped presets."""
    root = resources.files("uuvpid") / "presets"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _read(name_or_path: str | Path) -> tuple[dict, str]:
    s = str(name_or_path)
    if s in presets():
        return tomllib.loads((resources.files("uuvpid") / "presets" / f"{s}.toml").read_text()), s
    p = Path(s)
    if not p.is_file():
        raise ValueError(f"config {s!r}: not a preset ({', '.join(presets())}) and no such file")
    try:
        return tomllib.loads(p.read_text()), str(p)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config {s}: invalid TOML: {exc}") from None


def _raw(name_or_path, depth: int = 0) -> dict:
    d, src = _read(name_or_path)
    if "preset" in d:
        _check(depth < 5, f"config {src}: preset chain too deep")
        base = _raw(d.pop("preset"), depth + 1)
        d = _merge(base, d)
    return d


def config_from_dict(d: dict) -> Config:
    """Build a `Config` from a nested dict (unknown keys are an error)."""
    d = dict(d)
    d.pop("preset", None)
    known = {f.name for f in fields(Config)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"config: unknown top-level key(s): {', '.join(unknown)}")
    kw = {k: d[k] for k in ("name", "seed") if k in d}
    for k, cls in (("vehicle", VehicleConfig), ("sim", SimConfig), ("policy", PolicyConfig),
                   ("train", TrainConfig), ("evaluate", EvalConfig)):
        if k in d:
            kw[k] = _sub(cls, d[k], k)
    if "cem" in d:
        _check(isinstance(d["cem"], dict), "[cem] must be a table")
        try:
            kw["cem"] = CEMConfig.from_dict(d["cem"])
        except ValueError as exc:
            raise ValueError(f"[cem]: {exc}") from None
    scen = dict(SCENARIOS)
    for name, sd in d.get("scenarios", {}).items():
        _check(isinstance(sd, dict), f"[scenarios.{name}] must be a table")
        sd = {k: v for k, v in sd.items() if k != "name"}
        try:
            scen[name] = Scenario.from_dict(sd, base=replace(SCENARIOS.get(name, Scenario()), name=name))
        except ValueError as exc:
            raise ValueError(f"[scenarios.{name}]: {exc}") from None
    kw["scenarios"] = scen
    return Config(**kw)


def load_config(name_or_path: str | Path = "paper", overrides: dict | None = None) -> Config:
    """Load a preset or TOML file (following ``preset = ...``), then apply nested ``overrides``."""
    d = _raw(name_or_path)
    if overrides:
        d = _merge(d, overrides)
    return config_from_dict(d)


# ---------------------------------------------------------------------------------------------
# A minimal TOML writer for the resolved config (tomllib only reads)


def _tv(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and v != v:
            return "nan"
        if isinstance(v, float) and abs(v) == float("inf"):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_tv(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v)} to TOML")


def _to_toml(d: dict, prefix: str = "") -> str:
    lines, tables = [], []
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif v is not None:
            lines.append(f"{k} = {_tv(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        name = f"{prefix}{k}"
        body = _to_toml(v, name + ".")
        out += f"\n[{name}]\n{body}"
    return out
