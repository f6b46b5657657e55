"""Derivatives through ``core.soa.vmap`` are ``jax.vmap``'s: custom rules, checkpoints and branches.

A Hypothesis property test draws small programs (elementwise operations, a dot, reductions,
slices, selects, a ``cond`` on an unbatched predicate, a ``switch`` on batch data, a checkpointed
scan, a custom-JVP square root) and compares values, reverse-mode and forward-mode derivatives of
both batchings; the named examples pin what the element form used to get wrong.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mjx_quadarm.core import soa


@jax.custom_jvp
def safe_sqrt(x):
    return jnp.sqrt(x)


@safe_sqrt.defjvp
def _safe_sqrt_jvp(primals, tangents):
    (x,), (t,) = primals, tangents
    y = jnp.sqrt(x)
    return y, jnp.where(x > 0, t / (2 * jnp.where(x > 0, y, 1.0)), 0.0)


@jax.custom_vjp
def clipped_gradient(x):
    return x


clipped_gradient.defvjp(lambda x: (x, None), lambda _, g: (jnp.clip(g, -0.05, 0.05),))

M = np.array([[1.0, 0.0, 0.5, 0.0], [0.0, 2.0, 0.0, 0.0], [0.3, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.7]], np.float32)


def _scan(v, w):
    def body(c, t):
        return c * 0.9 + 0.1 * jnp.cos(c) * (t + w[1]), jnp.sum(c)

    c, ys = jax.lax.scan(jax.checkpoint(body), v, jnp.arange(3.0))
    return c + 0.01 * ys.sum()


#: Each operation maps one vehicle's (4,) vector, with the shared (3,) parameters w and the
#: vehicle's branch index i, to a new (4,) vector. No ``max`` reduction: its derivative divides by
#: the count of elements equal to the maximum, and under ``jit`` XLA may recompute the maximum
#: with a fused multiply-add the elements lack, so ``jax.vmap`` itself gave nan there (0 / 0).
OPS = {
    "sin": lambda v, w, i: jnp.sin(v),
    "affine": lambda v, w, i: v * w[0] + w[1],
    "tanh": lambda v, w, i: jnp.tanh(v) * v,
    "safe_sqrt": lambda v, w, i: safe_sqrt(v * v * (v[0] > 0) + w[2] ** 2 * 0.0),
    "dot": lambda v, w, i: jnp.dot(M, v),
    "sum": lambda v, w, i: v + jnp.sum(v) * 0.1,
    "prod": lambda v, w, i: v * jnp.prod(jnp.tanh(v) + 1.5) * 0.2,
    "slices": lambda v, w, i: jnp.concatenate([v[2:], v[:2][::-1]]) * 1.1,
    "select": lambda v, w, i: jnp.where(v > 0, v, 0.5 * v),
    "cond": lambda v, w, i: jax.lax.cond(w[0] > 0, lambda a: a * 2.0, lambda a: jnp.sin(a), v),
    "switch": lambda v, w, i: jax.lax.switch(i, [lambda a: a * 1.5, lambda a: jnp.cos(a), lambda a: a[::-1]], v),
    "scan": lambda v, w, i: _scan(v, w),
    "norm": lambda v, w, i: v * jnp.dot(v, v) * 0.05,
}


def _program(names):
    def f(x, w, i):
        v = x
        for n in names:
            v = OPS[n](v, w, i)
        return jnp.sum(v * jnp.arange(1.0, 5.0)), v

    return f


def _compare(f, x, w, i, rtol=2e-5):
    outs = {}
    for name, batch in (("vmap", jax.vmap), ("soa", soa.vmap)):
        g = batch(f, in_axes=(0, None, 0))
        loss = lambda x, w: jnp.sum(g(x, w, i)[0])  # noqa: E731
        value = jax.jit(lambda x, w: g(x, w, i))(x, w)
        grads = jax.jit(jax.grad(loss, argnums=(0, 1)))(x, w)
        tangent = jax.jit(lambda x, w: jax.jvp(lambda s: g(x + s * x[::-1], w * (1 + s), i)[1], (0.0,), (1.0,))[1])(x, w)
        outs[name] = (value, grads, tangent)
    for a, b in zip(jax.tree_util.tree_leaves(outs["vmap"]), jax.tree_util.tree_leaves(outs["soa"])):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=rtol, atol=rtol)
    return outs


@settings(max_examples=12, deadline=None)
@given(names=st.lists(st.sampled_from(sorted(OPS)), min_size=1, max_size=5),
       seed=st.integers(0, 2**16), sign=st.sampled_from([-1.0, 1.0]))
def test_values_and_derivatives_of_drawn_programs_match_vmap(names, seed, sign):
    x = jax.random.normal(jax.random.PRNGKey(seed), (5, 4))
    x = x.at[0].set(0.0)  # a vehicle where the safe square root's custom rule matters
    w = jnp.asarray([0.8 * sign, 0.3, 0.5])
    _compare(_program(names), x, w, jnp.arange(5) % 3)


def test_a_custom_jvp_rule_is_kept_where_the_inlined_one_would_give_inf():
    """At 0 the safe square root's rule gives 0; differentiating its body (as the element form
    once did, inlining the rule) gives inf."""
    f = lambda x, w, i: (jnp.sum(safe_sqrt(x * x)), x)  # noqa: E731
    x = jnp.zeros((3, 4)).at[1].set(1.0)
    outs = _compare(f, x, jnp.ones(3), jnp.zeros(3, jnp.int32))
    assert np.all(np.isfinite(np.asarray(outs["soa"][1][0])))


def test_a_custom_vjp_rule_is_kept():
    f = lambda x, w: jnp.sum(clipped_gradient(x * w[0]) ** 2)  # noqa: E731
    x = jnp.linspace(-2.0, 2.0, 12).reshape(3, 4)
    w = jnp.asarray([3.0, 0.0, 0.0])
    got = [jax.grad(lambda x, w: batch(f, in_axes=(0, None))(x, w).sum(), argnums=(0, 1))(x, w)
           for batch in (jax.vmap, soa.vmap)]
    for a, b in zip(jax.tree_util.tree_leaves(got[0]), jax.tree_util.tree_leaves(got[1])):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-6)
    assert float(jnp.max(jnp.abs(got[1][0]))) <= 0.05 * 3.0 + 1e-6  # the clip acted


def test_a_derivative_with_respect_to_a_closed_over_value():
    x = jax.random.normal(jax.random.PRNGKey(3), (4, 4))
    got = [jax.grad(lambda w: batch(lambda v: jnp.sum(jnp.sin(v * w) * w))(x).sum())(0.7)
           for batch in (jax.vmap, soa.vmap)]
    assert float(got[1]) == pytest.approx(float(got[0]), rel=1e-5)


def test_a_cond_on_an_unbatched_predicate_stays_a_cond_and_scopes_reach_the_hlo():
    def f(x, w):
        with jax.named_scope("stage_one"):
            y = jnp.sin(x) * w
        return jax.lax.cond(w > 0, lambda a: a * 2.0, lambda a: jnp.cos(a), y)

    x = jnp.ones((8, 3))
    text = jax.jit(soa.vmap(f, in_axes=(0, None))).lower(x, 0.5).as_text(debug_info=True)
    assert "stablehlo.case" in text or "stablehlo.if" in text
    assert "stage_one" in text
    np.testing.assert_allclose(np.asarray(soa.vmap(f, in_axes=(0, None))(x, -0.5)),
                               np.asarray(jax.vmap(f, in_axes=(0, None))(x, -0.5)), rtol=1e-6)
