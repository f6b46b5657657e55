"""The sweep's program: one per plant, serving every row of a sweep (SPEC 8), compiled and run.

Every row is data (``closed_loop.Row`` plus the grid point, seed and model factors: ``RowInputs``), so
rows of any scenario, law, swing mode, estimator, gains and horizon share one compiled program.
The program advances a batch by one *segment* of ``SEGMENT_STEPS`` steps (a ``lax.scan``); the
engine calls it until the batch's longest row has ended, so a chunk costs only its own longest
horizon and one program serves every horizon. The first call (``k0 == 0``) starts every vehicle
(a ``lax.cond`` on the unbatched step counter, not a per-row select). On GPUs the carry's
buffers are donated from call to call.

``compile_program`` compiles it for a batch shape within a memory budget (halving the batch until
it fits) and shards it over the local devices along the batch axis; ``run_batch`` runs a padded
batch to its longest row's end; ``finalize_rows`` reduces it to one result row per rollout
(``metrics.finalize``).
"""

from __future__ import annotations

import os
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mjx_quadarm.control import estimation
from mjx_quadarm.control.laws import LAWS, gains_by_law, law_of, mode_index
from mjx_quadarm.core import interrupt, soa
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.numerics import float_dtype, precise
from mjx_quadarm.loop import metrics, montecarlo as mcarlo, scenarios as traj
from mjx_quadarm.loop.closed_loop import Carry, Extras, Loop, Row
from mjx_quadarm.loop.columns import true_param_columns
from mjx_quadarm.loop.rollout import index_tree
from mjx_quadarm.model.params import PlantParams, nominal_params, scale_vehicle, with_links
from mjx_quadarm.plant.registry import PLANTS, make_plant
from mjx_quadarm.sweep import design

SEGMENT_STEPS = 1000  # steps per program call (1 s at 1 kHz)


class RowInputs(NamedTuple):
    """The per-rollout leaves a batch holds (leading axis: rollouts)."""

    seed: np.ndarray  # int32, the Monte-Carlo vehicle
    m_p: np.ndarray  # [kg], the grid point (the controller's model; the truth is perturbed around it)
    l_p: np.ndarray  # [m]
    model_factors: np.ndarray  # (13,) the controller's masses and inertias relative to the nominal (sysid)
    row: Row
    rls_acceleration: np.ndarray  # int32 ``estimation.RLSParams.acceleration`` (0 rates, 1 positions)
    design: DesignInputs  # the arm and its actuators (``sweep.design``): the truth's nominal and the model's


class DesignInputs(NamedTuple):
    """A row's design leaves: link lengths l1, l2 [m], masses m1, m2 [kg] and principal inertias
    I1, I2 (3,) [kg m^2] (``params.with_links``, computed on the host in float64 so that the
    nominal design is Table 3's to the bit), joint torque limit tau_arm_max [N m], joint lag T_j
    [s], joint-2 range alpha2_range [rad] (tendon plant)."""

    l1: np.ndarray
    l2: np.ndarray
    m1: np.ndarray
    m2: np.ndarray
    I1: np.ndarray
    I2: np.ndarray
    tau_arm_max: np.ndarray
    T_j: np.ndarray
    alpha2_range: np.ndarray


class MonteCarlo(NamedTuple):
    """The sweep's Monte-Carlo model, an argument of the program (so specs that differ only in
    these numbers share it): base seed (int32), perturbation, sensor noise and gust."""

    base_seed: np.ndarray
    perturbation: mcarlo.Perturbation
    noise: mcarlo.SensorNoise
    gust: mcarlo.Gust


def monte_carlo(spec) -> MonteCarlo:
    f32 = lambda t: jax.tree_util.tree_map(lambda x: np.asarray(x, float_dtype()), t)  # noqa: E731
    return MonteCarlo(np.int32(spec.base_seed), f32(spec.perturbation), f32(spec.noise), f32(spec.gust))


class Output(NamedTuple):
    carry: Carry
    true: object  # VehicleParams of the perturbed truth
    gust_draw: mcarlo.GustDraw


