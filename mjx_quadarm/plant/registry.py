"""The plants by name (``PLANTS``): sweeps, the tuner, single runs and sysid flights build theirs here.

``tendon`` and ``rigid`` are the MJX plants of SPEC section 3 (``mjx_plant.Plant``), ``model`` the
10-DOF model itself (``model_plant.ModelPlant``). Every plant has the same interface (``init``,
``step``, ``step_wrench``, ``measure``, ``compact``/``expand``, ``cable_length``,
``payload_position``), so nothing above this layer asks which kind it flies.
"""

from __future__ import annotations

from mjx_quadarm.core.registry import Registry
from mjx_quadarm.model.params import PlantParams
from mjx_quadarm.plant.mjcf import PlantKind
from mjx_quadarm.plant.mjx_plant import Plant
from mjx_quadarm.plant.model_plant import ModelPlant

PLANTS: Registry = Registry("plant")
PLANTS.register(PlantKind.TENDON.value, Plant)
PLANTS.register(PlantKind.RIGID.value, Plant)
PLANTS.register(PlantKind.MODEL.value, ModelPlant)


def make_plant(kind: PlantKind | str, nominal: PlantParams | None = None, solver_iterations: int | None = None,
               ls_iterations: int | None = None, integrator: str | None = None):
    """The plant ``kind`` (solver settings and integrator apply to the MJX plants; the model plant
    integrates with RK4 and refuses another integrator)."""
    kind = PlantKind(kind)
    return PLANTS.get(kind.value)(kind, nominal, solver_iterations=solver_iterations, ls_iterations=ls_iterations,
                                  integrator=integrator)
