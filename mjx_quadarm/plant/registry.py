"""The plants by name (``PLANTS``): sweeps, the tuner, single runs and sysid flights build theirs here.

Each entry is a ``plant.interface.PlantEntry``: a factory ``(config, nominal) -> Plant`` and the
plant's config type (its settings, typed). Built in: ``tendon`` and ``rigid``, the MJX plants of
SPEC section 3 (``mjx_plant.BuiltinPlant``), ``model``, the 10-DOF model itself
(``model_plant.ModelPlant``), and ``mjcf``, the user's own MJCF (``user_plant.UserPlant``). A plant
of your own: ``PLANTS.register("name", PlantEntry(factory, MyConfig))`` before the spec is read;
``sweep.plant = "name"`` then flies it (tests/test_plant_interface.py).
"""

from __future__ import annotations

from dataclasses import dataclass

from mjx_quadarm.core.registry import Registry
from mjx_quadarm.model.params import PlantParams
from mjx_quadarm.plant.interface import Plant, PlantConfig, PlantEntry
from mjx_quadarm.plant.mjx_plant import BuiltinPlant, SolverConfig, TendonConfig
from mjx_quadarm.plant.model_plant import ModelConfig, ModelPlant
from mjx_quadarm.plant.user_plant import UserConfig, UserPlant


@dataclass(frozen=True)
class RigidConfig(SolverConfig):
    """The rigid plant's settings: the solver's (``SolverConfig``); no modeling choices."""


def _tendon(config: TendonConfig, nominal: PlantParams | None) -> BuiltinPlant:
    return BuiltinPlant("tendon", nominal, config.solver_iterations, config.ls_iterations, config.integrator,
                        config.options)


def _rigid(config: RigidConfig, nominal: PlantParams | None) -> BuiltinPlant:
    return BuiltinPlant("rigid", nominal, config.solver_iterations, config.ls_iterations, config.integrator)


PLANTS: Registry[PlantEntry] = Registry("plant")
PLANTS.register("tendon", PlantEntry(_tendon, TendonConfig, "MJX, a tendon cable to a sphere payload (SPEC 3)"))
PLANTS.register("rigid", PlantEntry(_rigid, RigidConfig, "MJX, a rigid massless rod to a point payload (SPEC 3)"))
PLANTS.register("model", PlantEntry(ModelPlant, ModelConfig, "the 10-DOF model in pure JAX, RK4 (eqs. 7-9)"))
PLANTS.register("mjcf", PlantEntry(UserPlant, UserConfig, "MJX on your own MJCF ([plant] mjcf and [plant.map])",
                                   defaults_fly=False))


def default_plants() -> tuple[str, ...]:
    """The plants that fly with their defaults (``PlantEntry.defaults_fly``)."""
    return tuple(n for n in PLANTS if PLANTS.get(n).defaults_fly)


def config_of(name: str, **settings) -> PlantConfig:
    """The plant ``name``'s config from keyword settings (``None`` values: the plant's defaults); a
    setting the plant does not have is a ``ValueError`` naming it."""
    return PLANTS.get(name).config.of(str(name), **settings)


def make_plant(name: str, nominal: PlantParams | None = None, config: PlantConfig | None = None,
               **settings) -> Plant:
    """The plant ``name``, built from ``config`` (or from keyword ``settings``, ``config_of``) at
    the parameters ``nominal`` (Table 3's by default)."""
    entry = PLANTS.get(name)
    if config is None:
        config = entry.config.of(str(name), **settings)
    elif settings:
        raise ValueError(f"plant: give {name!r} a config or settings, not both")
    if not isinstance(config, entry.config):
        raise ValueError(f"plant: the {name!r} plant's settings are a {entry.config.__name__}, "
                         f"not a {type(config).__name__}")
    return entry.factory(config, nominal)
