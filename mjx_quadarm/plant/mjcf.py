"""MJCF models of the two plants of SPEC section 3, built from the parameter pytrees.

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


def _vec(a) -> str:
    return " ".join(f"{float(x):.12g}" for x in np.ravel(a))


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


def build_mjcf(kind: MJCFKind | str, vehicle: VehicleParams, act: ActuatorParams,
               integrator: str | None = None, options: PlantOptions | None = None) -> str:
    """MJCF text of one plant, with ``vehicle`` and ``act`` parameters baked in, and the tendon
    plant's modeling choices ``options`` (``plant.options``; default options: the same text).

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
    rotors = "\n".join(
        f'      <site name="rotor{i}" pos="{_vec([d * x, d * y, 0])}" size="0.06 0.005" type="cylinder" rgba=".2 .2 .8 .5"/>'
        for i, (x, y) in enumerate(ROTOR_XY)
    )
    rotor_act = "\n".join(
        f'    <motor name="rotor{i}" site="rotor{i}" gear="0 0 1 0 0 {ROTOR_SPIN[i] * c:.12g}" ctrlrange="0 {t_max:.12g}"/>'
        for i in range(4)
    )
    l1, l2, lp = float(v.l1), float(v.l2), float(v.lp)
    air = (f' density="{float(opts.air_density):.12g}" viscosity="{float(opts.air_viscosity):.12g}"'
           if opts.air else "")
    mount = _vec(opts.arm_mount)
    if kind is MJCFKind.RIGID:
        a2_range = 'limited="false"'
        payload_in_arm = f"""
          <body name="payload" pos="0 0 {-l2:.12g}">
            <joint name="swing_y" type="hinge" axis="0 1 0"/>
            <joint name="swing_x" type="hinge" axis="1 0 0"/>
            <inertial pos="0 0 {-lp:.12g}" mass="{float(v.mp):.12g}" diaginertia="{_vec([POINT_PAYLOAD_INERTIA] * 3)}"/>
            <geom type="capsule" fromto="0 0 0 0 0 {-lp:.12g}" size="0.003" rgba=".8 .1 .1 1"/>
            <geom type="sphere" pos="0 0 {-lp:.12g}" size="{PAYLOAD_RADIUS}" rgba=".9 .6 .1 1"/>
            <site name="payload" pos="0 0 {-lp:.12g}" size="0.01"/>
          </body>"""
        payload_free = ""
        tendon = ""
    else:
        a2_range = f'limited="true" range="{-float(act.alpha2_max):.12g} {float(act.alpha2_max):.12g}"'
        payload_in_arm = ""
        ip = payload_inertia(float(v.mp), opts)
        attach = opts.attach_offset
        mx, my, mz = (float(x) for x in opts.arm_mount)
        if opts.payload == "box":
            shape = f'type="box" size="{_vec([opts.payload_size / 2] * 3)}"'
        else:
            shape = f'type="sphere" size="{PAYLOAD_RADIUS}"'
        payload_free = f"""
    <body name="payload" pos="{_vec([mx, my, mz - (l1 + l2 + lp) - attach])}">
      <freejoint name="payload_free"/>
      <inertial pos="0 0 0" mass="{float(v.mp):.12g}" diaginertia="{_vec([ip] * 3)}"/>
      <geom {shape} rgba=".9 .6 .1 1"/>
      <site name="payload" pos="0 0 {attach:.12g}" size="0.01"/>
    </body>"""
        if opts.cable == "spring":  # MuJoCo's pull-only cable: a spring beyond l_p, nothing below
            cable = (f'stiffness="{float(opts.cable_stiffness):.12g}" damping="{float(opts.cable_damping):.12g}" '
                     f'springlength="0 {lp:.12g}" width="0.003" rgba=".8 .1 .1 1"')
        else:
            cable = (f'limited="true" range="0 {lp:.12g}" width="0.003" rgba=".8 .1 .1 1"\n'
                     f'             solreflimit="{_vec(CABLE_SOLREF)}" solimplimit="{_vec(CABLE_SOLIMP)}"')
        tendon = f"""
  <tendon>
    <spatial name="cable" {cable}>
      <site site="hook"/>
      <site site="payload"/>
    </spatial>
  </tendon>"""
    return f"""<mujoco model="quadarm_{kind.value}">
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{float(act.dt):.12g}" integrator="{integrator}" gravity="0 0 {-float(v.g):.12g}"{air}>
    <flag contact="disable"/>
  </option>
  <default>
    <geom contype="0" conaffinity="0"/>
  </default>
  <visual><global offwidth="1280" offheight="960"/></visual>
  <worldbody>
    <light pos="0 0 6" dir="0 0 -1" directional="true"/>
    <body name="uav" pos="0 0 0">
      <freejoint name="uav_free"/>
      <inertial pos="0 0 0" mass="{float(v.m0):.12g}" diaginertia="{_vec(v.I0)}"/>
      <geom type="box" size="0.08 0.08 0.02" rgba=".3 .3 .3 1"/>
      <geom type="capsule" fromto="{_vec([-d, -d, 0, d, d, 0])}" size="0.008" rgba=".3 .3 .3 1"/>
      <geom type="capsule" fromto="{_vec([-d, d, 0, d, -d, 0])}" size="0.008" rgba=".3 .3 .3 1"/>
{rotors}
      <body name="link1" pos="{mount}">
        <joint name="alpha1" type="hinge" axis="0 0 1"/>
        <inertial pos="0 0 {-l1 / 2:.12g}" mass="{float(v.m1):.12g}" diaginertia="{_vec(v.I1)}"/>
        <geom type="capsule" fromto="0 0 0 0 0 {-l1:.12g}" size="0.01" rgba=".1 .6 .1 1"/>
        <body name="link2" pos="0 0 {-l1:.12g}">
          <joint name="alpha2" type="hinge" axis="0 1 0" {a2_range}/>
          <inertial pos="0 0 {-l2 / 2:.12g}" mass="{float(v.m2):.12g}" diaginertia="{_vec(v.I2)}"/>
          <geom type="capsule" fromto="0 0 0 0 0 {-l2:.12g}" size="0.008" rgba=".1 .8 .4 1"/>
          <site name="hook" pos="0 0 {-l2:.12g}" size="0.008"/>{payload_in_arm}
        </body>
      </body>
    </body>{payload_free}
  </worldbody>{tendon}
  <actuator>
{rotor_act}
    <motor name="tau_a1" joint="alpha1" gear="1" ctrlrange="{-t_j:.12g} {t_j:.12g}"/>
    <motor name="tau_a2" joint="alpha2" gear="1" ctrlrange="{-t_j:.12g} {t_j:.12g}"/>
  </actuator>
</mujoco>
"""


def compile_model(kind: MJCFKind | str, vehicle: VehicleParams, act: ActuatorParams,
                  integrator: str | None = None, options: PlantOptions | None = None):
    """Compiled ``mujoco.MjModel`` of a plant (MuJoCo C side)."""
    return mujoco.MjModel.from_xml_string(build_mjcf(kind, vehicle, act, integrator, options))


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
