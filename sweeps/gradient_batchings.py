"""The tuner's reverse-mode gradient batched both ways, side by side in one process: ``jax.vmap`` of a
window's ``value_and_grad`` (``Windows.reverse``) against the element form's hand-written reverse mode
(``Windows.reverse_by_adjoint`` under ``core.soa.vmap``), from the same anchors; the model plant,
mcg/coop on the figure-8, 2 vehicles x 2 windows of 20 steps after 150 (results/bench/NOTES.md,
2026-12-25). Prints compile and run seconds, StableHLO size and the two gradients' difference.

  python3 sweeps/gradient_batchings.py [32|64] [vmap,soa]
"""
import os
import sys
import time

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1 --xla_cpu_multi_thread_eigen=false")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mjx_quadarm.control import laws as C  # noqa: E402
from mjx_quadarm.loop import montecarlo as mc, scenarios as TR  # noqa: E402
from mjx_quadarm.model.params import nominal_params  # noqa: E402
from mjx_quadarm.plant.registry import make_plant  # noqa: E402
from mjx_quadarm.tune import objective as T  # noqa: E402
from mjx_quadarm.tune.windows import Windows, compiler_options, make_fleet  # noqa: E402

bits = sys.argv[1] if len(sys.argv) > 1 else "32"
batchings = sys.argv[2].split(",") if len(sys.argv) > 2 else ["vmap", "soa"]
if bits == "64":
    jax.config.update("jax_enable_x64", True)
dt = jnp.float64 if bits == "64" else jnp.float32
nom = nominal_params()
f = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, dt), t)  # noqa: E731
ref, tmpl = f(nom.vehicle), f(T.project(C.mcg_gains(0.9), jax.tree_util.tree_map(np.asarray, nom.vehicle)))
raw0 = f(T.from_gains(tmpl, ref))
scen = TR.SCENARIOS.index("figure8")
sp = TR.make_params("figure8", 1.5)
fleet = make_fleet(nom.vehicle, nom.actuator, [0.24, 0.4], [1.15, 0.8], [scen] * 2, [1.5] * 2,
                   [float(sp.accel)] * 2, [0, 1], 1, mc.Perturbation(), dt)
w = jnp.asarray([10.0, 1.0, 0.01, 100.0], dt)
platform = jax.default_backend()
plant = make_plant("model")
first = Windows(plant, "coop", 150, 20, 2, tmpl, ref, scenario=scen)  # the anchors of both, by jax.vmap
anchors = jax.jit(first.anchors).lower(raw0, fleet).compile(compiler_options(platform, "anchors"))(raw0, fleet)
grads = {}
for b in batchings:
    win = Windows(plant, "coop", 150, 20, 2, tmpl, ref, scenario=scen, batching=b)
    t0 = time.perf_counter()
    low = jax.jit(win.reverse).lower(raw0, w, fleet, anchors)
    t1 = time.perf_counter()
    fn = low.compile(compiler_options(platform, "reverse", b))
    t2 = time.perf_counter()
    jax.block_until_ready(fn(raw0, w, fleet, anchors))
    t3 = time.perf_counter()
    e = jax.block_until_ready(fn(raw0, w, fleet, anchors))
    t4 = time.perf_counter()
    ops = sum(1 for line in low.as_text().splitlines() if " = " in line)
    print(f"{b}: trace/lower {t1 - t0:.1f} s, compile {t2 - t1:.1f} s, run {t4 - t3:.3f} s, {ops} StableHLO ops, "
          f"loss {float(e.loss):.10g}", flush=True)
    grads[b] = np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(e.grads)])
if len(grads) == 2:
    a, b = grads.values()
    print(f"gradient: {np.linalg.norm(a - b) / np.linalg.norm(a):.3g} relative in norm, "
          f"{np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-30)):.3g} at most elementwise")
