"""The stability-preserving gain parameterization (tuning, part one)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.control import laws as C
from mjx_quadarm.tune import objective as T
from mjx_quadarm.model.params import nominal_vehicle

V = nominal_vehicle()


def _random_params(key, scale=3.0):
    template = T.from_gains(T.project(C.mcg_gains(), V), V)
    leaves, tree = jax.tree_util.tree_flatten(template)
    keys = jax.random.split(key, len(leaves))
    return jax.tree_util.tree_unflatten(tree, [scale * jax.random.normal(k, jnp.shape(x)) for k, x in zip(keys, leaves)])


@pytest.mark.parametrize("seed", range(5))
def test_any_reals_give_gains_inside_the_conditions(seed):
    g = T.to_gains(_random_params(jax.random.PRNGKey(seed)), C.mcg_gains(), V)
    v = T.violations(g, V)
    assert all(x <= 1e-6 for x in v.values()), v


def test_table4_gains_miss_the_time_scale_separation_and_projection_fixes_it():
    v = T.violations(C.mcg_gains(), V)
    assert v["omega_att >= 10 omega_pos"] == pytest.approx(1 - 3.0 / float(T.attitude_stiffness_bound(C.mcg_gains().kp_pos, V)))
    assert 0.01 < v["omega_att >= 10 omega_pos"] < 0.03  # yaw stiffness 3.0 vs 3.06 needed
    p = T.project(C.mcg_gains(), V)
    assert all(x < 0 for x in T.violations(p, V).values())
    np.testing.assert_allclose(p.kp_pos, C.mcg_gains().kp_pos)  # only what violates moves
    np.testing.assert_allclose(p.kp_att[:2], C.mcg_gains().kp_att[:2])


def test_round_trip():
    p = T.project(C.mcg_gains(k_coup=0.4), V)
    g = T.to_gains(T.from_gains(p, V), p, V)
    for a, b in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(p)):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-5)


def test_map_is_differentiable():
    raw = T.from_gains(T.project(C.mcg_gains(), V), V)
    total = lambda r: sum(jnp.sum(jnp.asarray(x)) for x in jax.tree_util.tree_leaves(T.to_gains(r, C.mcg_gains(), V)))
    grads = jax.tree_util.tree_leaves(jax.grad(total)(raw))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in grads)
    assert all(np.any(np.asarray(x) != 0) for x in grads)


@pytest.mark.slow  # reverse mode through the float64 loop (on the model plant, the tuner's default)
def test_window_loss_gradient_matches_central_differences(x64):
    """Float64, model plant, one window of 60 steps of the figure-8 take-off (mcg/coop).

    One window: with several, the gradient is the truncated one by design (the state's gradient
    is stopped between windows) and differs from the central differences of the full loss."""
    from mjx_quadarm.loop import scenarios as TR
    from mjx_quadarm.model.params import nominal_params
    from mjx_quadarm.plant.registry import make_plant

    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), nominal_params())
    plant = make_plant("model")
    loss = T.make_window_loss(plant, "coop", "figure8", window_steps=60, n_windows=1,
                              weights=T.LossWeights(tracking=1.0, swing=1.0, effort=0.01, domain=100.0))
    template = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), C.mcg_gains(k_coup=0.5))
    sp = TR.ScenarioParams(jnp.float64(1.5), jnp.float64(3.0))
    f = lambda r: loss(r, template, p, p.vehicle, sp)  # noqa: E731
    raw0 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), T.from_gains(T.project(template, V), V))
    # run a few times only: compiled with XLA's loop emitters on the CPU, ~20 % quicker to compile
    # and slower to run (tune.windows.compiler_options has the figures)
    options = {"xla_cpu_use_fusion_emitters": False} if jax.default_backend() == "cpu" else {}
    vg = jax.jit(jax.value_and_grad(f, has_aux=True)).lower(raw0).compile(compiler_options=options)
    (value, terms), grads = vg(raw0)
    flat = np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(grads)])
    assert np.all(np.isfinite(flat)) and np.any(flat != 0) and np.all(np.isfinite(np.asarray(terms)))
    value_only = lambda r: vg(r)[0][0]  # noqa: E731  (one compiled program for everything)
    rng = np.random.default_rng(0)
    for _ in range(2):  # random directions in the space of the reals
        d = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.standard_normal(np.shape(x))), raw0)
        h = 1e-5
        plus = value_only(jax.tree_util.tree_map(lambda x, y: x + h * y, raw0, d))
        minus = value_only(jax.tree_util.tree_map(lambda x, y: x - h * y, raw0, d))
        fd = float(plus - minus) / (2 * h)
        ad = float(sum(jnp.vdot(a, b) for a, b in zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(d))))
        assert abs(ad - fd) <= 1e-3 * abs(fd), (ad, fd)
