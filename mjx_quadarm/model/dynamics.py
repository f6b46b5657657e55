"""The 10-DOF Lagrangian model ``M(q) q_ddot + C(q, q_dot) q_dot + G(q) = B(q) u`` (eqs. 7-12).

Pure JAX, one vehicle. The mass matrix is assembled from body Jacobians,
``M = sum_i m_i Jv_i^T Jv_i + Jw_i^T (R_i I_i R_i^T) Jw_i`` (eq. 8), the Coriolis matrix from
Christoffel symbols of ``M`` (so ``M_dot - 2C`` is skew-symmetric), ``G = dV/dq``.

Input matrix (our reading, SPEC section 4): ``u = [f_T, tau_phi, tau_theta, tau_psi, tau_a1, tau_a2]``
with ``f_T`` along the body z axis through the UAV centre of mass and ``tau_*`` body-frame torques.
The generalized forces are ``B = [[R0 e_z, 0, 0], [0, T_b^T, 0], [0, 0, I_2], [0, 0, 0]]`` (10 x 6).
The paper's ``B_p`` column ``R0 e_z / m_total`` is an acceleration, not a generalized force;
we use the force so that ``M q_ddot = B u - ...`` holds exactly.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_quadarm.model import kinematics as kin
from mjx_quadarm.model.params import VehicleParams

N_Q = 10
IDX_ACT = slice(0, 8)
IDX_UNACT = slice(8, 10)


def _positions(v: VehicleParams, q):
    f = kin.forward_kinematics(v, q)
    return jnp.stack([f.p_world_uav, f.p_world_link1_com, f.p_world_link2_com, f.p_world_payload])


def mass_matrix(v: VehicleParams, q):
    """Generalized mass matrix ``M(q)`` (10 x 10) [SI, mixed kg and kg m^2] (eqs. 8, 10), closed form
    from the bodies' Jacobians (``chain``)."""
    return _terms_of_chain(v, chain(v, q, jnp.zeros_like(q)), q.dtype)[0].M


def mass_matrix_autodiff(v: VehicleParams, q):
    """``M(q)`` from position Jacobians by ``jacfwd`` through the forward kinematics (the reference
    ``mass_matrix`` is tested against)."""
    return _mass_matrix(v, q, jax.jacfwd(lambda qq: _positions(v, qq))(q))


def _mass_matrix(v: VehicleParams, q, Jv):
    """``M(q)`` from the bodies' position Jacobians ``Jv`` (4, 3, 10)."""
    Jw0, Jw1, Jw2 = kin.angular_velocity_jacobians(q)
    f = kin.forward_kinematics(v, q)
    masses = jnp.stack([jnp.asarray(v.m0), jnp.asarray(v.m1), jnp.asarray(v.m2), jnp.asarray(v.mp)]).astype(q.dtype)
    M = jnp.einsum("b,bim,bin->mn", masses, Jv, Jv)
    for Jw, R, I in ((Jw0, f.R_world_body, v.I0), (Jw1, f.R_world_link1, v.I1), (Jw2, f.R_world_link2, v.I2)):
        I_world = R @ jnp.diag(jnp.asarray(I, dtype=q.dtype)) @ R.T
        M = M + Jw.T @ I_world @ Jw
    return 0.5 * (M + M.T)


def potential_energy(v: VehicleParams, q):
    """``V = g sum_i m_i z_i`` [J] (eq. 7)."""
    p = _positions(v, q)
    masses = jnp.stack([jnp.asarray(v.m0), jnp.asarray(v.m1), jnp.asarray(v.m2), jnp.asarray(v.mp)]).astype(q.dtype)
    return v.g * jnp.dot(masses, p[:, 2])


def kinetic_energy(v: VehicleParams, q, qd):
    """``T = 1/2 q_dot^T M(q) q_dot`` [J] (eq. 7)."""
    return 0.5 * qd @ mass_matrix(v, q) @ qd


def gravity_vector(v: VehicleParams, q):
    """``G(q) = dV/dq`` (10,)."""
    return jax.grad(lambda qq: potential_energy(v, qq))(q)


def coriolis_matrix(v: VehicleParams, q, qd):
    """Christoffel-form ``C(q, q_dot)`` (10 x 10): ``C_ij = sum_k Gamma_ijk q_dot_k``.

    ``Gamma_ijk = 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i)``.
    """
    dM = jax.jacfwd(lambda qq: mass_matrix(v, qq))(q)  # dM[i, j, k] = dM_ij / dq_k
    t1 = jnp.einsum("ijk,k->ij", dM, qd)
    t2 = jnp.einsum("ikj,k->ij", dM, qd)
    t3 = jnp.einsum("jki,k->ij", dM, qd)
    return 0.5 * (t1 + t2 - t3)


