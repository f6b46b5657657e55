"""Controller pieces (SPEC section 5)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.control import laws as C
from mjx_quadarm.model import dynamics as dyn
from mjx_quadarm.model import kinematics as kin
from mjx_quadarm.loop import scenarios as T
from mjx_quadarm.control.attitude import attitude_errors, desired_rotation
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.checks.validation import random_states


def test_attitude_command_reproduces_thrust_direction_and_yaw(x64):
    rng = np.random.default_rng(0)
    for _ in range(50):
        f = rng.normal(size=3) * np.array([3, 3, 1]) + np.array([0, 0, 9.81])
        yaw = rng.uniform(-np.pi, np.pi)
        R = desired_rotation(jnp.asarray(f), jnp.asarray(yaw))
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(jnp.linalg.det(R), 1.0, atol=1e-12)
        np.testing.assert_allclose(R[:, 2], f / np.linalg.norm(f), atol=1e-12)
        np.testing.assert_allclose(kin.euler_from_R(R)[2], yaw, atol=1e-12)


def test_so3_error_zero_at_target_and_antisymmetric(x64):
    q = random_states(10, seed=11)[0]
    for a, b in zip(q[:-1], q[1:]):
        R1, R2 = kin.R_world_body(jnp.asarray(a[3:6])), kin.R_world_body(jnp.asarray(b[3:6]))
        w = jnp.asarray(b[0:3])
        e_same, ew_same, _ = attitude_errors(R1, R1, w, w)
        np.testing.assert_allclose(e_same, 0.0, atol=1e-12)
        np.testing.assert_allclose(ew_same, 0.0, atol=1e-12)
        e12 = attitude_errors(R1, R2, w, w)[0]
        e21 = attitude_errors(R2, R1, w, w)[0]
        np.testing.assert_allclose(e12, -e21, atol=1e-12)
        assert np.linalg.norm(e12) > 0


def _random_blocks(seed):
    v = nominal_params().vehicle
    q, qd = (jnp.asarray(a[0]) for a in random_states(1, seed=seed))
    M = dyn.mass_matrix(v, q)
    return M[8:, :8], M[8:, 8:]


def test_wls_matches_closed_form_primal(x64):
    rng = np.random.default_rng(3)
    for seed in range(10):
        M_ua, M_uu = _random_blocks(seed)
        e = jnp.asarray(rng.normal(size=2))
        cols = jnp.ones(8)
        eps_rel = 1e-3
        delta = C.wls_correction(M_ua, M_uu, e, cols, eps_rel)
        # primal normal equations of eq. 30: (M_ua^T W M_ua + eps I) d = M_ua^T W e
        W = jnp.linalg.inv(M_uu)
        L = jnp.linalg.cholesky(W)
        A = L.T @ M_ua
        eps = eps_rel * 0.5 * jnp.trace(A @ A.T)
        d_ref = jnp.linalg.solve(M_ua.T @ W @ M_ua + eps * jnp.eye(8), M_ua.T @ W @ e)
        np.testing.assert_allclose(delta, d_ref, rtol=1e-8, atol=1e-12)


def test_platform_channel_columns(x64):
    """uav and coop correct only the platform columns 0:6; wls (the literal eq. 31) all eight; none and
    arm none."""
    rng = np.random.default_rng(4)
    M_ua, M_uu = _random_blocks(5)
    e = jnp.asarray(rng.normal(size=2))
    for mode, nonzero in (("uav", slice(0, 6)), ("coop", slice(0, 6)), ("wls", slice(0, 8)), ("none", slice(0, 0)),
                          ("arm", slice(0, 0))):
        delta = np.asarray(C.wls_correction(M_ua, M_uu, e, jnp.asarray(C.PLATFORM_COLUMNS[C.SwingMode(mode)]), 1e-3))
        assert np.all(np.delete(delta, np.arange(8)[nonzero]) == 0.0), mode
        assert np.all(delta[nonzero] != 0.0), mode


def test_pseudoinverse_drops_small_singular_values(x64):
    rng = np.random.default_rng(6)
    U, _ = np.linalg.qr(rng.normal(size=(8, 8)))
    V, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    S = np.array([2.0, 1.0, 0.5, 0.1, 1.5e-3, 1e-4])
    B = U[:, :6] @ np.diag(S) @ V.T
    Bp = np.asarray(C.regularized_pinv(jnp.asarray(B), 1e-3))
    sv = np.sort(np.linalg.svd(Bp, compute_uv=False))[::-1]
    kept = S[S > 1e-3 * S[0]]
    np.testing.assert_allclose(sv[: len(kept)], np.sort(1.0 / kept)[::-1], rtol=1e-8)
    np.testing.assert_allclose(sv[len(kept):], 0.0, atol=1e-8)


@pytest.mark.parametrize("rel_tol", [1e-3, 0.5, 0.8, 1.5])
def test_closed_form_input_pinv_equals_the_thresholded_svd(rel_tol, x64):
    rng = np.random.default_rng(7)
    qs = rng.normal(size=(40, 10))
    qs[:, 3:6] = rng.uniform(-np.pi, np.pi, size=(40, 3))
    qs[:8, 4] = np.pi / 2 - np.array([0.0, 1e-9, 1e-6, 1e-4, 1e-3, 1e-2, 0.3, 1.0])  # near and at gimbal lock
    qs[8:12, 4] = -np.pi / 2 + np.array([0.0, 1e-7, 1e-3, 0.1])
    for q in qs:
        q = jnp.asarray(q)
        want = np.asarray(C.regularized_pinv(dyn.input_matrix(q)[0:8], rel_tol))
        got = np.asarray(C.input_pinv(q, rel_tol))
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6 * max(1.0, np.abs(want).max()))


def _controller_inputs(seed=12):
    p = nominal_params()
    q, qd = (jnp.asarray(a[0]) for a in random_states(1, seed=seed, rate_scale=0.3))
    sp = T.make_params("figure8", 1.5)
    ref = T.reference("figure8", sp, jnp.asarray(7.3))
    ff = C.AttitudeFF(jnp.zeros(3), jnp.zeros(3))
    return p, q, qd, ref, ff


def _law_over_modes(gains_list, modes, p, ref, ff, q, qd):
    """The mcg law with ``mode`` as int32 batch data, one lane per (gains, mode), in one compile."""
    G = jax.tree_util.tree_map(lambda *x: jnp.stack([jnp.asarray(v, q.dtype) for v in x]), *gains_list)
    f = jax.jit(jax.vmap(lambda g, m: C.mcg_law(g, p.vehicle, p.actuator, ref, ff, q, qd, m)))
    return f(G, jnp.asarray([C.mode_index(m) for m in modes], jnp.int32))


@pytest.mark.slow  # CI's budget; test_arm_channel checks k_coup = 0 == none in every mode in float32
def test_k_coup_zero_equals_no_compensation(x64):
    p, q, qd, ref, ff = _controller_inputs()
    modes = ["none", "arm", "uav", "coop", "wls"]
    g0, g1 = C.mcg_gains(k_coup=0.0), C.mcg_gains(k_coup=1.0)
    u, info = _law_over_modes([g0] * 5 + [g1] * 4, modes + modes[1:], p, ref, ff, q, qd)
    for i in range(1, 5):
        np.testing.assert_array_equal(u[i], u[0], err_msg=modes[i])
        assert float(info.delta_norm[i]) == 0.0 and float(info.delta_arm[i]) == 0.0
    for i in range(5, 9):  # k_coup = 1: each mode corrects
        assert float(info.delta_norm[i]) > 0.0 or abs(float(info.delta_arm[i])) > 0.0, modes[i - 4]
    # the mode fixed when traced (single runs) gives the batched command
    u_none, _ = jax.jit(C.make_controller("mcg", "none"))(g1, p.vehicle, p.actuator, ref, ff, q, qd)
    np.testing.assert_allclose(u_none, u[0], rtol=0, atol=1e-12)


def test_mcg_realizes_a_feasible_command_exactly(x64):
    """Feedback linearization: when the commanded accelerations are realizable (a vertical climb with
    the cable vertical), the model's accelerations under the MCG command are exactly the commanded."""
    p = nominal_params()
    q = jnp.zeros(10).at[2].set(3.0)
    qd = jnp.zeros(10).at[2].set(0.1)
    ref = T.Reference(jnp.array([0.0, 0.0, 3.5]), jnp.zeros(3), jnp.array([0.0, 0.0, 0.3]), jnp.asarray(0.0))
    ff = C.AttitudeFF(jnp.zeros(3), jnp.zeros(3))
    g = C.mcg_gains()
    u, _ = _law_over_modes([g, g], ["none", "coop"], p, ref, ff, q, qd)
    qdd = jax.vmap(lambda uu: dyn.forward_dynamics(p.vehicle, q, qd, uu))(u)
    a_z = 0.3 + g.kd_pos[2] * (0.0 - 0.1) + g.kp_pos[2] * 0.5
    for row in qdd:
        np.testing.assert_allclose(row, jnp.zeros(10).at[2].set(a_z), atol=1e-9)


