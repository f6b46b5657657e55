"""Controllers ``pd`` and ``mcg`` (paper Section 3; SPEC section 5), pure JAX, one vehicle.

A controller is built once from its name and swing mode (``make_controller``); the returned
function ``control(gains, model, ref, ff, q, q_dot) -> (u, info)`` sees only measured states,
the reference, and its own model parameters ``model`` (a ``VehicleParams``; nominal, identified,
or with an estimated payload mass). ``u = [f_T, tau_phi, tau_theta, tau_psi, tau_a1, tau_a2]``.

``pd``: position PD to thrust and attitude (eqs. 14-19), SO(3) attitude PD without gyroscopic or
feed-forward terms, arm held at zero by a joint PD.

``mcg``: the same position law and attitude command, the SO(3) law with gyroscopic and
feed-forward terms (eq. 23) turned into desired accelerations ``a_a,d`` of all eight actuated
coordinates, swing compensation in two channels, and the MCG law
``u = B_a^+ (M_aa a_comp + M_au q_ddot_u* + C_a + G_a)`` (eqs. 34-37). The channels (SPEC 5):
the platform channel, the WLS of eqs. 29-32 on the platform columns 0:6 of ``M_ua``; the arm
channel, eq. 11 with joint-1 swing-plane steering (``arm_channel``). Modes ``none``, ``uav``
(platform), ``arm``, ``coop`` (both) and ``wls`` (the literal eq. 31 on all eight columns with one
shaping scale, which puts ~98 % of the correction on translation). Our readings where the paper
is silent (also in ``docs/controllers.md``):

- eq. 28 with its signs restored: ``r = K_D,u q_dot_u + K_P,u q_u - C_u q_dot - G_u``;
- ``K_P,u = k_Pu (m_p g l_p) I`` and ``K_D,u = 2 zeta_u sqrt(K_P,u m_p l_p^2) I`` from the controller's
  model, so that ``k_Pu = 1`` leaves the natural gravity stiffness and adds only damping
  (Table 4 gives no swing gains);
- Tikhonov ``eps = eps_wls * tr(A A^T) / 2`` (relative, so one value serves every m_p, l_p);
- the platform-translation part of the correction enters through the thrust direction: the
  corrected ``a_p`` is what the attitude command is built from (a quadrotor realizes horizontal
  acceleration only by tilting), and ``eta_ddot,d`` is recomputed from it;
- saturation priority (section 5.1), per channel (``shaping``): the nominal command is never
  scaled; the platform correction keeps the largest share that fits rotors, thrust and
  ``tilt_max`` (the working domain's pi/6); the arm correction, on top of it, the share that fits
  the arm torques and rotors;
- ``omega_d`` and its derivative are the feed-forward of the attitude the reference acceleration
  alone demands (exact, by forward-mode AD through the trajectory); feedback adds none.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_quadarm.control import arm_channel, shaping
from mjx_quadarm.control.attitude import attitude_errors, desired_rotation, hat
from mjx_quadarm.control.reference import Reference
from mjx_quadarm.core.registry import Registry
from mjx_quadarm.model import dynamics as dyn, kinematics as kin
from mjx_quadarm.model.params import ActuatorParams, VehicleParams


class ControllerName(str, Enum):
    PD = "pd"
    MCG = "mcg"
    TUNED = "tuned"  # the mcg law with gains from ``quadarm tune`` (a gains TOML), not Table 4's

    @property
    def law(self) -> "ControllerName":
        """The control law this name runs (``tuned`` is ``mcg`` with other gains)."""
        return ControllerName.MCG if self is ControllerName.TUNED else self


class SwingMode(str, Enum):
    """Which swing-compensation channels act (SPEC section 5)."""

    NONE = "none"  # neither channel
    ARM = "arm"  # the arm channel (eq. 11, joint 1 steered) alone
    UAV = "uav"  # the platform channel (eqs. 29-32 on columns 0:6) alone: "No Arm" of Table 7
    COOP = "coop"  # both channels: "With Arm" of Table 7
    WLS = "wls"  # the literal eq. 31 on all eight columns, one shaping scale (the first reading's coop)


SWING_MODES = tuple(m.value for m in SwingMode)  # a row's ``mode`` is its index here (batch data)
#: Per mode: the columns of ``M_ua`` the platform channel's WLS may use (a 0/1 mask of eight).
PLATFORM_COLUMNS = {
    SwingMode.NONE: np.zeros(8), SwingMode.ARM: np.zeros(8), SwingMode.UAV: np.r_[np.ones(6), np.zeros(2)],
    SwingMode.COOP: np.r_[np.ones(6), np.zeros(2)], SwingMode.WLS: np.ones(8),
}
PLATFORM_TABLE = np.stack([PLATFORM_COLUMNS[SwingMode(m)] for m in SWING_MODES])  # (modes, 8)
ARM_CHANNEL_TABLE = np.array([SwingMode(m) in (SwingMode.ARM, SwingMode.COOP) for m in SWING_MODES])
SINGLE_SCALE_TABLE = np.array([SwingMode(m) is SwingMode.WLS for m in SWING_MODES])


def mode_index(mode: SwingMode | str) -> int:
    return SWING_MODES.index(SwingMode(mode).value)


class PDGains(NamedTuple):
    """Table 4 "Traditional" gains; arm-joint gains are ours (the paper gives none).

    kp_pos [1/s^2], kd_pos [1/s] (eq. 14); kp_att [N m/rad], kd_att [N m s/rad];
    kp_arm [N m/rad], kd_arm [N m s/rad]; ki_pos [1/s^3]: integral action on the position error
    (ours: section 3.3 mentions it, Table 4 gives none, so 0 is Table 4's law).
    """

    kp_pos: np.ndarray
    kd_pos: np.ndarray
    kp_att: np.ndarray
    kd_att: np.ndarray
    kp_arm: np.ndarray
    kd_arm: np.ndarray
    ki_pos: np.ndarray = np.zeros(3)


class MCGGains(NamedTuple):
    """Table 4 MCG-FBL gains plus the terms the paper leaves open.

    kp_pos [1/s^2], kd_pos [1/s]; kp_att [N m/rad], kd_att [N m s/rad] (eq. 23, divided by the
    UAV inertia into angular accelerations); kp_arm [1/s^2], kd_arm [1/s] (arm held at zero);
    swing_stiffness [-] and swing_damping [-] (the platform channel's ``K_P,u, K_D,u`` relative
    to the payload pendulum, see module docstring); k_coup [-] in [0, 1] (eq. 32, both channels);
    eps_wls [-] (eq. 31); svd_tol [-] (eq. 37, threshold relative to sigma_max); tilt_max [rad]:
    the swing correction may not tilt the desired attitude past this (command shaping, 5.1).

    The arm channel (eq. 11, ``arm_channel``): k_arm [-] in [0, 1], its gain (the channel acts,
    joint-1 steering included, only where ``k_coup k_arm > 0``); arm_stiffness [-] and arm_damping [-] (eq. 11's ``K_P,u, K_D,u`` relative to
    the pendulum); kp_hold [1/s^2], kd_hold [1/s] (2,): the arm's hold while the channel acts
    (joint 1 to its steered angle, joint 2 to zero); steer_swing [rad]: swing amplitude where
    steering starts (full at twice it); alpha2_max [rad]: joint-2 range the channel may use.

    ki_pos [1/s^3]: integral action on the position error, as in ``PDGains`` (0: Table 4's law).
    """

    kp_pos: np.ndarray
    kd_pos: np.ndarray
    kp_att: np.ndarray
    kd_att: np.ndarray
    kp_arm: np.ndarray
    kd_arm: np.ndarray
    swing_stiffness: np.ndarray
    swing_damping: np.ndarray
    k_coup: float
    eps_wls: float
    svd_tol: float
    tilt_max: float
    k_arm: float = 1.0
    arm_stiffness: float = 0.0
    arm_damping: float = 0.3
    kp_hold: np.ndarray = np.array([25.0, 1.0])
    kd_hold: np.ndarray = np.array([10.0, 2.0])
    steer_swing: float = float(np.radians(1.0))
    alpha2_max: float = 0.4
    ki_pos: np.ndarray = np.zeros(3)


ARM_CHANNEL_FIELDS = ("k_arm", "arm_stiffness", "arm_damping", "kp_hold", "kd_hold", "steer_swing", "alpha2_max")


def pd_gains() -> PDGains:
    return PDGains(
        kp_pos=np.array([2.0, 2.0, 4.0]), kd_pos=np.array([3.0, 3.0, 4.0]),
        kp_att=np.array([6.45, 6.33, 1.53]), kd_att=np.array([0.84, 0.83, 0.28]),
        kp_arm=np.array([0.01, 0.05]), kd_arm=np.array([0.002, 0.01]),
    )


def mcg_gains(k_coup: float = 1.0) -> MCGGains:
    return MCGGains(
        kp_pos=np.array([3.0, 3.0, 5.0]), kd_pos=np.array([4.0, 4.0, 5.0]),
        kp_att=np.array([8.0, 8.0, 3.0]), kd_att=np.array([1.2, 1.2, 0.5]),
        kp_arm=np.array([25.0, 25.0]), kd_arm=np.array([10.0, 10.0]),
        swing_stiffness=np.array([1.0, 1.0]), swing_damping=np.array([0.5, 0.5]),
        k_coup=float(k_coup), eps_wls=1e-3, svd_tol=1e-3, tilt_max=float(np.pi / 6),
    )


class AttitudeFF(NamedTuple):
    """Attitude feed-forward: desired body rate [rad/s] and its derivative [rad/s^2]."""

    w_d: jnp.ndarray
    w_d_dot: jnp.ndarray


class ControlInfo(NamedTuple):
    """Diagnostics of one control step."""

    delta_norm: jnp.ndarray  # |k_coup * Delta a_a| of the platform channel before shaping
    shaping: jnp.ndarray  # scale s in [0, 1] kept of the platform channel's correction
    R_d: jnp.ndarray  # desired attitude
    delta_arm: jnp.ndarray  # joint-2 acceleration of the arm channel (eq. 11) before shaping [rad/s^2]
    shaping_arm: jnp.ndarray  # scale in [0, 1] kept of the arm channel's correction
    a_cmd: jnp.ndarray  # (8,) actuated accelerations the command realizes on the model [SI]

    @classmethod
    def nominal(cls, R_d, a_cmd=None) -> "ControlInfo":
        """No swing correction (``a_cmd`` zero when the law has none to report)."""
        z = jnp.zeros((), R_d.dtype)
        a_cmd = jnp.zeros(8, R_d.dtype) if a_cmd is None else a_cmd
        return cls(z, z + 1.0, R_d, z, z + 1.0, a_cmd)


E_Z = np.array([0.0, 0.0, 1.0])


def _position_accel(gains, ref: Reference, q, qd):
    """``a_p,d = p_ddot_d + K_D,p (p_dot_d - p_dot) + K_P,p (p_d - p)`` (eq. 14), plus
    ``K_I,p int (p_d - p) dt`` where the loop keeps the integral (``ref.e_int``; anti-windup there)."""
    a = ref.a + gains.kd_pos * (ref.v - qd[0:3]) + gains.kp_pos * (ref.p - q[0:3])
    if ref.e_int is None:
        return a
    return a + gains.ki_pos * ref.e_int


def pd_control(gains: PDGains, model: VehicleParams, act: ActuatorParams, ref: Reference, ff: AttitudeFF, q, qd,
               mode=0):
    """Traditional PD (Table 4): eqs. 14-19, SO(3) PD without gyroscopic or feed-forward terms (no ``mode``)."""
    g_vec = model.g * jnp.asarray(E_Z, q.dtype)
    a_p = _position_accel(gains, ref, q, qd)
    f_T = model.m_total * jnp.linalg.norm(a_p + g_vec)  # eq. 15
    R_d = desired_rotation(a_p + g_vec, ref.yaw)
    R = kin.R_world_body(q[3:6])
    w_b = kin.T_body_euler(q[3:6]) @ qd[3:6]
    e_R, _, _ = attitude_errors(R, R_d, w_b, jnp.zeros(3, q.dtype))
    tau = -gains.kp_att * e_R - gains.kd_att * w_b
    tau_arm = -gains.kp_arm * q[6:8] - gains.kd_arm * qd[6:8]
    u = jnp.concatenate([f_T[None], tau, tau_arm])
    return u, ControlInfo.nominal(R_d)


def regularized_pinv(B, rel_tol):
    """``B^+ = V Sigma_r^-1 U^T`` dropping singular values ``<= rel_tol * sigma_max`` (eqs. 36-37).

    The SVD's derivative is undefined where singular values coincide (``B_a`` has five equal ones
    at level flight), so gradients flow through the equal, smooth ``(B^T B)^-1 B^T`` whenever no
    singular value is dropped; the thresholded SVD value is used (without gradient) otherwise.
    """
    B_ng = jax.lax.stop_gradient(B)
    U, S, Vt = jnp.linalg.svd(B_ng, full_matrices=False)
    keep = S > rel_tol * S[0]
    S_inv = jnp.where(keep, 1.0 / jnp.where(keep, S, 1.0), 0.0)
    p_svd = (Vt.T * S_inv) @ U.T
    full_rank = jnp.all(keep)
    B_safe = jnp.where(full_rank, B, jnp.eye(*B.shape, dtype=B.dtype))
    p_smooth = jnp.linalg.solve(B_safe.T @ B_safe, B_safe.T)
    return jnp.where(full_rank, p_smooth, p_svd)


def input_pinv(q, rel_tol):
    """``B_a^+`` of the actuated rows of ``B(q)`` (eqs. 36-37) in closed form, equal to
    ``regularized_pinv(input_matrix(q)[0:8], rel_tol)`` (tested) at a fraction of its cost.

    ``B_a = blockdiag(R0 e_z, T_b^T, I_2)`` and ``T_b = R_x(phi)^T N`` with
    ``N = [[1, 0, -s], [0, 1, 0], [0, 0, c]]`` (``s, c = sin, cos theta``), so the singular
    values of ``B_a`` are four ones and those of ``P = [[1, 0], [-s, c]]``:
    ``sigma_1,2^2 = 1 +- |s|``. Each is kept where it exceeds ``rel_tol sigma_1`` as in eq. 37;
    with ``sigma_2`` alone dropped (near theta = +-pi/2), ``P^+ = P^T (P P^T - sigma_2^2 I) /
    (sigma_1^2 (sigma_1^2 - sigma_2^2))`` (= ``v_1 u_1^T / sigma_1``).
    """
    dt = q.dtype
    phi, theta = q[3], q[4]
    sp, cp, st, ct = jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta)
    abs_s = jnp.abs(st)
    s1_sq, s2_sq = 1.0 + abs_s, 1.0 - abs_s
    cut = rel_tol * jnp.sqrt(s1_sq)  # rel_tol * sigma_max
    keep_one = 1.0 > cut
    keep_1, keep_2 = jnp.sqrt(s1_sq) > cut, jnp.sqrt(jnp.maximum(s2_sq, 0.0)) > cut
    o, z = jnp.ones((), dt), jnp.zeros((), dt)
    P = jnp.stack([jnp.stack([o, z]), jnp.stack([-st, ct])])
    ct_safe = jnp.where(keep_2, ct, 1.0)
    P_inv = jnp.stack([jnp.stack([o, z]), jnp.stack([st / ct_safe, 1.0 / ct_safe])])
    PPt = P @ P.T
    den = jnp.where(keep_2 | ~keep_1, 1.0, s1_sq * (s1_sq - s2_sq))
    P_trunc = P.T @ (PPt - s2_sq * jnp.eye(2, dtype=dt)) / den
    P_plus = jnp.where(keep_2, P_inv, jnp.where(keep_1, P_trunc, 0.0))
    # (N^T)^+ in the coordinates (0, 1, 2): P^+ on (0, 2), the middle one unchanged.
    one_kept = jnp.where(keep_one, o, z)
    Nt_plus = jnp.stack([jnp.stack([P_plus[0, 0], z, P_plus[0, 1]]), jnp.stack([z, one_kept, z]),
                         jnp.stack([P_plus[1, 0], z, P_plus[1, 1]])])
    X = jnp.stack([jnp.stack([o, z, z]), jnp.stack([z, cp, sp]), jnp.stack([z, -sp, cp])])  # R_x(phi)^T
    Tbt_plus = X @ Nt_plus  # (T_b^T)^+ = (N^T X^T)^+ = X (N^T)^+
    e_thrust = kin.R_world_body(q[3:6])[:, 2] * one_kept
    out = jnp.zeros((6, 8), dt)
    out = out.at[0, 0:3].set(e_thrust)
    out = out.at[1:4, 3:6].set(Tbt_plus)
    return out.at[4:6, 6:8].set(one_kept * jnp.eye(2, dtype=dt))


def wls_correction(M_ua, M_uu, e, columns, eps_rel):
    """``Delta = argmin |M_ua' d - e|^2_W + eps |d|^2`` with ``W = M_uu^-1`` (eqs. 30-31).

    ``M_ua'`` keeps only ``columns`` (a 0/1 mask of the eight actuated coordinates), so the
    correction is exactly zero outside them. Closed form ``A^T (A A^T + eps I)^-1 b`` with
    ``A = L^T M_ua'``, ``b = L^T e`` and ``W = L L^T``; ``eps = eps_rel tr(A A^T) / 2``.
    """
    P = M_ua * columns
    N = P @ P.T
    # with W = L L^T = M_uu^-1: A A^T + eps I = L^T (N + eps M_uu) L, so the correction is
    # P^T (N + eps M_uu)^-1 e and tr(A A^T) = tr(N M_uu^-1): no factorization (2 x 2 closed forms)
    eps = eps_rel * 0.5 * jnp.trace(N @ dyn.inv2(M_uu)) + 1e-30
    return P.T @ (dyn.inv2(N + eps * M_uu) @ e)


def swing_gains(gains: MCGGains, model: VehicleParams):
    """``(K_P,u, K_D,u)`` diagonals from the pendulum of the controller's model."""
    k_grav = model.mp * model.g * model.lp
    kp = gains.swing_stiffness * k_grav
    kd = 2.0 * gains.swing_damping * jnp.sqrt(kp * model.mp * model.lp**2)
    return kp, kd


def _attitude_accel(gains: MCGGains, model: VehicleParams, R_d, ff: AttitudeFF, q, qd):
    """``eta_ddot,d`` from eq. 23 divided by the UAV inertia (gyroscopic term left to ``C``)."""
    eta, eta_dot = q[3:6], qd[3:6]
    Tb = kin.T_body_euler(eta)
    w_b = Tb @ eta_dot
    R = kin.R_world_body(eta)
    e_R, e_w, R_e = attitude_errors(R, R_d, w_b, ff.w_d)
    J = jnp.asarray(model.I0, q.dtype)
    w_dot = (-gains.kp_att * e_R - gains.kd_att * e_w) / J + R_e.T @ ff.w_d_dot - hat(w_b) @ (R_e.T @ ff.w_d)
    return kin.T_body_euler_inv(eta) @ (w_dot - kin.T_body_euler_dot(eta, eta_dot) @ eta_dot)


def _mode_entry(table, mode, dtype):
    """A mode's entry of a per-mode table: NumPy for a Python int (fixed when traced), else gathered."""
    if isinstance(mode, (int, np.integer)):
        return table[int(mode)]
    return jnp.asarray(table, dtype)[mode]


def mcg_law(gains: MCGGains, model: VehicleParams, act: ActuatorParams, ref: Reference, ff: AttitudeFF, q, qd,
            mode=0, terms: dyn.Terms | None = None):
    """The MCG law (eqs. 23-37) with swing ``mode`` an index of ``SWING_MODES``: a Python int (only
    its channels are traced) or an int32 array (batch data: every channel is computed and each row
    keeps its own; ``none`` rows get exactly the nominal command). ``terms``: ``M, C q_dot, G`` of
    ``model`` at ``(q, q_dot)`` if the caller has them (the loop shares one evaluation with the
    estimator), else evaluated here.

    Channels (SPEC 5): the platform channel corrects the desired actuated accelerations by the WLS
    of eqs. 29-32 on its mode's columns; the arm channel (``arm_channel``) adds eq. 11's joint-2
    acceleration and steers joint 1. Each is shaped on its own (``shaping``)."""
    dt = q.dtype
    concrete = isinstance(mode, (int, np.integer))
    g_vec = model.g * jnp.asarray(E_Z, dt)
    M, h, G = dyn.model_terms(model, q, qd) if terms is None else terms
    M_aa, M_au, M_ua, M_uu = M[:8, :8], M[:8, 8:], M[8:, :8], M[8:, 8:]
    M_uu_inv = dyn.inv2(M_uu)
    B_pinv = input_pinv(q, gains.svd_tol)
    arm_mode = _mode_entry(ARM_CHANNEL_TABLE, mode, bool)
    alpha_dd = -gains.kp_arm * q[6:8] - gains.kd_arm * qd[6:8]
    if not (concrete and not arm_mode):
        arm_on = arm_mode & (gains.k_coup * gains.k_arm > 0)
        theta_r, theta_r_dot = arm_channel.relative_swing(model, ref, ff, q, qd)
        alpha1_target, _ = arm_channel.steering(gains, model, q, theta_r, theta_r_dot)
        alpha_dd = jnp.where(arm_on, arm_channel.hold_accel(gains, q, qd, alpha1_target), alpha_dd)

    def accel_command(a_p, extra):
        """``a_a,d`` for a position acceleration, plus an attitude/arm correction ``extra`` (5,)."""
        R_d = desired_rotation(a_p + g_vec, ref.yaw)
        eta_dd = _attitude_accel(gains, model, R_d, ff, q, qd)
        return jnp.concatenate([a_p, eta_dd + extra[0:3], alpha_dd + extra[3:5]]), R_d

    def law(a_comp):
        """Eqs. 34-35."""
        qdd_u = -M_uu_inv @ (M_ua @ a_comp + h[8:] + G[8:])
        return B_pinv @ (M_aa @ a_comp + M_au @ qdd_u + h[:8] + G[:8])

    a_p = _position_accel(gains, ref, q, qd)
    a_nom, R_d = accel_command(a_p, jnp.zeros(5, dt))
    u_nom = law(a_nom)
    if concrete and int(mode) == 0:
        return u_nom, ControlInfo.nominal(R_d, a_nom)
    zero = jnp.zeros((), dt)
    u, a_cmd, info = u_nom, a_nom, ControlInfo.nominal(R_d, a_nom)
    cols = _mode_entry(PLATFORM_TABLE, mode, dt)
    if not (concrete and not np.any(cols)):  # the platform channel, eqs. 28-32
        kp_u, kd_u = swing_gains(gains, model)
        r = kd_u * qd[8:] + kp_u * q[8:] - h[8:] - G[8:]  # eq. 28
        e = M_ua @ a_nom - r  # eq. 29
        delta = gains.k_coup * wls_correction(M_ua, M_uu, e, cols, gains.eps_wls)
        a_full, R_d_full = accel_command(a_p - delta[0:3], -delta[3:8])
        u_full = law(a_full)
        single = _mode_entry(SINGLE_SCALE_TABLE, mode, bool)
        s = shaping.platform_scale(model, act, u_nom, u_full - u_nom, a_p, -delta[0:3], gains.tilt_max, single)
        on = jnp.any(cols > 0)
        u = jnp.where(on, u_nom + s * (u_full - u_nom), u_nom)
        a_cmd = jnp.where(on, a_nom + s * (a_full - a_nom), a_nom)
        info = info._replace(delta_norm=jnp.where(on, _safe_norm(delta), zero), shaping=jnp.where(on, s, zero + 1.0),
                             R_d=jnp.where(on, R_d_full, R_d))
    if not (concrete and not arm_mode):  # the arm channel, eq. 11, on top of the shaped platform command
        d_alpha = gains.k_coup * gains.k_arm * arm_channel.eq11_accel(gains, model, M_ua, theta_r, theta_r_dot)
        d_alpha = d_alpha * arm_channel.range_room(gains, q, qd, d_alpha)
        d_a = jnp.concatenate([jnp.zeros(6, dt), d_alpha])
        du = B_pinv @ (M_aa @ d_a - M_au @ (M_uu_inv @ (M_ua @ d_a)))  # eq. 35 is affine in a
        s_arm = shaping.arm_scale(model, act, u, du)
        on_arm = arm_on
        u = jnp.where(on_arm, u + s_arm * du, u)
        a_cmd = jnp.where(on_arm, a_cmd + s_arm * d_a, a_cmd)
        info = info._replace(delta_arm=jnp.where(on_arm, d_alpha[1], zero), shaping_arm=jnp.where(on_arm, s_arm,
                                                                                                  zero + 1.0))
    return u, info._replace(a_cmd=a_cmd)


def _safe_norm(x):
    """Euclidean norm with a zero (not NaN) derivative at the origin."""
    n2 = jnp.sum(x * x)
    pos = n2 > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, n2, 1.0)), 0.0)