def mass_matrix_dot(v: VehicleParams, q, qd):
    """Time derivative ``M_dot = dM/dq . q_dot``."""
    return jax.jvp(lambda qq: mass_matrix(v, qq), (q,), (qd,))[1]


def _kinetic_energy_direct(v: VehicleParams, q, qd):
    """``T(q, q_dot)`` from body velocities, without forming ``M`` (cheap to differentiate)."""
    vel = jax.jvp(lambda qq: _positions(v, qq), (q,), (qd,))[1]  # (4, 3)
    f = kin.forward_kinematics(v, q)
    masses = jnp.stack([jnp.asarray(v.m0), jnp.asarray(v.m1), jnp.asarray(v.m2), jnp.asarray(v.mp)]).astype(q.dtype)
    T = 0.5 * jnp.dot(masses, jnp.sum(vel * vel, axis=1))
    for Jw, R, I in zip(kin.angular_velocity_jacobians(q), (f.R_world_body, f.R_world_link1, f.R_world_link2),
                        (v.I0, v.I1, v.I2)):
        w_body = R.T @ (Jw @ qd)
        T = T + 0.5 * jnp.dot(w_body * jnp.asarray(I, q.dtype), w_body)
    return T


def coriolis_vector(v: VehicleParams, q, qd):
    """``C(q, q_dot) q_dot`` (10,) in closed form (``chain``: Newton-Euler projected on the Jacobians)."""
    return _terms_of_chain(v, chain(v, q, qd), q.dtype)[0].h


def coriolis_vector_autodiff(v: VehicleParams, q, qd):
    """``C(q, q_dot) q_dot = M_dot q_dot - dT/dq`` (10,), without forming ``C``, by autodiff (the
    reference ``coriolis_vector`` is tested against).

    ``M_dot q_dot`` is the derivative along ``q_dot`` of the momentum ``dT/dq_dot = M q_dot``.
    Equal to ``coriolis_matrix(v, q, qd) @ qd`` (tested).
    """
    momentum = lambda qq: jax.grad(_kinetic_energy_direct, argnums=2)(v, qq, qd)  # noqa: E731
    M_dot_qd = jax.jvp(momentum, (q,), (qd,))[1]
    return M_dot_qd - jax.grad(_kinetic_energy_direct, argnums=1)(v, q, qd)


class Terms(NamedTuple):
    """The model's terms at one state: ``M(q)`` (10 x 10), ``h = C(q, q_dot) q_dot`` (10,), ``G(q)`` (10,)
    (eqs. 7-10; SI, mixed kg and kg m^2)."""

    M: jnp.ndarray
    h: jnp.ndarray
    G: jnp.ndarray


def model_terms(v: VehicleParams, q, qd) -> Terms:
    """``M, C q_dot, G`` of the model ``v`` at ``(q, q_dot)``, from one ``chain`` pass."""
    return _terms_of_chain(v, chain(v, q, qd), q.dtype)[0]


def model_terms_autodiff(v: VehicleParams, q, qd) -> Terms:
    """``model_terms`` by autodiff through the forward kinematics (the reference it is tested against)."""
    return Terms(mass_matrix_autodiff(v, q), coriolis_vector_autodiff(v, q, qd), gravity_vector(v, q))


def _payload_slope(v: VehicleParams, q, qd, J) -> Terms:
    """``d Terms / d m_p`` from the payload's position Jacobian ``J`` (3, 10): the terms are affine in
    the payload mass (a point mass, eq. 8), with slope ``M_p = J^T J``, ``h_p = J^T (J_dot q_dot)``,
    ``G_p = g J^T e_z``; ``J_dot q_dot`` is the second derivative of the payload position along
    ``q_dot``."""
    pos = lambda qq: kin.forward_kinematics(v, qq).p_world_payload  # noqa: E731
    accel_qd = jax.jvp(lambda qq: jax.jvp(pos, (qq,), (qd,))[1], (q,), (qd,))[1]
    return Terms(J.T @ J, J.T @ accel_qd, v.g * J[2])


def payload_terms(v: VehicleParams, q, qd) -> Terms:
    """``d Terms / d m_p`` at ``(q, q_dot)`` (see ``_payload_slope``), from one ``chain`` pass."""
    return _terms_of_chain(v, chain(v, q, qd), q.dtype)[1]


