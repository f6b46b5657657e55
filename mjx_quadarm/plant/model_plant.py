"""The paper's 10-DOF model as a plant (``plant = "model"``): pure JAX, differentiable, RK4 at 1 kHz.

The rigid MJX plant is this model in MuJoCo's form (a rigid massless rod to a point payload);
here the same equations of motion, eqs. 7-9, ``M(q) q_ddot + C(q, q_dot) q_dot + G(q) = B(q) u +
Q_ext``, are integrated directly in the model's own coordinates (ZYX Euler angles, world swing
angles): ``M, C q_dot, G`` from the closed-form chain pass (``model.dynamics.model_terms``,
checked against MuJoCo's and an independent Lagrangian's), a 10 x 10 Cholesky solve written out
(``model.dynamics.solve_spd``: no LAPACK call, no loop), classical RK4 with
the input held over the period. Around it everything is the MJX plants': the mixer with its
saturation priorities, the rotor and joint first-order lags, the rotor thrust range and the
arm's torque range (MuJoCo's ``ctrlrange``), the gust as a world force on the UAV's centre of
mass (generalized force ``Q_ext = [f, 0, ...]``, since ``q[0:3]`` is that point). The cable is
rigid (length ``l_p``, never slack); joint 2 has no range limit (as on the rigid plant).

Why: reverse mode through MJX's generic RK4 costs the tuner most of its time; this plant is a few
times cheaper to differentiate and to compile (docs/tuning.md, results/bench/NOTES.md). The
interface is ``plant.interface.Plant``; its state is compact already (``ModelState``). Its only
setting (``ModelConfig``) is the integrator, RK4.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp

from mjx_quadarm.model import dynamics as dyn
from mjx_quadarm.model import kinematics as kin
from mjx_quadarm.model.params import PlantParams
from mjx_quadarm.plant import actuators
from mjx_quadarm.plant.interface import PlantConfig


@dataclass(frozen=True)
class ModelConfig(PlantConfig):
    """The model plant's settings: its integrator (``None`` or ``"RK4"``, the only one it has); it
    reads no ``[plant]`` keys and has no constraint solver."""

    integrator: str | None = None

    def __post_init__(self):
        if self.integrator not in (None, "RK4"):
            raise ValueError(f"integrator: the model plant integrates with RK4, not {self.integrator!r}")


class ModelState(NamedTuple):
    """The model plant's state: 10-DOF ``q`` (m, rad), ``q_dot`` (m/s, rad/s), rotor speeds [rad/s] (4,),
    lagged arm torques [N m] (2,). Compact as it is (what the next step reads)."""

    q: jnp.ndarray
    qd: jnp.ndarray
    omega_rotor: jnp.ndarray
    tau_joint: jnp.ndarray


def accelerations(params: PlantParams, q, qd, u, f_ext_world=None):
    """``q_ddot`` of eq. 9 under the input ``u`` (6,) and an optional world force on the UAV [N]."""
    v = params.vehicle
    t = dyn.model_terms(v, q, qd)
    rhs = dyn.input_matrix(q) @ u - t.h - t.G
    if f_ext_world is not None:
        rhs = rhs.at[0:3].add(f_ext_world.astype(rhs.dtype))
    return dyn.solve_spd(t.M, rhs)


def rk4(params: PlantParams, q, qd, u, dt, f_ext_world=None):
    """One classical RK4 step of ``(q, q_dot)`` with ``u`` and the external force held."""
    return dyn.rk4(lambda qq, qqd: accelerations(params, qq, qqd, u, f_ext_world), q, qd, dt)


class ModelPlant:
    """The 10-DOF model behind the plant interface; see the module docstring."""

    name = "model"

    def __init__(self, config: ModelConfig | None = None, nominal: PlantParams | None = None):
        """Nothing to build (``nominal``, the parameters an MJCF would be compiled at, is unused)."""
        self.config = config or ModelConfig()

    def init(self, params: PlantParams, q, qd=None, omega_rotor=None) -> ModelState:
        """State at ``(q, q_dot)`` with rotors at hover speed (or ``omega_rotor``) and zero arm torque."""
        qd = jnp.zeros_like(q) if qd is None else qd
        if omega_rotor is None:
            omega_rotor = actuators.hover_omega(params.vehicle, params.actuator)
        omega = jnp.asarray(omega_rotor, q.dtype) * jnp.ones(4, q.dtype)
        return ModelState(q, jnp.asarray(qd, q.dtype), omega, jnp.zeros(2, q.dtype))

    def _ctrl(self, params: PlantParams, omega, tau):
        """What MuJoCo's actuators would apply: rotor thrusts and torques in their ranges."""
        return actuators.clamp_controls(params.actuator, actuators.rotor_thrusts(params.actuator, omega), tau)

    def step(self, params: PlantParams, state: ModelState, u, f_ext_world=None) -> ModelState:
        """Advance one period ``dt`` under the controller command ``u`` (6,): mixer, lags, RK4."""
        act = params.actuator
        omega, tau = actuators.lagged_command(params.vehicle, act, state.omega_rotor, state.tau_joint, u)
        thrusts, tau_applied = self._ctrl(params, omega, tau)
        u_applied = jnp.concatenate([actuators.allocation_matrix(act).astype(omega.dtype) @ thrusts, tau_applied])
        q, qd = rk4(params, state.q, state.qd, u_applied.astype(state.q.dtype), act.dt, f_ext_world)
        return ModelState(q, qd, omega, tau)

    def step_wrench(self, params: PlantParams, state: ModelState, ctrl) -> ModelState:
        """Advance one period with 4 rotor thrusts [N] and 2 arm torques [N m] (clamped to the ranges
        of ``actuators.clamp_controls``), no mixer or lag."""
        act = params.actuator
        ctrl = ctrl.astype(state.q.dtype)
        thrusts, tau = actuators.clamp_controls(act, ctrl[0:4], ctrl[4:6])
        u = jnp.concatenate([actuators.allocation_matrix(act).astype(ctrl.dtype) @ thrusts, tau])
        q, qd = rk4(params, state.q, state.qd, u, act.dt)
        return state._replace(q=q, qd=qd)

    def compact(self, state: ModelState) -> ModelState:
        return state

    def expand(self, params: PlantParams, c: ModelState) -> ModelState:
        return c

    def measure(self, params: PlantParams, state: ModelState):
        """10-DOF ``(q, q_dot)``: the state itself (the swing angles are the model's world angles)."""
        return state.q, state.qd

    def cable_length(self, params: PlantParams, state: ModelState):
        """Hook-to-payload distance [m]: ``l_p`` (the model's cable is rigid)."""
        return jnp.asarray(params.vehicle.lp, state.q.dtype)

    def payload_position(self, params: PlantParams, state: ModelState):
        """World payload position [m] (forward kinematics)."""
        return kin.forward_kinematics(params.vehicle, state.q).p_world_payload