def _mcg_control(mode: SwingMode):
    index = mode_index(mode)

    def control(gains: MCGGains, model: VehicleParams, act: ActuatorParams, ref: Reference, ff: AttitudeFF, q, qd):
        return mcg_law(gains, model, act, ref, ff, q, qd, index)

    return control


ControlFn = Callable[..., tuple]


@dataclass(frozen=True)
class Law:
    """A control law the closed loop can run; registered in ``LAWS`` under its name.

    control: ``(gains, model, act, ref, ff, q, q_dot, mode) -> (u, ControlInfo)`` for one vehicle;
      ``mode`` is an index of ``SWING_MODES`` (Python int or int32 batch data);
    default_gains: ``k_coup -> gains`` (a pytree; Table 4's where the law is the paper's);
    modes: the swing modes it accepts; feedforward: whether it uses the attitude feed-forward
    ``AttitudeFF`` (the loop computes it only for rows that need it); estimator: whether its model
    may take the RLS payload-mass estimate; model_terms: whether ``control`` takes a keyword
    ``terms`` (``dynamics.Terms`` of its model at the measured state, shared with the estimator).
    """

    name: str
    control: ControlFn
    default_gains: Callable[[float], Any]
    modes: tuple[str, ...] = ("none",)
    feedforward: bool = False
    estimator: bool = False
    model_terms: bool = False


