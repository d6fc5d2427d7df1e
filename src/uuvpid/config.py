"""Study configuration: frozen dataclasses loaded from TOML presets and files (unknown keys rejected).

A config file has the tables ``[vehicle]``, ``[sim]``, ``[policy]``, ``[cem]``, ``[train]``,
``[evaluate]`` and ``[scenarios.NAME]`` (overrides of a built-in scenario or a new one), plus a
top-level ``seed``. A file may start from a preset with ``preset = "paper"``; the keys it gives
replace the preset's. Presets shipped: ``paper`` (the default: the paper's set-up), ``quick``
(a smoke-test budget) and ``improved`` (our improvements switched on).

Every value is checked when the config is built, and an error names the field
(``train.epochs: expected an integer >= 1 (at most 1000000), got true``): a bool is not a number,
a string is neither a number nor a list, and values are finite wherever infinity means nothing.
Sizes are capped, so that a typo fails at load rather than as a MemoryError mid-run:
``train.steps`` and ``evaluate.steps`` at most `MAX_STEPS` = 20 000 control steps (1000 s at
20 Hz; the paper uses 200 and 2000), ``train.epochs`` 1e6, ``train.validation_episodes`` and
``evaluate.episodes`` 10 000, ``train.episodes_per_candidate`` 1000, ``sim.substeps`` 1000 and
``sim.dt`` in (0, 1] s.
"""

from __future__ import annotations

import hashlib
import json
import re
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path

from .config_fields import _bool, _check, _int, _is_int, _num, _num_tuple, _show, _str, _str_tuple
from .config_fields import to_toml as _to_toml
from .constants import ALPHA_MODES, P_KINDS
from .control import registry as _registry
from .learning.optim.cem import CEMConfig
from .learning.optim.cmaes import CMAESConfig
from .physics.scenarios import SCENARIOS, Scenario

__all__ = [
    "MAX_STEPS",
    "Config",
    "EvalConfig",
    "OptimizerConfig",
    "PolicyConfig",
    "SimConfig",
    "TrainConfig",
    "VehicleConfig",
    "CONTROLLERS",
    "TUNED_VARIANTS",
    "VARIANTS",
    "load_config",
    "presets",
]

# Trained variants and their config overrides, the certified tuned variants, and every controller
# the evaluation knows (fixed, trained and derived: `lb_deterministic` is the trained `lb` policy
# with its mean action, `tuned` the better certified tuned variant) come from the one registry.
VARIANTS = _registry.VARIANTS
TUNED_VARIANTS = _registry.TUNED_VARIANTS
CONTROLLERS = tuple(c for c in _registry.controller_names() if _registry.spec(c).kind != "external")
PARAMETERIZATIONS = ("network", "constant", "residual")
OPTIMIZERS = ("cem", "cmaes")
RISKS = ("mean", "cvar", "worst")  # a candidate's cost over its K episodes (learning.objective)


# Caps on the sizes a config may ask for: the randomness of every episode is drawn ahead of time
# (about 7 MB per episode of MAX_STEPS control steps), so a typo such as ``steps = 100000000`` is
# refused here rather than met as a MemoryError after the first epochs.
MAX_STEPS = 20_000  # control steps per episode (1000 s at 20 Hz; the paper uses 200 and 2000)
MAX_EPOCHS = 1_000_000
MAX_EPISODES = 10_000  # evaluation episodes per scenario, validation episodes
MAX_EPISODES_PER_CANDIDATE = 1_000
MAX_SUBSTEPS = 1_000
MAX_DT = 1.0  # s, the control period