def row_inputs(rows, tuned_gains=None, sysid_models=None, variant_gains=None, experiment_gains=()) -> RowInputs:
    """The inputs of a table of rows (``spec.expand``'s columns), any mix of controllers and scenarios.

    ``tuned`` rows (any variant of ``laws.VARIANTS``) get their experiment's own gains
    (``experiment_gains``: (name, gains) pairs, ``SweepSpec.experiment_gains``), else ``tuned_gains``
    (or ``variant_gains[name]``); the others their law's defaults at their ``k_coup``.
    """
    own_gains = dict(experiment_gains)
    variant_gains = dict(variant_gains or {})
    if tuned_gains is not None:
        variant_gains.setdefault("tuned", tuned_gains)
    n = len(rows)
    nominal = design.nominal_design()
    defaults = {**design.columns(nominal), "ki_pos": 0.0, "corner_radius": traj.SQUARE_RADIUS}
    col = lambda c: rows[c].to_numpy(np.float64) if c in rows else np.full(n, defaults[c])  # noqa: E731
    f32 = lambda c: col(c).astype(float_dtype()) if c in defaults else rows[c].to_numpy(float_dtype())  # noqa: E731
    gains, laws, modes = [], np.zeros(n, np.int32), np.zeros(n, np.int32)
    cache: dict = {}
    experiments = rows["experiment"] if "experiment" in rows else [""] * n
    for i, (c, m, k, ki, guard, exp) in enumerate(zip(rows["controller"], rows["mode"], rows["k_coup"], col("ki_pos"),
                                                      col("alpha2_guard"), experiments)):
        law = law_of(c)
        mine = c != law.name and exp in own_gains
        key = (c, float(k), float(ki), float(guard), exp if mine else None)
        if key not in cache:
            own = None
            if mine:
                own = own_gains[exp]
            elif c != law.name:
                if c not in variant_gains:
                    raise SpecError(f"controller: {c!r} rows need tuned gains ([tune] or sweep.gains)")
                own = variant_gains[c]
            g = gains_by_law(c, float(k), own)
            g = {name: with_design_gains(lg, float(ki), float(guard)) for name, lg in g.items()}
            cache[key] = jax.tree_util.tree_map(lambda x: np.asarray(x, float_dtype()), g)
        gains.append(cache[key])
        laws[i], modes[i] = LAWS.index(law.name), mode_index(m)
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *gains)
    factors = np.ones((n, 13), float_dtype())
    if "model" in rows:
        for i, (s, m) in enumerate(zip(rows["seed"], rows["model"])):
            if m != "nominal":
                if sysid_models is None:
                    raise SpecError(f"model: {m!r} rows need sweep.sysid")
                try:
                    factors[i] = sysid_models.model_factors(int(s), m)
                except ValueError as e:
                    raise SpecError(f"model: {e}") from None
    rls = (rows["estimator"] == "rls").to_numpy() if "estimator" in rows else np.zeros(n, bool)
    scen = np.asarray([traj.SCENARIOS.index(s) for s in rows["scenario"]], np.int32)
    row = Row(laws, modes, rls, scen, traj.ScenarioParams(f32("speed"), f32("accel"), f32("corner_radius")), stacked,
              rows["n_steps"].to_numpy(np.int32))
    acc = np.asarray([estimation.ACCELERATIONS.index(a) if a else 0 for a in rows.get("rls_acceleration", [""] * n)],
                     np.int32)
    links = with_links(nominal_params().vehicle, *(col(k) for k in ("l1", "l2", "m1", "m2")))
    inertias = {"I1": np.asarray(links.I1, float_dtype()), "I2": np.asarray(links.I2, float_dtype())}
    return RowInputs(rows["seed"].to_numpy(np.int32), f32("m_p"), f32("l_p"), factors, row, acc,
                     DesignInputs(*(inertias[k] if k in inertias else f32(k) for k in DesignInputs._fields)))


def with_design_gains(gains, ki_pos: float, alpha2_guard: float):
    """A law's gains with a row's integral gain (every law that has ``ki_pos``) and arm-channel range
    guard (``alpha2_max``, where the law has one and the row sets it: not NaN)."""
    if hasattr(gains, "ki_pos"):
        gains = gains._replace(ki_pos=np.full(3, ki_pos))
    if hasattr(gains, "alpha2_max") and not np.isnan(alpha2_guard):
        gains = gains._replace(alpha2_max=alpha2_guard)
    return gains


