"""A plant from the user's own MJCF (``plant = "mjcf"``): MJX on the user's model, with the same
mixer, rotor and joint lags, measurement and interface as the built-in plants (SPEC section 3).

The model and its map are loaded and checked by ``user_mjcf.load``. What the plant adds:

- **Control**: the mixer's rotor thrusts [N] and arm torques [N m] (after the lags) become the
  mapped actuators' controls through their gears (thrust / thrust gear, torque / arm gear); MuJoCo
  applies the file's control ranges, and the yaw moment is the file's (its yaw gear per thrust gear,
  whatever the mixer assumed: a model error the laws meet, as on a real vehicle).
- **Measurement** (``measure``): the 10-DOF ``(q, q_dot)`` of SPEC section 1 from ``qpos``:
  the platform's centre of mass (the base's tree without the arm), ZYX Euler angles of the base,
  the two arm joints, and the swing angles of the vector from the cable's attachment site to the
  hook site (MJX's kinematics); rates as the exact time derivative of that map (``jax.jvp`` along
  ``qpos``'s rate: free joints' linear velocity and quaternion rate ``q x (0, w_body) / 2``).
- **Rows' parameters** (``model``): the row's payload mass and cable length (the spring's rest
  length or the limit of the tendon that joins hook and attachment), the Monte-Carlo masses as
  ratios to Table 3's (platform bodies with ``m0``, joint 1's bodies with ``m1``, joint 2's with
  ``m2``; each body's inertia with its mass; the drawn inertia factors are not applied: the user's
  bodies have their own frames), gravity and the arm's torque limit.
- Contacts are off unless the spec asks (``[plant] contacts = true``): the plant flies its own copy
  of the file's model in which no geom collides (``user_mjcf.plant_model``), so any file MuJoCo
  loads flies, meshes and cylinders included; the integrator, timestep and solver are the file's
  (the timestep must be the loop's 1 ms) unless the spec sets them, on that copy.

Start states: ``init(params, q, q_dot)`` puts the base where the 10-DOF state's centre of mass
and attitude say, the arm at its angles, the payload (unturned) with its attachment point ``l_p``
from the hook along the swing direction, rotor hinges at rest.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_quadarm.model import kinematics as kin
from mjx_quadarm.model.params import PlantParams, nominal_vehicle
from mjx_quadarm.plant import actuators
from mjx_quadarm.plant._mjx import mjx
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.plant import user_mjcf
from mjx_quadarm.plant.mjx_plant import MJXPlant, PlantState, SolverConfig, local_device
from mjx_quadarm.plant.user_mjcf import UserModel, plant_model, under

_TABLE3 = nominal_vehicle()


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


USER_KEYS = ("mjcf", "contacts", "map")  # the [plant] keys of the mjcf plant


@dataclass(frozen=True)
class UserConfig(SolverConfig):
    """The mjcf plant's settings: the solver's (``SolverConfig``; ``None``: the file's), the file
    (``mjcf``), its map (``vehicle_map``) and whether contacts act (``contacts``); ``load`` compiles
    and checks the file (``user``, ``user_mjcf.load``) and hashes it (``sha256``, in the spec's hash)."""

    mjcf: str | None = None
    vehicle_map: user_mjcf.VehicleMap | None = None
    contacts: bool = False
    sha256: str | None = None
    user: UserModel | None = field(default=None, compare=False, repr=False)

    @classmethod
    def from_spec(cls, plant_table: dict, sweep_table: dict, source: str, plant: str) -> UserConfig:
        """``[plant] mjcf`` (relative to the spec), ``contacts`` and ``[plant.map]`` (data only)."""
        for k in plant_table:
            if k not in USER_KEYS:
                raise SpecError(f"plant.{k}: the mjcf plant's modeling choices are its file's; its [plant] keys "
                                f"are {', '.join(USER_KEYS)}")
        if "mjcf" not in plant_table or not isinstance(plant_table["mjcf"], str):
            raise SpecError("plant.mjcf: sweep.plant = \"mjcf\" needs the path of your MJCF file (relative to the spec)")
        path = Path(plant_table["mjcf"])
        if not path.is_absolute() and source != "<string>":
            path = Path(source).parent / path
        contacts = plant_table.get("contacts", False)
        if not isinstance(contacts, bool):
            raise SpecError(f"plant.contacts: must be true or false, got {contacts!r}")
        try:
            vehicle_map = user_mjcf.parse_map(plant_table.get("map"), "plant.map")
        except ValueError as e:
            raise SpecError(str(e)) from None
        return cls(**cls._solver(sweep_table), mjcf=str(path), vehicle_map=vehicle_map, contacts=contacts)

    @property
    def needs_files(self) -> bool:
        return True

    def load(self) -> UserConfig:
        """The file compiled and checked against its map (and contacts, when they act), and hashed."""
        if self.user is not None:
            return self
        path = Path(self.mjcf)
        user = user_mjcf.load(path, self.vehicle_map)
        if self.contacts:
            user_mjcf.check_contacts(user.mj_model)
        return replace(self, sha256=hashlib.sha256(path.read_bytes()).hexdigest(), user=user)

    @classmethod
    def of_model(cls, user: UserModel, contacts: bool = False, **solver) -> UserConfig:
        """The config of a model loaded already (``user_mjcf.load``)."""
        return cls(**solver, vehicle_map=user.vehicle_map, contacts=contacts, user=user)

    def hashed(self) -> dict:
        if self.sha256 is None:
            raise RuntimeError("plant.mjcf: the file is not read yet (UserConfig.load)")
        return {"mjcf": {"sha256": self.sha256, "map": self.vehicle_map._asdict(), "contacts": self.contacts}}


class UserPlant(MJXPlant):
    """The plant of a user's MJCF (module docstring); ``plant.interface.Plant``."""

    name = "mjcf"

    def __init__(self, config: UserConfig, nominal: PlantParams | None = None):
        if config.user is None:
            if config.mjcf is None:
                raise ValueError("plant: the mjcf plant needs a file and its map ([plant] mjcf and [plant.map])")
            config = config.load()
        self.config = config
        user, contacts, integrator = config.user, config.contacts, config.integrator
        solver_iterations, ls_iterations = config.solver_iterations, config.ls_iterations
        self.user = user
        self.body_uav = user.body_base  # the body gusts push
        self.site_hook, self.site_payload = user.site_hook, user.site_attachment  # the cable's two ends
        if abs(float(user.mj_model.opt.timestep) - 1e-3) > 1e-12:
            raise ValueError(f"plant.mjcf: the file's timestep is {user.mj_model.opt.timestep} s; the loop runs at "
                             f"0.001 s")
        m = plant_model(user, contacts)  # a copy: the caller's model is left as it is
        if integrator is not None:
            m.opt.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{integrator.upper()}")
        if solver_iterations is not None:
            m.opt.iterations = int(solver_iterations)
        if ls_iterations is not None:
            m.opt.ls_iterations = int(ls_iterations)
        self.mj_model = m
        u = user
        link1 = m.jnt_bodyid[u.joint_arm[0]]
        link2 = m.jnt_bodyid[u.joint_arm[1]]
        bodies = range(1, m.nbody)
        self.bodies_platform = np.array([b for b in bodies if under(m, b, u.body_base) and not under(m, b, link1)])
        self.bodies_link1 = np.array([b for b in bodies if under(m, b, link1) and not under(m, b, link2)])
        self.bodies_link2 = np.array([b for b in bodies if under(m, b, link2)])
        self.bodies_payload = np.array([b for b in bodies if under(m, b, u.body_payload)])
        self.mass_payload = float(m.body_mass[self.bodies_payload].sum())
        self.cable = self._find_cable()
        self.cable_spring = bool(m.tendon_lengthspring[self.cable, 0] == 0 and m.tendon_lengthspring[self.cable, 1] > 0)
        if not self.cable_spring and not m.tendon_limited[self.cable]:
            raise ValueError("plant.mjcf: the tendon from hook to attachment is neither limited (an inextensible "
                             "cable) nor a spring with springlength \"0 L\" (a pull-only cable)")
        jnt_free = lambda b: m.body_jntadr[b]  # noqa: E731  (the free joint is the body's first: user_mjcf checks it)
        self.qadr_base, self.dadr_base = m.jnt_qposadr[jnt_free(u.body_base)], m.jnt_dofadr[jnt_free(u.body_base)]
        self.qadr_payload = m.jnt_qposadr[jnt_free(u.body_payload)]
        self.dadr_payload = m.jnt_dofadr[jnt_free(u.body_payload)]
        self.dadr_arm = m.jnt_dofadr[u.joint_arm]
        # the platform's centre of mass in the base's frame (rotors spin about their own axes: it stays)
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        mass = m.body_mass[self.bodies_platform]
        com = (mass[:, None] * d.xipos[self.bodies_platform]).sum(0) / mass.sum()
        self.com_base = d.xmat[u.body_base].reshape(3, 3).T @ (com - d.xpos[u.body_base])
        self.attach_local = m.site_pos[u.site_attachment].copy()  # in the payload body's frame
        self.joint_types = m.jnt_type.copy()
        if np.any(m.jnt_type == mujoco.mjtJoint.mjJNT_BALL):
            raise ValueError("plant.mjcf: ball joints are not supported (free and hinge/slide joints are)")
        self.mjx_model = mjx.put_model(m, device=local_device())

    def _find_cable(self) -> int:
        m, u = self.mj_model, self.user
        for t in range(m.ntendon):
            adr, n = m.tendon_adr[t], m.tendon_num[t]
            if n == 2 and np.all(m.wrap_type[adr:adr + n] == mujoco.mjtWrap.mjWRAP_SITE) and \
                    set(m.wrap_objid[adr:adr + n]) == {u.site_hook, u.site_attachment}:
                return t
        raise ValueError(f"plant.map: no spatial tendon runs from the hook site {u.vehicle_map.hook!r} to the "
                         f"attachment site {u.vehicle_map.attachment!r}")

    # ------------------------------------------------------------------ model and state maps
    def model(self, params: PlantParams) -> mjx.Model:
        """The MJX model with the row's payload mass, cable length, masses (as ratios to Table 3's),
        gravity and arm torque limit (module docstring)."""
        m, v, act = self.mjx_model, params.vehicle, params.actuator
        dt = m.body_mass.dtype
        f = lambda x: jnp.asarray(x, dt)  # noqa: E731
        scale = jnp.ones(m.nbody, dt)
        for bodies, ratio in ((self.bodies_platform, f(v.m0) / _TABLE3.m0), (self.bodies_link1, f(v.m1) / _TABLE3.m1),
                              (self.bodies_link2, f(v.m2) / _TABLE3.m2), (self.bodies_payload, f(v.mp) / self.mass_payload)):
            scale = scale.at[bodies].set(ratio)
        fields = dict(body_mass=m.body_mass * scale, body_inertia=m.body_inertia * scale[:, None])
        if self.cable_spring:
            fields["tendon_lengthspring"] = m.tendon_lengthspring.at[self.cable, 1].set(f(v.lp))
        else:
            fields["tendon_range"] = m.tendon_range.at[self.cable, 1].set(f(v.lp))
        t_j = f(act.tau_joint_max) / jnp.asarray(self.user.arm_gear, dt)
        fields["actuator_ctrlrange"] = m.actuator_ctrlrange.at[self.user.actuator_arm].set(jnp.stack([-t_j, t_j], -1))
        zero = jnp.zeros((), dt)
        fields["opt"] = m.opt.replace(gravity=jnp.stack([zero, zero, -f(v.g)]))
        return m.replace(**fields)

    def _kinematics(self, params: PlantParams, qpos):
        model = self.model(params)
        d = mjx.make_data(model, device=local_device()).replace(qpos=qpos)
        return mjx.kinematics(model, d)

    def _coordinates(self, params: PlantParams, qpos):
        """``(q10, attachment point, hook)`` of a ``qpos``."""
        b = self.qadr_base
        quat = qpos[b + 3:b + 7] / jnp.linalg.norm(qpos[b + 3:b + 7])
        R0 = kin.R_from_quat(quat)
        p0 = qpos[b:b + 3] + R0 @ jnp.asarray(self.com_base, qpos.dtype)
        d = self._kinematics(params, qpos)
        hook, attach = d.site_xpos[self.user.site_hook], d.site_xpos[self.user.site_attachment]
        q = jnp.concatenate([p0, kin.euler_from_R(R0), qpos[self.user.qpos_arm], kin.swing_from_dir(hook - attach)])
        return q, attach, hook

    def _qpos_rate(self, qpos, qvel):
        """``d qpos / dt`` of ``qvel``: free joints' linear velocity and quaternion rate, hinges' rates."""
        m = self.mj_model
        parts = []
        for j in range(m.njnt):
            qa, da = m.jnt_qposadr[j], m.jnt_dofadr[j]
            if self.joint_types[j] == mujoco.mjtJoint.mjJNT_FREE:
                w = jnp.concatenate([jnp.zeros(1, qvel.dtype), qvel[da + 3:da + 6]])
                parts += [qvel[da:da + 3], 0.5 * _quat_mul(qpos[qa + 3:qa + 7], w)]
            else:
                parts.append(qvel[da:da + 1])
        return jnp.concatenate(parts)

    def q10_to_mj(self, params: PlantParams, q, qd):
        """MuJoCo ``(qpos, qvel)`` of a 10-DOF state (module docstring)."""
        v, u = params.vehicle, self.user
        dtype = self.mjx_model.body_mass.dtype
        qpos0 = jnp.asarray(self.mj_model.qpos0, dtype)

        def pos_map(qq):
            R0 = kin.R_world_body(qq[3:6])
            b, pa = self.qadr_base, self.qadr_payload
            qpos = qpos0.at[b:b + 3].set(qq[0:3] - R0 @ jnp.asarray(self.com_base, qq.dtype))
            qpos = qpos.at[b + 3:b + 7].set(kin.quat_from_R(R0)).at[u.qpos_arm].set(qq[6:8])
            hook = self._kinematics(params, qpos).site_xpos[u.site_hook]
            attach = hook - v.lp * kin.cable_dir(qq[8], qq[9])
            qpos = qpos.at[pa:pa + 3].set(attach - jnp.asarray(self.attach_local, qq.dtype))
            return qpos.at[pa + 3:pa + 7].set(jnp.array([1.0, 0.0, 0.0, 0.0], qq.dtype))

        q, qd = jnp.asarray(q, dtype), jnp.asarray(qd, dtype)
        qpos, qpos_dot = jax.jvp(pos_map, (q,), (qd,))
        b, pa = self.qadr_base, self.qadr_payload
        qvel = jnp.zeros(self.mj_model.nv, dtype)
        qvel = qvel.at[self.dadr_base:self.dadr_base + 3].set(qpos_dot[b:b + 3])
        qvel = qvel.at[self.dadr_base + 3:self.dadr_base + 6].set(kin.T_body_euler(q[3:6]) @ qd[3:6])
        qvel = qvel.at[self.dadr_arm].set(qd[6:8])
        qvel = qvel.at[self.dadr_payload:self.dadr_payload + 3].set(qpos_dot[pa:pa + 3])
        return qpos, qvel

    # ------------------------------------------------------------------ dynamics
    def _ctrl(self, thrusts, tau, dtype):
        u = self.user
        ctrl = jnp.zeros(self.mj_model.nu, dtype)
        ctrl = ctrl.at[u.actuator_rotors].set((thrusts / jnp.asarray(u.thrust_gear, thrusts.dtype)).astype(dtype))
        return ctrl.at[u.actuator_arm].set((tau / jnp.asarray(u.arm_gear, tau.dtype)).astype(dtype))

    def _controls(self, act, omega, tau, dtype):
        """MuJoCo's ``ctrl`` of the mapped actuators: thrust / thrust gear, torque / arm gear."""
        return self._ctrl(actuators.rotor_thrusts(act, omega), tau, dtype)

    def measure(self, params: PlantParams, state: PlantState):
        """10-DOF ``(q, q_dot)`` of the current state (module docstring)."""
        qpos, qvel = state.data.qpos, state.data.qvel
        q, qd = jax.jvp(lambda x: self._coordinates(params, x)[0], (qpos,), (self._qpos_rate(qpos, qvel),))
        return q, qd

    def cable_length(self, params: PlantParams, state: PlantState):
        """Hook-to-attachment distance [m]."""
        _, attach, hook = self._coordinates(params, state.data.qpos)
        return jnp.linalg.norm(hook - attach)

    def payload_position(self, params: PlantParams, state: PlantState):
        """World position of the cable's attachment point on the payload [m]."""
        return self._coordinates(params, state.data.qpos)[1]
