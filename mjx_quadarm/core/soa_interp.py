"""The element form's interpreter (``core.soa``): one vehicle's jaxpr evaluated with every small
per-vehicle array held as its elements, each a ``(B,)`` array (the rules: ``core.soa``'s docstring).
``_Interp(B).run(jaxpr, consts, args)`` takes and returns values in one of three forms: ``Dense``
(unbatched), ``Batched`` (``jax.vmap``'s form) or ``Exploded`` (an object array of elements).
"""

from __future__ import annotations

import contextlib
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend import core as jcore

#: Per-vehicle arrays up to this many elements are exploded; larger ones (tables, long time
#: series) stay batched arrays and go through ``jax.vmap``.
MAX_ELEMENTS = 512

#: The element form's program is cut every this many element operations (``None``: never): at the
#: end of the equation that passes the count, every (B,) element still to be read goes through one
#: ``lax.optimization_barrier``, so XLA's fusion passes see pieces of about this size rather than
#: one graph of the whole step (their time grows faster than the graph: docs/performance.md,
#: "Compile: a program cut into pieces"). The values are unchanged: a barrier is the identity.
FENCE_EVERY: int | None = None

_ELEMENTWISE = frozenset("""
add sub mul div rem pow max min neg sign floor ceil round is_finite exp exp2 log log1p expm1 tanh
logistic sin cos tan asin acos atan atan2 sinh cosh asinh acosh atanh sqrt rsqrt cbrt abs integer_pow
square not and or xor eq ne lt le gt ge select_n convert_element_type clamp nextafter erf erfc erf_inv
lgamma digamma shift_left shift_right_logical shift_right_arithmetic population_count add_any
reduce_precision copy copy_p real imag conj stop_gradient
""".split())
#: Data movement: for each, the positions of its data operands (the rest are indices, which must
#: be constants for the element form).
_MOVES = {
    "broadcast_in_dim": (0,), "reshape": (0,), "squeeze": (0,), "expand_dims": (0,), "transpose": (0,),
    "slice": (0,), "rev": (0,), "concatenate": None, "pad": (0, 1), "gather": (0,), "dynamic_slice": (0,),
    "dynamic_update_slice": (0, 1), "scatter": (0, 2), "stack": None, "split": (0,),
}
#: Reductions and the binary operation that folds them.
_REDUCE = {"reduce_sum": lax.add_p, "reduce_max": lax.max_p, "reduce_min": lax.min_p, "reduce_prod": lax.mul_p,
           "reduce_and": lax.and_p, "reduce_or": lax.or_p}
_CALLS = ("jit", "pjit", "closed_call", "core_call", "custom_jvp_call", "custom_vjp_call", "custom_vjp_call_jaxpr",
          "remat", "remat2", "checkpoint", "custom_lin")


#: Constant folding on NumPy for the operations whose float results are exact (IEEE rounding, as
#: XLA's); the rest are evaluated by JAX on the host.
_NUMPY = {
    "add": lambda p, a, b: a + b, "add_any": lambda p, a, b: a + b, "sub": lambda p, a, b: a - b,
    "mul": lambda p, a, b: a * b, "div": lambda p, a, b: (a / b) if a.dtype.kind in "fc" else np.trunc(a / b).astype(a.dtype),
    "neg": lambda p, a: -a, "max": lambda p, a, b: np.maximum(a, b), "min": lambda p, a, b: np.minimum(a, b),
    "abs": lambda p, a: np.abs(a), "sqrt": lambda p, a: np.sqrt(a), "eq": lambda p, a, b: a == b,
    "ne": lambda p, a, b: a != b, "lt": lambda p, a, b: a < b, "le": lambda p, a, b: a <= b,
    "gt": lambda p, a, b: a > b, "ge": lambda p, a, b: a >= b, "not": lambda p, a: ~a,
    "and": lambda p, a, b: a & b, "or": lambda p, a, b: a | b,
    "select_n": lambda p, c, *xs: np.choose(c.astype(np.int32), xs),
    "convert_element_type": lambda p, a: a.astype(p["new_dtype"]),
    "stop_gradient": lambda p, a: a, "copy": lambda p, a: a, "copy_p": lambda p, a: a,
}


def _np_broadcast(p, x):
    shape, dims = tuple(p["shape"]), tuple(p["broadcast_dimensions"])
    expanded = np.reshape(x, [x.shape[dims.index(d)] if d in dims else 1 for d in range(len(shape))])
    return np.broadcast_to(expanded, shape)


def _np_slice(p, x):
    strides = p["strides"] or (1,) * x.ndim
    return x[tuple(slice(a, b, c) for a, b, c in zip(p["start_indices"], p["limit_indices"], strides))]


