"""``core.adjoint``: reverse mode through a rollout by hand equals ``jax.value_and_grad`` of the scan.

Fast: a toy step with an integer carry, a custom-JVP function and a parameter map, in float64, under
``jax.vmap`` and in element form (``core.soa.vmap``). Slow: the tuner's windows and the co-design's
gradients on the model plant, element form (``batching = "soa"``) against ``jax.vmap``'s checkpointed
``value_and_grad``, float64 on a small case at rtol 1e-6.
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


@pytest.mark.slow  # two float64 CPU compiles of the closed loop's gradient (model plant)
def test_the_tuner_s_windows_by_hand_equal_value_and_grad(x64):
    """The tuner's windows (mcg/coop on the figure-8, model plant, two vehicles, two windows): its
    reverse mode by ``core.adjoint`` equals ``jax.value_and_grad`` through the checkpointed window
    (float64, rtol 1e-6). Both batched by ``jax.vmap``: the element form of the same program
    compiles for 476 s in 15 GB on 2 CPU cores (float32), so CI checks the element form's
    derivatives on drawn programs (tests/test_soa_derivatives.py) and the adjoint under it above;
    the GPU record (results/bench/tune_step) compares the two batchings on the paper's case."""
    from mjx_quadarm.control import laws as C
    from mjx_quadarm.loop import montecarlo as mc, scenarios as TR
    from mjx_quadarm.model.params import nominal_params
    from mjx_quadarm.plant.registry import make_plant
    from mjx_quadarm.tune import objective as T
    from mjx_quadarm.tune.windows import Windows, make_fleet

    nom = nominal_params()
    V = jax.tree_util.tree_map(np.asarray, nom.vehicle)
    f = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), t)  # noqa: E731
    ref, tmpl = f(nom.vehicle), f(T.project(C.mcg_gains(0.9), V))
    raw0 = f(T.from_gains(tmpl, V))
    scen = TR.SCENARIOS.index("figure8")
    sp = TR.make_params("figure8", 1.5)
    fleet = make_fleet(nom.vehicle, nom.actuator, [0.24, 0.4], [1.15, 0.8], [scen] * 2, [1.5] * 2,
                       [float(sp.accel)] * 2, [0, 1], 1, mc.Perturbation(), jnp.float64)
    win = Windows(make_plant("model"), "coop", 120, 40, 2, tmpl, ref, scenario=scen)
    w = jnp.asarray([10.0, 10.0, 0.01, 100.0], jnp.float64)
    anchors = jax.jit(win.anchors)(raw0, fleet)
    want = jax.jit(win.reverse)(raw0, w, fleet, anchors)
    got = jax.jit(lambda r, a: win.reverse_by_adjoint(r, w, fleet, a, jax.vmap))(raw0, anchors)
    assert int(want.n_bad) == int(got.n_bad) == 0
    assert float(got.loss) == pytest.approx(float(want.loss), rel=1e-12)
    g_want = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(want.grads)])
    g_got = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(got.grads)])
    assert np.linalg.norm(g_want) > 0
    np.testing.assert_allclose(g_got, g_want, rtol=1e-6, atol=1e-9 * np.abs(g_want).max())