def payload_terms_autodiff(v: VehicleParams, q, qd) -> Terms:
    """``payload_terms`` by autodiff (the reference it is tested against)."""
    return _payload_slope(v, q, qd, jax.jacfwd(lambda qq: kin.forward_kinematics(v, qq).p_world_payload)(q))


def model_and_payload_terms(v: VehicleParams, q, qd) -> tuple[Terms, Terms]:
    """``(model_terms, payload_terms)`` from one ``chain`` pass (the payload's share is the slope)."""
    return _terms_of_chain(v, chain(v, q, qd), q.dtype)


# ---------------------------------------------------------------------------------------------- one forward pass
class Chain(NamedTuple):
    """One forward pass over the chain at ``(q, q_dot)`` (world frame): per body (UAV, link 1, link 2,
    payload) the position Jacobian ``Jv`` (4, 3, 10) of its centre of mass and the bias acceleration
    ``a`` (4, 3) = ``J_dot_v q_dot`` (the acceleration at ``q_ddot = 0``); per rigid body (UAV, link 1,
    link 2) the body-frame angular-velocity Jacobian ``Jw_body`` (3, 3, 10), the angular velocity
    ``w_body`` (3, 3) and bias angular acceleration ``w_dot_body`` (3, 3) in the body's own frame."""

    Jv: jnp.ndarray
    a: jnp.ndarray
    Jw_body: jnp.ndarray
    w_body: jnp.ndarray
    w_dot_body: jnp.ndarray


def _columns(axes, point, origins, dtype):
    """(3, 10) Jacobian of a point: identity on x0, then ``axis_j x (p - origin_j)`` for each joint."""
    cols = [jnp.eye(3, dtype=dtype)]
    for a, o in zip(axes, origins):
        cols.append(jnp.cross(a, point - o)[:, None])
    J = jnp.concatenate(cols, axis=1)
    return jnp.concatenate([J, jnp.zeros((3, N_Q - J.shape[1]), dtype)], axis=1) if J.shape[1] < N_Q else J