#: Data movement on NumPy id arrays (the rest through JAX on the host, once per form).
_NUMPY_MOVES = {
    "broadcast_in_dim": _np_broadcast,
    "reshape": lambda p, x: np.reshape(x, p["new_sizes"]) if p.get("dimensions") is None else None,
    "squeeze": lambda p, x: np.squeeze(x, axis=tuple(p["dimensions"])),
    "expand_dims": lambda p, x: np.expand_dims(x, tuple(p["dimensions"])),
    "transpose": lambda p, x: np.transpose(x, p["permutation"]),
    "slice": _np_slice,
    "rev": lambda p, x: np.flip(x, tuple(p["dimensions"])),
    "concatenate": lambda p, *xs: np.concatenate(xs, axis=p["dimension"]),
    "stack": lambda p, *xs: np.stack(xs, axis=p["axis"]),
    "split": lambda p, x: np.split(x, np.cumsum([int(s) for s in p["sizes"]])[:-1], axis=p["axis"]),
}
_MOVE_IDS: dict = {}  # element ids of each data movement form (shared by every trace of this process)


class Dense:
    """Unbatched: the same value for every vehicle (a NumPy constant or a traced array)."""

    __slots__ = ("x",)

    def __init__(self, x):
        self.x = x


class Batched:
    """A batched array ``(B, *shape)`` (``jax.vmap``'s form)."""

    __slots__ = ("x",)

    def __init__(self, x):
        self.x = x


class Exploded:
    """A per-vehicle array as an object array of its elements: NumPy scalars (constants), ``()``
    arrays (unbatched) or ``(B,)`` arrays."""

    __slots__ = ("e",)

    def __init__(self, e):
        self.e = e


def _is_const(x) -> bool:
    return isinstance(x, (np.ndarray, np.generic))


def _explodable(aval) -> bool:
    return (not jax.dtypes.issubdtype(aval.dtype, jax.dtypes.extended)) and int(np.prod(aval.shape)) <= MAX_ELEMENTS


