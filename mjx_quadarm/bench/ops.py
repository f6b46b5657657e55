"""Operations a vehicle-step by stage: the jaxpr of one vehicle's closed-loop step, counted.

The GPU's element-form step costs one thread's serial chain of scalar operations a vehicle
(docs/performance.md), so the count of the step's primitive equations, by the loop's named stages
(``loop.closed_loop.Loop.step``: measure, terms, estimate, reference, feedforward, control,
observe, actuate) and within them by the next scope, is a proxy that moves with GPU time and
compile. Each equation counts once per scalar element it computes (a ``dot`` its multiply-adds),
an equation repeated on the same inputs once and an unused one not at all (as XLA's CSE and DCE
leave them); data movement (slices, reshapes, concatenations, broadcasts) is counted apart. A
``lax.switch`` on batch data counts every branch (the element form runs them all); a scan counts
its body once. ``batch`` > 0 counts the element form's own program (``core.soa.vmap`` at that
batch, after its constant folding: what the GPU compiles), ``batch`` 0 the one-vehicle jaxpr.

    python -m mjx_quadarm.bench.ops [plant] [depth] [batch]     (JSON on stdout)
"""

from __future__ import annotations

import math
from collections import Counter

#: Primitives that move data and compute nothing (folded by the element form into addressing).
MOVES = frozenset({
    "slice", "dynamic_slice", "dynamic_update_slice", "reshape", "squeeze", "expand_dims", "broadcast_in_dim",
    "concatenate", "transpose", "convert_element_type", "copy", "copy_p", "gather", "scatter", "pad", "rev",
    "iota", "select_n", "stop_gradient", "pjit", "jit", "closed_call", "custom_jvp_call", "custom_vjp_call",
    "custom_vjp_call_jaxpr", "remat", "checkpoint", "name", "optimization_barrier", "squeeze_p",
})


def _size(aval) -> int:
    return int(math.prod(getattr(aval, "shape", ()) or (1,)))


def _cost(eqn) -> int:
    """Scalar operations one equation emits in element form."""
    name = eqn.primitive.name
    out = sum(_size(v.aval) for v in eqn.outvars)
    if name == "dot_general":
        (lc, _), _ = eqn.params["dimension_numbers"]
        k = math.prod(eqn.invars[0].aval.shape[d] for d in lc) if lc else 1
        return out * max(2 * k - 1, 1)
    if name.startswith("reduce_") or name in ("argmax", "argmin"):
        return max(_size(eqn.invars[0].aval) - out, out)
    if name in ("cumsum", "cumprod", "cummax", "cummin"):
        return _size(eqn.invars[0].aval)
    return out


def _subjaxprs(eqn):
    p = eqn.params
    for key in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        if key in p and p[key] is not None:
            j = p[key]
            yield getattr(j, "jaxpr", j)
    if "branches" in p:
        for b in p["branches"]:
            yield getattr(b, "jaxpr", b)
    for key in ("cond_jaxpr", "body_jaxpr"):
        if key in p:
            yield getattr(p[key], "jaxpr", p[key])


def _live(jaxpr) -> set:
    """The variables the outputs depend on (a backward walk over the equations)."""
    live = {v for v in jaxpr.outvars if not hasattr(v, "val")}  # variables, not literals
    for eqn in reversed(jaxpr.eqns):
        if eqn.effects or any(v in live for v in eqn.outvars):
            live.update(v for v in eqn.invars if not hasattr(v, "val"))
    return live


