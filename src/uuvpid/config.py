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

from .lyapunov import ALPHA_MODES, P_KINDS
from .optim.cem import CEMConfig
from .optim.cmaes import CMAESConfig
from .scenarios import SCENARIOS, Scenario

__all__ = ["Config", "EvalConfig", "OptimizerConfig", "PolicyConfig", "SimConfig", "TrainConfig",
           "VehicleConfig", "CONTROLLERS", "TUNED_VARIANTS", "VARIANTS", "load_config", "presets"]

# The tuning recipe of the tuned variants (docs/tuning.md §3): CMA-ES, and an objective that ranks
# parameters rather than initial states: every candidate runs the same 8 episodes, drawn from all
# three scenarios, and the kept solution is the best one on fixed validation episodes.
_TUNING = {"optimizer": {"name": "cmaes"},
           "train": {"episodes_per_candidate": 8, "common_random_numbers": True,
                     "scenarios": ["nominal", "sensor_noise", "actuator_noise_current"],
                     "validation_every": 5, "validation_episodes": 24}}

# Trained variants: the paper's (`lb`) and one switch each (config overrides), all trained by the
# same pipeline; then the tuned variants, which have their own recipe (`_TUNING`).
VARIANTS = {
    "lb": {},
    "lb_constrained": {"policy": {"positive_actions": True}},
    "lb_constrained_orth": {"policy": {"positive_actions": True, "P_kind": "orthogonal"}},
    "lb_scaled": {"policy": {"input_scaling": True}},
    "lb_alpha_paper": {"policy": {"alpha_mode": "paper"}},
    "lb_crn": {"train": {"common_random_numbers": True}},
    "lb_improved": {"policy": {"input_scaling": True, "positive_actions": True, "P_kind": "orthogonal"},
                    "train": {"common_random_numbers": True}},
    # the paper's state-dependent policy in the certified form (docs/tuning.md §2)
    "lb_certified": {"policy": {"certified": True, "P_kind": "orthogonal"}},
    # the 19 gain-map parameters held constant: raw (like the paper's action), and certified
    "constant": {"policy": {"parameterization": "constant", "positive_actions": True,
                            "P_kind": "identity", "start_omega": 2.5}, **_TUNING},
    "constant_certified": {"policy": {"parameterization": "constant", "certified": True,
                                      "P_kind": "identity", "start_omega": 2.5}, **_TUNING},
    # a network correcting the tuned constant parameters; it starts exactly at them
    "residual_certified": {"policy": {"parameterization": "residual", "certified": True,
                                      "P_kind": "identity", "input_scaling": True,
                                      "residual_base": "constant_certified"}, **_TUNING},
}
# Certified tuned variants: `tuned` names the one of them with the lowest validation cost.
TUNED_VARIANTS = ("constant_certified", "residual_certified")
# Controllers the evaluation knows: the naive baseline, its alpha ablation, the variants,
# `lb_deterministic` (the trained `lb` policy evaluated with its mean action: is the paper's
# explanation, the stochastic adaptation, behind the LB PID's lower stability?) and `tuned`.
CONTROLLERS = ("naive", "naive_alpha_paper") + tuple(VARIANTS) + ("lb_deterministic", "tuned")
PARAMETERIZATIONS = ("network", "constant", "residual")
OPTIMIZERS = ("cem", "cmaes")


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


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
    P_kind: str = "uniform"  # "uniform" (the paper: U(0, 1) entries), "orthogonal" or "identity"
    parameterization: str = "network"  # "network" (the paper's), "constant" or "residual"
    certified: bool = False  # Lambda = lambda_min + softplus(.), eps = eps_min + softplus(.)
    residual_base: str = ""  # residual: the variant (in the same run) or policy path it corrects
    start_omega: float = 0.0  # constant search start: 0 = the naive PID, else a critically damped
    #                           PD of this natural frequency [rad/s] (uuvpid.train.pd_start)

    def __post_init__(self):
        _check(self.P_kind in P_KINDS,
               f"policy.P_kind must be one of {', '.join(P_KINDS)}, got {self.P_kind!r}")
        _check(self.parameterization in PARAMETERIZATIONS,
               f"policy.parameterization must be one of {', '.join(PARAMETERIZATIONS)}, "
               f"got {self.parameterization!r}")
        _check(isinstance(self.residual_base, str), "policy.residual_base must be a string")
        _check(not isinstance(self.start_omega, bool) and isinstance(self.start_omega, (int, float))
               and 0 <= self.start_omega < 100,
               f"policy.start_omega: expected a number in [0, 100) rad/s, got {self.start_omega!r}")
        _check(self.certified is not True or self.P_kind != "uniform",
               "policy.certified needs P_kind = 'orthogonal' or 'identity' (with the paper's "
               "U(0, 1) P, Lambda > 0 does not make sym(P diag(Lambda) P^-1) positive definite)")
        _check(self.parameterization == "residual" or not self.residual_base,
               "policy.residual_base is only used with parameterization = 'residual'")
        _check(self.alpha_mode in ALPHA_MODES,
               f"policy.alpha_mode must be one of {sorted(ALPHA_MODES)}, got {self.alpha_mode!r}")
        for k in ("input_scaling", "positive_actions", "deterministic", "certified"):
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
    episodes_per_candidate: int = 1  # K episodes per candidate and epoch; the cost is their mean
    scenarios: tuple = ()  # a mix: episodes cycle through these instead of `scenario`
    validation_every: int = 0  # > 0: score the optimiser's mean every N epochs, keep the best
    fixed_episodes: bool = False  # the same training episodes every epoch (a fixed training set)

    def __post_init__(self):
        object.__setattr__(self, "scenarios", _str_tuple(self.scenarios, "train.scenarios"))
        for k in ("epochs", "steps", "validation_episodes", "episodes_per_candidate"):
            v = getattr(self, k)
            _check(_is_int(v) and v >= 1, f"train.{k}: expected an integer >= 1, got {v!r}")
        _check(_is_int(self.validation_every) and self.validation_every >= 0,
               f"train.validation_every: expected an integer >= 0, got {self.validation_every!r}")
        for k in ("common_random_numbers", "fixed_episodes"):
            _check(isinstance(getattr(self, k), bool), f"train.{k} must be true or false")
        _check(isinstance(self.scenario, str), f"train.scenario must be a string, got {self.scenario!r}")

    @property
    def scenario_mix(self) -> tuple:
        """The training scenarios: ``scenarios`` if given, else ``(scenario,)``."""
        return self.scenarios or (self.scenario,)


