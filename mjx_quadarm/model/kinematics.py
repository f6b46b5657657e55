"""Kinematics of the 10-DOF quadrotor-arm-payload system (paper Section 2.2; SPEC section 1).

Generalized coordinates ``q = [x0, y0, z0, phi, theta, psi, alpha1, alpha2, theta_x, theta_y]``.
All functions are for one vehicle and pure JAX; batch them with ``jax.vmap``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from mjx_quadarm.model.params import VehicleParams

E_Z = (0.0, 0.0, 1.0)


def rot_x(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([o, z, z]), jnp.stack([z, c, -s]), jnp.stack([z, s, c])])


def rot_y(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, z, s]), jnp.stack([z, o, z]), jnp.stack([-s, z, c])])


def rot_z(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def R_world_body(eta):
    """ZYX rotation ``R0 = Rz(psi) Ry(theta) Rx(phi)`` from body to world (Section 2.1)."""
    return rot_z(eta[2]) @ rot_y(eta[1]) @ rot_x(eta[0])


def T_body_euler(eta):
    """``T_b(eta)`` with ``w_body = T_b eta_dot`` (eq. 2). Singular at theta = +-pi/2."""
    phi, theta = eta[0], eta[1]
    sp, cp, st, ct = jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta)
    z, o = jnp.zeros_like(phi), jnp.ones_like(phi)
    return jnp.stack([jnp.stack([o, z, -st]), jnp.stack([z, cp, sp * ct]), jnp.stack([z, -sp, cp * ct])])


def T_body_euler_inv(eta):
    """``T_b(eta)^-1`` in closed form, ``eta_dot = T_b^-1 w_body`` (eq. 2 inverted; theta != +-pi/2)."""
    phi, theta = eta[0], eta[1]
    sp, cp, ct = jnp.sin(phi), jnp.cos(phi), jnp.cos(theta)
    tt, sec = jnp.tan(theta), 1.0 / ct
    z, o = jnp.zeros_like(phi), jnp.ones_like(phi)
    return jnp.stack([jnp.stack([o, sp * tt, cp * tt]), jnp.stack([z, cp, -sp]), jnp.stack([z, sp * sec, cp * sec])])


def T_body_euler_dot(eta, eta_dot):
    """``d T_b / dt`` along ``eta_dot`` in closed form (eq. 2)."""
    phi, theta = eta[0], eta[1]
    dphi, dtheta = eta_dot[0], eta_dot[1]
    sp, cp, st, ct = jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta)
    z = jnp.zeros_like(phi)
    return jnp.stack([jnp.stack([z, z, -ct * dtheta]),
                      jnp.stack([z, -sp * dphi, cp * ct * dphi - sp * st * dtheta]),
                      jnp.stack([z, -cp * dphi, -sp * ct * dphi - cp * st * dtheta])])


def euler_from_R(R):
    """ZYX Euler angles ``[phi, theta, psi]`` of a rotation matrix (inverse of ``R_world_body``)."""
    phi = jnp.arctan2(R[2, 1], R[2, 2])
    theta = -jnp.arcsin(jnp.clip(R[2, 0], -1.0, 1.0))
    psi = jnp.arctan2(R[1, 0], R[0, 0])
    return jnp.stack([phi, theta, psi])


def quat_from_R(R):
    """Unit quaternion ``[w, x, y, z]`` (MuJoCo order) of a rotation matrix near identity tilt.

    Uses the ``w``-branch, valid for rotations of less than pi, which covers the working domain.
    """
    w = 0.5 * jnp.sqrt(jnp.maximum(1.0 + R[0, 0] + R[1, 1] + R[2, 2], 1e-12))
    x = (R[2, 1] - R[1, 2]) / (4 * w)
    y = (R[0, 2] - R[2, 0]) / (4 * w)
    z = (R[1, 0] - R[0, 1]) / (4 * w)
    return jnp.stack([w, x, y, z])


def R_from_quat(quat):
    """Rotation matrix of a unit quaternion ``[w, x, y, z]``."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
        ]
    )


