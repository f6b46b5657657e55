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
import numpy as np

from mjx_quadarm.control.laws import LAWS, pd_gains
from mjx_quadarm.control.reference import Reference
from mjx_quadarm.loop import montecarlo as mcarlo
from mjx_quadarm.loop.closed_loop import Loop, Row, initial_q
from mjx_quadarm.loop.scenarios import ScenarioParams
from mjx_quadarm.model.params import PlantParams, VehicleParams, nominal_params, to_vector
from mjx_quadarm.plant.actuators import applied_input
from mjx_quadarm.plant.registry import make_plant
from mjx_quadarm.sysid.spec import Excitation, SysidSpec

Z_HOVER = 2.0  # [m]
T_RISE = 2.0  # [s]
F0, F1 = 0.1, 1.0  # horizontal chirp [Hz]
F0_TORQUE, F1_TORQUE = 0.3, 3.0  # torque chirps [Hz]
STEP_PERIOD = 2.0  # [s]
ARM_KP, ARM_KD = 0.3, 0.03  # [N m/rad], [N m s/rad]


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
    on the sweep's closed loop (``closed_loop.Loop``) with the excitation as its reference and input offset."""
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


# ---------------------------------------------------------------------------------------------- the flights of a spec
_FLIGHTS: dict = {}  # noise-free flights of this process, by everything that determines them


def excitation_flights(spec: SysidSpec):
    """Measured ``(q, q_dot)`` and applied ``u`` of every seed's flight, and the true vehicles (NumPy)."""
    f32 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
    nominal = f32(nominal_params(spec.m_p, spec.l_p))
    dt = float(nominal.actuator.dt)
    n = int(round(spec.excitation.duration_s / dt))
    seeds = jnp.asarray(spec.seeds, jnp.int32)
    key = (spec.plant, spec.integrator, n, tuple(spec.seeds), spec.base_seed, tuple(spec.perturbation), tuple(spec.excitation),
           spec.m_p, spec.l_p)
    if key not in _FLIGHTS:  # the flight does not depend on the sensor noise: fly once per process
        flight = make_flight(make_plant(spec.plant, integrator=spec.integrator), n)
        pert, ex = f32(spec.perturbation), f32(spec.excitation)

        def one(seed):
            truth = mcarlo.vehicle_for(spec.base_seed, seed, nominal.vehicle, pert, mcarlo.Gust()).true
            rec = flight(PlantParams(truth, nominal.actuator), nominal.vehicle, ex)
            return rec.q, rec.qd, rec.u_applied, to_vector(truth), truth.lp

        _FLIGHTS[key] = jax.device_get(jax.jit(jax.vmap(one))(seeds))
    q, qd, u, xi_true, lp = _FLIGHTS[key]
    noise = f32(spec.noise)

    def add_noise(seed, q, qd):
        e = jax.vmap(lambda k: mcarlo.noise_vector(mcarlo.row_keys(spec.base_seed, seed).noise, k, noise))(
            jnp.arange(n))
        return q + e[:, :10], qd + e[:, 10:]

    q, qd = jax.device_get(jax.jit(jax.vmap(add_noise))(seeds, q, qd))
    return (np.asarray(q, np.float64), np.asarray(qd, np.float64), np.asarray(u, np.float64),
            np.asarray(xi_true, np.float64), np.asarray(lp, np.float64), nominal.vehicle, dt)
