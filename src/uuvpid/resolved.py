"""A run's names resolved once: the plant and model vehicles and each trained variant's config.

A `Config` names its vehicles (a built-in name or a TOML file) and its variants (``lb``,
``constant_certified``, ...); every stage of a study needs the objects they name. `resolve`
builds them once, and the stages take the `ResolvedRun` (or its ``plant`` and ``model``) instead
of looking the names up again::

    run = resolve(config)                 # each vehicle file parsed once
    evaluate(config, pols, plant=run.plant, model=run.model)
    run.for_variant("lb")                 # the variant's Config, built once

Every function that takes them also works without (keyword defaults that resolve the config's
names), so the public API is unchanged (docs/architecture.md §1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from .config import VARIANTS, Config

if TYPE_CHECKING:
    from .physics.vehicle import Vehicle

__all__ = ["ResolvedRun", "resolve"]


@dataclass(frozen=True, eq=False)
class ResolvedRun:
    """``config`` with its names resolved: ``plant`` and ``model`` (`uuvpid.physics.vehicle.Vehicle`;
    the same object when the config names one file for both), ``variants`` ({variant: its
    config, `Config.for_variant`}: those the study trains, the others built on first use) and
    ``trained`` (the trained variants in training order, `Config.trained_variants`)."""

    config: Config
    plant: Vehicle
    model: Vehicle
    variants: dict[str, Config] = field(default_factory=dict)
    trained: tuple[str, ...] = ()

    def for_variant(self, variant: str) -> Config:
        """The config of a trained variant (`Config.for_variant`), resolved once per run."""
        if variant not in VARIANTS:
            return self.config.for_variant(variant)  # the same error
        if variant not in self.variants:
            self.variants[variant] = self.config.for_variant(variant)
        return self.variants[variant]

    def trained_variants(self) -> list[str]:
        """The variants the evaluated controllers need, in training order (`Config.trained_variants`)."""
        return list(self.trained)


def resolve(
    config: Config | ResolvedRun, *, plant: Vehicle | None = None, model: Vehicle | None = None
) -> ResolvedRun:
    """Resolve ``config``'s names once (a `ResolvedRun` is returned as it is).

    The model is loaded with its controlled DOFs and checked (`VehicleConfig.load_model`), the
    plant without the check (`VehicleConfig.load_plant`); when both name one file and the config
    overrides no DOF, the file is parsed once and the one `Vehicle` is both (the check of the
    model is the stricter). ``plant`` / ``model`` given are taken as they are.
    """
    if isinstance(config, ResolvedRun):
        return config
    vc = config.vehicle
    if model is None:
        model = vc.load_model()
    if plant is None:
        same = vc.plant == vc.model and not vc.controlled_dofs and not vc.allocation
        plant = model if same else vc.load_plant()
    trained = tuple(config.trained_variants())
    return ResolvedRun(config, plant, model, {v: config.for_variant(v) for v in trained}, trained)
