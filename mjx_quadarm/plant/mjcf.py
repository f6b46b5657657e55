"""MJCF models of the two plants of SPEC section 3, built from the parameter pytrees as a
``mujoco.MjSpec`` (``build_spec``: MuJoCo's model editing API, models as data), compiled by
``compile_model``; ``build_mjcf`` is MuJoCo's own MJCF text of the spec (six significant digits:
for reading and the viewer; the checked-in ``models/`` are that text at the nominal parameters).
Values enter the spec rounded to 12 significant digits, as the MJCF text of the earlier builder
printed them, so the compiled models equal its models field by field.

- ``tendon`` (default, the paper's): the payload is a free body; the cable is a spatial tendon
  from the hook site to the payload site, limited to ``[0, l_p]``, so it can go slack.
- ``rigid``: the cable is a massless rod hinged at the hook (two hinges, y then x), the payload
  a point mass at its end. No joint-2 range constraint and no other constraint, so the plant is
  smooth and reverse-differentiable; ``|alpha2| > pi/3`` is reported as leaving the domain.

Body frames and joints follow SPEC section 1 exactly, so the 10-DOF model's kinematics map
onto MuJoCo's: UAV free joint at its centre of mass; joint 1 about body z at that point; link 1
along -z; joint 2 about link-1 y at the end of link 1; link 2 along -z; hook at its end.
Rotor thrusts act at four sites in the UAV's centre-of-mass plane (quad X layout), each with its
drag moment ``(k_m/k_f) * thrust`` about the body z axis, via the actuator gear.
"""

from __future__ import annotations

from enum import Enum
from pathlib import Path

import mujoco
import numpy as np

from mjx_quadarm.model.params import ActuatorParams, VehicleParams, nominal_params
from mjx_quadarm.plant.options import PlantOptions

# Inertia given to the rigid plant's point payload so MuJoCo accepts the body [kg m^2].
POINT_PAYLOAD_INERTIA = 1e-10
# Radius of the tendon plant's payload sphere; its rotation is decoupled from the cable [m].
PAYLOAD_RADIUS = 0.03
# Constraint reference of the cable limit [time constant s, damping ratio]; 2 dt is MuJoCo's floor.
CABLE_SOLREF = (0.002, 1.0)
CABLE_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)

# Rotor positions as multiples of arm_length/sqrt(2) and spin signs (+1: drag moment about +z).
ROTOR_XY = np.array([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]])
ROTOR_SPIN = np.array([1.0, -1.0, 1.0, -1.0])


class MJCFKind(str, Enum):
    """Which of the two MJX plants of SPEC section 3 an MJCF built here is for (the plants
    themselves are named in ``plant.registry``; the model plant and the user's MJCF have no MJCF
    built here)."""

    TENDON = "tendon"
    RIGID = "rigid"


def payload_sphere_inertia(mp) -> float:
    """Inertia of the tendon plant's payload sphere of mass ``mp`` [kg m^2]."""
    return 0.4 * mp * PAYLOAD_RADIUS**2


def payload_inertia(mp, options: PlantOptions | None = None):
    """Principal inertia (each axis) of the tendon plant's payload of mass ``mp`` [kg m^2]: the
    sphere's, or a cube's of edge ``options.payload_size`` (``m s^2 / 6``)."""
    if options is None or options.payload == "point":
        return payload_sphere_inertia(mp)
    return mp * float(options.payload_size) ** 2 / 6.0


def default_integrator(kind: MJCFKind | str) -> str:
    """MuJoCo integrator per plant: ``RK4`` for ``rigid``, ``Euler`` (MuJoCo's default) for ``tendon``.

    The rigid plant validates the analytic model and drives gradient tuning, where accuracy and
    smoothness matter: at 1 kHz, semi-implicit Euler drifts about 9 mm in 2 s from the exact
    solution on a random state, RK4 0.3 um (measured, ``tests/test_model_vs_mujoco.py``).
    The tendon plant, with its unilateral cable constraint, keeps MuJoCo's default Euler.
    """
    return "RK4" if MJCFKind(kind) is MJCFKind.RIGID else "Euler"


def _r(x) -> float:
    """A value as the model carries it: rounded to 12 significant digits (what the MJCF text of
    ``build_mjcf`` prints and MuJoCo reads back), so the spec and its text compile alike."""
    return float(f"{float(x):.12g}")


def _rs(xs) -> list:
    return [_r(x) for x in np.ravel(xs)]


