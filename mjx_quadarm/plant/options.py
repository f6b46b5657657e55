"""The tendon plant's modeling choices as options (SPEC section 3; the authors' MJCF beside ours).

The paper's authors fly a MuJoCo model whose masses and inertias are Table 3's but whose modeling
choices differ from the tendon plant's. ``PlantOptions`` names each choice; the defaults are the
tendon plant of SPEC section 3, and a default ``PlantOptions`` builds the same MJCF text and the
same program as no options at all (its rows are the same to the bit).

- ``cable``: ``"constraint"`` (an inextensible limit, solref 2 ms, damping ratio 1) or ``"spring"``
  (MuJoCo's pull-only cable: a spatial tendon with spring length range ``[0, l_p]``, tension
  ``k (L - l_p)`` beyond ``l_p``, none below; ``cable_stiffness`` [N/m], ``cable_damping`` [N s/m]).
- ``payload``: ``"point"`` (a 3-cm sphere attached at its centre) or ``"box"`` (a cube of edge
  ``payload_size`` [m] whose attachment point is ``payload_attach`` [m] above its centre, so the
  cable's pull turns it).
- ``air_density`` [kg/m^3] and ``air_viscosity`` [Pa s]: MuJoCo's inertia-box fluid forces on every
  body (both 0: no air).
- ``arm_mount``: joint 1's position in the UAV frame from the UAV's centre of mass [m] (the
  authors' platform has it 1.9 cm below).
- ``integrator``: MuJoCo's integrator (``None``: the plant's default, Euler).

The options are fixed when a program is built (one program per option set): the cable's kind and
the air's presence change the MJX model's structure, and the values of a set are few. The
measurement keeps its meaning under every option: the swing angles and the cable length are of the
vector from the cable's attachment point on the payload to the hook.
"""

from __future__ import annotations

import math
from typing import NamedTuple

CABLES = ("constraint", "spring")
PAYLOADS = ("point", "box")
INTEGRATORS = ("Euler", "RK4", "implicit", "implicitfast")


class PlantOptions(NamedTuple):
    """Modeling choices of the tendon plant (module docstring); hashable, so a program key."""

    cable: str = "constraint"
    cable_stiffness: float = 500.0  # [N/m], spring cable only
    cable_damping: float = 0.0  # [N s/m], spring cable only
    payload: str = "point"
    payload_size: float = 0.06  # [m], box edge
    payload_attach: float = 0.0  # [m], attachment point above the payload's centre (box only)
    air_density: float = 0.0  # [kg/m^3]
    air_viscosity: float = 0.0  # [Pa s]
    arm_mount: tuple = (0.0, 0.0, 0.0)  # [m], joint 1 in the UAV frame from its centre of mass
    integrator: str | None = None

    @property
    def is_default(self) -> bool:
        """True when every choice is the tendon plant's of SPEC section 3."""
        return self == PlantOptions()

    @property
    def air(self) -> bool:
        return self.air_density > 0 or self.air_viscosity > 0

    @property
    def attach_offset(self) -> float:
        """Attachment point above the payload's centre [m] (0 for the point payload)."""
        return float(self.payload_attach) if self.payload == "box" else 0.0

    @property
    def mounted_off_centre(self) -> bool:
        return any(float(x) != 0.0 for x in self.arm_mount)

    def as_dict(self) -> dict:
        """The options as TOML/JSON-ready values (the manifest records them)."""
        d = self._asdict()
        d["arm_mount"] = [float(x) for x in self.arm_mount]
        if d["integrator"] is None:
            del d["integrator"]
        return d


# The authors' modeling choices (their model/uav_MW.xml, read in the fidelity issue's table):
# a 500 N/m spring cable without damping, a 6-cm box payload hung 3 cm above its centre, air at
# sea level, joint 1 1.9 cm below the platform's centre of mass, RK4 at 1 ms.
AUTHORS = PlantOptions(cable="spring", cable_stiffness=500.0, cable_damping=0.0, payload="box", payload_size=0.06,
                       payload_attach=0.03, air_density=1.225, air_viscosity=1.8e-5, arm_mount=(0.0, 0.0, -0.019),
                       integrator="RK4")

_FIELDS = set(PlantOptions._fields)


def from_table(table: dict, where: str = "plant") -> PlantOptions:
    """``PlantOptions`` from a spec's ``[plant]`` table; ``ValueError`` naming the field on bad input."""
    unknown = sorted(set(table) - _FIELDS)
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown option; choose from {', '.join(PlantOptions._fields)}")
    d = dict(table)

    def choice(name, allowed):
        if name in d and d[name] not in allowed:
            raise ValueError(f"{where}.{name}: {d[name]!r} is not one of {', '.join(allowed)}")

    choice("cable", CABLES)
    choice("payload", PAYLOADS)
    choice("integrator", INTEGRATORS)

    def number(name, positive: bool):
        if name not in d:
            return
        x = d[name]
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x < 0 \
                or (positive and x == 0):
            raise ValueError(f"{where}.{name}: must be a {'positive' if positive else 'non-negative'} "
                             f"finite number, got {x!r}")
        d[name] = float(x)

    number("cable_stiffness", True)
    number("payload_size", True)
    for name in ("cable_damping", "payload_attach", "air_density", "air_viscosity"):
        number(name, False)
    if "arm_mount" in d:
        m = d["arm_mount"]
        if not isinstance(m, (list, tuple)) or len(m) != 3 or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and abs(x) < 1.0
                for x in m):
            raise ValueError(f"{where}.arm_mount: must be three finite offsets under 1 m, got {m!r}")
        d["arm_mount"] = tuple(float(x) for x in m)
    opts = PlantOptions(**d)
    if opts.payload == "box" and opts.payload_attach > opts.payload_size / 2 + 1e-12:
        raise ValueError(f"{where}.payload_attach: {opts.payload_attach} m is outside the box "
                         f"(half its edge is {opts.payload_size / 2} m)")
    if opts.payload == "point" and opts.payload_attach:
        raise ValueError(f"{where}.payload_attach: the point payload is attached at its centre; "
                         f"set payload = \"box\" for an offset attachment")
    return opts
