"""The plants by name (``PLANTS``): sweeps, the tuner, single runs and sysid flights build theirs here.

``tendon`` and ``rigid`` are the MJX plants of SPEC section 3 (``mjx_plant.Plant``), ``model`` the
10-DOF model itself (``model_plant.ModelPlant``), ``mjcf`` the user's own MJCF
(``user_plant.UserPlant``). Every plant has the same interface (``init``,
``step``, ``step_wrench``, ``measure``, ``compact``/``expand``, ``cable_length``,
``payload_position``), so nothing above this layer asks which kind it flies.
"""

from __future__ import annotations

from mjx_quadarm.core.registry import Registry
from mjx_quadarm.model.params import PlantParams
from mjx_quadarm.plant.mjcf import PlantKind
from mjx_quadarm.plant.mjx_plant import Plant
from mjx_quadarm.plant.model_plant import ModelPlant
from mjx_quadarm.plant.options import PlantOptions
from mjx_quadarm.plant.user_mjcf import UserModel
from mjx_quadarm.plant.user_plant import UserPlant

PLANTS: Registry = Registry("plant")
PLANTS.register(PlantKind.TENDON.value, Plant)
PLANTS.register(PlantKind.RIGID.value, Plant)
PLANTS.register(PlantKind.MODEL.value, ModelPlant)
PLANTS.register(PlantKind.MJCF.value, UserPlant)


def make_plant(kind: PlantKind | str, nominal: PlantParams | None = None, solver_iterations: int | None = None,
               ls_iterations: int | None = None, integrator: str | None = None, options: PlantOptions | None = None,
               user: UserModel | None = None, contacts: bool = False):
    """The plant ``kind`` (solver settings and integrator apply to the MJX plants; the model plant
    integrates with RK4 and refuses another integrator; ``options``, the modeling choices of
    ``plant.options``, are the tendon plant's; ``user`` and ``contacts``, a loaded user MJCF
    (``user_mjcf.load``) and whether its contacts act, the ``mjcf`` plant's)."""
    kind = PlantKind(kind)
    extra = {"user": user, "contacts": contacts} if kind is PlantKind.MJCF else {}
    return PLANTS.get(kind.value)(kind, nominal, solver_iterations=solver_iterations, ls_iterations=ls_iterations,
                                  integrator=integrator, options=options, **extra)