class _Interp:
    """One interpretation at batch ``B``. ``pack``: a scan's exploded carries travel packed by dtype
    (the forward program's form); off, each element is a carry of its own, so that a derivative
    taken through the result (``soa_autodiff``) can tell primal carries from tangent ones.
    ``keep_remat``: a ``jax.checkpoint`` region stays one (for a derivative taken through the result);
    otherwise it is inlined."""

    def __init__(self, B: int, pack: bool = True, keep_remat: bool = False, fence_every: int | None = -1):
        self.B = B
        self.pack, self.keep_remat = bool(pack), bool(keep_remat)
        self.fallbacks: dict[str, int] = {}
        self.fence_every = FENCE_EVERY if fence_every == -1 else fence_every
        self.n_ops = 0  # element operations emitted
        self.n_fences = 0
        self._mark = 0  # n_ops at the last cut
        self._levels: list = []  # the jaxprs being run, outermost first: (env, last use of each var, eqn index)

    # ------------------------------------------------------------------ conversions
    def elem_b(self, e, dtype):
        """An element as a ``(B,)`` array of ``dtype``."""
        if _is_const(e):
            return jnp.full((self.B,), e, dtype)
        e = e.astype(dtype) if e.dtype != dtype else e
        return e if e.shape == (self.B,) else lax.broadcast_in_dim(e, (self.B,), ())

    def explode(self, v, aval) -> Exploded:
        if isinstance(v, Exploded):
            return v
        shape = tuple(aval.shape)
        out = np.empty(shape, object)
        if isinstance(v, Dense) and _is_const(v.x):
            arr = np.asarray(v.x, aval.dtype)
            for idx in np.ndindex(*shape):
                out[idx] = arr[idx]
            return Exploded(out)
        if isinstance(v, Dense):  # unbatched: its elements are () arrays
            flat = v.x.reshape(-1)
            for n, idx in enumerate(np.ndindex(*shape)):
                out[idx] = flat[n]
        elif shape == ():
            out[()] = v.x
        else:  # batched: its elements are (B,) columns
            flat = v.x.reshape(self.B, -1)
            for n, idx in enumerate(np.ndindex(*shape)):
                out[idx] = flat[:, n]
        return Exploded(out)

    def batched(self, v, aval) -> Batched:
        if isinstance(v, Batched):
            return v
        shape = tuple(aval.shape)
        if isinstance(v, Dense):
            return Batched(jnp.broadcast_to(jnp.asarray(v.x, aval.dtype), (self.B, *shape)))
        elems = [self.elem_b(e, aval.dtype) for e in v.e.reshape(-1)]
        if not shape:
            return Batched(elems[0])
        return Batched(jnp.stack(elems, axis=1).reshape((self.B, *shape)))

    def settle(self, v, aval):
        """The canonical form of a batched result: exploded when small, else batched."""
        if isinstance(v, Dense):
            return v
        return self.explode(v, aval) if _explodable(aval) else self.batched(v, aval)

    # ------------------------------------------------------------------ element operations
    def bind_elem(self, prim, params, elems, dtype):
        if all(_is_const(e) for e in elems):
            return self.const_eval(prim, params, elems)
        name = prim.name
        if name in ("add", "add_any"):
            a, b = elems
            if _is_const(a) and a == 0 and b.dtype == dtype:
                return b
            if _is_const(b) and b == 0 and a.dtype == dtype:
                return a
        elif name == "sub":
            a, b = elems
            if _is_const(b) and b == 0 and a.dtype == dtype:
                return a
        elif name == "mul":
            a, b = elems
            for c, o in ((a, b), (b, a)):
                if _is_const(c) and not np.issubdtype(np.asarray(c).dtype, np.bool_):
                    if c == 0:
                        return np.zeros((), dtype)[()]
                    if c == 1 and o.dtype == dtype:
                        return o
        elif name == "select_n":
            if _is_const(elems[0]):
                return elems[1 + int(elems[0])]
            if all(_is_const(c) for c in elems[1:]) and len({np.asarray(c).tobytes() for c in elems[1:]}) == 1:
                return elems[1]
        elif name == "convert_element_type" and elems[0].dtype == params["new_dtype"]:
            return elems[0]
        elif name in ("stop_gradient", "copy", "copy_p"):
            return elems[0]
        shaped = [e for e in elems if not _is_const(e)]
        if any(e.shape == (self.B,) for e in shaped):
            elems = [e if _is_const(e) or e.shape == (self.B,) else lax.broadcast_in_dim(e, (self.B,), ())
                     for e in elems]
            if name == "select_n":  # the cases must have one shape
                elems = elems[:1] + [jnp.full((self.B,), e, dtype) if _is_const(e) else e for e in elems[1:]]
        self.n_ops += 1
        return prim.bind(*elems, **params)

    def const_eval(self, prim, params, vals):
        fast = _NUMPY.get(prim.name)
        if fast is not None and (prim.name != "convert_element_type" or not params.get("weak_type")):
            with np.errstate(all="ignore"):
                out = fast(params, *[np.asarray(v) for v in vals])
            return np.asarray(out, out.dtype)[()]
        with jax.ensure_compile_time_eval():
            out = prim.bind(*[np.asarray(v) for v in vals], **params)
        if prim.multiple_results:
            return [np.asarray(o)[()] for o in out]
        return np.asarray(out)[()]

    def add(self, a, b, dtype):
        return self.bind_elem(lax.add_p, {}, [a, b], dtype)

    def mul(self, a, b, dtype):
        return self.bind_elem(lax.mul_p, {"out_dtype": None}, [a, b], dtype)

    # ------------------------------------------------------------------ the interpreter
    def run(self, jaxpr, consts: Sequence, args: Sequence):
        env: dict = {}

        def read(v):
            if isinstance(v, jcore.Literal):
                return Dense(np.asarray(v.val, v.aval.dtype))
            return env[v]

        for var, val in zip(jaxpr.constvars, consts):
            env[var] = val
        for var, val in zip(jaxpr.invars, args):
            env[var] = val
        level = None
        if self.fence_every:
            last = {}
            for i, eqn in enumerate(jaxpr.eqns):
                for v in eqn.invars:
                    if not isinstance(v, jcore.Literal):
                        last[v] = i
            for v in jaxpr.outvars:
                if not isinstance(v, jcore.Literal):
                    last[v] = len(jaxpr.eqns)
            level = [env, last, -1]
            self._levels.append(level)
        try:
            for i, eqn in enumerate(jaxpr.eqns):
                ins = [read(v) for v in eqn.invars]
                if level is not None:
                    level[2] = i
                with _source_of(eqn):  # the equation's named scopes and traceback, as eval_jaxpr keeps them
                    outs = self.apply(eqn, ins)
                for var, val in zip(eqn.outvars, outs):
                    if not isinstance(var, jcore.DropVar):
                        env[var] = val
                if level is not None and self.n_ops - self._mark >= self.fence_every:
                    self.fence()
        finally:
            if level is not None:
                self._levels.pop()
        return [read(v) for v in jaxpr.outvars]

    def fence(self):
        """One ``lax.optimization_barrier`` over every (B,) element that a jaxpr being run (this
        one and those that called it, up to the enclosing loop or branch) still reads."""
        self._mark = self.n_ops
        found: dict[int, object] = {}
        for env, last, i in self._levels:
            for var, val in env.items():
                if last.get(var, -1) > i and isinstance(val, Exploded):
                    for e in val.e.reshape(-1):
                        if not _is_const(e) and e.shape == (self.B,):
                            found.setdefault(id(e), e)
        if len(found) < 2:
            return
        new = dict(zip(found, lax.optimization_barrier(list(found.values()))))
        self.n_fences += 1
        for env, last, i in self._levels:
            for var, val in list(env.items()):
                if last.get(var, -1) > i and isinstance(val, Exploded):
                    flat = val.e.reshape(-1)
                    e = np.empty(flat.shape, object)
                    for n, x in enumerate(flat):
                        e[n] = x if _is_const(x) else new.get(id(x), x)
                    env[var] = Exploded(e.reshape(val.e.shape))

    @contextlib.contextmanager
    def _new_trace(self):
        """A region traced apart (a loop's body, a kept branch, a checkpoint): the values of the
        jaxprs around it are not its values, so a cut inside it covers its own only."""
        saved, self._levels = self._levels, []
        try:
            yield
        finally:
            self._levels = saved

    def apply(self, eqn, ins):
        prim, params = eqn.primitive, eqn.params
        name = prim.name
        avals_in = [v.aval for v in eqn.invars]
        avals_out = [v.aval for v in eqn.outvars]
        if name == "remat2" and self.keep_remat and not all(isinstance(v, Dense) for v in ins):
            return self.remat(eqn, ins, avals_in, avals_out)
        if name in _CALLS:  # inlined, whatever its inputs (a call's own bind needs its functions)
            sub = params.get("jaxpr", params.get("call_jaxpr", params.get("fun_jaxpr")))
            if sub is not None:
                if isinstance(sub, jcore.ClosedJaxpr):
                    return self.run(sub.jaxpr, [Dense(_np_or(c)) for c in sub.consts], ins)
                return self.run(sub, [], ins)
        if all(isinstance(v, Dense) for v in ins):
            vals = [v.x for v in ins]
            if all(_is_const(x) for x in vals) and name not in ("scan", "while") and not eqn.effects:
                try:
                    with jax.ensure_compile_time_eval():
                        out = _bind(eqn, vals)
                    out = out if prim.multiple_results else [out]
                    return [Dense(np.asarray(o)) for o in out]
                except Exception:  # noqa: BLE001  not evaluable eagerly (keys, effects): trace it
                    pass
            out = _bind(eqn, vals)
            return [Dense(o) for o in (out if prim.multiple_results else [out])]
        if name in _ELEMENTWISE and all(_explodable(a) for a in avals_out) and not prim.multiple_results:
            return [self.elementwise(prim, params, ins, avals_in, avals_out[0])]
        if name in _MOVES and all(_explodable(a) for a in avals_out):
            out = self.move(eqn, ins, avals_in, avals_out)
            if out is not None:
                return out
        if name == "dot_general" and _explodable(avals_out[0]) and all(_explodable(a) for a in avals_in):
            return [self.dot(params, ins, avals_in, avals_out[0])]
        if name in _REDUCE and _explodable(avals_in[0]) and all(avals_in[0].shape[a] for a in params["axes"]):
            return [self.reduce(name, params, ins[0], avals_in[0], avals_out[0])]
        if name == "scatter-add" and _explodable(avals_out[0]):
            out = self.scatter_add(eqn, ins, avals_in, avals_out[0])
            if out is not None:
                return [out]
        if name == "cond":
            return self.cond(eqn, ins, avals_in, avals_out)
        if name == "scan":
            return self.scan(eqn, ins, avals_in, avals_out)
        return self.fallback(eqn, ins, avals_in, avals_out)

    def fallback(self, eqn, ins, avals_in, avals_out):
        """``jax.vmap`` of the primitive: correct for any, fused for none."""
        prim, params = eqn.primitive, eqn.params
        self.fallbacks[prim.name] = self.fallbacks.get(prim.name, 0) + 1
        axes = [None if isinstance(v, Dense) else 0 for v in ins]
        vals = [v.x if isinstance(v, Dense) else self.batched(v, a).x for v, a in zip(ins, avals_in)]
        out = jax.vmap(lambda *xs: _bind(eqn, xs), in_axes=axes)(*vals)
        out = out if prim.multiple_results else [out]
        return [self.settle(Batched(o), a) for o, a in zip(out, avals_out)]

    def elementwise(self, prim, params, ins, avals_in, aval_out):
        shape = tuple(aval_out.shape)
        es = [self.explode(v, a).e for v, a in zip(ins, avals_in)]
        es = [np.broadcast_to(e, shape) if e.shape != shape else e for e in es]
        out = np.empty(shape, object)
        for idx in np.ndindex(*shape):
            out[idx] = self.bind_elem(prim, params, [e[idx] for e in es], aval_out.dtype)
        return Exploded(out)

    def move(self, eqn, ins, avals_in, avals_out):
        """Data movement at constant indices: the primitive applied to element ids says which input
        element lands where (evaluated once, on NumPy)."""
        data = _MOVES[eqn.primitive.name]
        data = tuple(range(len(ins))) if data is None else data
        if any(i not in data and not (isinstance(ins[i], Dense) and _is_const(ins[i].x)) for i in range(len(ins))):
            return None
        if any(not _explodable(avals_in[i]) for i in data):
            return None
        key = (eqn.primitive.name, repr(sorted((k, repr(v)) for k, v in eqn.params.items())),
               tuple((tuple(a.shape), str(a.dtype)) for a in avals_in),
               tuple(np.asarray(ins[i].x).tobytes() for i in range(len(ins)) if i not in data))
        ids = _MOVE_IDS.get(key)
        if ids is None:
            args, offset = [], 0
            for i, a in enumerate(avals_in):
                if i in data:
                    n = int(np.prod(a.shape))
                    args.append(np.arange(offset, offset + n, dtype=np.int32).reshape(a.shape))
                    offset += n
                else:
                    args.append(np.asarray(ins[i].x))
            params = dict(eqn.params)
            if eqn.primitive.name == "gather" and params.get("fill_value") is not None:
                params["fill_value"] = -1
            if eqn.primitive.name == "scatter" and params.get("update_jaxpr") is not None:
                return None
            res = None
            if eqn.primitive.name in _NUMPY_MOVES:
                res = _NUMPY_MOVES[eqn.primitive.name](params, *args)
            if res is None:
                try:
                    with jax.ensure_compile_time_eval():
                        res = eqn.primitive.bind(*args, **params)
                except Exception:  # noqa: BLE001  a form this trick does not cover: vmap it
                    return None
            ids = [np.asarray(r) for r in (res if eqn.primitive.multiple_results else [res])]
            if any(i.size and (i.min() < 0 or i.max() >= offset) for i in ids):
                return None
            _MOVE_IDS[key] = ids
        elems = np.concatenate([self.explode(ins[i], avals_in[i]).e.reshape(-1) for i in data])
        outs = []
        for id_arr, aval in zip(ids, avals_out):
            dtype = aval.dtype
            out = np.empty(id_arr.shape, object)
            for idx in np.ndindex(*id_arr.shape):
                out[idx] = _cast(elems[id_arr[idx]], dtype)
            outs.append(Exploded(out))
        return outs

    def scatter_add(self, eqn, ins, avals_in, aval_out):
        """``operand.at[indices].add(updates)`` at constant indices: which update lands on which
        element, from the primitive applied to one-hot updates (once, on the host)."""
        if not (isinstance(ins[1], Dense) and _is_const(ins[1].x)) or not _explodable(avals_in[2]):
            return None
        op_aval, up_aval = avals_in[0], avals_in[2]
        key = ("scatter-add", repr(sorted((k, repr(v)) for k, v in eqn.params.items())), tuple(op_aval.shape),
               tuple(up_aval.shape), np.asarray(ins[1].x).tobytes())
        W = _MOVE_IDS.get(key)
        if W is None:
            n_up = int(np.prod(up_aval.shape))
            basis = np.eye(n_up, dtype=np.float32).reshape((n_up, *up_aval.shape))
            zeros = np.zeros(op_aval.shape, np.float32)
            params = dict(eqn.params)
            try:
                with jax.ensure_compile_time_eval():
                    W = np.asarray(jax.vmap(lambda u: jax.lax.scatter_add(
                        zeros, np.asarray(ins[1].x), u, params["dimension_numbers"],
                        indices_are_sorted=params.get("indices_are_sorted", False),
                        unique_indices=params.get("unique_indices", False), mode=params.get("mode")))(basis))
            except Exception:  # noqa: BLE001  vmap it instead
                return None
            W = W.reshape(n_up, -1)
            _MOVE_IDS[key] = W
        op = self.explode(ins[0], op_aval).e.reshape(-1)
        up = self.explode(ins[2], up_aval).e.reshape(-1)
        dtype = aval_out.dtype
        out = np.empty(op.shape, object)
        for j in range(op.size):
            acc = _cast(op[j], dtype)
            for k in np.flatnonzero(W[:, j]):
                term = _cast(up[k], dtype)
                if W[k, j] != 1:
                    term = self.mul(term, np.asarray(W[k, j], dtype)[()], dtype)
                acc = self.add(acc, term, dtype)
            out[j] = acc
        return Exploded(out.reshape(aval_out.shape))

    def dot(self, params, ins, avals_in, aval_out):
        (lc, rc), (lb, rb) = params["dimension_numbers"]
        l = self.explode(ins[0], avals_in[0]).e
        r = self.explode(ins[1], avals_in[1]).e
        lf = [d for d in range(l.ndim) if d not in lc and d not in lb]
        rf = [d for d in range(r.ndim) if d not in rc and d not in rb]
        L = np.transpose(l, (*lb, *lf, *lc))
        R = np.transpose(r, (*rb, *rf, *rc))
        nb = int(np.prod([l.shape[d] for d in lb]))
        nk = int(np.prod([l.shape[d] for d in lc]))
        if l.size == 0 or r.size == 0:  # an empty operand: the sums are empty
            out = np.empty(tuple(aval_out.shape), object)
            out[...] = np.zeros((), aval_out.dtype)[()]
            return Exploded(out)
        L = L.reshape(nb, -1, nk)
        R = R.reshape(nb, -1, nk)
        dtype = aval_out.dtype
        out = np.empty((nb, L.shape[1], R.shape[1]), object)
        for b in range(nb):
            for i in range(L.shape[1]):
                for j in range(R.shape[1]):
                    acc = np.zeros((), dtype)[()]
                    for k in range(nk):
                        acc = self.add(acc, self.mul(_cast(L[b, i, k], dtype), _cast(R[b, j, k], dtype), dtype), dtype)
                    out[b, i, j] = acc
        return Exploded(out.reshape(aval_out.shape))

    def reduce(self, name, params, v, aval_in, aval_out):
        axes = tuple(params["axes"])
        e = self.explode(v, aval_in).e
        keep = [d for d in range(e.ndim) if d not in axes]
        e = np.transpose(e, (*keep, *axes)).reshape(int(np.prod([e.shape[d] for d in keep])), -1)
        prim = _REDUCE[name]
        p = {"out_dtype": None} if name == "reduce_prod" else {}
        out = np.empty(e.shape[0], object)
        for i in range(e.shape[0]):
            acc = e[i, 0]
            for k in range(1, e.shape[1]):
                acc = self.bind_elem(prim, p, [acc, e[i, k]], aval_out.dtype)
            out[i] = acc
        return Exploded(out.reshape(aval_out.shape))

    # ------------------------------------------------------------------ regions kept whole
    def _leaves(self, vals, avals):
        """The traced leaves of ``vals`` (unbatched arrays, (B,) elements, batched arrays) and a
        function rebuilding the values from new leaves; NumPy constants stay where they are."""
        leaves, slots = [], []
        for v in vals:
            if isinstance(v, Dense):
                slots.append(("D", None if _is_const(v.x) else len(leaves), v.x))
                if not _is_const(v.x):
                    leaves.append(v.x)
            elif isinstance(v, Batched):
                slots.append(("B", len(leaves), None))
                leaves.append(v.x)
            else:
                where = np.empty(v.e.shape, object)
                for idx in np.ndindex(*v.e.shape):
                    e = v.e[idx]
                    where[idx] = None if _is_const(e) else len(leaves)
                    if not _is_const(e):
                        leaves.append(e)
                slots.append(("E", where, v.e))

        def rebuild(new):
            out = []
            for kind, pos, orig in slots:
                if kind == "D":
                    out.append(Dense(orig if pos is None else new[pos]))
                elif kind == "B":
                    out.append(Batched(new[pos]))
                else:
                    e = np.empty(orig.shape, object)
                    for idx in np.ndindex(*orig.shape):
                        e[idx] = orig[idx] if pos[idx] is None else new[pos[idx]]
                    out.append(Exploded(e))
            return out

        return leaves, rebuild

    def _materialized(self, outs, avals):
        """Outputs as a flat list of arrays of one form whatever produced them (every element a
        (B,) array, every large array batched), and the function turning such a list back."""
        flat = []
        for v, a in zip(outs, avals):
            if _explodable(a):
                flat.extend(self.elem_b(e, a.dtype) for e in self.explode(v, a).e.reshape(-1))
            else:
                flat.append(self.batched(v, a).x)

        def back(arrs):
            res, n = [], 0
            for a in avals:
                if _explodable(a):
                    res.append(_exploded(arrs, n, a.shape))
                    n += int(np.prod(a.shape))
                else:
                    res.append(Batched(arrs[n]))
                    n += 1
            return res

        return flat, back

    def remat(self, eqn, ins, avals_in, avals_out):
        """A ``jax.checkpoint`` region as one: its element program inside ``jax.checkpoint``, so a
        derivative taken through the result rematerializes it as ``jax.vmap``'s would."""
        leaves, rebuild = self._leaves(ins, avals_in)
        sub, holder = eqn.params["jaxpr"], {}

        def region(*new):
            with self._new_trace():
                flat, back = self._materialized(self.run(sub, [], rebuild(new)), avals_out)
            holder["back"] = back
            return flat

        kw = {k: eqn.params[k] for k in ("prevent_cse", "policy") if k in eqn.params}
        flat = jax.checkpoint(region, **kw)(*leaves)
        return holder["back"](flat)

    def cond_kept(self, eqn, index, ops, avals_in, avals_out):
        """A ``cond``/``switch`` on an unbatched traced index: still one, its branches in element form."""
        leaves, rebuild = self._leaves(ops, avals_in[1:])
        holder = {}

        def branch(br):
            def fn(new):
                with self._new_trace():
                    flat, back = self._materialized(
                        self.run(br.jaxpr, [Dense(_np_or(c)) for c in br.consts], rebuild(list(new))), avals_out)
                holder["back"] = back
                return flat
            return fn

        flat = lax.switch(index, [branch(br) for br in eqn.params["branches"]], tuple(leaves))
        return holder["back"](list(flat))

    def cond(self, eqn, ins, avals_in, avals_out):
        branches = eqn.params["branches"]
        index, ops = ins[0], ins[1:]
        if isinstance(index, Dense) and _is_const(index.x):
            br = branches[int(np.clip(int(index.x), 0, len(branches) - 1))]
            return self.run(br.jaxpr, [Dense(_np_or(c)) for c in br.consts], ops)
        if isinstance(index, Dense):  # unbatched: one branch runs, as jax.vmap keeps it
            return self.cond_kept(eqn, index.x, ops, avals_in, avals_out)
        outs = [self.run(br.jaxpr, [Dense(_np_or(c)) for c in br.consts], ops) for br in branches]
        result = []
        for k, aval in enumerate(avals_out):
            cases = [o[k] for o in outs]
            sel_params = {}
            if _explodable(aval) and (isinstance(index, (Dense, Exploded))):
                idx = self.explode(index, avals_in[0]).e[()]
                es = [self.explode(c, aval).e for c in cases]
                out = np.empty(tuple(aval.shape), object)
                for i in np.ndindex(*aval.shape):
                    out[i] = self.bind_elem(lax.select_n_p, sel_params, [idx] + [_cast(e[i], aval.dtype) for e in es],
                                            aval.dtype)
                result.append(Exploded(out))
            else:
                i_b = self.batched(index, avals_in[0]).x
                cs = [self.batched(c, aval).x for c in cases]
                result.append(self.settle(Batched(jax.vmap(lambda i, *c: lax.select_n(i, *c))(i_b, *cs)), aval))
        return result

    def scan(self, eqn, ins, avals_in, avals_out):
        p = eqn.params
        body = p["jaxpr"]
        nc, ncar = p.get("num_consts"), p.get("num_carry")
        if nc is None or ncar is None:
            nc, ncar = _scan_layout(eqn)
        consts, init, xs = ins[:nc], ins[nc:nc + ncar], ins[nc + ncar:]
        carry_avals = avals_in[nc:nc + ncar]
        xs_avals = avals_in[nc + ncar:]
        # every carry batched: exploded elements as (B,) arrays, or one (B, ...) array; the (B,)
        # elements travel packed, one (n, B) array per dtype, so that a kernel of the loop body
        # reads and writes a few arrays rather than hundreds (GPU fusions take ~100 operands)
        kinds = ["E" if _explodable(a) else "V" for a in carry_avals]
        layout: list = []

        def flatten_carry(vals):
            elems, big = [], []
            for v, a, kind in zip(vals, carry_avals, kinds):
                if kind == "E":
                    elems.extend(self.elem_b(e, a.dtype) for e in self.explode(v, a).e.reshape(-1))
                else:
                    big.append(self.batched(v, a).x)
            packed, lay = _pack(elems) if self.pack else (elems, None)
            layout[:] = [lay]
            return packed, big

        def unflatten_carry(flat):
            packed, big = flat
            elems = _unpack(packed, layout[0]) if self.pack else list(packed)
            vals, n, m = [], 0, 0
            for a, kind in zip(carry_avals, kinds):
                if kind == "E":
                    vals.append(_exploded(elems, n, a.shape))
                    n += int(np.prod(a.shape))
                else:
                    vals.append(Batched(big[m]))
                    m += 1
            return vals

        # loop-invariant elements (the row's parameters and gains): packed the same way
        traced = [(i, idx) for i, v in enumerate(consts) if isinstance(v, Exploded)
                  for idx in np.ndindex(*v.e.shape) if not _is_const(v.e[idx])]
        const_elems = [consts[i].e[idx] for i, idx in traced]
        const_packed, const_layout = _pack(const_elems) if self.pack else (const_elems, None)

        def body_consts_vals():
            elems = _unpack(const_packed, const_layout) if self.pack else list(const_packed)
            out = [Exploded(v.e.copy()) if isinstance(v, Exploded) else v for v in consts]
            for (i, idx), e in zip(traced, elems):
                out[i].e[idx] = e
            return out

        xs_kinds, xs_flat = [], []
        for v, a in zip(xs, xs_avals):
            if isinstance(v, Dense):
                xs_kinds.append("D")
                xs_flat.append(v.x)
            else:
                xs_kinds.append("V")
                xs_flat.append(jnp.moveaxis(self.batched(v, a).x, 0, 1))
        y_avals = avals_out[ncar:]
        y_kinds: list = []
        body_consts = [Dense(_np_or(c)) for c in body.consts]

        def step(c_flat, x_flat):
            xs_vals = []
            for x, kind, a in zip(x_flat, xs_kinds, xs_avals):
                slot_aval = jax.core.ShapedArray(a.shape[1:], a.dtype)
                xs_vals.append(Dense(x) if kind == "D" else self.settle(Batched(x), slot_aval))
            with self._new_trace():
                outs = self.run(body.jaxpr, body_consts, body_consts_vals() + unflatten_carry(c_flat) + xs_vals)
            c_out, ys = outs[:ncar], outs[ncar:]
            y_flat = []
            y_kinds.clear()
            for y, a in zip(ys, y_avals):
                slot_aval = jax.core.ShapedArray(a.shape[1:], a.dtype)
                if isinstance(y, Dense):
                    y_kinds.append("D")
                    y_flat.append(jnp.asarray(y.x, a.dtype))
                else:
                    y_kinds.append("V")
                    y_flat.append(self.batched(y, slot_aval).x)
            return flatten_carry(c_out), y_flat

        c_flat, y_flat = lax.scan(step, flatten_carry(init), xs_flat, length=p["length"], reverse=p.get("reverse", False),
                                  unroll=p.get("unroll", 1))
        result = unflatten_carry(c_flat)
        for y, kind, a in zip(y_flat, y_kinds, y_avals):
            result.append(Dense(y) if kind == "D" else self.settle(Batched(jnp.moveaxis(y, 0, 1)), a))
        return result