BATCHINGS = {"vmap": jax.vmap, "soa": soa.vmap}


def compiler_options(platform: str, batching: str) -> dict:
    """XLA options of one compile (not process-wide): the element form on the CPU is compiled with
    XLA's loop emitters instead of its MLIR fusion emitters, which spend most of that compile in
    MLIR's inliner on its few very large fusions and run them slower (2 AMD EPYC cores, the
    element-form test's sweep of 20 rows: compile 214 -> 113 s, run 61 -> 15 s; ``jax.vmap``'s
    program compiles and runs the same either way, so it keeps the default; docs/performance.md)."""
    return {"xla_cpu_use_fusion_emitters": False} if platform == "cpu" and batching == "soa" else {}


#: Plants whose closed loop was measured faster in element form on a GPU (results/bench/NOTES.md);
#: "auto" batches the others with ``jax.vmap`` until they are measured.
SOA_PLANTS = frozenset({"model"})


def resolve_batching(batching: str, platform: str, plant: str) -> str:
    """``[sweep] batching`` for a plant on a device platform: "auto" is the element form
    (``core.soa``) on a GPU for the plants measured faster that way (``SOA_PLANTS``: 31 kernels a
    step instead of 279), ``jax.vmap`` otherwise; on the CPU XLA runs the element form 2-3x slower
    and compiles it 5x longer (docs/performance.md)."""
    if batching == "auto":
        return "soa" if platform != "cpu" and str(plant) in SOA_PLANTS else "vmap"
    return batching


class Program:
    """The compiled-once sweep program of one plant and Monte-Carlo model (see the module docstring)."""

    def __init__(self, plant, noise_on: bool, gust_on: bool, segment_steps: int = SEGMENT_STEPS, unroll: int = 1,
                 design_on: bool = False, batching: str = "vmap"):
        self.plant, self.segment_steps, self.unroll = plant, int(segment_steps), int(unroll)
        # how the one-vehicle program is batched: ``jax.vmap`` or ``core.soa.vmap`` (the same rows,
        # in element form: a few fused kernels a step on a GPU; see docs/performance.md)
        if batching not in BATCHINGS:
            raise ValueError(f"batching: {batching!r} is not one of {', '.join(BATCHINGS)}")
        self.batching = batching
        self.vmap = BATCHINGS[batching]
        # design axes as row data (``RowInputs.design``); without them Table 3's arm is a constant of
        # the program, as it was before the axes existed (the same rows to the bit)
        self.design_on = bool(design_on)
        self.loop = Loop(plant, noise=noise_on, gusts=gust_on)
        self.dtype = float_dtype()  # float32; float64 for a Program built inside ``jax.enable_x64``
        f32 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, self.dtype), t)  # noqa: E731
        nominal = nominal_params()
        self.act, self.base = f32(nominal.actuator), f32(nominal.vehicle)
        self.rls = estimation.cast(estimation.RLSParams(), self.dtype)

    def vehicle(self, mc: MonteCarlo, inp: RowInputs):
        """``(plant params, controller model, extras, Monte-Carlo vehicle)`` of one row."""
        # the grid point's (and design's) nominal vehicle: the truth is drawn around it, the model is it
        nominal_v, act = self.base._replace(mp=inp.m_p, lp=inp.l_p), self.act
        if self.design_on:
            d = inp.design
            nominal_v = nominal_v._replace(l1=d.l1, l2=d.l2, m1=d.m1, m2=d.m2, I1=d.I1, I2=d.I2)
            act = act._replace(tau_joint_max=d.tau_arm_max, tau_joint_lag=d.T_j, alpha2_max=d.alpha2_range)
        v = mcarlo.vehicle_for(mc.base_seed, inp.seed, nominal_v, mc.perturbation, mc.gust)
        model = scale_vehicle(nominal_v, inp.model_factors)  # the controller's model (nominal: factors 1)
        extras = Extras(v.keys.noise, mc.noise, mc.gust, v.gust_draw, self.rls._replace(acceleration=inp.rls_acceleration))
        return PlantParams(v.true, act), model, extras, v

    def _init_one(self, mc: MonteCarlo, inp: RowInputs) -> Carry:
        pp, _, extras, _ = self.vehicle(mc, inp)
        return self.loop.init(pp, inp.row, extras, self.dtype)

    def _segment_one(self, mc: MonteCarlo, inp: RowInputs, carry: Carry, k0) -> Output:
        pp, model, extras, v = self.vehicle(mc, inp)
        carry, _ = self.loop.run(pp, model, inp.row, extras, self.segment_steps, k0=k0, carry=carry,
                                 unroll=self.unroll)
        return Output(carry, v.true, v.gust_draw)

    def __call__(self, mc: MonteCarlo, inp: RowInputs, carry: Carry, k0) -> Output:
        """Advance the batch ``inp`` from ``carry`` at step ``k0`` by one segment (``k0 == 0``: from the start)."""
        carry = jax.lax.cond(k0 == 0, lambda: self.vmap(self._init_one, in_axes=(None, 0))(mc, inp), lambda: carry)
        return self.vmap(self._segment_one, in_axes=(None, 0, 0, None))(mc, inp, carry, k0)

    def carry_shape(self, mc, inp_shape) -> Carry:
        return jax.eval_shape(jax.vmap(self._init_one, in_axes=(None, 0)), mc, inp_shape)


