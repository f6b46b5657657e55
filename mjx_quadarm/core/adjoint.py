"""Reverse mode through a rollout by hand: a forward scan that keeps every step's carry, then a
reverse scan of one step's VJP.

``jax.value_and_grad`` of a ``lax.scan`` with ``jax.checkpoint`` per step is one program of the
whole window's forward pass, its residuals and its transposed loop. ``sum_and_gradient`` computes
the same derivative from two loops whose bodies are one step each: the forward loop (the step,
its carry kept) and the reverse loop (``jax.vjp`` of that step at the kept carry, which recomputes
the step's linearization, as a checkpoint per step does). Batched by ``core.soa.vmap`` each body
is one step's element program, not a whole checkpointed window's. Its compile is still far more
than a forward step's: XLA's fusion passes grow with the square of a fusion's size (measured:
docs/performance.md, "Derivatives in element form").

What is differentiated: ``params``'s inexact leaves (the rest, and every integer or boolean leaf of
the carry, ride along undifferentiated); the carry's initial value is held fixed (the tuner's
windows start from anchors), so its cotangent is not formed.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np


def _inexact(x) -> bool:
    return jnp.issubdtype(jnp.result_type(x), jnp.inexact)


def _split(tree):
    """``(inexact leaves, other leaves, merge(inexact, other) -> tree)``."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    mask = [_inexact(x) for x in leaves]

    def merge(floats, others):
        fi, oi = iter(floats), iter(others)
        return jax.tree_util.tree_unflatten(treedef, [next(fi) if m else next(oi) for m in mask])

    return [x for x, m in zip(leaves, mask) if m], [x for x, m in zip(leaves, mask) if not m], merge


def sum_and_gradient(step: Callable, params: Any, carry: Any, xs: Any, coefs) -> tuple:
    """``(sum over steps of y, gradients)`` of ``step(params, carry, x) -> (carry, y)`` scanned over
    ``xs`` from ``carry``, ``y`` a vector ``(m,)``; ``coefs`` ``(R, m)``: ``gradients`` has
    ``params``'s structure with a leading axis ``R``, row ``r`` the derivative of
    ``coefs[r] . sum(y)`` with respect to ``params`` (the initial carry held fixed). Memory: one
    carry a step of the scan."""
    p_float, p_other, p_merge = _split(params)

    def forward(state, x):
        c, total = state
        c_next, y = step(params, c, x)
        return (c_next, total + y), c

    y_shape = jax.eval_shape(lambda c, x: step(params, c, x)[1], carry,
                             jax.tree_util.tree_map(lambda a: a[0], xs))
    (_, total), kept = jax.lax.scan(forward, (carry, jnp.zeros(y_shape.shape, y_shape.dtype)), xs)

    def backward(state, inp):
        ct_carry, acc = state
        c, x = inp
        c_float, c_other, c_merge = _split(c)

        def one(pf, cf):
            c_next, y = step(p_merge(pf, p_other), c_merge(cf, c_other), x)
            return _split(c_next)[0], y

        _, pull = jax.vjp(one, p_float, c_float)
        ct_p, ct_c = jax.vmap(pull)((ct_carry, coefs))
        return (ct_c, [a + g for a, g in zip(acc, ct_p)]), None

    c_float0 = _split(carry)[0]
    R = coefs.shape[0]
    init = ([jnp.zeros((R, *jnp.shape(x)), jnp.result_type(x)) for x in c_float0],
            [jnp.zeros((R, *jnp.shape(x)), jnp.result_type(x)) for x in p_float])
    (_, grads), _ = jax.lax.scan(backward, init, (kept, xs), reverse=True)
    zeros_other = [jnp.zeros((R, *jnp.shape(x)), jnp.float32) for x in p_other]
    return total, p_merge(grads, zeros_other)


def vjp(fn: Callable, *primals):
    """``jax.vjp(fn, *primals)`` whose pullback takes any cotangent for the outputs that are not
    inexact (integer, boolean: their cotangent is JAX's ``float0`` zero whatever is given), so that
    ``sum_and_gradient``'s gradients pull back through the map that made its ``params``."""
    out, pull = jax.vjp(fn, *primals)
    leaves, treedef = jax.tree_util.tree_flatten(out)

    def pullback(ct):
        cts = jax.tree_util.tree_leaves(ct)
        return pull(jax.tree_util.tree_unflatten(treedef, [
            c if _inexact(y) else np.zeros(np.shape(y), jax.dtypes.float0) for c, y in zip(cts, leaves)]))

    return out, pullback
