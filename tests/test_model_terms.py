"""The closed-form model terms (one ``dynamics.chain`` pass) equal the autodiff ones, in float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.model import dynamics as dyn
from mjx_quadarm.model.params import nominal_params

pytestmark = pytest.mark.numbers


def _vehicles():
    v = nominal_params().vehicle
    yield v
    yield v._replace(m1=0.09, m2=0.31, l1=0.13, l2=0.48, lp=2.1, mp=0.7, I1=np.array([2e-4, 3e-4, 1e-4]),
                     I2=np.array([4e-3, 5e-3, 2e-4]), I0=np.array([0.03, 0.05, 0.07]))


def test_closed_form_terms_equal_autodiff_on_wide_states(x64):
    """M, C q_dot, G and the payload slope on 40 random states per vehicle, angles to +-1.4 rad and
    rates to +-6 /s, to 1e-12 relative (the autodiff path nests jvp, grad and jacfwd)."""
    rng = np.random.default_rng(7)
    terms = jax.jit(dyn.model_and_payload_terms)
    ref = jax.jit(lambda v, q, qd: (dyn.model_terms_autodiff(v, q, qd), dyn.payload_terms_autodiff(v, q, qd)))
    for v in _vehicles():
        v = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), v)
        for _ in range(40):
            q = jnp.asarray(np.r_[rng.uniform(-3, 3, 3), rng.uniform(-1.4, 1.4, 7)])
            qd = jnp.asarray(rng.uniform(-6, 6, 10))
            (got, got_slope), (want, want_slope) = terms(v, q, qd), ref(v, q, qd)
            for a, b in zip(tuple(got) + tuple(got_slope), tuple(want) + tuple(want_slope)):
                b = np.asarray(b)
                np.testing.assert_allclose(np.asarray(a), b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max()))


def test_closed_form_detects_a_wrong_inertia(x64):
    """The comparison can fail: a link-2 inertia off by 1e-6 kg m^2 in one path shows in M."""
    v = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), nominal_params().vehicle)
    q = jnp.asarray(np.linspace(-0.5, 0.5, 10))
    wrong = v._replace(I2=v.I2 + jnp.asarray([1e-6, 0.0, 0.0]))
    diff = np.abs(np.asarray(dyn.mass_matrix(wrong, q) - dyn.mass_matrix_autodiff(v, q))).max()
    assert diff > 1e-7