# ---------------------------------------------------------------------------------------------- compiled and run
def pad(tree, size: int):
    def pad(x):
        x = np.asarray(x)
        if len(x) == size:
            return x
        return np.concatenate([x, np.repeat(x[-1:], size - len(x), axis=0)])

    return jax.tree_util.tree_map(pad, tree)


def take(tree, lo: int, hi: int):
    return jax.tree_util.tree_map(lambda x: x[lo:hi], tree)


def device_memory_budget(devices) -> float:
    """Bytes a sweep may use per device when the spec leaves it open: half a GPU, a quarter of the RAM."""
    try:
        stats = devices[0].memory_stats() or {}
    except Exception:  # CPU backends may not report
        stats = {}
    if "bytes_limit" in stats:
        return 0.5 * stats["bytes_limit"]
    try:
        return 0.25 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 4e9


CPU_MAX_BATCH = 128  # rollouts per CPU device and call: larger mcg batches deadlock XLA's CPU runtime (docs/sweeps.md)
_COMPILED: dict = {}  # compiled programs of this process, by plant, Monte-Carlo model, registries and batch shape
_PLANTS: dict = {}


def plant_for(spec):
    """The spec's plant, built once per process for each plant, config and float type."""
    key = (spec.plant, spec.plant_config, str(float_dtype()))  # MJX fields take the dtype
    if key not in _PLANTS:
        _PLANTS[key] = make_plant(spec.plant, config=spec.plant_config)
    return _PLANTS[key]


class Compiled(NamedTuple):
    fn: object
    program: object  # program.Program
    batch: int  # rollouts per call (a multiple of the device count)
    sharding: object
    replicated: object
    bytes: int
    compile_s: float
    new: bool  # compiled by this call (not found in this process's cache)
    trace_s: float = 0.0  # of compile_s: tracing and lowering to StableHLO (the rest: XLA's compile)