def cable_dir(theta_x, theta_y):
    """Unit vector ``q_c`` from the payload up to the hook (eq. 6, SPEC section 1)."""
    cx, sx, cy, sy = jnp.cos(theta_x), jnp.sin(theta_x), jnp.cos(theta_y), jnp.sin(theta_y)
    return jnp.stack([sy * cx, -sx, cx * cy])


def swing_from_dir(q_c):
    """World swing angles ``(theta_x, theta_y)`` of a (not necessarily unit) cable vector."""
    theta_x = jnp.arctan2(-q_c[1], jnp.sqrt(q_c[0] ** 2 + q_c[2] ** 2))
    theta_y = jnp.arctan2(q_c[0], q_c[2])
    return jnp.stack([theta_x, theta_y])


def swing_angle(theta_x, theta_y):
    """Total swing angle from the vertical ``arccos(cos tx cos ty)`` [rad].

    Evaluated as ``atan2(|q_c,horizontal|, q_c,z)``, which is equal but has a finite derivative
    at zero swing (``arccos`` has an infinite one there, which poisons gradients).
    """
    q_c = cable_dir(theta_x, theta_y)
    h2 = q_c[0] ** 2 + q_c[1] ** 2
    pos = h2 > 0
    h = jnp.where(pos, jnp.sqrt(jnp.where(pos, h2, 1.0)), 0.0)
    return jnp.arctan2(h, q_c[2])


class Frames(NamedTuple):
    """World-frame positions [m] and orientations of every part for one configuration."""

    p_world_uav: jnp.ndarray  # UAV centre of mass = joint 1
    R_world_body: jnp.ndarray  # UAV body
    p_world_link1_com: jnp.ndarray
    R_world_link1: jnp.ndarray
    p_world_joint2: jnp.ndarray  # end of link 1
    p_world_link2_com: jnp.ndarray
    R_world_link2: jnp.ndarray
    p_world_hook: jnp.ndarray  # end of link 2, cable attachment
    p_world_payload: jnp.ndarray


def forward_kinematics(v: VehicleParams, q) -> Frames:
    """Positions and rotations of all bodies (SPEC section 1).

    ``p1 = p0 + R0 [0,0,-l1]``, ``R1 = R0 Rz(alpha1)``, ``R2 = R1 Ry(alpha2)``,
    ``p2 = p1 + R2 [0,0,-l2]``, ``p_p = p2 - l_p q_c``.
    """
    p0, eta = q[0:3], q[3:6]
    R0 = R_world_body(eta)
    R1 = R0 @ rot_z(q[6])
    R2 = R1 @ rot_y(q[7])
    down = jnp.array([0.0, 0.0, -1.0], dtype=q.dtype)
    p1 = p0 + v.l1 * (R0 @ down)
    c1 = p0 + 0.5 * v.l1 * (R0 @ down)
    p2 = p1 + v.l2 * (R2 @ down)
    c2 = p1 + 0.5 * v.l2 * (R2 @ down)
    pp = p2 - v.lp * cable_dir(q[8], q[9])
    return Frames(p0, R0, c1, R1, p1, c2, R2, p2, pp)


def angular_velocity_jacobians(q):
    """World angular-velocity Jacobians ``(Jw0, Jw1, Jw2)``, each (3, 10), of UAV and links (eqs. 3-5).

    ``w0 = R0 T_b eta_dot``, ``w1 = w0 + alpha1_dot R0 e_z``, ``w2 = w1 + alpha2_dot R1 e_y``.
    """
    eta = q[3:6]
    R0 = R_world_body(eta)
    R1 = R0 @ rot_z(q[6])
    z3 = jnp.zeros((3, 3), dtype=q.dtype)
    z1 = jnp.zeros((3, 1), dtype=q.dtype)
    Tw = R0 @ T_body_euler(eta)
    a1 = R0[:, 2:3]
    a2 = R1[:, 1:2]
    Jw0 = jnp.concatenate([z3, Tw, z1, z1, z1, z1], axis=1)
    Jw1 = jnp.concatenate([z3, Tw, a1, z1, z1, z1], axis=1)
    Jw2 = jnp.concatenate([z3, Tw, a1, a2, z1, z1], axis=1)
    return Jw0, Jw1, Jw2