LAWS: Registry[Law] = Registry("controller")
LAWS.register("pd", Law("pd", pd_control, lambda k_coup=0.0: pd_gains()))
LAWS.register("mcg", Law("mcg", mcg_law, mcg_gains, SWING_MODES, feedforward=True, estimator=True,
                          model_terms=True))
#: Controller variants: a name that runs a registered law with gains from a gains TOML.
VARIANTS = {"tuned": "mcg"}


def controller_names() -> tuple[str, ...]:
    return LAWS.names() + tuple(VARIANTS)


def law_of(name: str) -> Law:
    """The registered law a controller name runs (``tuned`` runs ``mcg``)."""
    name = str(getattr(name, "value", name))
    if name in VARIANTS:
        return LAWS.get(VARIANTS[name])
    if name not in LAWS:
        raise ValueError(f"controller: unknown controller {name!r}; choose from {', '.join(controller_names())}")
    return LAWS.get(name)


def check_mode(controller: str, mode: str) -> str:
    """``mode`` if the controller's law accepts it, else ``ValueError`` naming the field."""
    law = law_of(controller)
    if mode not in law.modes:
        if law.modes == ("none",):
            raise ValueError(f"mode: controller {str(controller)!r} has no swing compensation, got mode {mode!r}")
        raise ValueError(f"mode: unknown swing mode {mode!r} of {str(controller)!r}; choose from "
                         f"{', '.join(law.modes)}")
    return mode


