import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.loop import scenarios as T


def _sample(scenario, sp, n=40001):
    ts = jnp.linspace(0.0, T.horizon(scenario, sp), n)
    ref = jax.vmap(lambda t: T.reference(scenario, sp, t))(ts)
    return np.asarray(ts), ref


@pytest.mark.parametrize("scenario", [s.value for s in T.Scenario])
def test_references_start_at_initial_hover_and_derivatives_agree(scenario, x64):
    sp = T.make_params(scenario)
    ts, ref = _sample(scenario, sp)
    np.testing.assert_allclose(ref.p[0], T.P_INITIAL, atol=1e-12)
    np.testing.assert_allclose(ref.v[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(ref.yaw, 0.0)
    # away from the reference's own jumps, velocity and acceleration are the derivatives of position
    dt = ts[1] - ts[0]
    v_num = np.gradient(np.asarray(ref.p), dt, axis=0)
    a_num = np.gradient(np.asarray(ref.v), dt, axis=0)
    ok_v = np.linalg.norm(v_num - np.asarray(ref.v), axis=1) < 1e-3
    ok_a = np.linalg.norm(a_num - np.asarray(ref.a), axis=1) < 1e-2
    assert ok_v.mean() > 0.995 and ok_a.mean() > 0.99


@pytest.mark.parametrize("scenario,speed", [("figure8", 1.0), ("figure8", 1.5), ("square", None)])
def test_constant_speed_loops_close(scenario, speed, x64):
    sp = T.make_params(scenario, speed)
    t0, t1 = T.window(scenario, sp)
    ts = jnp.linspace(t0 + 1e-6, t1 - 1e-6, 20001)
    ref = jax.vmap(lambda t: T.reference(scenario, sp, t))(ts)
    np.testing.assert_allclose(np.linalg.norm(ref.v, axis=1), sp.speed, rtol=1e-6)
    np.testing.assert_allclose(ref.p[0], ref.p[-1], atol=1e-4)  # one full loop
    if scenario == "square":  # the figure-8's window starts after its speed ramp, away from the start
        np.testing.assert_allclose(ref.p[0], T.start_point(scenario), atol=1e-4)


def test_square_geometry(x64):
    sp = T.make_params("square")
    t0, t1 = T.window("square", sp)
    assert abs((t1 - t0) - 30.0) < 1e-9  # one loop in 30 s at the default speed
    ts = jnp.linspace(t0, t1, 30001)
    ref = jax.vmap(lambda t: T.reference("square", sp, t))(ts)
    p = np.asarray(ref.p)
    np.testing.assert_allclose(p[:, 0].max() - p[:, 0].min(), T.SQUARE_SIDE, atol=1e-6)
    np.testing.assert_allclose(p[:, 1].max() - p[:, 1].min(), T.SQUARE_SIDE, atol=1e-6)
    np.testing.assert_allclose(p[:, 2], T.SQUARE_Z)
    a = np.linalg.norm(np.asarray(ref.a), axis=1)
    np.testing.assert_allclose(a.max(), sp.speed**2 / T.SQUARE_RADIUS, rtol=1e-6)  # corner centripetal


@pytest.mark.parametrize("speed,accel", [(3.0, 0.3 * 9.81), (5.0, 0.5 * 9.81)])
def test_accel_brake_profile(speed, accel, x64):
    sp = T.make_params("accel_brake", speed)
    assert sp.accel == pytest.approx(accel)
    t1, t2, t3 = T.accel_times(sp)
    assert t2 - t1 == pytest.approx(T.ACCEL_CRUISE)
    assert T.reference("accel_brake", sp, (t1 + t2) / 2).v[0] == pytest.approx(speed)
    assert T.reference("accel_brake", sp, (t1 + T.T_PREFIX) / 2).a[0] == pytest.approx(accel)
    assert T.reference("accel_brake", sp, (t2 + t3) / 2).a[0] == pytest.approx(-accel)
    end = T.reference("accel_brake", sp, t3 + 10.0)
    np.testing.assert_allclose(end.v, 0.0, atol=1e-12)
    assert T.window("accel_brake", sp) == pytest.approx((t3, t3 + 60.0))


@pytest.mark.slow  # CI's budget (about 20 s on 2 cores)
def test_figure8_jerk_by_jvp_is_the_derivative_of_acceleration(x64):
    """The arc-length table has an exact custom derivative, so forward-mode jerk (used by the attitude
    feed-forward) is the true derivative of the acceleration, not the table's piecewise slope."""
    sp = T.make_params("figure8", 1.5)
    accel = jax.vmap(lambda t: T.reference("figure8", sp, t).a)
    jerk = jax.vmap(lambda t: jax.jvp(lambda tt: T.reference("figure8", sp, tt).a, (t,), (jnp.ones_like(t),))[1])
    ts = jnp.linspace(6.0, 8.0, 2001)
    j_num = np.gradient(np.asarray(accel(ts)), float(ts[1] - ts[0]), axis=0)
    j = np.asarray(jerk(ts))
    assert np.abs(j).max() > 0.1
    np.testing.assert_allclose(j[5:-5], j_num[5:-5], atol=1e-3 * np.abs(j).max())


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_figure8_lookup_equals_jnp_interp_bit_for_bit(dtype, x64):
    """The O(1) arc-length look-up replaces ``jnp.interp``'s binary search without changing a bit."""
    S = T._FIG8_S.astype(dtype)
    rng = np.random.default_rng(0)
    s = np.concatenate([rng.uniform(-0.1, float(S[-1]) + 0.1, 20000).astype(dtype), S,
                        np.nextafter(S, np.inf), np.nextafter(S, -np.inf), [0.0, float(S[-1])]]).astype(dtype)
    s = jnp.asarray(s)
    want = jnp.interp(s, jnp.asarray(S), jnp.asarray(T._FIG8_TH, dtype=dtype))
    got = jax.jit(jax.vmap(T._interp_fig8))(s)  # (compiled, as in the loop; eager dispatch rounds differently)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