@dataclass(frozen=True)
class VehicleConfig:
    """The plant and the controller's internal model (built-in name or TOML path; a relative path
    in a config file is relative to that file's folder), and the DOFs the controller regulates
    (empty: the model file's ``controlled_dofs``, else every actuated DOF;
    docs/vehicle_model.md §15)."""

    plant: str = "rexrov2"
    model: str = "rexrov2"
    controlled_dofs: tuple = ()
    # the controller's thrust allocation, overriding the model file's [allocation] table
    # (docs/vehicle_model.md §9): "" keeps the file's, else "pinv_clip" or "bounded_ls"
    allocation: str = ""
    allocation_torque_weight: float = 1.0  # bounded_ls: W's torque weight (forces weigh 1)

    def __post_init__(self):
        from .physics.vehicle import ALLOCATION_METHODS

        _str(self, "vehicle", "plant", empty=False)
        _str(self, "vehicle", "model", empty=False)
        _str(self, "vehicle", "allocation")
        _check(
            self.allocation in ("", *ALLOCATION_METHODS),
            f"vehicle.allocation: expected {' or '.join(repr(m) for m in ALLOCATION_METHODS)} "
            f'(or "" for the model file\'s), got {self.allocation!r}',
        )
        _num(self, "vehicle", "allocation_torque_weight", 0, 1e12, lo_open=True)
        _check(
            self.allocation == "bounded_ls" or self.allocation_torque_weight == 1.0,
            "vehicle.allocation_torque_weight is only used with vehicle.allocation = 'bounded_ls'",
        )
        v = self.controlled_dofs
        _check(
            isinstance(v, (list, tuple)) and all(isinstance(x, str) for x in v),
            f'vehicle.controlled_dofs: expected a list of DOF names (e.g. ["x", "z", "yaw"]), got {_show(v)}',
        )
        if v:
            from .physics.actuation import dof_indices

            dof_indices(v, "vehicle.controlled_dofs")
        object.__setattr__(self, "controlled_dofs", tuple(v))

    def load_plant(self):
        """The plant `Vehicle`. Its actuation is not judged: the controller's model allocates
        and declares the controlled DOFs (`load_model`), the plant only produces thrust."""
        from .physics.vehicle import load_vehicle

        return load_vehicle(self.plant, check_control=False)

    def load_model(self):
        """The controller's model `Vehicle`, with its controlled DOFs (checked) and the
        allocation this table names (if any)."""
        import dataclasses

        from .physics.vehicle import Allocation, load_vehicle

        v = load_vehicle(self.model, self.controlled_dofs or None)
        if self.allocation:
            spec = Allocation(self.allocation, 1.0, self.allocation_torque_weight)
            v = dataclasses.replace(v, allocation_spec=spec)
        return v


@dataclass(frozen=True)
class SimConfig:
    """Control period and RK4 substeps per period."""

    dt: float = 0.05
    substeps: int = 2

    def __post_init__(self):
        _num(self, "sim", "dt", 0, MAX_DT, lo_open=True)
        _int(self, "sim", "substeps", 1, MAX_SUBSTEPS)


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
    #                           PD of this natural frequency [rad/s] (uuvpid.learning.train.pd_start)
    filter_gain: float = 1.0  # the pose filter's gain l in (0, 1]; 1 = off (docs/pose_filter.md)
    tune_filter: bool = False  # tune l with the gains (its log is one more search coordinate,
    #                            started at filter_gain; constant and residual parameterisations)

    def __post_init__(self):
        t = "policy"
        _str(self, t, "alpha_mode", tuple(ALPHA_MODES))
        for k in ("input_scaling", "positive_actions", "deterministic", "certified"):
            _bool(self, t, k)
        _int(self, t, "P_seed", 0)
        _num(self, t, "P_max_cond", 1)
        _str(self, t, "P_kind", P_KINDS)
        _str(self, t, "parameterization", PARAMETERIZATIONS)
        _str(self, t, "residual_base")
        _num(self, t, "start_omega", 0, 100, hi_open=True)
        _num(self, t, "filter_gain", 0, 1, lo_open=True)
        _bool(self, t, "tune_filter")  # with the network: refused when it is trained (train.py)
        _check(
            self.certified is not True or self.P_kind != "uniform",
            "policy.certified needs P_kind = 'orthogonal' or 'identity' (with the paper's "
            "U(0, 1) P, Lambda > 0 does not make sym(P diag(Lambda) P^-1) positive definite)",
        )
        _check(
            self.parameterization == "residual" or not self.residual_base,
            "policy.residual_base is only used with parameterization = 'residual'",
        )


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
    # the objective beyond tracking (uuvpid.learning.objective, docs/process_variation.md §3)
    risk: str = "mean"  # over a candidate's K episodes: "mean", "cvar" or "worst"
    risk_level: float = 0.25  # cvar: the mean of the ceil(risk_level K) worst episodes
    effort_saturation: float = 0.0  # cost per step (from effort_after on) with a saturated thruster
    effort_rate: float = 0.0  # weight of the relative thrust rate, sum_k mean_i (df / f_max)^2
    effort_after: float = 0.0  # s, saturated steps count from this time on

    def __post_init__(self):
        t = "train"
        _int(self, t, "epochs", 1, MAX_EPOCHS)
        _int(self, t, "steps", 1, MAX_STEPS)
        _str(self, t, "scenario", empty=False)
        _int(self, t, "validation_episodes", 1, MAX_EPISODES)
        _bool(self, t, "common_random_numbers")
        _int(self, t, "episodes_per_candidate", 1, MAX_EPISODES_PER_CANDIDATE)
        object.__setattr__(self, "scenarios", _str_tuple(self.scenarios, "train.scenarios"))
        _int(self, t, "validation_every", 0, MAX_EPOCHS)
        _bool(self, t, "fixed_episodes")
        _str(self, t, "risk", RISKS)
        _num(self, t, "risk_level", 0, 1, lo_open=True)
        _num(self, t, "effort_saturation", 0, 1e9)
        _num(self, t, "effort_rate", 0, 1e9)
        _num(self, t, "effort_after", 0, 1e6)

    @property
    def scenario_mix(self) -> tuple:
        """The training scenarios: ``scenarios`` if given, else ``(scenario,)``."""
        return self.scenarios or (self.scenario,)