def build_spec(kind: MJCFKind | str, vehicle: VehicleParams, act: ActuatorParams,
               integrator: str | None = None, options: PlantOptions | None = None) -> mujoco.MjSpec:
    """The ``mujoco.MjSpec`` of one plant, with ``vehicle`` and ``act`` parameters baked in, and the
    tendon plant's modeling choices ``options`` (``plant.options``; default options: the default plant).

    The start configuration is hover at the origin with the arm and cable vertical.
    """
    try:
        kind = MJCFKind(kind)
    except ValueError:
        raise ValueError(f"plant: the {str(kind)!r} plant has no MJCF built here (plant.model_plant, "
                         f"plant.user_plant)") from None
    opts = options or PlantOptions()
    if kind is not MJCFKind.TENDON and not opts.is_default:
        raise ValueError(f"plant: options are the tendon plant's; the {kind.value} plant takes none")
    integrator = integrator or opts.integrator or default_integrator(kind)
    v = vehicle
    d = act.arm_length / np.sqrt(2.0)
    c = act.km / act.kf
    t_max = act.kf * act.omega_max**2 * (1 + 1e-9)  # the mixer's bound; viewer sliders use it
    t_j = float(act.tau_joint_max)
    l1, l2, lp = float(v.l1), float(v.l2), float(v.lp)
    G, J = mujoco.mjtGeom, mujoco.mjtJoint

    s = mujoco.MjSpec()
    s.modelname = f"quadarm_{kind.value}"
    s.compiler.degree = False
    s.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    s.compiler.autolimits = True
    s.option.timestep = _r(act.dt)
    s.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
    s.option.gravity = [0.0, 0.0, _r(-float(v.g))]
    if opts.air:
        s.option.density, s.option.viscosity = _r(opts.air_density), _r(opts.air_viscosity)
    s.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    s.default.geom.contype = s.default.geom.conaffinity = 0
    s.visual.global_.offwidth, s.visual.global_.offheight = 1280, 960
    s.worldbody.add_light(pos=[0, 0, 6], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)

    def inertial(body, ipos, mass, diag):
        body.explicitinertial = True
        body.ipos, body.mass, body.inertia = _rs(ipos), _r(mass), _rs(diag)

    def capsule(body, fromto, radius, rgba):
        body.add_geom(type=G.mjGEOM_CAPSULE, fromto=_rs(fromto), size=[radius, 0, 0], rgba=rgba)

    uav = s.worldbody.add_body(name="uav", pos=[0, 0, 0])
    uav.add_freejoint(name="uav_free")
    inertial(uav, [0, 0, 0], v.m0, v.I0)
    uav.add_geom(type=G.mjGEOM_BOX, size=[0.08, 0.08, 0.02], rgba=[.3, .3, .3, 1])
    capsule(uav, [-d, -d, 0, d, d, 0], 0.008, [.3, .3, .3, 1])
    capsule(uav, [-d, d, 0, d, -d, 0], 0.008, [.3, .3, .3, 1])
    for i, (x, y) in enumerate(ROTOR_XY):
        uav.add_site(name=f"rotor{i}", pos=_rs([d * x, d * y, 0]), size=[0.06, 0.005, 0.005], type=G.mjGEOM_CYLINDER,
                     rgba=[.2, .2, .8, .5])
    link1 = uav.add_body(name="link1", pos=_rs(opts.arm_mount))
    link1.add_joint(name="alpha1", type=J.mjJNT_HINGE, axis=[0, 0, 1])
    inertial(link1, [0, 0, -l1 / 2], v.m1, v.I1)
    capsule(link1, [0, 0, 0, 0, 0, -l1], 0.01, [.1, .6, .1, 1])
    link2 = link1.add_body(name="link2", pos=[0, 0, _r(-l1)])
    a2 = link2.add_joint(name="alpha2", type=J.mjJNT_HINGE, axis=[0, 1, 0])
    inertial(link2, [0, 0, -l2 / 2], v.m2, v.I2)
    capsule(link2, [0, 0, 0, 0, 0, -l2], 0.008, [.1, .8, .4, 1])
    link2.add_site(name="hook", pos=[0, 0, _r(-l2)], size=[0.008, 0.005, 0.005])
    if kind is MJCFKind.RIGID:
        a2.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        pay = link2.add_body(name="payload", pos=[0, 0, _r(-l2)])
        pay.add_joint(name="swing_y", type=J.mjJNT_HINGE, axis=[0, 1, 0])
        pay.add_joint(name="swing_x", type=J.mjJNT_HINGE, axis=[1, 0, 0])
        inertial(pay, [0, 0, -lp], v.mp, [POINT_PAYLOAD_INERTIA] * 3)
        capsule(pay, [0, 0, 0, 0, 0, -lp], 0.003, [.8, .1, .1, 1])
        pay.add_geom(type=G.mjGEOM_SPHERE, pos=[0, 0, _r(-lp)], size=[PAYLOAD_RADIUS, 0, 0], rgba=[.9, .6, .1, 1])
        pay.add_site(name="payload", pos=[0, 0, _r(-lp)], size=[0.01, 0.005, 0.005])
    else:
        a2.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        a2.range = [_r(-float(act.alpha2_max)), _r(float(act.alpha2_max))]
        ip = payload_inertia(float(v.mp), opts)
        attach = opts.attach_offset
        mx, my, mz = (float(x) for x in opts.arm_mount)
        pay = s.worldbody.add_body(name="payload", pos=_rs([mx, my, mz - (l1 + l2 + lp) - attach]))
        pay.add_freejoint(name="payload_free")
        inertial(pay, [0, 0, 0], v.mp, [ip] * 3)
        if opts.payload == "box":
            pay.add_geom(type=G.mjGEOM_BOX, size=_rs([opts.payload_size / 2] * 3), rgba=[.9, .6, .1, 1])
        else:
            pay.add_geom(type=G.mjGEOM_SPHERE, size=[PAYLOAD_RADIUS, 0, 0], rgba=[.9, .6, .1, 1])
        pay.add_site(name="payload", pos=[0, 0, _r(attach)], size=[0.01, 0.005, 0.005])
        cable = s.add_tendon(name="cable", width=0.003, rgba=[.8, .1, .1, 1])
        if opts.cable == "spring":  # MuJoCo's pull-only cable: a spring beyond l_p, nothing below
            cable.stiffness = [_r(opts.cable_stiffness), *list(cable.stiffness)[1:]]
            cable.damping = [_r(opts.cable_damping), *list(cable.damping)[1:]]
            cable.springlength = [0.0, _r(lp)]
        else:
            cable.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            cable.range = [0.0, _r(lp)]
            cable.solref_limit, cable.solimp_limit = list(CABLE_SOLREF), list(CABLE_SOLIMP)
        cable.wrap_site("hook")
        cable.wrap_site("payload")
    for i in range(4):
        rotor = s.add_actuator(name=f"rotor{i}", target=f"rotor{i}", trntype=mujoco.mjtTrn.mjTRN_SITE,
                               gear=[0, 0, 1, 0, 0, _r(ROTOR_SPIN[i] * c)], ctrlrange=[0.0, _r(t_max)])
        rotor.set_to_motor()
    for name, joint in (("tau_a1", "alpha1"), ("tau_a2", "alpha2")):
        arm = s.add_actuator(name=name, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT, gear=[1, 0, 0, 0, 0, 0],
                             ctrlrange=[_r(-t_j), _r(t_j)])
        arm.set_to_motor()
    return s


def build_mjcf(kind: MJCFKind | str, vehicle: VehicleParams, act: ActuatorParams,
               integrator: str | None = None, options: PlantOptions | None = None) -> str:
    """MJCF text of one plant (``build_spec``'s, as MuJoCo writes it)."""
    return build_spec(kind, vehicle, act, integrator, options).to_xml()


def compile_model(kind: MJCFKind | str, vehicle: VehicleParams, act: ActuatorParams,
                  integrator: str | None = None, options: PlantOptions | None = None):
    """Compiled ``mujoco.MjModel`` of a plant (MuJoCo C side)."""
    return build_spec(kind, vehicle, act, integrator, options).compile()


def example_path(kind: MJCFKind | str):
    """Path of the checked-in example model of a plant (nominal parameters)."""
    return Path(__file__).parent / "models" / f"quadarm_{MJCFKind(kind).value}.xml"


def write_examples() -> list:
    """Regenerate the checked-in example models from the nominal parameters."""
    p = nominal_params()
    paths = []
    for kind in MJCFKind:
        path = example_path(kind)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(build_mjcf(kind, p.vehicle, p.actuator))
        paths.append(path)
    return paths


if __name__ == "__main__":
    for _p in write_examples():
        print(_p)
