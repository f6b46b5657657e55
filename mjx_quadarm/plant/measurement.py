"""Measurement layer: MJX state of either plant to the 10-DOF ``(q, q_dot)`` (SPEC section 3).

Computed from ``qpos``/``qvel`` only (what an IMU, motion capture, joint encoders and a payload
tracker give), never from quantities MuJoCo caches during the step: after ``mjx.step`` the
cached positions (``site_xpos``) belong to the previous state.

- UAV: position and world velocity from the free joint; ZYX Euler angles from its quaternion;
  ``eta_dot = T_b(eta)^-1 w_b``.
- Arm: joint angles and rates.
- Swing: world angles of the vector from the payload to the hook (eq. 6 inverted), and their
  rates as the exact time derivative of that map. The hook is at the end of link 2 (arm
  forward kinematics); the payload is the tendon plant's free body, or the rigid rod's tip.

Under the tendon plant's options (``plant.options``) the same quantities keep their meaning: the
hook follows joint 1 where it is mounted (``arm_mount``), and the payload point is the cable's
attachment on the box (``payload_attach`` above its centre, turned with it). Default options
take exactly the default path.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_quadarm.model import kinematics as kin
from mjx_quadarm.model.params import VehicleParams
from mjx_quadarm.plant.mjcf import MJCFKind
from mjx_quadarm.plant.options import PlantOptions


def _hat(w):
    z = jnp.zeros_like(w[0])
    return jnp.stack([jnp.stack([z, -w[2], w[1]]), jnp.stack([w[2], z, -w[0]]), jnp.stack([-w[1], w[0], z])])


def _hook(v: VehicleParams, p0, R0, alpha, options: PlantOptions | None = None):
    down = jnp.array([0.0, 0.0, -1.0], dtype=p0.dtype)
    arm = v.l1 * down + v.l2 * (kin.rot_z(alpha[0]) @ kin.rot_y(alpha[1]) @ down)
    if options is not None and options.mounted_off_centre:
        arm = arm + jnp.asarray(options.arm_mount, p0.dtype)
    return p0 + R0 @ arm


def _cable_vector(kind: MJCFKind, v: VehicleParams, p0, R0, alpha, tail, options: PlantOptions | None = None):
    """Hook minus payload position [m]; ``tail`` is the rod angles (rigid) or payload position (tendon)."""
    hook = _hook(v, p0, R0, alpha, options)
    if kind is MJCFKind.RIGID:
        down = jnp.array([0.0, 0.0, -1.0], dtype=p0.dtype)
        R_rod = R0 @ kin.rot_z(alpha[0]) @ kin.rot_y(alpha[1]) @ kin.rot_y(tail[0]) @ kin.rot_x(tail[1])
        return -v.lp * (R_rod @ down)
    return hook - tail


def _split(kind: MJCFKind, qpos, qvel, options: PlantOptions | None = None):
    quat = qpos[3:7] / jnp.linalg.norm(qpos[3:7])
    if kind is MJCFKind.RIGID:
        tail, tail_dot = qpos[9:11], qvel[8:10]
    else:
        tail, tail_dot = qpos[9:12], qvel[8:11]
        if options is not None and options.attach_offset:  # the attachment point on the turning box
            R_p = kin.R_from_quat(qpos[12:16] / jnp.linalg.norm(qpos[12:16]))
            offset = jnp.array([0.0, 0.0, options.attach_offset], qpos.dtype)
            tail = tail + R_p @ offset
            tail_dot = tail_dot + R_p @ jnp.cross(qvel[11:14], offset)  # free joint: body-frame w
    return qpos[0:3], quat, qpos[7:9], qvel[0:3], qvel[3:6], qvel[6:8], tail, tail_dot


def measure(kind: MJCFKind | str, v: VehicleParams, qpos, qvel, options: PlantOptions | None = None):
    """10-DOF ``(q, q_dot)`` from MuJoCo ``qpos, qvel`` of the given plant kind (and tendon options)."""
    kind = MJCFKind(kind)
    p0, quat, alpha, v0, w_b, alpha_dot, tail, tail_dot = _split(kind, qpos, qvel, options)
    R0 = kin.R_from_quat(quat)
    eta = kin.euler_from_R(R0)
    eta_dot = kin.T_body_euler_inv(eta) @ w_b

    def swing(p, R, a, t):
        return kin.swing_from_dir(_cable_vector(kind, v, p, R, a, t, options))

    theta_r, theta_r_dot = jax.jvp(swing, (p0, R0, alpha, tail), (v0, R0 @ _hat(w_b), alpha_dot, tail_dot))
    q = jnp.concatenate([p0, eta, alpha, theta_r])
    qd = jnp.concatenate([v0, eta_dot, alpha_dot, theta_r_dot])
    return q, qd


def cable_length(kind: MJCFKind | str, v: VehicleParams, qpos, options: PlantOptions | None = None):
    """Hook-to-payload (attachment point) distance [m]; equals ``l_p`` on the rigid plant."""
    kind = MJCFKind(kind)
    p0, quat, alpha, *_rest = _split(kind, qpos, jnp.zeros(14, qpos.dtype), options)
    tail = _rest[-2]
    return jnp.linalg.norm(_cable_vector(kind, v, p0, kin.R_from_quat(quat), alpha, tail, options))


def payload_position(kind: MJCFKind | str, v: VehicleParams, qpos, options: PlantOptions | None = None):
    """World position of the payload point [m] (the cable's attachment point under the box option)."""
    kind = MJCFKind(kind)
    p0, quat, alpha, *_rest = _split(kind, qpos, jnp.zeros(14, qpos.dtype), options)
    tail = _rest[-2]
    R0 = kin.R_from_quat(quat)
    return _hook(v, p0, R0, alpha, options) - _cable_vector(kind, v, p0, R0, alpha, tail, options)
