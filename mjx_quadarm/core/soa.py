"""``vmap`` into structure-of-arrays form: one vehicle's program, batched so that XLA fuses it.

``jax.vmap`` keeps a vehicle's small arrays as arrays: a ``(B, 10, 10)`` mass matrix, a
``(B, 4, 3, 10)`` Jacobian. Their dots, reductions, concatenations and scatters each compile to a
kernel of their own on a GPU, so one step of the closed loop was hundreds of kernels of 2-3 us
each at any batch (docs/performance.md). ``soa.vmap(f)`` has ``jax.vmap(f)``'s meaning (the
same outputs, batch axis 0) but batches ``f`` by interpreting its jaxpr with every small
per-vehicle array *exploded* into its elements, each a ``(B,)`` array:

- elementwise operations act element by element (one ``(B,)`` operation each);
- data movement (slices, reshapes, transposes, concatenations, pads, gathers and scatters at
  constant indices) only rearranges elements: no operation at all;
- ``dot_general`` and reductions become sums of products of elements, with structural zeros and
  ones folded away (the Jacobians and input matrices of ``model.dynamics`` are mostly zeros);
- ``cond`` and ``switch`` on batch data evaluate every branch and select, as ``vmap`` does; on an
  unbatched index they stay one ``cond``;
- ``scan`` carries exploded elements, so the time loop's state stays in this form;
- what has no element form (``while`` loops, random bits, gathers at computed indices, arrays
  larger than ``MAX_ELEMENTS``) runs through ``jax.vmap`` and is exploded again after.

What remains is a graph of elementwise operations on ``(B,)`` arrays, which XLA fuses into a few
loop kernels (the same form as ``../shared/tools/fuse_toy.py``'s ``soa`` variant). The
arithmetic is the same operations on the same values; sums of products are added in order of
their index, so results agree with ``jax.vmap``'s to float rounding (tests/test_soa.py), and a
product with a structural zero is folded to zero (where ``jax.vmap`` gives ``0 * inf = nan``
this gives 0; a state that is not finite is caught by the loop's divergence test either way).

Derivatives: ``jax.grad`` or ``jax.jvp`` of a ``soa.vmap``-ed function are ``jax.vmap``'s. JAX
differentiates ``f`` of one vehicle with its own rules (custom JVPs and VJPs, checkpoints,
branches) and the derivative is batched in element form (``_with_derivatives``); a ``cond`` on an
unbatched index stays a ``cond`` and every equation keeps its named scopes (docs/performance.md,
"Derivatives in element form"). For a gradient whose every step is element form, differentiate
inside ``f`` (``core.adjoint``: a loop of one step's VJP).
"""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

from mjx_quadarm.core.soa_interp import MAX_ELEMENTS, Batched, Dense, _Interp, _is_const, _np_or

__all__ = ["MAX_ELEMENTS", "vmap"]


def _inexact(x) -> bool:
    return jnp.issubdtype(jnp.result_type(x), jnp.inexact)


def _has_custom_vjp(jaxpr) -> bool:
    """Whether a jaxpr (or one inside it) holds a ``custom_vjp`` function."""
    for eqn in jaxpr.eqns:
        if eqn.primitive.name.startswith("custom_vjp"):
            return True
        for p in eqn.params.values():
            for sub in (p if isinstance(p, (tuple, list)) else (p,)):
                inner = getattr(sub, "jaxpr", sub)
                if isinstance(inner, jcore.Jaxpr) and _has_custom_vjp(inner):
                    return True
    return False


def _interpret(jaxpr, consts, flat, flat_axes, B, **options):
    """``jaxpr`` of one vehicle applied to a batch: ``(flat outputs batched along axis 0, fallbacks)``."""
    interp = _Interp(B, **options)
    ins = [Dense(np.asarray(x, v.aval.dtype) if isinstance(x, (bool, int, float, complex)) else x) if ax is None
           else interp.settle(Batched(jnp.asarray(x)), v.aval) for x, ax, v in zip(flat, flat_axes, jaxpr.invars)]
    outs = interp.run(jaxpr, [Dense(_np_or(c)) for c in consts], ins)
    return [interp.batched(o, v.aval).x for o, v in zip(outs, jaxpr.outvars)], interp.fallbacks


def _traced(fn, flat, flat_axes):
    """The jaxpr of ``fn`` of one vehicle's flat inputs."""
    avals = [jax.ShapeDtypeStruct(np.shape(x)[1:] if ax == 0 else np.shape(x), jnp.result_type(x))
             for x, ax in zip(flat, flat_axes)]
    return jax.make_jaxpr(fn)(*avals)


