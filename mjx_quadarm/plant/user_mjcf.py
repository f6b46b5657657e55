"""A vehicle from the user's own MJCF file: what of it the engine needs, found through a map and
checked at load (SPEC section 3's frames and rotor order).

A spec names the file (``[plant] mjcf = "vehicle.xml"``) and maps its parts (``[plant.map]``):

- ``base``: the floating platform's body (it must have a free joint);
- ``arm_joints``: the two arm hinges, joint 1 about z, then joint 2 about y (in their bodies' frames);
- ``payload``: the payload's body (a free joint); ``attachment``: the cable's site on it;
- ``hook``: the cable's site on the arm (on joint 2's body or below it);
- ``rotors``: the four rotor actuators in our rotor order (front-left, rear-left, rear-right,
  front-right: ``mjcf.ROTOR_XY``), each a motor on a site whose gear is ``(0, 0, thrust, 0, 0,
  ±yaw)``: thrust per control unit [N] and drag moment per control unit [N m], the yaw signs
  ``+, -, +, -`` (``mjcf.ROTOR_SPIN``);
- ``arm_actuators``: the two arm motors on ``arm_joints``, in that order (torque per control unit
  = the gear [N m]).

``load(path, vehicle_map)`` compiles the file with MuJoCo and returns a ``UserModel``; every
problem is a ``ValueError`` of one line naming the map entry (``plant.map.rotors[2]: ...``).
``plant_model(user, contacts)`` is the plant's own copy of it: with contacts off, no geom can
collide and the file's ``<pair>``s are dropped (MJX refuses a pair it has no collision function for,
a cylinder against a mesh say, even with MuJoCo's contact flag off); with contacts on, such a
pair is one line naming both geoms (``unsupported_pair``).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

from mjx_quadarm.plant.mjcf import ROTOR_SPIN, ROTOR_XY

_ORDER = "front-left, rear-left, rear-right, front-right"
_NAMES = _ORDER.split(", ")


class VehicleMap(NamedTuple):
    """Names in the user's MJCF of the parts the engine needs (module docstring)."""

    base: str
    arm_joints: tuple
    payload: str
    attachment: str
    hook: str
    rotors: tuple
    arm_actuators: tuple


class UserModel(NamedTuple):
    """A loaded, checked user MJCF: the MuJoCo model and the ids and gears of the mapped parts."""

    mj_model: object
    vehicle_map: VehicleMap
    body_base: int
    body_payload: int
    joint_arm: np.ndarray  # (2,) joint ids
    qpos_arm: np.ndarray  # (2,) their qpos addresses
    site_attachment: int
    site_hook: int
    actuator_rotors: np.ndarray  # (4,)
    actuator_arm: np.ndarray  # (2,)
    thrust_gear: np.ndarray  # (4,) [N per control unit]
    yaw_gear: np.ndarray  # (4,) [N m per control unit], signed
    arm_gear: np.ndarray  # (2,) [N m per control unit]
    path: str = ""  # the file it was compiled from


def parse_map(table, where: str = "plant.map") -> VehicleMap:
    """``VehicleMap`` from a spec's ``[plant.map]`` table; ``ValueError`` naming the entry."""
    if not isinstance(table, dict):
        raise ValueError(f"{where}: must be a table naming {', '.join(VehicleMap._fields)}")
    unknown = sorted(set(table) - set(VehicleMap._fields))
    if unknown:
        raise ValueError(f"{where}.{unknown[0]}: unknown entry; the map names {', '.join(VehicleMap._fields)}")
    missing = [k for k in VehicleMap._fields if k not in table]
    if missing:
        raise ValueError(f"{where}.{missing[0]}: missing (the map names {', '.join(VehicleMap._fields)})")
    sizes = {"arm_joints": 2, "rotors": 4, "arm_actuators": 2}
    out = {}
    for k in VehicleMap._fields:
        v = table[k]
        if k in sizes:
            if not isinstance(v, list) or len(v) != sizes[k] or not all(isinstance(x, str) and x for x in v):
                raise ValueError(f"{where}.{k}: must be a list of {sizes[k]} names, got {v!r}")
            out[k] = tuple(v)
        else:
            if not isinstance(v, str) or not v:
                raise ValueError(f"{where}.{k}: must be a name, got {v!r}")
            out[k] = v
    return VehicleMap(**out)


def _id(m, obj, name: str, where: str, what: str) -> int:
    i = mujoco.mj_name2id(m, obj, name)
    if i < 0:
        raise ValueError(f"{where}: the model has no {what} named {name!r}")
    return i


