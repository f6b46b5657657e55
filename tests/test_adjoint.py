"""``core.adjoint``: reverse mode through a rollout by hand equals ``jax.value_and_grad`` of the scan.

A toy step with an integer carry, a custom-JVP function and a parameter map, in float64, under
``jax.vmap`` and in element form (``core.soa.vmap``). On the closed loop (model plant) the same
comparison runs where those programs are compiled anyway: the co-design's gradients in float64 at
rtol 1e-6 (tests/test_codesign.py), the tuner's windows in float32 (tests/test_windows.py), both
batched by ``jax.vmap``: the element form of the closed loop's reverse program compiles for
~470 s in 15 GB on 2 CPU cores (float32), so CI checks the element form's derivatives on drawn
programs (tests/test_soa_derivatives.py) and the adjoint under it here; its gradient against
``jax.vmap``'s on the closed loop is measured by sweeps/gradient_batchings.py
(results/bench/NOTES.md).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.core import adjoint, soa


@jax.custom_jvp
def _smooth_abs(x):
    return jnp.sqrt(x * x + 1e-3)


@_smooth_abs.defjvp
def _smooth_abs_jvp(p, t):
    (x,), (dx,) = p, t
    y = _smooth_abs(x)
    return y, x / y * dx


def _step(params, carry, k):
    """A damped oscillator with a saturating input, a step counter (int) and a flag (bool)."""
    gain, damping = params["gain"], params["damping"]
    x, v, n, hit = carry
    u = -gain * jnp.tanh(x) - damping * _smooth_abs(v) * v + 0.1 * jnp.sin(0.05 * k)
    v = v + 0.01 * u
    x = x + 0.01 * v
    hit = hit | (jnp.abs(x[0]) > 2.0)
    return (x, v, n + 1, hit), jnp.stack([jnp.sum(x * x), jnp.sum(u * u), jnp.where(hit, 1.0, 0.0) * x[1]])


def _reference(raw, carry, coef, n):
    """``jax.value_and_grad`` of the scan, a checkpoint per step (the tuner's ``jax.vmap`` form)."""

    def loss(raw):
        params = {"gain": jnp.exp(raw[0]) * jnp.ones(2), "damping": jax.nn.softplus(raw[1])}
        _, ys = jax.lax.scan(jax.checkpoint(lambda c, k: _step(params, c, k)), carry, jnp.arange(n))
        return coef @ jnp.sum(ys, axis=0), jnp.sum(ys, axis=0)

    return jax.value_and_grad(loss, has_aux=True)(raw)


def _by_hand(raw, carry, coef, n):
    params, pull = adjoint.vjp(lambda r: {"gain": jnp.exp(r[0]) * jnp.ones(2), "damping": jax.nn.softplus(r[1])}, raw)
    total, g = adjoint.sum_and_gradient(_step, params, carry, jnp.arange(n), coef[None])
    (grad,) = pull(jax.tree_util.tree_map(lambda x: x[0], g))
    return (coef @ total, total), grad


def _carries(B, dtype):
    x = jax.random.normal(jax.random.PRNGKey(2), (B, 2), dtype)
    return (x, -x[:, ::-1], jnp.zeros(B, jnp.int32), jnp.zeros(B, bool))


@pytest.mark.parametrize("batch", ["vmap", "soa"])
def test_by_hand_equals_value_and_grad_of_the_scan(x64, batch):
    raw = jnp.asarray([0.3, -0.2])
    coef = jnp.asarray([1.0, 0.01, 0.5])
    carry = _carries(5, jnp.float64)
    want = jax.jit(jax.vmap(lambda c: _reference(raw, c, coef, 60)))(carry)
    vm = soa.vmap if batch == "soa" else jax.vmap
    got = jax.jit(vm(lambda c: _by_hand(raw, c, coef, 60)))(carry)
    for a, b in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(got)):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10, atol=1e-12)
    assert float(jnp.max(jnp.abs(got[1]))) > 0


def test_several_cotangent_rows_are_several_gradients():
    raw = jnp.asarray([0.3, -0.2])
    coefs = jnp.asarray([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.3, 0.2, 0.1]])
    carry = jax.tree_util.tree_map(lambda x: x[0], _carries(1, jnp.float32))
    params, pull = adjoint.vjp(lambda r: {"gain": jnp.exp(r[0]) * jnp.ones(2), "damping": jax.nn.softplus(r[1])}, raw)
    total, g = adjoint.sum_and_gradient(_step, params, carry, jnp.arange(40), coefs)
    grads = jax.vmap(lambda ct: pull(ct)[0])(g)
    for r in range(3):
        (_, t), want = _reference(raw, carry, coefs[r], 40)
        np.testing.assert_allclose(np.asarray(grads[r]), np.asarray(want), rtol=2e-5, atol=1e-7)
        np.testing.assert_allclose(np.asarray(total), np.asarray(t), rtol=1e-6)

