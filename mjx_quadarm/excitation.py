"""Excitation flights for system identification (paper section 3.3, stage 2): chirps and steps, 1 kHz.

One vehicle, pure JAX; ``sysid`` ``vmap``s it over Monte-Carlo vehicles. The pd controller
(Table 4 position and attitude gains; arm joints stiffened to ``ARM_KP, ARM_KD`` so the arm stays
away from its joint limit) tracks

- the start point ``[0, 0.5, 0.98]`` raised by a cubic over the first 2 s to ``Z_HOVER``;
- a horizontal chirp, x: ``A(t) sin(phi(t))``, y: ``A(t) sin(phi(t) + pi/2)``, with the
  instantaneous frequency ``f`` rising linearly from ``F0`` to ``F1`` over the flight and
  ``A = min(a_xy, acc_xy / (2 pi f)^2)`` (acceleration-limited);
- vertical steps of ``+-A_z`` every ``STEP_PERIOD`` seconds;

and chirp torques are added to the command: yaw ``A_yaw`` and both arm joints ``A_arm`` (0.3 ->
3 Hz, the second joint a quarter period behind). Everything recorded is the truth; sensor noise
is added by the caller.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .actuators import applied_input
from .controllers import LAWS, pd_gains
from .loop import Loop, Row, initial_q
from .params import PlantParams, VehicleParams
from .trajectories import Reference, ScenarioParams

Z_HOVER = 2.0  # [m]
T_RISE = 2.0  # [s]
F0, F1 = 0.1, 1.0  # horizontal chirp [Hz]
F0_TORQUE, F1_TORQUE = 0.3, 3.0  # torque chirps [Hz]
STEP_PERIOD = 2.0  # [s]
ARM_KP, ARM_KD = 0.3, 0.03  # [N m/rad], [N m s/rad]


class Excitation(NamedTuple):
    """Amplitudes of the excitation: a_xy [m] (horizontal chirp, at most), acc_xy [m/s^2] (its
    acceleration, at most: the amplitude falls as 1/f^2 above the crossover), a_z [m] (steps),
    a_yaw [N m], a_arm [N m] (torque chirps); duration [s]."""

    a_xy: float = 0.5
    acc_xy: float = 3.0
    a_z: float = 0.3
    a_yaw: float = 0.015
    a_arm: float = 0.04
    duration_s: float = 10.0


class Record(NamedTuple):
    q: jnp.ndarray  # true 10-DOF state at step k
    qd: jnp.ndarray
    u_applied: jnp.ndarray  # input acting over step k -> k+1 (6,)


def _chirp_phase(t, f0, f1, duration):
    return 2 * math.pi * (f0 * t + 0.5 * (f1 - f0) / duration * t * t)


def reference(ex: Excitation, t, p_start) -> Reference:
    """Position reference with its first two derivatives (forward-mode AD through the formula)."""

    def pos(tt):
        s = jnp.clip(tt / T_RISE, 0.0, 1.0)
        rise = (3 * s * s - 2 * s * s * s) * (Z_HOVER - p_start[2])
        ramp = jnp.clip(tt / T_RISE, 0.0, 1.0)  # chirps fade in with the rise
        ph = _chirp_phase(tt, F0, F1, ex.duration_s)
        f = F0 + (F1 - F0) * tt / ex.duration_s
        amp = ramp * jnp.minimum(ex.a_xy, ex.acc_xy / (2 * math.pi * f) ** 2)
        step = ex.a_z * jnp.sign(jnp.sin(math.pi * jnp.floor(tt / STEP_PERIOD) + 0.5)) * (tt > T_RISE)
        return p_start + jnp.stack([amp * jnp.sin(ph), amp * jnp.sin(ph + math.pi / 2), rise + step])

    p, v = jax.jvp(pos, (t,), (jnp.ones_like(t),))
    a = jax.jvp(lambda tt: jax.jvp(pos, (tt,), (jnp.ones_like(tt),))[1], (t,), (jnp.ones_like(t),))[1]
    return Reference(p, v, a, jnp.zeros_like(t))


def torques(ex: Excitation, t):
    """Additive excitation torques on ``u`` (6,)."""
    ph = _chirp_phase(t, F0_TORQUE, F1_TORQUE, ex.duration_s)
    z = jnp.zeros_like(t)
    on = (t > T_RISE).astype(t.dtype)
    return on * jnp.stack([z, z, z, ex.a_yaw * jnp.sin(ph), ex.a_arm * jnp.sin(ph), ex.a_arm * jnp.cos(ph)])


def make_flight(plant, n_steps: int):
    """``flight(plant_params, model, ex) -> Record`` of ``n_steps`` steps (stacked along axis 0), flown
    on the sweep's closed loop (``loop.Loop``) with the excitation as its reference and input offset."""
    law_i = LAWS.index("pd")

    def flight(pp: PlantParams, model: VehicleParams, ex: Excitation):
        dtype = jnp.zeros(()).dtype
        g = pd_gains()
        gains = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), g._replace(
            kp_arm=g.kp_arm * 0 + ARM_KP, kd_arm=g.kd_arm * 0 + ARM_KD))
        others = {law.name: jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), law.default_gains(0.0))
                  for law in LAWS.entries() if law.name != "pd"}
        p_start = initial_q(dtype)[0:3]
        loop = Loop(plant, reference=lambda t: reference(ex, t, p_start), input_offset=lambda t: torques(ex, t))
        row = Row(law_i, 0, False, 0,
                  ScenarioParams(jnp.zeros((), dtype), jnp.zeros((), dtype)), {**others, "pd": gains},
                  jnp.int32(n_steps))

        def record(v):
            return Record(v.q, v.qd, applied_input(pp.actuator, v.new_state.omega_rotor, v.new_state.tau_joint))

        _, rec = loop.run(pp, model, row, None, n_steps, observe=record)
        return rec

    return flight
