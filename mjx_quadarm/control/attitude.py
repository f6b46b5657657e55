"""Geometric attitude command and SO(3) errors (eqs. 16-23).

Pure functions of one vehicle; the controllers in ``laws.py`` build on them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def hat(w):
    """Skew matrix ``[w]x`` with ``hat(w) @ x = w x x``."""
    z = jnp.zeros_like(w[0])
    return jnp.stack([jnp.stack([z, -w[2], w[1]]), jnp.stack([w[2], z, -w[0]]), jnp.stack([-w[1], w[0], z])])


def vee(S):
    """Inverse of ``hat`` for a skew matrix."""
    return jnp.stack([S[2, 1], S[0, 2], S[1, 0]])


def desired_rotation(force_dir, yaw):
    """``R_0,d = [x_b,d, y_b,d, z_b,d]`` from a desired thrust direction and yaw (eqs. 17-19).

    ``z_b,d = f / |f|``; the heading enters through ``y_c = [-sin psi, cos psi, 0]``:
    ``x_b,d = y_c x z_b,d / |y_c x z_b,d|``, ``y_b,d = z_b,d x x_b,d``. This differs from eq. 18
    (``y_b,d = z_b,d x x_c``) so that the ZYX yaw of ``R_0,d`` -- the yaw the vehicle measures --
    equals ``psi_d`` exactly, whatever the tilt (eq. 18 makes it exact only at level).
    Valid for tilts below 90 deg.
    """
    z_b = force_dir / jnp.linalg.norm(force_dir)
    y_c = jnp.stack([-jnp.sin(yaw), jnp.cos(yaw), jnp.zeros_like(yaw)])
    x_b = jnp.cross(y_c, z_b)
    x_b = x_b / jnp.linalg.norm(x_b)
    y_b = jnp.cross(z_b, x_b)
    return jnp.stack([x_b, y_b, z_b], axis=1)


def attitude_errors(R, R_d, w_body, w_d):
    """``e_R = 1/2 (R_e - R_e^T)^v`` with ``R_e = R_d^T R`` (eq. 21) and ``e_w = w - R_e^T w_d`` (eq. 20)."""
    R_e = R_d.T @ R
    e_R = 0.5 * vee(R_e - R_e.T)
    e_w = w_body - R_e.T @ w_d
    return e_R, e_w, R_e


def feedforward_rates(R_d_of_t, t):
    """Desired body rate ``w_d`` and its derivative of a rotation path ``R_d(t)``, by forward-mode AD.

    ``w_d = (R_d^T dR_d/dt)^v`` in the desired body frame.
    """

    def w_of_t(tt):
        R, R_dot = jax.jvp(R_d_of_t, (tt,), (jnp.ones_like(tt),))
        return vee(R.T @ R_dot)

    w_d, w_d_dot = jax.jvp(w_of_t, (t,), (jnp.ones_like(t),))
    return w_d, w_d_dot