def chain(v: VehicleParams, q, qd) -> Chain:
    """Jacobians and bias accelerations of every body by one forward pass (eqs. 3-6, SPEC section 1).

    Joints in order: the translation ``x0``, the ZYX Euler angles as three revolute joints through
    the UAV's centre of mass (``psi`` about ``e_z``, ``theta`` about ``Rz(psi) e_y``, ``phi`` about
    ``R0 e_x``), ``alpha1`` about ``R0 e_z`` through the UAV's centre, ``alpha2`` about ``R1 e_y``
    through joint 2, and the cable's world gimbal at the hook (``theta_y`` about ``e_y``, then
    ``theta_x`` about ``Ry(theta_y) e_x``: ``q_c = Ry(theta_y) Rx(theta_x) e_z``). An axis fixed in a
    frame that turns at ``w`` moves as ``w x axis``, so each joint adds ``q_dot_j axis_j`` to the angular
    velocity and ``w_parent x q_dot_j axis_j`` to its bias acceleration; a point at ``r`` from a
    frame's origin has bias acceleration ``a_origin + w_dot x r + w x (w x r)``.
    """
    dt = q.dtype
    p0 = q[0:3]
    phi, theta, psi, al1, al2, tx, ty = q[3], q[4], q[5], q[6], q[7], q[8], q[9]
    dphi, dtheta, dpsi, dal1, dal2, dtx, dty = qd[3], qd[4], qd[5], qd[6], qd[7], qd[8], qd[9]
    z = jnp.zeros((), dt)
    e_y, e_z = jnp.stack([z, z + 1, z]), jnp.stack([z, z, z + 1])
    R0 = kin.R_world_body(q[3:6])
    R1 = R0 @ kin.rot_z(al1)
    R2 = R1 @ kin.rot_y(al2)
    a_psi = e_z
    a_theta = jnp.stack([-jnp.sin(psi), jnp.cos(psi), z])
    a_phi = R0[:, 0]
    a1, a2 = R0[:, 2], R1[:, 1]
    # angular velocities and bias angular accelerations (world)
    w_psi = dpsi * a_psi
    w_pt = w_psi + dtheta * a_theta
    w0 = w_pt + dphi * a_phi
    w0_dot = jnp.cross(w_psi, dtheta * a_theta) + jnp.cross(w_pt, dphi * a_phi)
    w1 = w0 + dal1 * a1
    w1_dot = w0_dot + jnp.cross(w0, dal1 * a1)
    w2 = w1 + dal2 * a2
    w2_dot = w1_dot + jnp.cross(w1, dal2 * a2)
    # points
    d0, d2 = -a1, -R2[:, 2]  # link 1 and link 2 directions, downwards along each link
    c1 = p0 + 0.5 * v.l1 * d0
    p1 = p0 + v.l1 * d0
    c2 = p1 + 0.5 * v.l2 * d2
    p2 = p1 + v.l2 * d2
    b_x = jnp.stack([jnp.cos(ty), z, -jnp.sin(ty)])  # Ry(theta_y) e_x
    q_c = kin.cable_dir(tx, ty)
    r_p = -v.lp * q_c
    w_c = dty * e_y + dtx * b_x
    w_c_dot = jnp.cross(dty * e_y, dtx * b_x)

    def accel(w, w_dot, r):
        return jnp.cross(w_dot, r) + jnp.cross(w, jnp.cross(w, r))

    a_p1 = accel(w0, w0_dot, v.l1 * d0)
    a_c1 = 0.5 * a_p1
    a_c2 = a_p1 + accel(w2, w2_dot, 0.5 * v.l2 * d2)
    a_p2 = a_p1 + accel(w2, w2_dot, v.l2 * d2)
    a_pp = a_p2 + accel(w_c, w_c_dot, r_p)
    euler = (a_phi, a_theta, a_psi)
    o3 = (p0, p0, p0)
    Jv = jnp.stack([
        _columns((), p0, (), dt),
        _columns(euler + (a1,), c1, o3 + (p0,), dt),
        _columns(euler + (a1, a2), c2, o3 + (p0, p1), dt),
        # the cable's gimbal is world-referenced: the platform and arm joints move the payload as
        # they move the hook, the gimbal turns r_p = -l_p q_c about the hook
        _columns(euler + (a1, a2), p2, o3 + (p0, p1), dt).at[:, 8].set(jnp.cross(b_x, r_p))
        .at[:, 9].set(jnp.cross(e_y, r_p)),
    ])
    zc = jnp.zeros((3, 1), dt)
    Tw = jnp.stack(euler, axis=1)
    Jw0 = jnp.concatenate([jnp.zeros((3, 3), dt), Tw, zc, zc, zc, zc], axis=1)
    Jw1 = jnp.concatenate([jnp.zeros((3, 3), dt), Tw, a1[:, None], zc, zc, zc], axis=1)
    Jw2 = jnp.concatenate([jnp.zeros((3, 3), dt), Tw, a1[:, None], a2[:, None], zc, zc], axis=1)
    Rs = jnp.stack([R0, R1, R2])
    to_body = lambda x: jnp.einsum("bji,b...j->b...i", Rs, x)  # noqa: E731  R^T x per body
    Jw_body = jnp.einsum("bji,bjn->bin", Rs, jnp.stack([Jw0, Jw1, Jw2]))
    return Chain(Jv, jnp.stack([jnp.zeros(3, dt), a_c1, a_c2, a_pp]), Jw_body, to_body(jnp.stack([w0, w1, w2])),
                 to_body(jnp.stack([w0_dot, w1_dot, w2_dot])))


def _terms_of_chain(v: VehicleParams, ch: Chain, dtype) -> tuple[Terms, Terms]:
    """``M, C q_dot, G`` and their payload slope from one ``chain`` pass (eq. 8 and Newton-Euler):
    ``M = sum m Jv^T Jv + Jw^T I Jw``, ``C q_dot = sum m Jv^T a + Jw^T (I w_dot + w x I w)``,
    ``G = g sum m Jv_z``; the payload's share over its mass is the slope."""
    masses = jnp.stack([jnp.asarray(v.m0), jnp.asarray(v.m1), jnp.asarray(v.m2), jnp.asarray(v.mp)]).astype(dtype)
    inertia = jnp.stack([jnp.asarray(v.I0), jnp.asarray(v.I1), jnp.asarray(v.I2)]).astype(dtype)  # (3 bodies, 3)
    Jp, a_p = ch.Jv[3], ch.a[3]
    rigid_M = jnp.einsum("b,bim,bin->mn", masses[:3], ch.Jv[:3], ch.Jv[:3])
    rigid_M = rigid_M + jnp.einsum("bi,bim,bin->mn", inertia, ch.Jw_body, ch.Jw_body)
    Iw = inertia * ch.w_body
    moment = inertia * ch.w_dot_body + jnp.cross(ch.w_body, Iw)
    rigid_h = jnp.einsum("b,bim,bi->m", masses[:3], ch.Jv[:3], ch.a[:3]) + jnp.einsum("bim,bi->m", ch.Jw_body, moment)
    rigid_G = v.g * jnp.einsum("b,bm->m", masses[:3], ch.Jv[:3, 2])
    slope = Terms(Jp.T @ Jp, Jp.T @ a_p, v.g * Jp[2])
    M = rigid_M + masses[3] * slope.M
    return Terms(0.5 * (M + M.T), rigid_h + masses[3] * slope.h, rigid_G + masses[3] * slope.G), slope