def count(jaxpr, depth: int = 2, prefix: tuple = (), per: int = 1) -> tuple[Counter, Counter]:
    """``(compute, moves)``: scalar operations by the first ``depth`` scopes of their name stack,
    over ``per`` vehicles (an element-form jaxpr's ``(B,)`` operation is one a vehicle)."""
    compute, moves = Counter(), Counter()
    seen: dict = {}  # common-subexpression elimination, as XLA's: an equation on the same inputs counts once
    alias: dict = {}
    live = _live(jaxpr)
    for eqn in jaxpr.eqns:
        if not (eqn.effects or any(v in live for v in eqn.outvars)):
            continue  # dead code, as XLA drops it
        scopes = prefix + tuple(s.name for s in getattr(eqn.source_info.name_stack, "stack", ()))
        subs = list(_subjaxprs(eqn))
        if not subs and not eqn.effects:
            ins = tuple(alias.get(v, v) if not hasattr(v, "val") else ("lit", repr(v.val))
                        for v in eqn.invars)
            try:
                key = (eqn.primitive, tuple(sorted((k, repr(p)) for k, p in eqn.params.items())), ins)
                hash(key)
            except TypeError:
                key = None
            if key is not None and key in seen:
                for a, b in zip(eqn.outvars, seen[key]):
                    alias[a] = b
                continue
            if key is not None:
                seen[key] = [alias.get(v, v) for v in eqn.outvars]
        if subs:
            for s in subs:
                c, m = count(s, depth, scopes, per)
                compute.update(c)
                moves.update(m)
            continue
        key = "/".join(scopes[:depth]) or "(top)"
        if eqn.primitive.name in MOVES:
            moves[key] += sum(_size(v.aval) for v in eqn.outvars) / per
        else:
            compute[key] += _cost(eqn) / per
    return compute, moves


def closed_loop_jaxpr(plant_name: str = "model", controller: str = "mcg", mode: str = "coop", batch: int = 0):
    """The jaxpr of one vehicle's closed-loop step as the sweep's program flies it (every row as
    data: the law, the scenario and the estimator switch on batch data); ``batch`` > 0: of
    ``batch`` vehicles' step in element form (``core.soa.vmap``, what the GPU compiles)."""
    import jax
    import numpy as np

    from mjx_quadarm.bench.throughput import _bench_spec, _inputs
    from mjx_quadarm.plant.registry import make_plant
    from mjx_quadarm.sweep.program import Program, monte_carlo

    spec = _bench_spec(plant_name)
    prog = Program(make_plant(plant_name), spec.noise_on, spec.gust_on, segment_steps=1, design_on=spec.design_on)
    mc = monte_carlo(spec)
    inp = _inputs(max(batch, 1), controller, 1, mode)

    def one_step(mc, inp, carry):  # the carry an input: a step from a constant state would fold away
        pp, model, extras, _ = prog.vehicle(mc, inp)
        return prog.loop.step(pp, model, inp.row, extras, carry, np.int32(0))[0]

    def setup(mc, inp, carry):  # what the step's jaxpr holds besides the step: the vehicle's draw
        return prog.vehicle(mc, inp)

    if batch:
        from mjx_quadarm.core import soa

        carry = prog.carry_shape(mc, inp)
        return (jax.make_jaxpr(soa.vmap(one_step, in_axes=(None, 0, 0)))(mc, inp, carry),
                jax.make_jaxpr(soa.vmap(setup, in_axes=(None, 0, 0)))(mc, inp, carry))
    inp = jax.tree_util.tree_map(lambda x: x[0], inp)
    carry = jax.eval_shape(prog._init_one, mc, inp)
    return jax.make_jaxpr(one_step)(mc, inp, carry), jax.make_jaxpr(setup)(mc, inp, carry)


def ops_by_stage(plant_name: str = "model", depth: int = 2, batch: int = 0) -> dict:
    """``{"total": n, "moves": n, "stages": {scope: n}}`` for one vehicle's step (see the module
    docstring), the vehicle's set-up (drawing the Monte-Carlo truth, which the step's jaxpr also
    holds) left out."""
    step, setup = closed_loop_jaxpr(plant_name, batch=batch)
    c, m = count(step.jaxpr, depth, per=batch or 1)
    c0, m0 = count(setup.jaxpr, depth, per=batch or 1)
    c.subtract(c0)
    m.subtract(m0)
    stages = {k: round(v) for k, v in sorted(c.items(), key=lambda kv: -kv[1]) if v > 0.5}
    return {"total": sum(stages.values()), "moves": round(sum(v for v in m.values() if v > 0)), "stages": stages}


if __name__ == "__main__":  # python -m mjx_quadarm.bench.ops [plant] [depth]
    import json
    import sys

    a = sys.argv[1:] + [None] * 3
    r = ops_by_stage(a[0] or "model", int(a[1] or 2), int(a[2] or 0))
    print(json.dumps(r, indent=1))
