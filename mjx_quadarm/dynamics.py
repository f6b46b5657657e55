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

from . import kinematics as kin
from .params import VehicleParams

N_Q = 10
IDX_ACT = slice(0, 8)
IDX_UNACT = slice(8, 10)


def _positions(v: VehicleParams, q):
    f = kin.forward_kinematics(v, q)
    return jnp.stack([f.p_world_uav, f.p_world_link1_com, f.p_world_link2_com, f.p_world_payload])


def mass_matrix(v: VehicleParams, q):
    """Generalized mass matrix ``M(q)`` (10 x 10) [SI, mixed kg and kg m^2] (eqs. 8, 10)."""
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
    """``C(q, q_dot) q_dot = M_dot q_dot - dT/dq`` (10,), without forming ``C``.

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
    """``M, C q_dot, G`` of the model ``v`` at ``(q, q_dot)``."""
    return Terms(mass_matrix(v, q), coriolis_vector(v, q, qd), gravity_vector(v, q))


def _payload_slope(v: VehicleParams, q, qd, J) -> Terms:
    """``d Terms / d m_p`` from the payload's position Jacobian ``J`` (3, 10): the terms are affine in
    the payload mass (a point mass, eq. 8), with slope ``M_p = J^T J``, ``h_p = J^T (J_dot q_dot)``,
    ``G_p = g J^T e_z``; ``J_dot q_dot`` is the second derivative of the payload position along
    ``q_dot``."""
    pos = lambda qq: kin.forward_kinematics(v, qq).p_world_payload  # noqa: E731
    accel_qd = jax.jvp(lambda qq: jax.jvp(pos, (qq,), (qd,))[1], (q,), (qd,))[1]
    return Terms(J.T @ J, J.T @ accel_qd, v.g * J[2])


def payload_terms(v: VehicleParams, q, qd) -> Terms:
    """``d Terms / d m_p`` at ``(q, q_dot)`` (see ``_payload_slope``)."""
    return _payload_slope(v, q, qd, jax.jacfwd(lambda qq: kin.forward_kinematics(v, qq).p_world_payload)(q))


def model_and_payload_terms(v: VehicleParams, q, qd) -> tuple[Terms, Terms]:
    """``(model_terms, payload_terms)`` sharing the bodies' position Jacobians (one ``jacfwd``)."""
    Jv = jax.jacfwd(lambda qq: _positions(v, qq))(q)  # (4, 3, 10); the payload is body 3
    terms = Terms(_mass_matrix(v, q, Jv), coriolis_vector(v, q, qd), gravity_vector(v, q))
    return terms, _payload_slope(v, q, qd, Jv[3])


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


def rk4_step(v: VehicleParams, q, qd, u, dt):
    """One classical Runge-Kutta 4 step of the analytic model with constant input ``u``."""

    def f(x):
        return jnp.concatenate([x[N_Q:], forward_dynamics(v, x[:N_Q], x[N_Q:], u)])

    x = jnp.concatenate([q, qd])
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x[:N_Q], x[N_Q:]


def total_energy(v: VehicleParams, q, qd):
    """``T + V`` [J]."""
    return kinetic_energy(v, q, qd) + potential_energy(v, q)