try:  # the equations' named scopes (``jax.named_scope``) into the HLO's metadata, as ``eval_jaxpr`` does
    from jax._src import source_info_util as _siu
except ImportError:  # pragma: no cover  a JAX without it: no scopes, the same program
    _siu = None


def _source_of(eqn):
    if _siu is None:
        return contextlib.nullcontext()
    return _siu.user_context(eqn.source_info.traceback,
                             name_stack=_siu.current_name_stack() + eqn.source_info.name_stack)


def _bind(eqn, vals):
    """``eqn``'s primitive applied to ``vals`` (call primitives with their functions, as ``eval_jaxpr``)."""
    params = eqn.primitive.get_bind_params(eqn.params)
    subfuns, params = params if isinstance(params, tuple) else ((), params)  # older JAX: (functions, params)
    return eqn.primitive.bind(*subfuns, *vals, **params)


def _exploded(elems, start: int, shape) -> Exploded:
    """An array of ``shape`` from the elements ``elems[start:start + size]`` (in C order)."""
    size = int(np.prod(shape))
    e = np.empty(size, object)
    for i in range(size):
        e[i] = elems[start + i]
    return Exploded(e.reshape(shape))


def _pack(elems):
    """Elements (each ``(B,)`` or ``()``) stacked by dtype and shape: ``(arrays, layout)`` with
    ``layout[i] = (key, row)``."""
    groups: dict = {}
    layout = []
    for e in elems:
        key = (str(e.dtype), tuple(e.shape))
        rows = groups.setdefault(key, [])
        layout.append((key, len(rows)))
        rows.append(e)
    return {k: jnp.stack(v) for k, v in groups.items()}, layout


