"""Command shaping: the saturation priority of section 5.1 (altitude and attitude before swing
damping), per channel (SPEC section 5), one vehicle.

The nominal command (position, attitude, arm hold) is never scaled. Each swing correction is
scaled by the largest ``s`` in [0, 1] that keeps what it touches inside the bounds, in turn:

1. the platform channel (eqs. 29-32): every rotor thrust (under thrust and roll/pitch torque; yaw
   is the mixer's lowest priority), the total thrust, and the corrected desired tilt within
   ``tilt_max`` (the working domain's pi/6); not the arm torques, which are the arm channel's;
2. the arm channel (eq. 11), on top of the shaped platform command: both arm torques and every
   rotor thrust (the arm's reaction on the platform).

So a saturated arm torque never removes the platform correction and vice versa. ``wls`` (the
literal eq. 31 on all eight columns) keeps the first implementation's single scale over rotors,
thrust, tilt and arm torques.
"""

from __future__ import annotations

import jax.numpy as jnp

from mjx_quadarm.model.params import ActuatorParams, VehicleParams, thrust_bounds
from mjx_quadarm.plant.actuators import allocation_inverse

E_Z = (0.0, 0.0, 1.0)


def _linear_room(x, d, lo, hi):
    """Largest ``s >= 0`` with ``lo <= x + s d <= hi`` element-wise (0 where ``x`` is already outside)."""
    room = jnp.where(d > 0, hi - x, x - lo)
    mag = jnp.abs(d)
    s = jnp.where(mag > 1e-12, jnp.maximum(room, 0.0) / jnp.where(mag > 1e-12, mag, 1.0), jnp.inf)
    return jnp.min(s)


def _tilt_room(model: VehicleParams, a_nom, d, tilt_max, iters: int = 12):
    """Largest ``s`` on the grid ``k / 2^iters`` in [0, 1] with the tilt of ``a_nom + s d + g e_z`` at
    most ``tilt_max`` (the value a bisection of ``iters`` halvings finds), in closed form.

    The admissible accelerations form a convex cone, so the admissible ``s`` form an interval that
    holds 0 where ``a_nom`` is admissible; its end is the first root in (0, 1] of
    ``f_z(s)^2 - cos^2(tilt_max) |f(s)|^2`` (a quadratic in ``s``, with ``f = a_nom + s d + g e_z``).
    """
    g_vec = model.g * jnp.asarray(E_Z, a_nom.dtype)
    cos_max = jnp.cos(tilt_max)
    c = a_nom + g_vec
    k = cos_max * cos_max

    def ok(s):
        f = c + s * d
        return f[2] >= cos_max * jnp.linalg.norm(f)

    alpha = d[2] * d[2] - k * jnp.dot(d, d)
    beta = 2.0 * (c[2] * d[2] - k * jnp.dot(c, d))
    gamma = c[2] * c[2] - k * jnp.dot(c, c)
    disc = jnp.sqrt(jnp.maximum(beta * beta - 4.0 * alpha * gamma, 0.0))
    quad = jnp.abs(alpha) > 1e-12 * jnp.maximum(jnp.abs(beta), 1e-30)
    a_safe = jnp.where(quad, alpha, 1.0)
    r1, r2 = (-beta - disc) / (2.0 * a_safe), (-beta + disc) / (2.0 * a_safe)
    big = jnp.asarray(jnp.inf, a_nom.dtype)
    first = jnp.minimum(jnp.where(r1 > 0, r1, big), jnp.where(r2 > 0, r2, big))
    linear = jnp.where(beta < 0, -gamma / jnp.where(beta < 0, beta, -1.0), big)
    s_star = jnp.clip(jnp.where(quad, first, linear), 0.0, 1.0)
    n = 2.0**iters
    lo = jnp.floor(s_star * n) / n
    lo = jnp.where(ok(lo), lo, jnp.maximum(lo - 1.0 / n, 0.0))  # a root rounded up onto the grid
    one = jnp.ones((), a_nom.dtype)
    return jnp.where(ok(one), one, jnp.where(ok(0.0 * one), lo, 0.0 * one))


def _rotor_room(model: VehicleParams, act: ActuatorParams, u, du):
    """Largest ``s >= 0`` keeping every rotor thrust of ``u + s du`` (thrust and roll/pitch torque)
    within the rotor-speed bounds."""
    dt = u.dtype
    A_inv = allocation_inverse(act).astype(dt)
    t_lo, t_hi = act.kf * act.omega_min**2, act.kf * act.omega_max**2
    wrench = lambda x: A_inv @ jnp.concatenate([x[0:3], jnp.zeros(1, dt)])  # noqa: E731
    return _linear_room(wrench(u), wrench(du), t_lo, t_hi)


def _joint_room(act: ActuatorParams, u, du):
    return _linear_room(u[4:6], du[4:6], -act.tau_joint_max, act.tau_joint_max)


def platform_scale(model: VehicleParams, act: ActuatorParams, u_nom, du, a_p_nom, d_a_p, tilt_max,
                   with_joints=False):
    """Scale of the platform correction ``du`` (step 1 of the module docstring); ``with_joints``
    (bool or bool array) adds both arm torques, as the single scale of ``wls`` does."""
    f_lo, f_hi = thrust_bounds(model, act)
    s = jnp.minimum(_rotor_room(model, act, u_nom, du), _linear_room(u_nom[0:1], du[0:1], f_lo, f_hi))
    s = jnp.minimum(s, _tilt_room(model, a_p_nom, d_a_p, tilt_max))
    s = jnp.where(with_joints, jnp.minimum(s, _joint_room(act, u_nom, du)), s)
    return jnp.clip(s, 0.0, 1.0)


def arm_scale(model: VehicleParams, act: ActuatorParams, u, du):
    """Scale of the arm correction ``du`` on top of the shaped platform command ``u`` (step 2)."""
    return jnp.clip(jnp.minimum(_joint_room(act, u, du), _rotor_room(model, act, u, du)), 0.0, 1.0)