@dataclass(frozen=True)
class OptimizerConfig:
    """Which optimiser trains the variant: the paper's CEM (table ``[cem]``) or CMA-ES (``[cmaes]``)."""

    name: str = "cem"

    def __post_init__(self):
        _str(self, "optimizer", "name", OPTIMIZERS)


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation: episodes per scenario, their length, and what is compared."""

    episodes: int = 20
    steps: int = 2000
    scenarios: tuple = ("nominal", "sensor_noise", "actuator_noise_current")
    controllers: tuple = ("naive", "lb", "lb_constrained", "naive_alpha_paper", "lb_deterministic")
    floor: bool = True  # the thrust-limited floor of every episode (uuvpid.study.floor)
    floor_horizon: int = 400  # its horizon [control steps]

    def __post_init__(self):
        t = "evaluate"
        _int(self, t, "episodes", 1, MAX_EPISODES)
        _int(self, t, "steps", 10, MAX_STEPS)
        object.__setattr__(self, "scenarios", _str_tuple(self.scenarios, "evaluate.scenarios"))
        object.__setattr__(self, "controllers", _str_tuple(self.controllers, "evaluate.controllers"))
        _check(len(self.scenarios) >= 1, "evaluate.scenarios: must not be empty")
        bad = [c for c in self.controllers if c not in CONTROLLERS]
        _check(not bad, f"evaluate.controllers: unknown controller(s) {bad}; choose from {list(CONTROLLERS)}")
        _check("naive" in self.controllers, "evaluate.controllers: must include 'naive' (the baseline)")
        _bool(self, t, "floor")
        _int(self, t, "floor_horizon", 1, MAX_STEPS)


@dataclass(frozen=True)
class BaselinesConfig:
    """The LQR and MPC baselines (docs/baselines.md §2): what their validation tries.

    ``r_grid``: thrust weights r of the stage cost 1/6 |z|^2 + r sum (f_i / f_max,i)^2;
    ``filter_gains``: pose-filter gains l (1 = off, docs/baselines.md §3); every pair is scored on
    ``validation_episodes`` episodes per evaluation scenario of ``validation_steps`` steps (their
    own random stream), the best kept. ``observer_gain``: the disturbance observer's low-pass
    gain per step. ``mpc_horizon``: the MPC's prediction steps.
    """

    r_grid: tuple = (1e-2, 1e-3, 1e-4)
    filter_gains: tuple = (1.0, 0.05, 0.02)
    observer_gain: float = 0.2
    validation_episodes: int = 8
    validation_steps: int = 2000
    mpc_horizon: int = 30

    def __post_init__(self):
        t = "baselines"
        _num_tuple(self, t, "r_grid", 0.0, 1e6)
        _num_tuple(self, t, "filter_gains", 0.0, 1.0)
        _num(self, t, "observer_gain", 0, 1, lo_open=True)
        _int(self, t, "validation_episodes", 1, MAX_EPISODES)
        _int(self, t, "validation_steps", 1, MAX_STEPS)
        _int(self, t, "mpc_horizon", 1, 1000)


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
    baselines: BaselinesConfig = field(default_factory=BaselinesConfig)
    variants: dict = field(default_factory=dict)  # {variant: nested overrides of its config}
    variant: str = ""  # set on a config resolved for one trained variant (by `for_variant`)

    def __post_init__(self):
        _check(
            isinstance(self.name, str) and self.name != "",
            f"name: expected a non-empty string, got {_show(self.name)}",
        )
        _check(
            _is_int(self.seed) and self.seed >= 0, f"seed: expected an integer >= 0, got {_show(self.seed)}"
        )
        object.__setattr__(self, "seed", int(self.seed))
        for k, cls in (
            ("vehicle", VehicleConfig),
            ("sim", SimConfig),
            ("policy", PolicyConfig),
            ("train", TrainConfig),
            ("evaluate", EvalConfig),
            ("optimizer", OptimizerConfig),
            ("cem", CEMConfig),
            ("cmaes", CMAESConfig),
            ("baselines", BaselinesConfig),
        ):
            _check(isinstance(getattr(self, k), cls), f"[{k}]: expected a {cls.__name__}")
        _check(
            isinstance(self.scenarios, dict)
            and all(isinstance(v, Scenario) for v in self.scenarios.values()),
            "[scenarios]: expected a table of scenarios",
        )
        for s in (self.train.scenario, *self.train.scenarios, *self.evaluate.scenarios):
            _check(s in self.scenarios, f"unknown scenario {s!r}; defined: {', '.join(self.scenarios)}")
        # an option the chosen optimiser would ignore is an error, not a silent no-op
        if self.optimizer.name == "cem":
            _check(
                self.cmaes == CMAESConfig(), "[cmaes] options are set but optimizer.name = 'cem' ignores them"
            )
        else:
            _check(
                self.cem == CEMConfig(),
                f"[cem] options are set but optimizer.name = {self.optimizer.name!r} ignores them",
            )
        _check(
            self.variant == "" or self.variant in VARIANTS,
            f"variant: unknown variant {self.variant!r}; choose from {', '.join(VARIANTS)}",
        )
        _check(
            not (self.policy.certified and self.policy.alpha_mode == "paper"),
            "policy.certified needs alpha_mode = 'corrected' (the paper's alpha breaks c4)",
        )
        _check(
            not (self.policy.parameterization == "constant" and self.optimizer.name == "cem"),
            "policy.parameterization = 'constant' needs optimizer.name = 'cmaes' (CEM starts at "
            "cem.init_mean and would ignore policy.start_omega)",
        )
        _check(
            self.policy.parameterization != "residual" or self.policy.residual_base,
            "policy.residual_base: a residual policy needs the variant or policy it corrects",
        )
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
        if self.baselines != BaselinesConfig():  # only when set: the hash of other configs stays
            d["baselines"] = {
                k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.baselines).items()
            }
        if self.variants:
            d["variants"] = self.variants
        if self.variant:
            d["variant"] = self.variant
        return d

    def to_toml(self, base: str | Path | None = None) -> str:
        """The resolved config as TOML text (loadable by `load_config`). With ``base`` (the folder
        the text is written to), vehicle file paths are written relative to it, as `load_config`
        reads them: the file then works from any directory and after the folder is moved."""
        d = self.to_dict()
        if base is not None:
            for k in ("plant", "model"):
                d["vehicle"][k] = _relative_vehicle(d["vehicle"][k], Path(base))
        return _to_toml(d)

    def hash(self) -> str:
        """SHA-256 (16 hex digits) of the canonical JSON of the resolved config; a vehicle file
        counts by its content (SHA-256), not its path, so a moved run keeps its hash."""
        d = self.to_dict()
        for k in ("plant", "model"):
            d["vehicle"][k] = _vehicle_identity(d["vehicle"][k])
        if not d["vehicle"]["controlled_dofs"]:
            del d["vehicle"]["controlled_dofs"]  # the hash of a config from before the key existed
        for table, k, off in (  # options at their defaults: the hash from before the keys existed
            ("policy", "filter_gain", 1.0),
            ("policy", "tune_filter", False),
            ("vehicle", "allocation", ""),
            ("vehicle", "allocation_torque_weight", 1.0),
        ):
            if d[table][k] == off:
                del d[table][k]
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]

    def with_local_vehicles(self, out: str | Path) -> Config:
        """Copy every vehicle file this config names (not the built-ins) into ``out/vehicles/``
        and return the config naming the copies: a run directory then carries its vehicles
        (docs/training_and_evaluation.md §8)."""
        from .fileio import atomic_write_text
        from .physics.vehicle import builtin_vehicles
        from .rundir import RunDir

        folder = RunDir(out).vehicles
        new: dict = {}
        for k in ("plant", "model"):
            v = getattr(self.vehicle, k)
            if v in builtin_vehicles():
                continue
            src = Path(v).resolve()
            dst = folder / src.name
            if src != dst.resolve():
                text = src.read_text(encoding="utf-8")
                if dst.exists() and dst.read_text(encoding="utf-8") != text:
                    dst = folder / f"{src.stem}-{k}{src.suffix}"  # two different files of one name
                folder.mkdir(parents=True, exist_ok=True)
                atomic_write_text(dst, text)
            new[k] = str(dst.resolve())
        return self.replace(vehicle=replace(self.vehicle, **new)) if new else self

    def replace(self, **kw) -> Config:
        """A copy with top-level fields replaced."""
        return replace(self, **kw)

    def for_variant(self, variant: str) -> Config:
        """The config a trained variant uses: this one with the variant's switches applied."""
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; choose from {', '.join(VARIANTS)}")
        if self.variant == variant:  # already resolved (e.g. a run's own config.toml): as it is
            return self
        d = self.to_dict()
        # what a variant IS comes from the variant, never from the config it is derived from
        # (a saved variant config.toml must not make `lb` a residual)
        d["policy"].update(parameterization="network", residual_base="")
        d = _merge(d, VARIANTS[variant])
        d = _merge(d, self.variants.get(variant, {}))
        d.pop("variants", None)
        d["variant"] = variant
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
    except TypeError as exc:  # not expected after the checks above; still one line naming the table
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