def _unpack(packed, layout):
    return [packed[key][row] for key, row in layout]


def _scan_layout(eqn):
    """``(num_consts, num_carry)`` of a scan whose parameters do not name them, from the avals:
    consts and carries enter the body as they are, scanned inputs lose their leading axis, the
    body returns the carries first."""
    body, length = eqn.params["jaxpr"], eqn.params["length"]
    ins = [v.aval for v in eqn.invars]
    b_in, b_out = body.in_avals, body.out_avals
    outs = [v.aval for v in eqn.outvars]
    same = lambda a, b: tuple(a.shape) == tuple(b.shape) and a.dtype == b.dtype  # noqa: E731
    for ncar in range(len(outs), -1, -1):
        for nc in range(len(ins) - ncar + 1):
            xs = ins[nc + ncar:]
            if (all(same(a, b) for a, b in zip(ins[:nc + ncar], b_in[:nc + ncar]))
                    and all(a.shape[:1] == (length,) and tuple(a.shape[1:]) == tuple(b.shape)
                            for a, b in zip(xs, b_in[nc + ncar:]))
                    and all(same(a, b) for a, b in zip(b_out[:ncar], b_in[nc:nc + ncar]))
                    and all(same(a, b) for a, b in zip(outs[:ncar], b_out[:ncar]))
                    and all(tuple(a.shape) == (length, *b.shape) for a, b in zip(outs[ncar:], b_out[ncar:]))):
                return nc, ncar
    raise ValueError(f"soa.vmap: cannot read the layout of a scan with parameters {sorted(eqn.params)}")


def _np_or(c):
    """A closed-over constant as NumPy where it is concrete (so it folds), else as it is."""
    try:
        return np.asarray(c)
    except Exception:  # noqa: BLE001  a tracer or a key
        return c


def _cast(e, dtype):
    if _is_const(e):
        return np.asarray(e, dtype)[()]
    return e if e.dtype == dtype else e.astype(dtype)