def _free_joint(m, body: int, where: str, name: str) -> None:
    n, adr = m.body_jntnum[body], m.body_jntadr[body]
    if n < 1 or m.jnt_type[adr] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError(f"{where}: body {name!r} has no free joint (it must float)")


def under(m, body: int, ancestor: int) -> bool:
    """Whether ``body`` is ``ancestor`` or in its tree (every body is in the world's, id 0)."""
    while body > 0:
        if body == ancestor:
            return True
        body = m.body_parentid[body]
    return ancestor == 0


def _motor(m, a: int, where: str, name: str, trn) -> None:
    if (m.actuator_dyntype[a] != mujoco.mjtDyn.mjDYN_NONE or m.actuator_gaintype[a] != mujoco.mjtGain.mjGAIN_FIXED
            or m.actuator_biastype[a] != mujoco.mjtBias.mjBIAS_NONE or m.actuator_gainprm[a, 0] != 1.0):
        raise ValueError(f"{where}: actuator {name!r} is not a motor (force = gear x control)")
    if m.actuator_trntype[a] != trn:
        kind = "a site" if trn == mujoco.mjtTrn.mjTRN_SITE else "a joint"
        raise ValueError(f"{where}: actuator {name!r} does not act on {kind}")


def load(path: str | Path, vehicle_map: VehicleMap, where: str = "plant") -> UserModel:
    """Compile ``path`` and check the mapped parts (module docstring); ``ValueError`` of one line."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{where}.mjcf: no file {str(path)!r}")
    try:
        m = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as e:
        raise ValueError(f"{where}.mjcf: MuJoCo cannot load {str(path)!r}: {str(e).splitlines()[0]}") from None
    vm, w = vehicle_map, f"{where}.map"
    B, J, S, A = mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_ACTUATOR
    base = _id(m, B, vm.base, f"{w}.base", "body")
    _free_joint(m, base, f"{w}.base", vm.base)
    payload = _id(m, B, vm.payload, f"{w}.payload", "body")
    _free_joint(m, payload, f"{w}.payload", vm.payload)
    if under(m, payload, base):
        raise ValueError(f"{w}.payload: body {vm.payload!r} is part of the base's tree; it hangs on the cable")
    joints = []
    for i, (name, axis) in enumerate(zip(vm.arm_joints, ("z", "y"))):
        j = _id(m, J, name, f"{w}.arm_joints[{i}]", "joint")
        if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"{w}.arm_joints[{i}]: joint {name!r} is not a hinge")
        want = np.eye(3)[{"z": 2, "y": 1}[axis]]
        if not np.allclose(m.jnt_axis[j], want, atol=1e-9):
            raise ValueError(f"{w}.arm_joints[{i}]: joint {name!r} turns about {m.jnt_axis[j].tolist()}; joint "
                             f"{i + 1} turns about {axis}")
        joints.append(j)
    if m.body_parentid[m.jnt_bodyid[joints[0]]] != base:
        raise ValueError(f"{w}.arm_joints[0]: joint {vm.arm_joints[0]!r} is not on a body attached to the base")
    if m.body_parentid[m.jnt_bodyid[joints[1]]] != m.jnt_bodyid[joints[0]]:
        raise ValueError(f"{w}.arm_joints[1]: joint {vm.arm_joints[1]!r} is not on the body after joint 1's")
    attach = _id(m, S, vm.attachment, f"{w}.attachment", "site")
    if m.site_bodyid[attach] != payload:
        raise ValueError(f"{w}.attachment: site {vm.attachment!r} is not on the payload body {vm.payload!r}")
    hook = _id(m, S, vm.hook, f"{w}.hook", "site")
    if not under(m, m.site_bodyid[hook], m.jnt_bodyid[joints[1]]):
        raise ValueError(f"{w}.hook: site {vm.hook!r} is not on joint 2's body or below it")
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)  # at qpos0: where the rotor sites sit in the base's frame
    R_base = d.xmat[base].reshape(3, 3)
    rotors = []
    for i, name in enumerate(vm.rotors):
        a = _id(m, A, name, f"{w}.rotors[{i}]", "actuator")
        _motor(m, a, f"{w}.rotors[{i}]", name, mujoco.mjtTrn.mjTRN_SITE)
        g = m.actuator_gear[a]
        if not (g[2] > 0 and np.allclose(g[[0, 1, 3, 4]], 0.0)):
            raise ValueError(f"{w}.rotors[{i}]: actuator {name!r} has gear {g.tolist()}; a rotor's is "
                             f"(0, 0, thrust > 0, 0, 0, yaw)")
        if not under(m, m.site_bodyid[m.actuator_trnid[a, 0]], base):
            raise ValueError(f"{w}.rotors[{i}]: actuator {name!r} acts on a site outside the base's tree")
        xy = (R_base.T @ (d.site_xpos[m.actuator_trnid[a, 0]] - d.xpos[base]))[:2]
        if not np.array_equal(np.sign(xy), ROTOR_XY[i]):
            where_xy = ", ".join(f"{'+' if v > 0 else '-' if v < 0 else '0'}{c}" for v, c in zip(xy, "xy"))
            raise ValueError(f"{w}.rotors[{i}]: actuator {name!r} sits at ({where_xy}) of the base; rotor {i + 1} "
                             f"of our order ({_ORDER}) is the {_NAMES[i]} one")
        rotors.append(a)
    yaw = m.actuator_gear[rotors, 5]
    if not np.array_equal(np.sign(yaw), ROTOR_SPIN):
        signs = ", ".join("+" if s > 0 else "-" if s < 0 else "0" for s in np.sign(yaw))
        raise ValueError(f"{w}.rotors: the yaw gears' signs are {signs}; in our rotor order ({_ORDER}) they "
                         f"alternate +, -, +, -")
    arm = []
    for i, name in enumerate(vm.arm_actuators):
        a = _id(m, A, name, f"{w}.arm_actuators[{i}]", "actuator")
        _motor(m, a, f"{w}.arm_actuators[{i}]", name, mujoco.mjtTrn.mjTRN_JOINT)
        if m.actuator_trnid[a, 0] != joints[i]:
            raise ValueError(f"{w}.arm_actuators[{i}]: actuator {name!r} does not drive {vm.arm_joints[i]!r}")
        arm.append(a)
    return UserModel(m, vm, base, payload, np.asarray(joints), m.jnt_qposadr[joints], attach, hook,
                     np.asarray(rotors), np.asarray(arm), m.actuator_gear[rotors, 2].copy(), yaw.copy(),
                     m.actuator_gear[arm, 0].copy(), str(path))


def plant_model(user: UserModel, contacts: bool, where: str = "plant"):
    """The plant's own copy of ``user.mj_model`` (the caller's is left as it is): with contacts off,
    MuJoCo's contact flag off, every geom's ``contype`` and ``conaffinity`` 0 and the file's
    ``<pair>``s dropped (recompiled from ``user.path`` without them: a compiled model cannot lose
    them); with contacts on, a ``ValueError`` naming the first pair MJX cannot collide."""
    m = user.mj_model
    if not contacts and m.npair:
        if not user.path:
            raise ValueError(f"{where}.mjcf: the model has <pair> elements and no file to drop them from")
        spec = mujoco.MjSpec.from_file(user.path)
        for pair in list(spec.pairs):
            spec.delete(pair)
        m = spec.compile()
    else:
        m = copy.deepcopy(m)
    if not contacts:
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        m.geom_contype[:] = 0
        m.geom_conaffinity[:] = 0
    else:
        check_contacts(m, where)
    return m


def check_contacts(m, where: str = "plant") -> None:
    """A ``ValueError`` of one line naming the first pair of geoms MJX cannot collide, if any."""
    bad = unsupported_pair(m)
    if bad is not None:
        raise ValueError(f"{where}.contacts: MJX cannot collide {bad[0]} with {bad[1]}; set [plant] contacts = "
                         f"false, or contype=\"0\" conaffinity=\"0\" on one of them")


def _geom_label(m, g: int) -> str:
    name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
    kind = mujoco.mjtGeom(m.geom_type[g]).name.removeprefix("mjGEOM_").lower()
    body = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g]) or f"body {m.geom_bodyid[g]}"
    return f"geom {name!r} ({kind})" if name else f"the {kind} geom {g} of {body!r}"


def unsupported_pair(m):
    """The first pair of geoms that may collide in ``m`` (MJX's own enumeration: explicit ``<pair>``s,
    then ``contype``/``conaffinity`` matches) with no MJX collision function, as two labels; or None.

    MJX has no public API for this; its private ``collision_driver`` is what ``mjx.put_model`` runs."""
    from mujoco.mjx._src import collision_driver  # noqa: PLC0415  (private: see the docstring)

    for g1, g2, _ in collision_driver.geom_pairs(m):
        if not collision_driver.has_collision_fn(m.geom_type[g1], m.geom_type[g2]):
            return _geom_label(m, g1), _geom_label(m, g2)
    return None
