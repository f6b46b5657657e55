"""``core.soa.vmap``: jax.vmap's meaning in element form (SPEC 9: the GPU runs it in a few kernels).

Fast: every rule of the interpreter against ``jax.vmap`` on a function that uses them all, and the
fallbacks it takes named. Slow: a sweep on plant = "model" with
every scenario, law and swing mode and the estimator, batched both ways, rows equal within
``row_tolerance`` (the CPU batches with ``jax.vmap`` by default; this is the GPU's path on the CPU).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.core import soa

TABLE = np.linspace(0.0, 3.0, 2048).astype(np.float32)  # larger than soa.MAX_ELEMENTS: stays an array


def everything(x, i, c, tab):
    """Scatter, dot, switch on batch data, gather at a computed index, scan with consts and outputs,
    reductions, a while loop, stack/split/concatenate, pad and integer arithmetic."""
    y = x.at[:, 3].set(1.0).at[0, 0].add(2.0)
    z = jnp.einsum("ij,j->i", y, x[0]) + (y @ y.T)[1]
    w = jax.lax.switch(i, [lambda a: a * 2, lambda a: jnp.sin(a), lambda a: a[::-1]], z)
    k = jnp.clip((jnp.abs(x[0, 0]) * 100).astype(jnp.int32) + i * 300, 0, tab.shape[0] - 1)

    def body(carry, t):
        a, b = carry
        return (a * 0.9 + jnp.cos(a) * t * c, b + a.sum()), jnp.stack([a.max(), b])

    (a, b), ys = jax.lax.scan(body, (w, jnp.float32(0.0)), jnp.arange(5.0))
    n = jax.lax.while_loop(lambda s: s[0] < 3 + i, lambda s: (s[0] + 1, s[1] * 1.5), (0, x[1, 1]))[1]
    halves = jnp.split(x.reshape(-1), 2)
    return (jnp.linalg.norm(w) + x[2, 3] + tab[k], a, b, ys, jnp.concatenate([halves[1], a, jnp.pad(x[1], (1, 2))]),
            n, jnp.argmax(x[3]) + i, jnp.where(x > 0, x, 0.0).sum(axis=0))


def _args(B=7):
    x = jax.random.normal(jax.random.PRNGKey(0), (B, 4, 4))
    return x, jnp.arange(B) % 3, 0.3, TABLE


def _max_rel(a, b):
    return max(float(jnp.max(jnp.abs(u.astype(float) - v.astype(float)) / (1.0 + jnp.abs(u.astype(float)))))
               for u, v in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def test_every_rule_matches_vmap():
    args = _args()
    want = jax.jit(jax.vmap(everything, in_axes=(0, 0, None, None)))(*args)
    fn = soa.vmap(everything, in_axes=(0, 0, None, None))
    got = jax.jit(fn)(*args)
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    for u, v in zip(jax.tree_util.tree_leaves(want), jax.tree_util.tree_leaves(got)):
        assert u.shape == v.shape and u.dtype == v.dtype
    assert _max_rel(want, got) < 1e-5
    # what has no element form goes through jax.vmap, and only that: the table gather at a computed
    # index, the while loop and the argmax
    assert set(fn.last_fallbacks) == {"dynamic_slice", "while", "argmax"}, fn.last_fallbacks


def _rollout_loss(gain, x0, target):
    """A checkpointed scan with a custom-JVP function inside, differentiated: the tuner's form
    (``tune.windows.Windows.reverse``: ``value_and_grad`` of a window, batched over windows)."""

    def step(x, t):
        u = -gain[0] * x[:2] - gain[1] * jax.nn.relu(x[2:]) + 0.1 * jnp.sin(t)
        x = x + 0.01 * jnp.concatenate([x[2:], u])
        return x, jnp.sum((x[:2] - target) ** 2)

    x, costs = jax.lax.scan(jax.checkpoint(step), x0, jnp.arange(30.0))
    return jnp.mean(costs) + 1e-3 * x @ x, costs[-1]


def test_a_gradient_through_a_checkpointed_scan_matches_vmap():
    gain = jnp.asarray([1.5, 0.7])
    x0 = jax.random.normal(jax.random.PRNGKey(1), (5, 4))
    target = jnp.asarray([0.2, -0.1])
    vg = jax.value_and_grad(_rollout_loss, has_aux=True)
    want = jax.jit(jax.vmap(vg, in_axes=(None, 0, None)))(gain, x0, target)
    fn = soa.vmap(vg, in_axes=(None, 0, None))
    got = jax.jit(fn)(gain, x0, target)
    assert _max_rel(want, got) < 1e-5
    assert fn.last_fallbacks == {}


@pytest.mark.parametrize("every", [1, 3, 7])
def test_a_program_cut_into_pieces_is_the_same_program(monkeypatch, every):
    """``FENCE_EVERY``: barriers in the emitted program (inside a scan's body too), the same values
    and the same gradient as uncut and as ``jax.vmap``."""
    from mjx_quadarm.core import soa_interp

    def f(x, y):
        def body(c, _):
            a = jnp.sin(c) * y
            b = jnp.cos(a) + c @ jnp.ones((3, 3))
            return a + b * 0.1, jnp.sum(b)

        return jax.lax.scan(body, x, None, length=4)

    x, y = jnp.arange(12.0).reshape(4, 3) / 10, jnp.linspace(0, 1, 3)
    loss = lambda g: lambda x: jnp.sum(g(f, in_axes=(0, None))(x, y)[1])  # noqa: E731
    ref, g_ref = jax.vmap(f, in_axes=(0, None))(x, y), jax.grad(loss(jax.vmap))(x)
    monkeypatch.setattr(soa_interp, "FENCE_EVERY", every)
    assert "optimization_barrier" in str(jax.make_jaxpr(soa.vmap(f, in_axes=(0, None)))(x, y))
    got, g_got = soa.vmap(f, in_axes=(0, None))(x, y), jax.grad(loss(soa.vmap))(x)
    for a, b in zip(ref, got):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(g_ref), np.asarray(g_got), rtol=1e-5, atol=1e-6)


def test_a_changed_constant_is_seen():
    """The comparison can fail: one constant moved by 1e-3 breaks it."""
    args = _args()
    want = jax.jit(jax.vmap(everything, in_axes=(0, 0, None, None)))(*args)
    moved = jax.jit(soa.vmap(everything, in_axes=(0, 0, None, None)))(args[0], args[1], args[2] * 1.001, args[3])
    assert _max_rel(want, moved) > 1e-5


def test_element_form_has_no_small_array_ops():
    """What the GPU fuses: the batched step of an einsum-heavy function lowers to elementwise
    operations on (B,) arrays, no dot or reduce over a vehicle's small arrays."""
    f = lambda m, v: jnp.einsum("bij,bj->i", m, jnp.stack([v, 2 * v])).sum()  # noqa: E731
    m, v = jnp.ones((16, 2, 3, 3)), jnp.ones((16, 3))
    hlo = jax.jit(soa.vmap(f)).lower(m, v).as_text()
    assert "dot_general" not in hlo and "stablehlo.reduce" not in hlo
    assert "dot_general" in jax.jit(jax.vmap(f)).lower(m, v).as_text()


def test_bad_in_axes_are_one_line_errors():
    with pytest.raises(ValueError, match="in_axes"):
        soa.vmap(lambda a: a, in_axes=(1,))(jnp.ones((3, 2)))
    with pytest.raises(ValueError, match="leading size"):
        soa.vmap(lambda a, b: a + b)(jnp.ones(3), jnp.ones(4))


#: The arm channel's peaks (joint-2 angle, joint torques) of mcg/coop rows on the step and the
#: square amplify last-bit differences beyond ``row_tolerance.RTOL``: measured on this spec (2-core
#: AMD EPYC), jax.vmap under SSE4_2 against AVX2 code generation differs by 2.6e-4 in row 15's
#: max_alpha2_rad, the element form against jax.vmap by 1.5e-3 at most (row 17's max_tau_a2_nm;
#: every other column within RTOL). They are compared at 3x that.
ARM_COLUMNS = ("max_alpha2_rad", "max_tau_a1_nm", "max_tau_a2_nm")
ARM_RTOL = 5e-3


@pytest.mark.slow
@pytest.mark.numbers
def test_sweep_rows_in_element_form_equal_vmap(tmp_path):
    """Every scenario, law and swing mode and the estimator on plant = "model" with Monte-Carlo
    vehicles and sensor noise, batched both ways: rows within ``row_tolerance`` (the arm channel's
    peaks within ``ARM_RTOL``); one metric moved by 1e-3 in one row fails the comparison."""
    import row_tolerance

    from mjx_quadarm.sweep import engine, spec as S, store

    def text(batching):
        return f'''
[sweep]
name = "soa"
plant = "model"
seeds = 2
chunk_size = 64
batching = "{batching}"
[montecarlo]
sigma_mass = 0.05
[montecarlo.noise]
position_m = 0.002
swing_rad = 0.005
[[experiment]]
name = "all_laws"
scenario = "figure8"
controllers = ["pd", "mcg/none", "mcg/uav", "mcg/arm", "mcg/coop", "mcg/wls"]
points = [[0.24, 1.15, 1.5]]
horizon_s = 6.5
[[experiment]]
name = "scenarios"
scenario = "step"
controllers = ["pd", "mcg/coop"]
horizon_s = 6.5
[[experiment]]
name = "square"
scenario = "square"
controllers = ["mcg/coop"]
estimator = "rls"
horizon_s = 6.5
[[experiment]]
name = "brake"
scenario = "accel_brake"
controllers = ["mcg/uav"]
points = [[0.24, 1.15, 3.0]]
horizon_s = 9.5
'''

    rows = {}
    for batching in ("vmap", "soa"):
        path = tmp_path / f"{batching}.toml"
        path.write_text(text(batching))
        engine.sweep(S.load(path), tmp_path / batching, progress=False)
        rows[batching] = store.load_rows(tmp_path / batching)
    skip = row_tolerance.NOT_RESULTS | {"config_hash"}
    bad = row_tolerance.mismatches(rows["vmap"], rows["soa"], ["row"], skip | set(ARM_COLUMNS))
    assert not bad, "\n".join(bad[:20])
    # the arm channel's peaks amplify last-bit differences more than the rest (see ARM_COLUMNS)
    for c in ARM_COLUMNS:
        a, b = rows["vmap"].sort_values("row")[c].to_numpy(), rows["soa"].sort_values("row")[c].to_numpy()
        assert np.all(np.abs(a - b) <= ARM_RTOL * np.abs(a) + 1e-6), (c, np.max(np.abs(a - b) / np.abs(a)))
    moved = rows["vmap"].copy()
    moved.loc[moved.index[0], "rms_error_m"] *= 1.001
    assert row_tolerance.mismatches(moved, rows["soa"], ["row"], skip | set(ARM_COLUMNS))


def test_the_spec_names_a_bad_batching():
    from mjx_quadarm.core.errors import SpecError
    from mjx_quadarm.sweep import spec as S
    from mjx_quadarm.sweep.program import resolve_batching

    base = '[sweep]\nname = "b"\nplant = "model"\n{}\n[[experiment]]\nname = "e"\nscenario = "step"\ncontrollers = ["pd"]\n'
    with pytest.raises(SpecError, match="sweep.batching"):
        S.parse(base.format('batching = "simd"'), "b")
    assert S.parse(base.format(""), "b").batching == "auto"
    assert "batching" not in S.parse(base.format(""), "b").normalized()  # auto keeps the config hash
    assert S.parse(base.format('batching = "soa"'), "b").normalized()["batching"] == "soa"
    assert resolve_batching("auto", "cpu", "model") == "vmap" and resolve_batching("auto", "gpu", "model") == "soa"
    assert resolve_batching("auto", "gpu", "tendon") == "vmap" and resolve_batching("soa", "cpu", "tendon") == "soa"
