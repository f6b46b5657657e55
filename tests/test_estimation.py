"""Payload-mass RLS (paper section 4.4): the regressor, the filter, convergence on the square, projection."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.model import dynamics as dyn
from mjx_quadarm.control import estimation as E
from mjx_quadarm.model.params import nominal_vehicle


def test_residual_is_exactly_linear_in_the_payload_mass():
    key = jax.random.PRNGKey(3)
    k1, k2, k3, k4 = jax.random.split(key, 4)
    q = 0.3 * jax.random.normal(k1, (10,))
    qd, qdd = jax.random.normal(k2, (10,)), jax.random.normal(k3, (10,))
    u = jnp.array([22.0, 0.1, -0.1, 0.02, 0.01, -0.02]) + 0.01 * jax.random.normal(k4, (6,))
    v = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), nominal_vehicle())
    phi, xi = jax.jit(E.regressor)(v, q, qd, qdd, u)  # (eager dispatch is slow)
    residual = jax.jit(lambda w: dyn.mass_matrix(w, q) @ qdd + dyn.coriolis_vector(w, q, qd) +
                       dyn.gravity_vector(w, q) - dyn.input_matrix(q) @ u)
    for m in (0.1, 0.37, 0.9):
        eps = residual(v._replace(mp=jnp.float32(m)))
        np.testing.assert_allclose(phi * m - xi, eps, rtol=2e-4, atol=2e-4)


def test_payload_terms_are_the_exact_slope_of_the_model_terms_in_m_p(x64):
    """The loop evaluates the model once per step and shifts it in m_p with ``payload_terms``."""
    rng = np.random.default_rng(4)
    v = jax.tree_util.tree_map(jnp.asarray, nominal_vehicle())
    terms, payload = jax.jit(dyn.model_terms), jax.jit(dyn.payload_terms)  # (eager dispatch is slow)
    for _ in range(3):
        q, qd = jnp.asarray(rng.normal(size=10)), jnp.asarray(rng.normal(size=10))
        slope = payload(v, q, qd)
        for m in (0.0, 0.37, 1.0):
            want = terms(v._replace(mp=jnp.asarray(m)), q, qd)
            got = dyn.shift_mass(terms(v, q, qd), slope, m - v.mp)
            for a, b in zip(got, want):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-10)
        shared, shared_slope = jax.jit(dyn.model_and_payload_terms)(v, q, qd)
        for a, b in zip(shared + shared_slope, terms(v, q, qd) + slope):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-12)
        assert float(jnp.abs(slope.M).max()) > 0.1 and float(jnp.abs(slope.h).max()) > 1e-3


def test_butterworth_has_unit_dc_gain_and_minus_3_db_at_the_cutoff():
    b0, b1, b2, a1, a2 = (float(c) for c in E.butterworth2(20.0, 1e-3))
    H = lambda f: (b0 + b1 * np.exp(-1j * 2 * np.pi * f * 1e-3) + b2 * np.exp(-2j * 2 * np.pi * f * 1e-3)) / (  # noqa
        1 + a1 * np.exp(-1j * 2 * np.pi * f * 1e-3) + a2 * np.exp(-2j * 2 * np.pi * f * 1e-3))
    assert abs(H(0.0)) == pytest.approx(1.0, abs=1e-6)  # float32 coefficients
    assert abs(H(20.0)) == pytest.approx(2 ** -0.5, rel=1e-5)
    assert abs(H(200.0)) < 0.02


RLS_SPEC = """
[sweep]
name = "rls"
plant = "tendon"
seeds = 1
chunk_size = 16
[montecarlo]
sigma_mass = 0.0
sigma_inertia = 0.0
sigma_length = 0.0
[[experiment]]
name = "rls"
scenario = "square"
controllers = ["mcg/coop"]
m_p = [0.10, 0.24, 0.50]
l_p = [0.5, 1.15, 2.0]
estimator = "rls"
horizon_s = 12.0
"""


@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
def test_rls_converges_within_10_s_on_the_square_and_stays_in_the_projection_interval(tmp_path):
    """Issue 7's acceptance: m_p in {0.10, 0.24, 0.50} x l_p in {0.5, 1.15, 2.0}, from 0.5 kg: within 5 % of
    the true mass in <= 10 s. The rest of the vehicle is nominal and the sensors are exact (the paper's
    Figure 6c setting): with the Monte-Carlo model on, the one-parameter regression also absorbs the
    other masses' errors and the differentiated noisy rates bias it (docs/sysid.md)."""
    from mjx_quadarm.sweep import engine, spec

    rows = engine.sweep(spec.parse(RLS_SPEC), tmp_path / "out", progress=False).rows
    assert len(rows) == 9 and set(rows["estimator"]) == {"rls"}
    assert (rows["status"] != "diverged").all()
    assert rows["rls_converged"].all(), rows[["m_p", "l_p", "true_mp", "mp_hat_final", "rls_convergence_time_s"]]
    assert (rows["rls_convergence_time_s"] <= 10.0).all(), rows[["m_p", "l_p", "rls_convergence_time_s"]]
    assert (rows["mp_hat_min"] >= 0.05 - 1e-6).all() and (rows["mp_hat_max"] <= 1.0 + 1e-6).all()
    np.testing.assert_allclose(rows["mp_hat_final"], rows["true_mp"], rtol=0.05)
    assert not np.allclose(rows["mp_hat_final"], 0.5)  # it moved from its start
