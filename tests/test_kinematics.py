import jax
import jax.numpy as jnp
import numpy as np

from mjx_quadarm.model import kinematics as kin
from mjx_quadarm.model.params import nominal_vehicle
from mjx_quadarm.checks.validation import random_states


def test_rotation_is_zyx_and_euler_roundtrip(x64):
    for q in random_states(10, seed=4)[0]:
        eta = jnp.asarray(q[3:6])
        R = kin.R_world_body(eta)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(kin.euler_from_R(R), eta, atol=1e-12)
        np.testing.assert_allclose(kin.R_from_quat(kin.quat_from_R(R)), R, atol=1e-12)
    # ZYX: a pure yaw turns body x towards world y
    np.testing.assert_allclose(kin.R_world_body(jnp.array([0.0, 0.0, np.pi / 2])) @ jnp.array([1.0, 0, 0]),
                               [0, 1, 0], atol=1e-12)


def test_T_b_maps_euler_rates_to_body_rates(x64):
    q, qd = random_states(5, seed=5)
    for a, b in zip(q, qd):
        eta, eta_dot = jnp.asarray(a[3:6]), jnp.asarray(b[3:6])
        R, R_dot = jax.jvp(kin.R_world_body, (eta,), (eta_dot,))
        W = R.T @ R_dot  # hat(w_body)
        w_b = jnp.array([W[2, 1], W[0, 2], W[1, 0]])
        np.testing.assert_allclose(kin.T_body_euler(eta) @ eta_dot, w_b, atol=1e-12)


def test_cable_direction_and_swing_angles(x64):
    for tx, ty in [(0.0, 0.0), (0.3, -0.2), (-0.9, 1.0)]:
        qc = kin.cable_dir(jnp.array(tx), jnp.array(ty))
        np.testing.assert_allclose(jnp.linalg.norm(qc), 1.0, atol=1e-12)
        np.testing.assert_allclose(kin.swing_from_dir(3.0 * qc), [tx, ty], atol=1e-12)
        np.testing.assert_allclose(kin.swing_angle(tx, ty), np.arccos(np.cos(tx) * np.cos(ty)), atol=1e-12)


def test_forward_kinematics_hanging_and_arm_moves_hook(x64):
    v = nominal_vehicle()
    fk = kin.forward_kinematics(v, jnp.zeros(10))
    np.testing.assert_allclose(fk.p_world_hook, [0, 0, -(v.l1 + v.l2)], atol=1e-12)
    np.testing.assert_allclose(fk.p_world_payload, [0, 0, -(v.l1 + v.l2 + v.lp)], atol=1e-12)
    # SPEC section 1: joint 2 swings the hook sideways by l2 sin(alpha2)
    fk2 = kin.forward_kinematics(v, jnp.zeros(10).at[7].set(0.5))
    np.testing.assert_allclose(fk2.p_world_hook[0], -v.l2 * np.sin(0.5), atol=1e-12)


def test_closed_form_T_b_inverse_and_derivative(x64):
    rng = np.random.default_rng(3)
    for _ in range(20):
        eta = jnp.asarray(rng.uniform(-1.3, 1.3, 3))
        eta_dot = jnp.asarray(rng.uniform(-5, 5, 3))
        np.testing.assert_allclose(kin.T_body_euler_inv(eta) @ kin.T_body_euler(eta), np.eye(3), atol=1e-12)
        want = jax.jvp(kin.T_body_euler, (eta,), (eta_dot,))[1]
        np.testing.assert_allclose(kin.T_body_euler_dot(eta, eta_dot), want, atol=1e-12)