def test_pd_rejects_swing_modes():
    with pytest.raises(ValueError, match="mode"):
        C.make_controller("pd", "coop")


def test_allocation_inverse_is_the_inverse():
    from mjx_quadarm.plant.actuators import allocation_inverse, allocation_matrix
    from mjx_quadarm.model.params import nominal_params

    act = nominal_params().actuator
    for a in (act, act._replace(arm_length=0.4, km=3e-7)):
        A = np.asarray(allocation_matrix(a), float)
        np.testing.assert_allclose(np.asarray(allocation_inverse(a), float), np.linalg.inv(A), rtol=1e-6, atol=1e-9)


def test_closed_form_tilt_room_equals_a_bisection():
    """The tilt room's closed form returns what 12 halvings of [0, 1] find (a grid of 2^-12), but for
    float32 ties on the boundary (one grid step, at most 0.1 % of the cases)."""
    from mjx_quadarm.control import shaping
    from mjx_quadarm.model.params import nominal_params

    v = nominal_params().vehicle
    tilt_max = jnp.float32(np.pi / 6)

    def bisect(a_nom, d):
        c = a_nom + v.g * jnp.asarray([0.0, 0.0, 1.0], a_nom.dtype)
        ok = lambda s: (c + s * d)[2] >= jnp.cos(tilt_max) * jnp.linalg.norm(c + s * d)  # noqa: E731

        def body(_, lh):
            mid = 0.5 * (lh[0] + lh[1])
            return jnp.where(ok(mid), mid, lh[0]), jnp.where(ok(mid), lh[1], mid)

        one = jnp.ones((), a_nom.dtype)
        lo, _ = jax.lax.fori_loop(0, 12, body, (0.0 * one, one))
        return jnp.where(ok(one), one, jnp.where(ok(0.0 * one), lo, 0.0 * one))

    rng = np.random.default_rng(1)
    a = jnp.asarray(rng.normal(0, 4, (5000, 3)), jnp.float32)
    d = jnp.asarray(rng.normal(0, 6, (5000, 3)), jnp.float32)
    got = np.asarray(jax.jit(jax.vmap(lambda x, y: shaping._tilt_room(v, x, y, tilt_max)))(a, d))
    want = np.asarray(jax.jit(jax.vmap(bisect))(a, d))
    assert ((want > 0) & (want < 1)).sum() > 1000  # the cases where the room is a root
    diff = np.abs(got - want)
    assert diff.max() <= 2.0**-12 + 1e-7 and (diff > 0).mean() <= 1e-3