def _with_derivatives(primal, one, inputs, axes, B, reverse_only: bool):
    """``primal(*inputs)`` (the element program) whose derivatives are those of ``one``, the
    one-vehicle function, taken by JAX and then put in element form: forward mode batches
    ``jax.jvp(one)`` (and reverse mode transposes that: its scans unpacked, its ``jax.checkpoint``
    regions kept); where ``one`` holds a ``custom_vjp`` function, which has no forward mode, reverse
    mode batches ``jax.vjp(one)`` instead. So every custom rule, checkpoint and branch of ``one``
    is differentiated as ``jax.vmap(one)`` would differentiate it."""
    n = len(inputs)
    diff_in = [i for i in range(n) if _inexact(inputs[i])]

    def with_diff(x, d):
        full = list(x)
        for i, v in zip(diff_in, d):
            full[i] = v
        return full

    if reverse_only:
        @jax.custom_vjp
        def f(*xs):
            return primal(*xs)

        def fwd(*xs):
            return primal(*xs), xs

        def bwd(xs, cts):
            diff_out = [k for k, c in enumerate(cts) if _inexact(c) and c.dtype != jax.dtypes.float0]

            def per(*args):
                x, ct = args[:n], args[n:]
                _, pull = jax.vjp(lambda *d: [one(*with_diff(x, d))[k] for k in diff_out], *[x[i] for i in diff_in])
                return list(pull(list(ct)))

            args = list(xs) + [cts[k] for k in diff_out]
            arg_axes = list(axes) + [0] * len(diff_out)
            closed = _traced(per, args, arg_axes)
            got, _ = _interpret(closed.jaxpr, closed.consts, args, arg_axes, B)
            out = [None] * n
            for g, i in zip(got, diff_in):
                out[i] = g if axes[i] == 0 else jnp.sum(g, axis=0)
            return tuple(out)

        f.defvjp(fwd, bwd)
        return f(*inputs)

    @jax.custom_jvp
    def f(*xs):
        return primal(*xs)

    @f.defjvp
    def f_jvp(xs, ts):
        kinds: list = []

        def per(*args):
            x, t = args[:n], args[n:]
            out, tout = jax.jvp(lambda *d: one(*with_diff(x, d)), tuple(x[i] for i in diff_in), tuple(t))
            kinds[:] = [(_inexact(o), np.shape(o)) for o in out]
            return list(out) + [to for to, o in zip(tout, out) if _inexact(o)]

        args = list(xs) + [ts[i] for i in diff_in]
        arg_axes = list(axes) + [axes[i] for i in diff_in]
        closed = _traced(per, args, arg_axes)
        # no cuts (``soa_interp.FENCE_EVERY``): one barrier over primal and tangent elements would
        # leave JAX's linearization of this program unable to tell the two apart
        got, _ = _interpret(closed.jaxpr, closed.consts, args, arg_axes, B, pack=False, keep_remat=True,
                            fence_every=None)
        outs, rest = got[:len(kinds)], iter(got[len(kinds):])
        tangents = [next(rest) if inexact else np.zeros((B, *shape), jax.dtypes.float0) for inexact, shape in kinds]
        return outs, tangents

    return f(*inputs)


def vmap(f: Callable, in_axes: Any = 0) -> Callable:
    """``jax.vmap(f, in_axes)`` (outputs batched along axis 0) in structure-of-arrays form; see the
    module docstring. ``in_axes``: 0 or None for all arguments, or a tuple of 0/None per positional
    argument. Its derivatives are ``jax.vmap(f)``'s: JAX differentiates ``f`` of one vehicle, with
    its own rules, and the derivative is batched in element form (``_with_derivatives``)."""

    @functools.wraps(f)
    def batched(*args):
        axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
        if len(axes) != len(args):
            raise ValueError(f"soa.vmap: in_axes has {len(axes)} entries for {len(args)} arguments")
        flat, tree = jax.tree_util.tree_flatten(args)
        flat_axes = []
        for a, ax in zip(args, axes):
            if ax not in (0, None):
                raise ValueError(f"soa.vmap: in_axes entries are 0 or None, not {ax!r}")
            flat_axes += [ax] * len(jax.tree_util.tree_leaves(a))
        sizes = {np.shape(x)[0] for x, ax in zip(flat, flat_axes) if ax == 0}
        if len(sizes) != 1:
            raise ValueError(f"soa.vmap: batched arguments need one leading size, got {sorted(sizes)}")
        B = sizes.pop()
        avals = [jax.ShapeDtypeStruct(np.shape(x)[1:] if ax == 0 else np.shape(x), jnp.result_type(x))
                 for x, ax in zip(flat, flat_axes)]
        closed, out_shape = jax.make_jaxpr(lambda *xs: f(*jax.tree_util.tree_unflatten(tree, xs)),
                                           return_shape=True)(*avals)
        # constants that are traced (closed-over values of an outer trace) become explicit unbatched
        # inputs, so that a derivative with respect to them goes through the rule too
        consts = [_np_or(c) for c in closed.consts]
        traced = [i for i, c in enumerate(consts) if not _is_const(c)]

        def merged(cs):
            full = list(consts)
            for i, c in zip(traced, cs):
                full[i] = c
            return full

        n_c = len(traced)
        fallbacks: dict = {}

        def primal(*xs):
            out, fb = _interpret(closed.jaxpr, merged(xs[:n_c]), list(xs[n_c:]), flat_axes, B)
            fallbacks.update(fb)
            return out

        def one(*xs):
            return jcore.jaxpr_as_fun(jcore.ClosedJaxpr(closed.jaxpr, merged(xs[:n_c])))(*xs[n_c:])

        out_flat = _with_derivatives(primal, one, [consts[i] for i in traced] + flat, [None] * n_c + flat_axes, B,
                                     _has_custom_vjp(closed.jaxpr))
        batched.last_fallbacks = dict(fallbacks)
        return jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(out_shape), list(out_flat))

    batched.last_fallbacks = {}
    return batched