def compile_program(plant, spec, sample, devices, batch: int, budget_bytes: float) -> Compiled:
    """Compile the sweep's one program for ``batch`` rollouts, halving the batch until it fits the budget.

    ``sample``: ``RowInputs`` of at least one row (shapes and dtypes only)."""

    mesh = Mesh(np.asarray(devices), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    replicated = NamedSharding(mesh, PartitionSpec())
    nd = len(devices)
    batching = resolve_batching(spec.batching, devices[0].platform, spec.plant)
    # what changes the traced program (the Monte-Carlo numbers, rows and gains are its arguments)
    structure = (spec.plant, spec.plant_config, id(PLANTS.get(spec.plant)), spec.noise_on,
                 spec.gust_on, spec.design_on, batching,
                 LAWS.signature(), traj.SCENARIOS.signature(), tuple(d.id for d in devices), str(float_dtype()))
    gpu = devices[0].platform != "cpu"
    mc = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype,
                                                               sharding=replicated), monte_carlo(spec))
    t0 = time.perf_counter()
    new = False
    trace_s = 0.0
    while True:
        batch = max(nd, -(-batch // nd) * nd)
        key = structure + (batch,)
        hit = _COMPILED.get(key)
        if hit is None:
            new = True
            prog = Program(plant, spec.noise_on, spec.gust_on, design_on=spec.design_on, batching=batching)
            args = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct((batch,) + x.shape[1:], x.dtype,
                                                                         sharding=sharding), sample)
            # empty leaves of MJX data (shape (batch, 0)) cannot be split: XLA keeps them replicated
            carry = jax.tree_util.tree_map(
                lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=replicated if 0 in x.shape else sharding),
                prog.carry_shape(mc, args))
            k0 = jax.ShapeDtypeStruct((), np.int32)
            with precise():
                t_trace = time.perf_counter()
                lowered = jax.jit(prog.__call__, donate_argnums=(2,) if gpu else ()).lower(mc, args, carry, k0)
                trace_s += time.perf_counter() - t_trace
                fn = lowered.compile(compiler_options(devices[0].platform, batching))
            hit = _COMPILED[key] = (fn, prog)
        fn, prog = hit
        ma = fn.memory_analysis()  # per device for a sharded program
        per_device = 0 if ma is None else (ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes)
        if per_device <= budget_bytes:
            return Compiled(fn, prog, batch, sharding, replicated, int(per_device), time.perf_counter() - t0, new,
                            trace_s)
        if batch <= nd:
            raise SpecError(f"sweep.memory_budget_mb: one rollout per device needs {per_device / 2**20:.1f} MB, more "
                            f"than the budget of {budget_bytes / 2**20:.1f} MB")
        batch = max(nd, batch // 2)


def run_batch(comp: Compiled, mc, inputs) -> tuple:
    """Run one padded batch of ``RowInputs`` to its longest row's end: ``(MetricsCarry, true, gust draw)``
    as NumPy (one program call per ``SEGMENT_STEPS`` steps). ``mc``: ``program.MonteCarlo``."""
    mc = jax.device_put(mc, comp.replicated)
    args = jax.device_put(inputs, comp.sharding)
    n_max = int(np.max(inputs.row.n_active))
    shapes = comp.program.carry_shape(mc, args)
    carry_shardings = comp.fn.input_shardings[0][2]  # made on the devices with the layout the program expects
    carry = jax.jit(lambda: jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes),
                    out_shardings=carry_shardings)()
    out = None
    for k0 in range(0, max(n_max, 1), comp.program.segment_steps):
        interrupt.check()  # between segments: a Ctrl-C loses at most this chunk's work
        out = comp.fn(mc, args, carry, np.int32(k0))
        carry = out.carry
    out = jax.device_get(out)
    return out.carry.metrics, out.true, out.gust_draw


def run_all(comp: Compiled, mc, inputs) -> tuple:
    """``run_batch`` over ``RowInputs`` of any length, batch by batch (the last one padded):
    ``(MetricsCarry, true, gust draw)`` of every row, concatenated."""
    n = len(inputs.seed)
    parts = []
    for lo in range(0, n, comp.batch):
        hi = min(lo + comp.batch, n)
        parts.append(take(run_batch(comp, mc, pad(take(inputs, lo, hi), comp.batch)), 0, hi - lo))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *parts)


def finalize_rows(rows, mc, true_v, draw, spec):
    out = []
    act = nominal_params().actuator
    for i, (_, r) in enumerate(rows.iterrows()):
        m = metrics.finalize(r["scenario"], index_tree(mc, i), (r["window_start_s"], r["horizon_s"]), act.dt)
        tv = index_tree(true_v, i)
        truth = true_param_columns(PlantParams(tv, act))
        extra = {}
        if spec.gust_on:
            extra = {"gust_t_start_s": float(draw.t_start[i]), "gust_heading_rad": float(draw.heading[i])}
        out.append({**truth, **extra, **m})
    return out
