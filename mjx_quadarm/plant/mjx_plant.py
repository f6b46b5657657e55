"""The high-fidelity plant in MuJoCo MJX at 1 kHz (SPEC section 3).

``BuiltinPlant(kind)`` is built once (it compiles the MJCF and puts it on the device); its methods are
pure functions of one vehicle, to be batched with ``jax.vmap`` by the engine:

- ``plant.model(params)``: the ``mjx.Model`` with the vehicle's masses, inertias and lengths
  written into the fields they change (so a vmap over ``params`` batches only those fields);
- ``plant.init(params, q, q_dot)``: a ``PlantState`` at a 10-DOF state, actuators at hover;
- ``plant.step(params, state, u)``: one period: mixer, rotor and joint lags, ``mjx.step``;
- ``plant.measure(params, state)``: the 10-DOF ``(q, q_dot)`` (``measurement`` module).

Solver: the tendon plant runs MJX's Newton solver with ``iterations = 1, ls_iterations = 4``
(``TENDON_SOLVER``) unless told otherwise; MuJoCo's defaults (100, 50) are a spec's
``solver_iterations = 100, ls_iterations = 50``. Measured on every paper scenario (pd and
mcg/coop at three (m_p, l_p) points, 10 s from the start): the payload stays within 1.7e-5 m of
the default solver's trajectory and the stretch within 2.4e-5 of l_p (as with the default), at
twice the closed-loop rate on a CPU (docs/model.md, tests/test_plant.py); the constraint
problem of one taut cable is solved in one Newton step, and the while loop of 100 iterations
is gone (reverse mode works through it, SPEC 9). The rigid plant keeps MuJoCo's defaults, and so
does the tendon plant under RK4 (the sysid flights): the (1, 4) evidence above was measured under
Euler only, and under RK4 it is not accurate enough for eq. 38, which on noise-free flights then
identified the link-1 mass 6.5 % off and two inertia combinations 15-16 % off (0.03 % and 0.2 %
with MuJoCo's defaults, about the same with two Newton iterations: one is not enough there;
docs/sysid.md).

Options: ``BuiltinPlant("tendon", options=PlantOptions(...))`` builds the tendon plant with the authors'
modeling choices (``plant.options``: spring cable, box payload with an offset attachment, air, arm
mount, integrator); the mass-dependent fields follow the row as above (a box's inertia with its mass,
the spring's rest length with ``l_p``), the rest is fixed in the program. Default options build the
default plant, op for op.

Parameters that MuJoCo derives at compile time for its constraint solver (``*_invweight0``)
keep their nominal values when a sweep perturbs masses; they only scale the softness of the
cable limit, whose stretch is measured per rollout.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_quadarm.core import spec_fields as F
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.model import kinematics as kin
from mjx_quadarm.model.params import PlantParams, nominal_params
from mjx_quadarm.plant import actuators
from mjx_quadarm.plant import options as plant_options
from mjx_quadarm.plant.interface import PlantConfig
from mjx_quadarm.plant._mjx import mjx
from mjx_quadarm.plant.measurement import cable_length, measure, payload_position
from mjx_quadarm.plant.mjcf import POINT_PAYLOAD_INERTIA, MJCFKind, compile_model, payload_inertia
from mjx_quadarm.plant.options import PlantOptions


class PlantState(NamedTuple):
    """Plant state: MJX data plus actuator lag states."""

    data: mjx.Data
    omega_rotor: jnp.ndarray  # (4,) rotor speeds [rad/s]
    tau_joint: jnp.ndarray  # (2,) applied arm-joint torques [N m]


class CompactData(NamedTuple):
    """What of ``mjx.Data`` the next step reads (positions, velocities, the solver's warm start, time):
    the loop's carry holds this, and ``Plant.expand`` rebuilds a full ``mjx.Data`` from it (MuJoCo
    derives everything else from ``qpos``, ``qvel`` and the inputs each step)."""

    qpos: jnp.ndarray
    qvel: jnp.ndarray
    qacc_warmstart: jnp.ndarray
    time: jnp.ndarray


class CompactState(NamedTuple):
    """``PlantState`` with ``CompactData`` in place of ``mjx.Data`` (the closed loop's carry)."""

    data: CompactData
    omega_rotor: jnp.ndarray
    tau_joint: jnp.ndarray


def local_device():
    """This process's first device: MJX defaults to ``jax.devices()[0]``, which in a multi-process
    run belongs to process 0 (another process cannot compute with arrays placed there)."""
    return jax.local_devices()[0]


TENDON_SOLVER = (1, 4)  # (iterations, ls_iterations) of the tendon plant under Euler by default (module docstring)


def _no_file(plant_table: dict) -> None:
    for k in ("mjcf", "contacts", "map"):  # the mjcf plant's keys (user_plant.USER_KEYS)
        if k in plant_table:
            raise SpecError(f"plant.{k}: only with sweep.plant = \"mjcf\" (a vehicle of your own)")


@dataclass(frozen=True)
class SolverConfig(PlantConfig):
    """Settings of an MJX plant: MuJoCo's solver iterations and line-search iterations (``None``:
    the plant's default, module docstring) and integrator (``None``: the plant's default)."""

    SWEEP_KEYS: ClassVar[tuple[str, ...]] = ("solver_iterations", "ls_iterations")
    solver_iterations: int | None = None
    ls_iterations: int | None = None
    integrator: str | None = None

    def __post_init__(self):
        for k in ("solver_iterations", "ls_iterations"):
            x = getattr(self, k)
            if x is not None and (isinstance(x, bool) or not isinstance(x, numbers.Integral) or x < 1):
                raise ValueError(f"{k}: must be a positive integer, got {x!r}")
        if self.integrator is not None and self.integrator not in plant_options.INTEGRATORS:
            raise ValueError(f"integrator: {self.integrator!r} is not one of {', '.join(plant_options.INTEGRATORS)}")

    @classmethod
    def _solver(cls, sweep_table: dict) -> dict:
        return {k: F.integer(sweep_table[k], f"sweep.{k}", 1) for k in cls.SWEEP_KEYS if k in sweep_table}

    @classmethod
    def from_spec(cls, plant_table: dict, sweep_table: dict, source: str, plant: str) -> PlantConfig:
        _no_file(plant_table)
        PlantConfig.from_spec(plant_table, {}, source, plant)
        return cls(**cls._solver(sweep_table))


@dataclass(frozen=True)
class TendonConfig(SolverConfig):
    """The tendon plant's settings: the solver's and the modeling choices of ``plant.options``
    (the ``[plant]`` table; its ``integrator`` is the one integrator, given once)."""

    options: plant_options.PlantOptions = plant_options.PlantOptions()

    def __post_init__(self):
        super().__post_init__()
        if self.integrator is not None and self.options.integrator not in (None, self.integrator):
            raise ValueError(f"integrator: {self.integrator!r} given beside the options' {self.options.integrator!r}")

    @classmethod
    def from_spec(cls, plant_table: dict, sweep_table: dict, source: str, plant: str) -> PlantConfig:
        _no_file(plant_table)
        try:
            opts = plant_options.from_table(plant_table, "plant")
        except ValueError as e:
            raise SpecError(str(e)) from None
        return cls(**cls._solver(sweep_table), options=opts)

    def hashed(self) -> dict:
        return {} if self.options.is_default else {"plant_options": self.options.as_dict()}

    def with_options(self, options: plant_options.PlantOptions) -> TendonConfig:
        """The same settings with other modeling choices (a ``[variants]`` entry)."""
        return dataclasses.replace(self, options=options)


class MJXPlant:
    """What the MJX plants share (``BuiltinPlant`` here, ``user_plant.UserPlant``): start states, the
    steps (mixer, lags, the plant's controls, ``mjx.step``), the compact carry and the velocity map.
    A subclass gives ``model(params)``, ``q10_to_mj(params, q, qd)``, ``_controls(act, omega, tau,
    dtype)`` (MuJoCo's ``ctrl`` of the rotor speeds and arm torques), ``_ctrl(thrusts, tau, dtype)``
    (of given thrusts and torques) and ``body_uav`` (the body gusts push)."""

    def init(self, params: PlantParams, q, qd=None, omega_rotor=None) -> PlantState:
        """Plant state at ``(q, q_dot)`` with rotors at hover speed (or ``omega_rotor``) and zero arm torque.

        Only ``qpos``/``qvel`` are set; MuJoCo's derived quantities are computed by the first step.
        Jitted here, because MJX functions run op by op are very slow.
        """
        qd = jnp.zeros_like(q) if qd is None else qd
        if omega_rotor is None:
            omega_rotor = actuators.hover_omega(params.vehicle, params.actuator)
        return self._init_jit(params, q, qd, omega_rotor)

    @functools.cached_property
    def _init_jit(self):
        def init(params, q, qd, omega_rotor):
            model = self.model(params)
            dtype = model.body_mass.dtype
            qpos, qvel = self.q10_to_mj(params, q, qd)
            data = mjx.make_data(model, device=local_device()).replace(qpos=qpos.astype(dtype), qvel=qvel.astype(dtype))
            omega = jnp.asarray(omega_rotor, dtype=q.dtype) * jnp.ones(4, q.dtype)
            return PlantState(data, omega, jnp.zeros(2, q.dtype))

        return jax.jit(init)

    # ------------------------------------------------------------------ dynamics
    def step(self, params: PlantParams, state: PlantState, u, f_ext_world=None) -> PlantState:
        """Advance one period ``dt`` under controller command ``u`` (6,).

        ``f_ext_world``: optional external force on the UAV's centre of mass, world frame [N] (3,)
        (wind gusts), held over the period.
        """
        act = params.actuator
        omega, tau = actuators.lagged_command(params.vehicle, act, state.omega_rotor, state.tau_joint, u)
        dtype = state.data.qpos.dtype
        data = state.data.replace(ctrl=self._controls(act, omega, tau, dtype))
        if f_ext_world is not None:
            data = data.replace(xfrc_applied=data.xfrc_applied.at[self.body_uav, 0:3].set(f_ext_world.astype(dtype)))
        data = mjx.step(self.model(params), data)
        return PlantState(data, omega, tau)

    def step_wrench(self, params: PlantParams, state: PlantState, ctrl) -> PlantState:
        """Advance one period with 4 rotor thrusts [N] and 2 arm torques [N m] (clamped to the
        ranges of ``actuators.clamp_controls``), no mixer or lag."""
        thrusts, tau = actuators.clamp_controls(params.actuator, ctrl[0:4], ctrl[4:6])
        data = state.data.replace(ctrl=self._ctrl(thrusts, tau, state.data.qpos.dtype))
        return state._replace(data=mjx.step(self.model(params), data))

    def velocity_jacobian(self, params: PlantParams, q):
        """``J = d qvel / d q_dot`` (nv x 10), so that ``M_10 = J^T M_mj J`` (SPEC section 4)."""
        return jax.jacfwd(lambda qd: self.q10_to_mj(params, q, qd)[1])(jnp.zeros_like(q))

    def compact(self, state: PlantState) -> CompactState:
        """The part of ``state`` the next step needs (``CompactData``)."""
        d = state.data
        return CompactState(CompactData(d.qpos, d.qvel, d.qacc_warmstart, d.time), state.omega_rotor, state.tau_joint)

    def expand(self, params: PlantParams, c: CompactState) -> PlantState:
        """A full ``PlantState`` from a ``CompactState`` (zeros for what MuJoCo derives in the step)."""
        data = mjx.make_data(self.model(params), device=local_device()).replace(qpos=c.data.qpos, qvel=c.data.qvel,
                                                        qacc_warmstart=c.data.qacc_warmstart, time=c.data.time)
        return PlantState(data, c.omega_rotor, c.tau_joint)



class BuiltinPlant(MJXPlant):
    """One of the two plants of SPEC section 3; see the module docstring."""

    def __init__(self, kind: MJCFKind | str = MJCFKind.TENDON, nominal: PlantParams | None = None,
                 solver_iterations: int | None = None, ls_iterations: int | None = None,
                 integrator: str | None = None, options: PlantOptions | None = None):
        self.kind = MJCFKind(kind)
        self.name = self.kind.value
        self.options = options or PlantOptions()
        # measurement's geometry of the options, None by default (the default path, op for op)
        self._geometry = None if self.options.is_default else self.options
        nominal = nominal or nominal_params()
        self.mj_model = compile_model(self.kind, nominal.vehicle, nominal.actuator, integrator, self.options)
        if self.kind is MJCFKind.TENDON and self.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER:
            solver_iterations = TENDON_SOLVER[0] if solver_iterations is None else solver_iterations
            ls_iterations = TENDON_SOLVER[1] if ls_iterations is None else ls_iterations
        if solver_iterations is not None:
            self.mj_model.opt.iterations = int(solver_iterations)
        if ls_iterations is not None:
            self.mj_model.opt.ls_iterations = int(ls_iterations)
        name = lambda obj, n: mujoco.mj_name2id(self.mj_model, obj, n)  # noqa: E731
        B = mujoco.mjtObj.mjOBJ_BODY
        self.body_uav, self.body_link1, self.body_link2, self.body_payload = (
            name(B, n) for n in ("uav", "link1", "link2", "payload"))
        self.site_hook = name(mujoco.mjtObj.mjOBJ_SITE, "hook")
        self.joint_alpha2 = name(mujoco.mjtObj.mjOBJ_JOINT, "alpha2")
        self.arm_actuators = np.array([name(mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in ("tau_a1", "tau_a2")])
        self.site_payload = name(mujoco.mjtObj.mjOBJ_SITE, "payload")
        self.mjx_model = mjx.put_model(self.mj_model, device=local_device())

    # ------------------------------------------------------------------ model and state maps
    def model(self, params: PlantParams) -> mjx.Model:
        """The MJX model with ``params.vehicle`` written into the fields it changes, and the arm's
        actuator limits of ``params.actuator`` (joint torque range; joint-2 range where limited)."""
        m = self.mjx_model
        v = params.vehicle
        dt = m.body_mass.dtype
        f = lambda x: jnp.asarray(x, dtype=dt)  # noqa: E731
        rigid = self.kind is MJCFKind.RIGID
        ip = POINT_PAYLOAD_INERTIA * jnp.ones(3, dt) if rigid else payload_inertia(f(v.mp), self.options) * jnp.ones(3, dt)
        mass = m.body_mass.at[self.body_uav].set(f(v.m0)).at[self.body_link1].set(f(v.m1))
        mass = mass.at[self.body_link2].set(f(v.m2)).at[self.body_payload].set(f(v.mp))
        inertia = m.body_inertia.at[self.body_uav].set(f(v.I0)).at[self.body_link1].set(f(v.I1))
        inertia = inertia.at[self.body_link2].set(f(v.I2)).at[self.body_payload].set(ip)
        zero = jnp.zeros((), dt)
        down = lambda a: jnp.stack([zero, zero, -f(a)])  # noqa: E731
        ipos = m.body_ipos.at[self.body_link1].set(down(0.5 * v.l1)).at[self.body_link2].set(down(0.5 * v.l2))
        pos = m.body_pos.at[self.body_link2].set(down(v.l1))
        site_pos = m.site_pos.at[self.site_hook].set(down(v.l2))
        act = params.actuator
        t_j = f(act.tau_joint_max)
        ctrlrange = m.actuator_ctrlrange.at[self.arm_actuators].set(jnp.stack([-t_j, t_j]))
        fields = dict(body_mass=mass, body_inertia=inertia, body_ipos=ipos, body_pos=pos, site_pos=site_pos,
                      actuator_ctrlrange=ctrlrange, opt=m.opt.replace(gravity=jnp.stack([zero, zero, -f(v.g)])))
        if self.mj_model.jnt_limited[self.joint_alpha2]:
            a2 = f(act.alpha2_max)
            fields["jnt_range"] = m.jnt_range.at[self.joint_alpha2].set(jnp.stack([-a2, a2]))
        if rigid:
            fields["body_ipos"] = ipos.at[self.body_payload].set(down(v.lp))
            fields["body_pos"] = pos.at[self.body_payload].set(down(v.l2))
            fields["site_pos"] = site_pos.at[self.site_payload].set(down(v.lp))
        elif self.options.cable == "spring":
            fields["tendon_lengthspring"] = m.tendon_lengthspring.at[0, 1].set(f(v.lp))
        else:
            fields["tendon_range"] = m.tendon_range.at[0, 1].set(f(v.lp))
        return m.replace(**fields)

    def q10_to_mj(self, params: PlantParams, q, qd):
        """MuJoCo ``(qpos, qvel)`` of a 10-DOF state ``(q, q_dot)``.

        UAV: free joint position and quaternion, world linear and body angular velocity
        ``w_b = T_b eta_dot``. Rigid rod: hinge angles ``(b, a)`` with
        ``R2 Ry(b) Rx(a) [0,0,-1] = -q_c``. Tendon: the payload's free joint at ``p_p``.
        """
        v = params.vehicle

        def pos_map(qq):
            fk = kin.forward_kinematics(v, qq)
            quat = kin.quat_from_R(fk.R_world_body)
            head = jnp.concatenate([qq[0:3], quat, qq[6:8]])
            if self.kind is MJCFKind.RIGID:
                d_local = fk.R_world_link2.T @ (-kin.cable_dir(qq[8], qq[9]))
                b = jnp.arctan2(-d_local[0], -d_local[2])
                a = jnp.arctan2(d_local[1], jnp.sqrt(d_local[0] ** 2 + d_local[2] ** 2))
                return jnp.concatenate([head, jnp.stack([b, a])])
            unit = jnp.array([1.0, 0.0, 0.0, 0.0], dtype=qq.dtype)
            g = self._geometry
            if g is None:
                return jnp.concatenate([head, fk.p_world_payload, unit])
            # the arm hangs from its mount; the box's centre sits below its attachment point
            shift = fk.R_world_body @ jnp.asarray(g.arm_mount, qq.dtype) - jnp.array([0.0, 0.0, g.attach_offset], qq.dtype)
            return jnp.concatenate([head, fk.p_world_payload + shift, unit])

        qpos, qpos_dot = jax.jvp(pos_map, (q,), (qd,))
        w_b = kin.T_body_euler(q[3:6]) @ qd[3:6]
        head = jnp.concatenate([qd[0:3], w_b, qd[6:8]])
        if self.kind is MJCFKind.RIGID:
            qvel = jnp.concatenate([head, qpos_dot[9:11]])
        else:
            qvel = jnp.concatenate([head, qpos_dot[9:12], jnp.zeros(3, q.dtype)])
        return qpos, qvel

    def _ctrl(self, thrusts, tau, dtype):
        """MuJoCo's ``ctrl`` of rotor thrusts [N] and arm torques [N m] (gear 1)."""
        return jnp.concatenate([thrusts, tau]).astype(dtype)

    def _controls(self, act, omega, tau, dtype):
        """MuJoCo's ``ctrl``: the four rotor thrusts [N] and the two arm torques [N m] (gear 1)."""
        return jnp.concatenate([actuators.rotor_thrusts(act, omega), tau]).astype(dtype)

    def measure(self, params: PlantParams, state: PlantState):
        """10-DOF ``(q, q_dot)`` of the current state (see ``measurement.measure``)."""
        return measure(self.kind, params.vehicle, state.data.qpos, state.data.qvel, self._geometry)

    def cable_length(self, params: PlantParams, state: PlantState):
        """Hook-to-payload distance [m] (``l_p`` on the rigid plant; the tendon's stretch beyond it)."""
        return cable_length(self.kind, params.vehicle, state.data.qpos, self._geometry)

    def payload_position(self, params: PlantParams, state: PlantState):
        """World payload position [m]."""
        return payload_position(self.kind, params.vehicle, state.data.qpos, self._geometry)


def hover_state(q_dtype=jnp.float32, p0=(0.0, 0.0, 0.0)):
    """10-DOF hover configuration at ``p0`` with arm and cable vertical."""
    q = np.zeros(10)
    q[0:3] = p0
    return jnp.asarray(q, dtype=q_dtype)