def inv2(A):
    """Inverse of a 2 x 2 matrix in closed form (the unactuated block ``M_uu`` and the WLS system)."""
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return jnp.stack([jnp.stack([A[1, 1], -A[0, 1]]), jnp.stack([-A[1, 0], A[0, 0]])]) / det


def solve_spd(A, b):
    """``A^-1 b`` for a symmetric positive definite ``A`` (n x n, here the 10 x 10 mass matrix) by a
    Cholesky factorization written out element by element: no LAPACK call and no loop in the
    compiled program, so it fuses under ``vmap`` and reverse mode goes straight through it
    (``jnp.linalg.solve`` is an LU with pivoting: a custom call and, for its permutation, a
    ``while_loop`` per solve)."""
    n = A.shape[-1]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        d = jnp.sqrt(A[j, j] - sum(L[j][k] * L[j][k] for k in range(j)))
        L[j][j] = d
        for i in range(j + 1, n):
            L[i][j] = (A[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / d
    y = []
    for i in range(n):
        y.append((b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x)


def shift_mass(t: Terms, slope: Terms, dm) -> Terms:
    """The terms with the payload mass changed by ``dm`` [kg] (exact: they are affine in ``m_p``)."""
    return Terms(t.M + dm * slope.M, t.h + dm * slope.h, t.G + dm * slope.G)


def input_matrix(q):
    """Input matrix ``B(q)`` (10 x 6) mapping ``u`` to generalized forces (eq. 11)."""
    eta = q[3:6]
    R0 = kin.R_world_body(eta)
    Tb = kin.T_body_euler(eta)
    B = jnp.zeros((N_Q, 6), dtype=q.dtype)
    B = B.at[0:3, 0].set(R0[:, 2])
    B = B.at[3:6, 1:4].set(Tb.T)
    B = B.at[6:8, 4:6].set(jnp.eye(2, dtype=q.dtype))
    return B


class MCG(NamedTuple):
    """Model terms at one state, with the actuated/unactuated block partition (eq. 10)."""

    M: jnp.ndarray
    C: jnp.ndarray
    G: jnp.ndarray
    B: jnp.ndarray

    @property
    def M_aa(self):
        return self.M[IDX_ACT, IDX_ACT]

    @property
    def M_au(self):
        return self.M[IDX_ACT, IDX_UNACT]

    @property
    def M_ua(self):
        return self.M[IDX_UNACT, IDX_ACT]

    @property
    def M_uu(self):
        return self.M[IDX_UNACT, IDX_UNACT]


def mcg_terms(v: VehicleParams, q, qd) -> MCG:
    """``M, C, G, B`` at ``(q, q_dot)``."""
    return MCG(mass_matrix(v, q), coriolis_matrix(v, q, qd), gravity_vector(v, q), input_matrix(q))


def forward_dynamics(v: VehicleParams, q, qd, u):
    """``q_ddot = M^-1 (B u - C q_dot - G)`` (eq. 9)."""
    t = mcg_terms(v, q, qd)
    return jnp.linalg.solve(t.M, t.B @ u - t.C @ qd - t.G)


def rk4(accel, q, qd, dt):
    """One classical Runge-Kutta 4 step of ``q_ddot = accel(q, q_dot)`` over ``dt``: ``(q, q_dot)``."""

    def f(x):
        return jnp.concatenate([x[N_Q:], accel(x[:N_Q], x[N_Q:])])

    x = jnp.concatenate([q, qd])
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x[:N_Q], x[N_Q:]


def rk4_step(v: VehicleParams, q, qd, u, dt):
    """One classical Runge-Kutta 4 step of the analytic model with constant input ``u``."""
    return rk4(lambda qq, qqd: forward_dynamics(v, qq, qqd, u), q, qd, dt)


def total_energy(v: VehicleParams, q, qd):
    """``T + V`` [J]."""
    return kinetic_energy(v, q, qd) + potential_energy(v, q)
