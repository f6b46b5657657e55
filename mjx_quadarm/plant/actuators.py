"""Actuators: quad-X mixer with saturation priorities, rotor and joint first-order lags (Section 5.1).

The controller commands ``u = [f_T, tau_phi, tau_theta, tau_psi, tau_a1, tau_a2]`` (N, N m, body
frame). The mixer inverts the rotor geometry to per-rotor thrusts under every bound of SPEC
section 2, in priority order (our reading of "attitude and altitude first"):

1. total thrust clipped to ``[max(0.3 m g, 4 k_f w_min^2), min(2.5 m g, 28 N, 4 k_f w_max^2)]``;
2. roll/pitch torque scaled down (direction kept) until every rotor is inside its thrust range;
3. yaw torque scaled down into what is left.

Rotor speeds ``w = sqrt(T / k_f)`` are then clipped to ``[w_min, w_max]`` (non-negative thrust).
Arm torques are clipped to ``+-tau_joint_max``. Lags use the exact zero-order-hold
discretization ``x <- x + (1 - exp(-dt/T)) (x_cmd - x)``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from mjx_quadarm.model.params import ActuatorParams, VehicleParams, thrust_bounds
from mjx_quadarm.plant.mjcf import ROTOR_SPIN, ROTOR_XY


def allocation_matrix(act: ActuatorParams):
    """``A`` (4 x 4) with ``[f_T, tau_x, tau_y, tau_z] = A @ rotor_thrusts``."""
    d = act.arm_length / np.sqrt(2.0)
    x = d * ROTOR_XY[:, 0]
    y = d * ROTOR_XY[:, 1]
    c = act.km / act.kf
    return jnp.stack([jnp.ones(4), y * jnp.ones(4), -x * jnp.ones(4), c * ROTOR_SPIN])


def allocation_inverse(act: ActuatorParams):
    """``A^-1`` in closed form: the rows of the quad-X allocation are orthogonal (the rotors sit
    symmetrically, spins alternate), so ``A^-1 = A^T diag(1 / |row_i|^2)`` (tested against ``inv``)."""
    A = allocation_matrix(act)
    return A.T / jnp.sum(A * A, axis=1)


def _scale_into(dv, up, down):
    """Largest ``s`` in [0, 1] with ``-down <= s dv <= up`` element-wise (``up, down >= 0``)."""
    eps = 1e-12
    pos = dv > eps
    neg = dv < -eps
    s_pos = jnp.where(pos, up / jnp.where(pos, dv, 1.0), jnp.inf)
    s_neg = jnp.where(neg, down / jnp.where(neg, -dv, 1.0), jnp.inf)
    return jnp.clip(jnp.min(jnp.minimum(s_pos, s_neg)), 0.0, 1.0)


class MixerOut(NamedTuple):
    """Mixer result: rotor speed commands [rad/s], arm torque commands [N m], realized wrench."""

    omega_cmd: jnp.ndarray  # (4,)
    tau_joint_cmd: jnp.ndarray  # (2,)
    wrench: jnp.ndarray  # (4,) [f_T, tau_x, tau_y, tau_z] realizable at steady state


def mix(vehicle: VehicleParams, act: ActuatorParams, u) -> MixerOut:
    """Map a controller command ``u`` (6,) to rotor-speed and joint-torque commands."""
    A = allocation_matrix(act).astype(u.dtype)
    A_inv = allocation_inverse(act).astype(u.dtype)
    f_lo, f_hi = thrust_bounds(vehicle, act)
    f = jnp.clip(u[0], f_lo, f_hi)
    t_min = act.kf * act.omega_min**2
    t_max = act.kf * act.omega_max**2
    base = f / 4.0
    up = jnp.maximum(t_max - base, 0.0)
    down = jnp.maximum(base - t_min, 0.0)
    zero = jnp.zeros_like(f)
    d_xy = A_inv @ jnp.stack([zero, u[1], u[2], zero])
    s_xy = _scale_into(d_xy, up, down)
    d_xy = s_xy * d_xy
    d_z = A_inv @ jnp.stack([zero, zero, zero, u[3]])
    s_z = _scale_into(d_z, up - d_xy, down + d_xy)
    thrusts = jnp.clip(base + d_xy + s_z * d_z, t_min, t_max)
    omega = jnp.clip(jnp.sqrt(thrusts / act.kf), act.omega_min, act.omega_max)
    tau_j = jnp.clip(u[4:6], -act.tau_joint_max, act.tau_joint_max)
    return MixerOut(omega, tau_j, A @ (act.kf * omega**2))


def lag(x, x_cmd, time_constant, dt):
    """Exact first-order lag update over one period ``dt``."""
    return x + (1.0 - jnp.exp(-dt / time_constant)) * (x_cmd - x)


def lagged_command(vehicle: VehicleParams, act: ActuatorParams, omega_rotor, tau_joint, u):
    """One period of the actuators: the mixer's command of ``u`` (6,), then the rotor-speed and
    joint-torque lags from ``(omega_rotor, tau_joint)``: the new ``(omega_rotor, tau_joint)``."""
    cmd = mix(vehicle, act, u)
    omega = lag(omega_rotor, cmd.omega_cmd, act.tau_rotor, act.dt)
    return omega, lag(tau_joint, cmd.tau_joint_cmd, act.tau_joint_lag, act.dt)


def rotor_thrusts(act: ActuatorParams, omega):
    """Per-rotor thrusts ``k_f w^2`` [N]."""
    return act.kf * omega**2


def clamp_controls(act: ActuatorParams, thrusts, tau_joint):
    """Rotor thrusts in ``[0, k_f w_max^2]`` [N] and arm torques in ``+-tau_joint_max`` [N m]: the
    ranges every plant applies (``plant.interface``; the MJX plants' ``ctrlrange`` as well)."""
    return (jnp.clip(thrusts, 0.0, act.kf * act.omega_max**2),
            jnp.clip(tau_joint, -act.tau_joint_max, act.tau_joint_max))


def applied_input(act: ActuatorParams, omega, tau_joint):
    """The input ``u`` actually acting (rotor speeds through the allocation, lagged joint torques) (6,)."""
    A = allocation_matrix(act).astype(omega.dtype)
    return jnp.concatenate([A @ rotor_thrusts(act, omega), tau_joint])


def hover_omega(vehicle: VehicleParams, act: ActuatorParams):
    """Rotor speed [rad/s] at which four rotors carry the whole vehicle's weight."""
    return jnp.sqrt(vehicle.m_total * vehicle.g / (4.0 * act.kf)) * jnp.ones(4)
