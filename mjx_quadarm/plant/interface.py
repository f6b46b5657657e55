"""The plant interface (SPEC section 3): what the closed loop, the tuner, sysid flights and single
runs call on a plant, and the typed settings each plant is built from.

A plant is an object with the methods of ``Plant`` below, each a pure function of one vehicle
(``params``, a ``model.params.PlantParams``, and the plant's own state pytree), batched by the
engine with ``jax.vmap``. ``plant.registry.PLANTS`` maps a name to a ``PlantEntry``: a factory
``(config, nominal) -> Plant`` and the plant's config type (a ``PlantConfig`` subclass: the keys of
the spec's ``[plant]`` table, and the ``[sweep]`` solver keys, that this plant reads). A plant
registered from outside the package flies a sweep like a built-in one (tests/test_plant_interface.py);
nothing above this layer asks which kind it flies.

Actuator semantics (the same for every plant): ``step`` takes the controller's command ``u``
(total thrust [N], body torques [N m], arm torques [N m]), runs the mixer and the rotor and joint
lags (``plant.actuators``), and applies rotor thrusts in ``[0, k_f omega_max^2]`` and arm torques
in ``[-tau_joint_max, tau_joint_max]``; ``step_wrench`` applies given rotor thrusts and arm torques
(no mixer or lag) clamped to the same ranges.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Protocol, runtime_checkable

from mjx_quadarm.model.params import PlantParams


@runtime_checkable
class Plant(Protocol):
    """One vehicle's plant. States are pytrees the plant defines; ``compact`` gives the part the
    next step reads (the closed loop's carry) and ``expand`` rebuilds a full state from it."""

    name: str  # the registry name (a row's ``plant`` column)

    def init(self, params: PlantParams, q, qd=None, omega_rotor=None) -> Any:
        """State at the 10-DOF ``(q, q_dot)`` (SPEC section 1), rotors at hover (or ``omega_rotor``
        [rad/s]), zero arm torque."""

    def step(self, params: PlantParams, state, u, f_ext_world=None) -> Any:
        """One period ``dt`` under the command ``u`` (6,): mixer, lags, the plant's dynamics;
        ``f_ext_world`` [N] (3,), a world force on the UAV's centre of mass held over the period."""

    def step_wrench(self, params: PlantParams, state, ctrl) -> Any:
        """One period with 4 rotor thrusts [N] and 2 arm torques [N m] (clamped), no mixer or lag."""

    def measure(self, params: PlantParams, state) -> tuple:
        """The 10-DOF ``(q, q_dot)`` of the state (m, rad; m/s, rad/s)."""

    def compact(self, state) -> Any:
        """The part of ``state`` the next step reads."""

    def expand(self, params: PlantParams, compact) -> Any:
        """A full state from ``compact(state)``."""

    def cable_length(self, params: PlantParams, state):
        """Hook-to-payload distance [m]."""

    def payload_position(self, params: PlantParams, state):
        """World payload position [m] (3,)."""


@dataclass(frozen=True)
class PlantConfig:
    """A plant's settings (none here): subclasses add fields, each a setting of that plant alone.

    ``from_spec`` reads them from a spec's ``[plant]`` table and ``[sweep]`` table (``SWEEP_KEYS``:
    the ``[sweep]`` keys this plant reads; data only, no file read); a key the plant does not read
    is one line naming it. ``load`` reads the files the settings name, where a run starts.
    ``hashed`` is what enters the spec's config hash beside the plant's name."""

    SWEEP_KEYS: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def from_spec(cls, plant_table: dict, sweep_table: dict, source: str, plant: str) -> PlantConfig:
        """The config of ``plant`` from the spec's tables (``source``: the spec's path, for relative
        paths). This base reads nothing and refuses every key."""
        for k in plant_table:
            raise ValueError(f"plant.{k}: the {plant!r} plant reads no [plant] settings")
        return cls()

    def hashed(self) -> dict:
        """The settings that change the rows, as plain JSON types (beside the plant's name)."""
        return {}

    @property
    def needs_files(self) -> bool:
        """The config names files that ``load`` reads (parsing a spec reads none)."""
        return False

    def load(self) -> PlantConfig:
        """The config with its files read, where a run starts (``sweep.loading``); ``ValueError``
        naming the field on a bad file. This base has none."""
        return self

    @classmethod
    def of(cls, plant: str, **settings) -> PlantConfig:
        """The config from keyword settings, one line naming a setting the plant does not have."""
        names = {f.name for f in dataclasses.fields(cls)}
        for k, v in settings.items():
            if k not in names and v is not None:
                have = ", ".join(sorted(names)) or "none"
                raise ValueError(f"plant: the {plant!r} plant has no setting {k!r} (its settings: {have})")
        return cls(**{k: v for k, v in settings.items() if k in names})


@dataclass(frozen=True)
class PlantEntry:
    """A registered plant: ``factory(config, nominal)`` builds it (``nominal``: the parameters an
    MJCF is compiled at, ``PlantParams`` or ``None`` for Table 3's), ``config`` is its settings'
    type, ``doc`` one line for listings; ``defaults_fly``: the plant flies with its config's
    defaults (what the tuner's ``tune.plant`` and ``quadarm run --plant`` build; the mjcf plant
    needs a file)."""

    factory: Callable[[PlantConfig, PlantParams | None], Plant]
    config: type[PlantConfig] = PlantConfig
    doc: str = ""
    defaults_fly: bool = True
