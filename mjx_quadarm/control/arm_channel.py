"""The mcg law's arm channel: eq. 11 with joint-1 swing-plane steering (SPEC section 5), one vehicle.

Eq. 11, ``delta_alpha_ddot = pinv(M_ua[:, 6:8]) (K_P,u theta + K_D,u theta_dot)``, is an arm
acceleration added to the arm's hold from swing feedback alone; it does not cancel ``M_ua a_nom``
(the platform channel, eqs. 29-32, does that). Under the unactuated dynamics (eq. 25) it changes
the swing acceleration by ``-M_uu^-1 M_ua[:, 6:8] delta = -M_uu^-1 P (K_P,u theta + K_D,u
theta_dot)`` with ``P`` the projection on the arm columns' range, so the positive sign adds
stiffness and damping.

Our readings where the paper is silent (also in ``docs/controllers.md``):

- **theta_r.** Eq. 11's swing is read as the swing about the cable's equilibrium under the
  reference acceleration (``q_c`` along ``a_ref + g e_z``): the oscillation the arm can damp. A
  quasi-static inclination (the figure-8's turns, 13 deg at 1.5 m/s) is the platform's; the
  arm's 2.3 cm cannot hold it, and feeding it back would integrate into joint-2 drift.
- **Joint 1 steers, joint 2 damps.** Joint 2 moves the hook along the link-1 x axis, whose world
  azimuth is ``psi + alpha1`` (small tilt). Joint 1 is driven so that this axis lies in the
  swing plane (joint 2's axis perpendicular to it): ``alpha1 -> beta - psi (mod pi)``, the value
  nearest the joint's present angle. The swing plane's azimuth ``beta`` is the principal axis of
  ``S = h h^T + h_dot h_dot^T / omega_n^2`` with ``h`` the payload's horizontal offset from the
  hook, so it does not flip when the swing passes through zero. Hysteresis near zero swing: the
  steering weight rises from 0 to 1 as the swing amplitude ``sqrt(tr S) / l_p`` goes from
  ``steer_swing`` to twice it, and with the planarity ``(l1 - l2) / (l1 + l2)`` of ``S`` from 0 to
  0.3; below that joint 1 stays where it is (its own angle is the memory, so the law keeps no
  state). At ``alpha2 = 0`` joint 1 does not move the hook (``M_ua[:, 6] = 0``), so eq. 11 acts
  through joint 2's column alone: the pseudoinverse of the 2 x 1 column, with joint 1 reserved
  for steering.
- **Gains.** ``K_P,u = arm_stiffness m_p g l_p`` and ``K_D,u = 2 arm_damping sqrt(m_p g l_p m_p
  l_p^2)``, from the controller's model like the platform channel's, so ``arm_damping`` is the
  damping ratio eq. 11 would add if the arm could realize it. It cannot: within ``|alpha2| <=
  alpha2_max`` the hook moves at most ``a_h = l2 sin(alpha2_max)`` (2.3 cm at 0.4 rad), and a
  pivot moving ``a_h`` in phase with the swing rate removes at most the damping ratio
  ``a_h / (2 l_p theta_0)`` from a swing of amplitude ``theta_0`` (0.029 at 20 deg, l_p = 1.15 m).
  ``arm_stiffness`` is 0 by default: a steady cable inclination (constant acceleration, a gust)
  would drive joint 2 against its range for no damping.
- **The hold.** Joint 2's hold is softer than the pendulum (``kp_hold[1] = 1 /s^2``, ``kd_hold[1] = 2 /s``: an
  acceleration at 2.9 rad/s passes with gain 0.9 and 38 deg of lead) when the
  channel acts: a hold stiffer than the pendulum turns an added acceleration into a late one
  (Table 4's 25 /s^2, 10 /s delays it by 119 deg at 2.9 rad/s, slightly anti-damping).
- **Range.** Over the last 20 % of ``alpha2_max`` (of joint 2's angle 0.1 s ahead at its present
  rate) a correction pushing joint 2 outward fades to 0 and its soft hold stiffens to Table 4's
  arm gains (25 /s^2, 10 /s), which stop it within the range.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mjx_quadarm.control.attitude import desired_rotation
from mjx_quadarm.model.kinematics import swing_from_dir
from mjx_quadarm.model.params import VehicleParams

STEER_PLANARITY = 0.3  # planarity of the swing (0 circular, 1 planar) above which steering is full
RANGE_LOOKAHEAD_S = 0.1  # joint-2 angle predicted this far ahead for the range guard [s]
RANGE_BAND = 0.2  # fraction of alpha2_max over which an outward correction fades to 0


def payload_offset(model: VehicleParams, q_u):
    """Horizontal offset of the payload from the hook, world frame [m]: ``-l_p q_c[0:2]`` (SPEC 1)."""
    tx, ty = q_u[0], q_u[1]
    return -model.lp * jnp.stack([jnp.sin(ty) * jnp.cos(tx), -jnp.sin(tx)])


def relative_swing(model: VehicleParams, ref, ff, q, qd):
    """``(theta_r, theta_r_dot)``: the swing angles and rates [rad, rad/s] relative to the cable's
    equilibrium under the reference acceleration (``q_c`` along ``a_ref + g e_z``; its rate from
    the attitude feed-forward ``w_d`` of that same direction)."""
    g_vec = model.g * jnp.asarray([0.0, 0.0, 1.0], q.dtype)
    R_ref = desired_rotation(ref.a + g_vec, ref.yaw)
    z_dot = R_ref @ jnp.stack([ff.w_d[1], -ff.w_d[0], jnp.zeros((), q.dtype)])  # R_ref (w_d x e_z)
    theta_eq, theta_eq_dot = jax.jvp(swing_from_dir, (R_ref[:, 2],), (z_dot,))
    return q[8:10] - theta_eq, qd[8:10] - theta_eq_dot


def swing_plane(model: VehicleParams, theta_r, theta_r_dot):
    """``(beta, amplitude, planarity)`` of the swing about equilibrium: the swing plane's world azimuth
    [rad] (mod pi), the amplitude [rad] and how planar it is [-] (principal axes of ``S``)."""
    h, h_dot = jax.jvp(lambda qu: payload_offset(model, qu), (theta_r,), (theta_r_dot,))
    omega_sq = model.g / model.lp
    S = jnp.outer(h, h) + jnp.outer(h_dot, h_dot) / omega_sq
    trace = S[0, 0] + S[1, 1]
    diff = S[0, 0] - S[1, 1]
    spread_sq = diff * diff + 4.0 * S[0, 1] ** 2
    live = spread_sq > 1e-20
    spread = jnp.sqrt(jnp.where(live, spread_sq, 1.0)) * live
    beta = 0.5 * jnp.arctan2(jnp.where(live, 2.0 * S[0, 1], 0.0), jnp.where(live, diff, 1.0))
    amp_sq = trace / model.lp**2
    amplitude = jnp.sqrt(jnp.where(amp_sq > 0, amp_sq, 1.0)) * (amp_sq > 0)
    planarity = spread / jnp.where(trace > 0, trace, 1.0)
    return beta, amplitude, planarity


def steering(gains, model: VehicleParams, q, theta_r, theta_r_dot):
    """Joint-1 target [rad] and steering weight [0, 1]: ``alpha1 + w wrap(beta - psi - alpha1)``,
    with ``wrap`` to ``[-pi/2, pi/2)`` (joint 2 acts either way along its axis)."""
    beta, amplitude, planarity = swing_plane(model, theta_r, theta_r_dot)
    err = beta - q[5] - q[6]
    err = err - jnp.pi * jnp.round(err / jnp.pi)
    w_amp = jnp.clip(amplitude / gains.steer_swing - 1.0, 0.0, 1.0)
    w = w_amp * jnp.clip(planarity / STEER_PLANARITY, 0.0, 1.0)
    return q[6] + w * err, w


def range_weight(gains, q, qd):
    """0 inside ``(1 - RANGE_BAND) alpha2_max``, rising to 1 at ``alpha2_max``, of joint 2's angle
    ``RANGE_LOOKAHEAD_S`` ahead at its present rate."""
    ahead = q[7] + RANGE_LOOKAHEAD_S * qd[7]
    band = RANGE_BAND * gains.alpha2_max
    return jnp.clip((jnp.abs(ahead) - (gains.alpha2_max - band)) / band, 0.0, 1.0), ahead


def hold_accel(gains, q, qd, alpha1_target):
    """Arm accelerations of the channel's hold [rad/s^2]: joint 1 to its steered angle, joint 2 to 0;
    joint 2's soft hold stiffens to Table 4's arm gains across the range band (``range_weight``)."""
    target = jnp.stack([alpha1_target, jnp.zeros((), q.dtype)])
    r, _ = range_weight(gains, q, qd)
    kp_h, kd_h = jnp.asarray(gains.kp_hold, q.dtype), jnp.asarray(gains.kd_hold, q.dtype)
    kp = jnp.stack([kp_h[0], kp_h[1] + r * (gains.kp_arm[1] - kp_h[1])])
    kd = jnp.stack([kd_h[0], kd_h[1] + r * (gains.kd_arm[1] - kd_h[1])])
    return -kp * (q[6:8] - target) - kd * qd[6:8]


def eq11_accel(gains, model: VehicleParams, M_ua, theta_r, theta_r_dot):
    """Eq. 11 through joint 2's column: ``(0, c^T (K_P,u theta_r + K_D,u theta_r_dot) / c^T c)``
    [rad/s^2], ``c = M_ua[:, 7]``, before the range guard."""
    k_grav = model.mp * model.g * model.lp
    kp = gains.arm_stiffness * k_grav
    kd = 2.0 * gains.arm_damping * jnp.sqrt(k_grav * model.mp * model.lp**2)
    r = kp * theta_r + kd * theta_r_dot
    c = M_ua[:, 7]
    cc = jnp.dot(c, c)
    ok = cc > 1e-12
    d2 = jnp.where(ok, jnp.dot(c, r) / jnp.where(ok, cc, 1.0), 0.0)
    return jnp.stack([jnp.zeros((), d2.dtype), d2])


def range_room(gains, q, qd, delta):
    """Scale in [0, 1] for ``delta`` (2,): 1 unless it pushes joint 2 outward into the range band."""
    r, ahead = range_weight(gains, q, qd)
    return jnp.where(delta[1] * ahead > 0, 1.0 - r, 1.0)