def read_toml(path: str | Path, what: str) -> dict:
    """The table of a TOML file; every failure (missing, a directory, unreadable, not UTF-8, not
    TOML) is one ValueError naming the file."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{what} {str(p)!r} is a directory, not a TOML file")
    if not p.exists():
        raise ValueError(f"{what} {str(p)!r}: no such file")
    try:
        text = p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ValueError(f"{what} {p}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"{what} {p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{what} {p}: invalid TOML: {exc}") from None


def _builtin_vehicle(name: str) -> bool:
    from .physics.vehicle import builtin_vehicles

    return name in builtin_vehicles()


def _relative_vehicle(v: str, base: Path) -> str:
    """A vehicle path as written into a file in folder ``base`` (relative to it, POSIX)."""
    if _builtin_vehicle(v) or not Path(v).is_absolute():
        return v
    import os

    return Path(os.path.relpath(v, base.resolve())).as_posix()


def _vehicle_identity(v: str) -> str:
    """A built-in vehicle's name, or a vehicle file's content hash (its path if unreadable)."""
    if _builtin_vehicle(v):
        return v
    try:
        return "sha256:" + hashlib.sha256(Path(v).read_bytes()).hexdigest()
    except OSError:
        return v


def _resolve_paths(d: dict, folder: Path) -> dict:
    """Paths in a config file, relative to its folder: the vehicle files (and a preset file)."""
    vt = d.get("vehicle")
    if isinstance(vt, dict):
        vt = dict(vt)
        for k in ("plant", "model"):
            v = vt.get(k)
            if isinstance(v, str) and v and not _builtin_vehicle(v) and not Path(v).is_absolute():
                vt[k] = str((folder / v).resolve())
        d["vehicle"] = vt
    pre = d.get("preset")
    if isinstance(pre, str) and pre and pre not in presets() and not Path(pre).is_absolute():
        d["preset"] = str((folder / pre).resolve())
    return d


def _read(name_or_path: str | Path) -> tuple[dict, str]:
    s = str(name_or_path)
    if s in presets():
        return tomllib.loads((resources.files("uuvpid") / "presets" / f"{s}.toml").read_text()), s
    p = Path(s)
    if not p.exists():
        raise ValueError(f"config {s!r}: not a preset ({', '.join(presets())}) and no such file")
    return _resolve_paths(read_toml(p, "config"), p.resolve().parent), str(p)


def _raw(name_or_path, depth: int = 0) -> dict:
    d, src = _read(name_or_path)
    if "preset" in d:
        _check(depth < 5, f"config {src}: preset chain too deep")
        _check(
            isinstance(d["preset"], str) and d["preset"] != "",
            f"config {src}: preset: expected a preset name or a file, got {_show(d['preset'])}",
        )
        base = _raw(d.pop("preset"), depth + 1)
        d = _merge(base, d)
    return d


def _prefixed(table: str, cls, msg: str) -> str:
    """``msg`` of a table's validation with the table in front: ``table.field ...`` when it starts
    with a field name, else ``table: ...``."""
    if msg.startswith((f"{table}.", f"{table}:")):
        return msg
    short = table.rsplit(".", 1)[-1]
    if msg.startswith(f"{short}."):  # the class's own prefix (e.g. "cmaes.sigma0: ...")
        return f"{table}.{msg[len(short) + 1 :]}"
    head = re.match(r"[A-Za-z_][A-Za-z0-9_]*", msg)
    if head and head.group(0) in {f.name for f in fields(cls)}:
        return f"{table}.{msg}"
    return f"{table}: {msg}"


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
    kw = {k: d[k] for k in ("name", "seed", "variant") if k in d}
    for k, cls in (
        ("vehicle", VehicleConfig),
        ("sim", SimConfig),
        ("policy", PolicyConfig),
        ("train", TrainConfig),
        ("evaluate", EvalConfig),
        ("optimizer", OptimizerConfig),
        ("baselines", BaselinesConfig),
    ):
        if k in d:
            kw[k] = _sub(cls, d[k], k)
    opt_tables: tuple[tuple[str, type[CEMConfig] | type[CMAESConfig]], ...] = (
        ("cem", CEMConfig),
        ("cmaes", CMAESConfig),
    )
    for k, opt_cls in opt_tables:
        if k in d:
            _check(isinstance(d[k], dict), f"[{k}] must be a table")
            try:
                kw[k] = opt_cls.from_dict(d[k])
            except (TypeError, ValueError) as exc:
                raise ValueError(_prefixed(k, opt_cls, str(exc))) from None
    if "variants" in d:
        kw["variants"] = d["variants"]
    scen = dict(SCENARIOS)
    _check(isinstance(d.get("scenarios", {}), dict), "[scenarios] must be a table of scenario tables")
    for name, sd in d.get("scenarios", {}).items():
        _check(isinstance(sd, dict), f"[scenarios.{name}] must be a table")
        sd = {k: v for k, v in sd.items() if k != "name"}
        try:
            scen[name] = Scenario.from_dict(sd, base=replace(SCENARIOS.get(name, Scenario()), name=name))
        except ValueError as exc:
            msg = re.sub(r"^(scenario( '[^']*')?: )+", "", str(exc))
            if msg.startswith("process_variation"):  # its own table's path (even in a scenario of that name)
                raise ValueError(f"scenarios.{name}.{msg}") from None
            raise ValueError(_prefixed(f"scenarios.{name}", Scenario, msg)) from None
    kw["scenarios"] = scen
    cfg = Config(**kw)
    if check_variants:
        for v in {*cfg.variants, *cfg.trained_variants()}:
            cfg.for_variant(v)
    return cfg


def load_config(
    name_or_path: str | Path = "paper", overrides: dict | None = None, *, check_variants: bool = True
) -> Config:
    """Load a preset or TOML file (following ``preset = ...``), then apply nested ``overrides``.

    ``check_variants=False`` skips building the configs of the variants it would train (see
    `config_from_dict`): for a variant's own resolved ``config.toml`` in a run directory.
    """
    d = _raw(name_or_path)
    if overrides:
        d = _merge(d, overrides)
    src = str(name_or_path)
    try:
        return config_from_dict(d, check_variants=check_variants)
    except ValueError as exc:
        if src in presets() or str(exc).startswith("config "):
            raise
        raise ValueError(f"config {src}: {exc}") from None