def make_controller(name: ControllerName | str, mode: SwingMode | str = SwingMode.NONE) -> ControlFn:
    """``control(gains, model, act, ref, ff, q, q_dot) -> (u, ControlInfo)`` for a controller and mode.

    ``pd`` takes no mode (``none`` only); ``tuned`` is the ``mcg`` law.
    """
    mode = SwingMode(mode).value
    law = law_of(name)
    check_mode(name, mode)
    index = mode_index(mode)
    return lambda gains, model, act, ref, ff, q, qd: law.control(gains, model, act, ref, ff, q, qd, index)


def default_gains(name: ControllerName | str, k_coup: float = 1.0):
    """Table 4 gains of a controller (plus our defaults for what Table 4 leaves open).

    ``tuned`` has no defaults: its gains come from a gains TOML (``gains_file.read_gains``).
    """
    name = str(getattr(name, "value", name))
    if name in VARIANTS:
        raise ValueError(f"controller: {name!r} needs a gains file (quadarm tune writes one)")
    return law_of(name).default_gains(k_coup)


def gains_by_law(controller: str, k_coup: float, gains=None) -> dict:
    """Every registered law's gains (a dict pytree, the per-row gains of the loop): ``gains`` (or
    the controller's defaults at ``k_coup``) for the controller's own law, defaults elsewhere."""
    own = law_of(controller).name
    out = {}
    for law in LAWS.entries():
        if law.name == own:
            out[law.name] = gains if gains is not None else default_gains(controller, k_coup)
        else:
            out[law.name] = law.default_gains(0.0)
    return out