@dataclass(frozen=True)
class OptimizerConfig:
    """Which optimiser trains the variant: the paper's CEM (table ``[cem]``) or CMA-ES (``[cmaes]``)."""

    name: str = "cem"

    def __post_init__(self):
        _check(self.name in OPTIMIZERS,
               f"optimizer.name must be one of {', '.join(OPTIMIZERS)}, got {self.name!r}")


def _str_tuple(v, field_name: str) -> tuple:
    _check(isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v),
           f"{field_name}: expected a list of names, got {v!r}")
    return tuple(v)


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation: episodes per scenario, their length, and what is compared."""

    episodes: int = 20
    steps: int = 2000
    scenarios: tuple = ("nominal", "sensor_noise", "actuator_noise_current")
    controllers: tuple = ("naive", "lb", "lb_constrained", "naive_alpha_paper", "lb_deterministic")
    floor: bool = True  # the thrust-limited floor of every episode (uuvpid.floor)
    floor_horizon: int = 400  # its horizon [control steps]

    def __post_init__(self):
        object.__setattr__(self, "scenarios", _str_tuple(self.scenarios, "evaluate.scenarios"))
        object.__setattr__(self, "controllers", _str_tuple(self.controllers, "evaluate.controllers"))
        _check(isinstance(self.episodes, int) and self.episodes >= 1, f"evaluate.episodes must be >= 1, got {self.episodes!r}")
        _check(isinstance(self.steps, int) and self.steps >= 10, f"evaluate.steps must be >= 10, got {self.steps!r}")
        _check(len(self.scenarios) >= 1, "evaluate.scenarios must not be empty")
        bad = [c for c in self.controllers if c not in CONTROLLERS]
        _check(not bad, f"evaluate.controllers: unknown controller(s) {bad}; choose from {list(CONTROLLERS)}")
        _check("naive" in self.controllers, "evaluate.controllers must include 'naive' (the baseline)")
        _check(isinstance(self.floor, bool), "evaluate.floor must be true or false")
        _check(_is_int(self.floor_horizon) and self.floor_horizon >= 1,
               f"evaluate.floor_horizon: expected an integer >= 1, got {self.floor_horizon!r}")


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
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    cmaes: CMAESConfig = field(default_factory=CMAESConfig)
    variants: dict = field(default_factory=dict)  # {variant: nested overrides of its config}

    def __post_init__(self):
        _check(_is_int(self.seed) and self.seed >= 0, f"seed: expected an integer >= 0, got {self.seed!r}")
        for s in (self.train.scenario, *self.train.scenarios, *self.evaluate.scenarios):
            _check(s in self.scenarios, f"unknown scenario {s!r}; defined: {', '.join(self.scenarios)}")
        # an option the chosen optimiser would ignore is an error, not a silent no-op
        if self.optimizer.name == "cem":
            _check(self.cmaes == CMAESConfig(),
                   "[cmaes] options are set but optimizer.name = 'cem' ignores them")
        else:
            _check(self.cem == CEMConfig(),
                   f"[cem] options are set but optimizer.name = {self.optimizer.name!r} ignores them")
        _check(self.policy.parameterization != "residual" or self.policy.residual_base,
               "policy.residual_base: a residual policy needs the variant or policy it corrects")
        _check(isinstance(self.variants, dict), "[variants] must be a table")
        for v, ov in self.variants.items():
            _check(v in VARIANTS, f"[variants.{v}]: unknown variant; choose from {', '.join(VARIANTS)}")
            _check(isinstance(ov, dict), f"[variants.{v}] must be a table")

    def scenario(self, name: str) -> Scenario:
        """The (possibly overridden) scenario of that name."""
        try:
            return self.scenarios[name]
        except KeyError:
            raise ValueError(f"unknown scenario {name!r}; defined: {', '.join(self.scenarios)}") from None

    def to_dict(self) -> dict:
        """Plain nested dict (TOML/JSON-able)."""
        d = {"name": self.name, "seed": self.seed}
        for f in ("vehicle", "sim", "policy", "train", "evaluate", "optimizer"):
            d[f] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(getattr(self, f)).items()}
        d["cem"] = {k: v for k, v in self.cem.to_dict().items() if v is not None}
        if self.optimizer.name == "cmaes":
            d["cmaes"] = self.cmaes.to_dict()
        d["scenarios"] = {k: v.to_dict() for k, v in self.scenarios.items()}
        if self.variants:
            d["variants"] = self.variants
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
        d = _merge(self.to_dict(), VARIANTS[variant])
        d = _merge(d, self.variants.get(variant, {}))
        d.pop("variants", None)
        try:
            return config_from_dict(d, check_variants=False)
        except ValueError as exc:
            raise ValueError(f"variant {variant}: {exc}") from None

    def trained_variants(self) -> list[str]:
        """The variants the evaluated controllers need, in training order (a residual's base first)."""
        out: list[str] = []

        def need(v):
            base = self.for_variant(v).policy.residual_base if v in VARIANTS else ""
            if base in VARIANTS:
                need(base)
            if v not in out:
                out.append(v)

        for c in self.evaluate.controllers:
            if c in VARIANTS:
                need(c)
            elif c == "lb_deterministic":
                need("lb")
            elif c == "tuned":
                for v in TUNED_VARIANTS:
                    need(v)
        return out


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


def config_from_dict(d: dict, check_variants: bool = True) -> Config:
    """Build a `Config` from a nested dict (unknown keys are an error).

    With ``check_variants``, the config of every variant it trains is built too, so that an
    error in one fails now rather than after the training of another.
    """
    d = dict(d)
    d.pop("preset", None)
    known = {f.name for f in fields(Config)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ValueError(f"config: unknown top-level key(s): {', '.join(unknown)}")
    kw = {k: d[k] for k in ("name", "seed") if k in d}
    for k, cls in (("vehicle", VehicleConfig), ("sim", SimConfig), ("policy", PolicyConfig),
                   ("train", TrainConfig), ("evaluate", EvalConfig), ("optimizer", OptimizerConfig)):
        if k in d:
            kw[k] = _sub(cls, d[k], k)
    for k, cls in (("cem", CEMConfig), ("cmaes", CMAESConfig)):
        if k in d:
            _check(isinstance(d[k], dict), f"[{k}] must be a table")
            try:
                kw[k] = cls.from_dict(d[k])
            except ValueError as exc:
                raise ValueError(f"[{k}]: {exc}") from None
    if "variants" in d:
        kw["variants"] = d["variants"]
    scen = dict(SCENARIOS)
    for name, sd in d.get("scenarios", {}).items():
        _check(isinstance(sd, dict), f"[scenarios.{name}] must be a table")
        sd = {k: v for k, v in sd.items() if k != "name"}
        try:
            scen[name] = Scenario.from_dict(sd, base=replace(SCENARIOS.get(name, Scenario()), name=name))
        except ValueError as exc:
            raise ValueError(f"[scenarios.{name}]: {exc}") from None
    kw["scenarios"] = scen
    cfg = Config(**kw)
    if check_variants:
        for v in {*cfg.variants, *cfg.trained_variants()}:
            cfg.for_variant(v)
    return cfg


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
