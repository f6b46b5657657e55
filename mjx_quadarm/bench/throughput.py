"""``quadarm bench``: closed-loop steps per second against batch size, beside physics-only MJX and a CPU baseline.

Three rates, measured in one run on one machine (SPEC section 10):

- ``closed_loop``: the sweep engine's own batched program (``sweep.program.Program``, every row as
  data): plant, controller, Monte-Carlo perturbation and online metrics, ``vmap`` over the batch;
- ``physics_mjx``: the same plant and batch (same batched model fields), ``mjx.step`` only,
  with constant hover thrust;
- ``cpu_mujoco_c``: what a user would otherwise write: MuJoCo C ``mj_step`` stepping the
  vehicles, the package's own controller, mixer, lags and metrics jitted for the CPU backend and
  batched over the vehicles each worker steps, one worker process per CPU core.

Compilation is excluded from every rate (reported separately); each rate is the best of
``repeats`` timed calls after a warm-up call. Steps are vehicle-steps (one vehicle, 1 ms).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import re
import time
from pathlib import Path

import numpy as np

from mjx_quadarm.core.environment import cpu_model


#: On a GPU: the latency floor of one vehicle, then the batch sizes of real work (a tuning fleet,
#: the paper sweep) up to where the card is full.
GPU_BATCHES = (1, 1024, 4096, 16384, 131072)
CPU_BATCHES = (16, 64, 128)  # mcg batches of 256 deadlock XLA's CPU runtime here


def _bench_spec(plant: str):
    from mjx_quadarm.sweep.spec import parse

    return parse(f'[sweep]\nname = "bench"\nplant = "{plant}"\n[[experiment]]\nname = "bench"\n'
                 f'scenario = "figure8"\ncontrollers = ["pd"]\n', "bench")


def _inputs(batch: int, controller: str, n_steps: int, mode: str = "none"):
    import pandas as pd

    from mjx_quadarm.loop import scenarios as traj
    from mjx_quadarm.sweep.program import row_inputs

    i = np.arange(batch)
    sp = traj.make_params("figure8", 1.5)
    rows = pd.DataFrame({"seed": i, "m_p": 0.10 + 0.40 * (i % 9) / 8, "l_p": 0.50 + 1.50 * (i % 7) / 6,
                         "speed": float(sp.speed), "accel": float(sp.accel), "n_steps": n_steps,
                         "k_coup": 1.0, "controller": controller, "mode": mode, "scenario": "figure8",
                         "estimator": "none"})
    return row_inputs(rows)


def _compiled(jitted, args: tuple, options: dict | None = None):
    """``(compiled, seconds in all, of them tracing and lowering)`` of ``jitted`` at ``args``."""
    from mjx_quadarm.core.numerics import precise

    with precise():
        t0 = time.perf_counter()
        lowered = jitted.lower(*args)
        t1 = time.perf_counter()
        compiled = lowered.compile(options or {})
    return compiled, time.perf_counter() - t0, t1 - t0


def _time(fn, args, repeats: int):
    import jax

    jax.block_until_ready(fn(args))  # warm-up
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(args))
        best = min(best, time.perf_counter() - t0)
    return best


def closed_loop_rate(plant, plant_name: str, controller: str, mode: str, batch: int, n_steps: int, repeats: int,
                     batching: str = "vmap"):
    """The sweep's own program (``sweep.program.Program``, every row as data, batched by ``batching``), one
    call of ``n_steps`` steps."""
    import jax

    from mjx_quadarm.sweep.program import Program, compiler_options, monte_carlo

    spec = _bench_spec(plant_name)
    prog = Program(plant, spec.noise_on, spec.gust_on, segment_steps=n_steps, design_on=spec.design_on,
                   batching=batching)
    mc = monte_carlo(spec)
    args = jax.device_put(_inputs(batch, controller, n_steps, mode))
    carry = jax.tree_util.tree_map(lambda s: jax.numpy.zeros(s.shape, s.dtype), prog.carry_shape(mc, args))
    compiled, t_compile, t_trace = _compiled(jax.jit(prog.__call__), (mc, args, carry, np.int32(0)),
                                             compiler_options(jax.devices()[0].platform, batching))
    return batch * n_steps / _time(lambda a: compiled(mc, a, carry, np.int32(0)), args, repeats), t_compile, t_trace


def gradient_rate(plant, batch: int, window_steps: int, repeats: int, n_windows: int = 2, start_steps: int = 150,
                  batching: str = "vmap"):
    """The tuner's gradient (``tune.windows.Windows.reverse``: reverse mode through ``n_windows``
    windows of ``window_steps`` steps per vehicle, mcg/coop on the figure-8, all side by side, batched
    by ``batching``), per vehicle-step of the windows; the anchoring forward rollout is not timed."""
    import jax
    import jax.numpy as jnp

    from mjx_quadarm.control import laws as C
    from mjx_quadarm.loop import montecarlo as mc
    from mjx_quadarm.loop import scenarios as traj
    from mjx_quadarm.model.params import nominal_params
    from mjx_quadarm.tune import objective as T
    from mjx_quadarm.tune.windows import Windows, compiler_options, make_fleet

    nom = nominal_params()
    f32 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
    ref = f32(nom.vehicle)
    tmpl = f32(T.project(C.mcg_gains(0.9), jax.tree_util.tree_map(np.asarray, nom.vehicle)))
    raw = f32(T.from_gains(tmpl, ref))
    scen = traj.SCENARIOS.index("figure8")
    win = Windows(plant, "coop", start_steps, window_steps, n_windows, tmpl, ref, scenario=scen, batching=batching)
    sp = traj.make_params("figure8", 1.5)
    i = np.arange(batch)
    fleet = make_fleet(nom.vehicle, nom.actuator, 0.10 + 0.40 * (i % 9) / 8, 0.50 + 1.50 * (i % 7) / 6,
                       [scen] * batch, [1.5] * batch, [float(sp.accel)] * batch, i, 1, mc.Perturbation())
    w = jnp.asarray([10.0, 10.0, 0.01, 100.0])
    anchors = jax.jit(win.anchors)(raw, fleet)
    # as the tuner compiles it (tune.run.compile_objective)
    compiled, t_compile, t_trace = _compiled(jax.jit(win.reverse), (raw, w, fleet, anchors),
                                             compiler_options(jax.default_backend(), "reverse"))
    seconds = _time(lambda a: compiled(*a), (raw, w, fleet, anchors), repeats)
    return batch * n_windows * window_steps / seconds, t_compile, t_trace


def physics_rate(plant, batch: int, n_steps: int, repeats: int, batching: str = "vmap"):
    """The plant's physics only (``mjx.step``; the model plant's RK4), same batched model fields as the
    closed loop, constant hover thrust."""
    import jax
    import jax.numpy as jnp

    from mjx_quadarm.plant.actuators import hover_omega, rotor_thrusts
    from mjx_quadarm.model.params import nominal_params
    from mjx_quadarm.loop.rollout import initial_q

    nominal = nominal_params()
    inp = _inputs(batch, "pd", n_steps)

    def one(m_p, l_p):
        v = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), nominal.vehicle)._replace(mp=m_p, lp=l_p)
        pp = nominal._replace(vehicle=v)
        state = plant.init(pp, initial_q(), jnp.zeros(10), hover_omega(v, nominal.actuator))
        ctrl = jnp.concatenate([rotor_thrusts(nominal.actuator, state.omega_rotor), jnp.zeros(2)])
        final, _ = jax.lax.scan(lambda s, _: (plant.step_wrench(pp, s, ctrl), None), state, None, length=n_steps)
        return plant.compact(final)

    from mjx_quadarm.sweep.program import BATCHINGS

    fn = BATCHINGS[batching](one)
    args = jax.device_put((inp.m_p, inp.l_p))
    compiled, t_compile, t_trace = _compiled(jax.jit(lambda a: fn(*a)), (args,))
    return batch * n_steps / _time(compiled, args, repeats), t_compile, t_trace


# ---------------------------------------------------------------------------------------------- cost proxies
PROXY_COLUMNS = ("flops_per_vstep", "bytes_per_vstep", "n_fusions", "n_custom_calls", "n_while", "carry_bytes_per_vehicle")


def hlo_counts(hlo_text: str) -> dict:
    """Fusions, custom calls and while loops among the instructions of an optimized HLO module."""
    ops = re.findall(r"=\s*[^=]*?\s(fusion|custom-call|while)\(", hlo_text)
    return {"n_fusions": ops.count("fusion"), "n_custom_calls": ops.count("custom-call"), "n_while": ops.count("while")}


def _cost(compiled) -> dict:
    c = compiled.cost_analysis()
    c = c[0] if isinstance(c, (list, tuple)) else c
    return {"flops": float(c.get("flops", np.nan)), "bytes": float(c.get("bytes accessed", np.nan))}


def _proxies(compiled, batch: int, carry_bytes: float) -> dict:
    cost = _cost(compiled)
    return {"flops_per_vstep": cost["flops"] / batch, "bytes_per_vstep": cost["bytes"] / batch,
            **hlo_counts(compiled.as_text()), "carry_bytes_per_vehicle": carry_bytes / batch}


def step_proxies(plant, plant_name: str, controller: str, mode: str, batch: int, batching: str = "vmap") -> dict:
    """Proxies that move with GPU time, of one compiled vmapped step (no scan), per vehicle-step:
    ``{"closed_loop": {...}, "physics_mjx": {...}}`` with XLA's flops and bytes accessed
    (``compiled.cost_analysis()``), the fusions, custom calls and while loops of the optimized HLO,
    and the carry's bytes per vehicle. The closed-loop step is ``Loop.step`` of the sweep's program
    (every row as data) on each row's vehicle; the physics step is ``Plant.step_wrench``."""
    import jax
    import jax.numpy as jnp

    from mjx_quadarm.core.numerics import precise
    from mjx_quadarm.sweep.program import BATCHINGS, Program, compiler_options, monte_carlo

    spec = _bench_spec(plant_name)
    prog = Program(plant, spec.noise_on, spec.gust_on, segment_steps=1, design_on=spec.design_on)
    batch_fn = BATCHINGS[batching]
    options = compiler_options(jax.devices()[0].platform, batching)  # as the sweep compiles it
    mc = monte_carlo(spec)
    inp = jax.device_put(_inputs(batch, controller, 1000, mode))
    carry = jax.jit(jax.vmap(prog._init_one, in_axes=(None, 0)))(mc, inp)
    pp, model, extras, _ = jax.jit(jax.vmap(prog.vehicle, in_axes=(None, 0)))(mc, inp)

    def closed(pp, model, row, extras, carry, k):
        return prog.loop.step(pp, model, row, extras, carry, k)[0]

    def physics(pp, state):
        ctrl = jnp.concatenate([state.omega_rotor, jnp.zeros(2, state.omega_rotor.dtype)])
        return plant.step_wrench(pp, state, ctrl)

    nbytes = lambda t: float(sum(x.nbytes for x in jax.tree_util.tree_leaves(t)))  # noqa: E731
    state = jax.jit(jax.vmap(plant.expand))(pp, carry.plant)  # the full plant state the physics step takes
    with precise():
        c_closed = jax.jit(batch_fn(closed, in_axes=(0, 0, 0, 0, 0, None))).lower(
            pp, model, inp.row, extras, carry, jnp.int32(10)).compile(options)
        c_phys = jax.jit(batch_fn(physics)).lower(pp, state).compile(options)
    return {"closed_loop": _proxies(c_closed, batch, nbytes(carry)),
            "physics_mjx": _proxies(c_phys, batch, nbytes(state))}


# ---------------------------------------------------------------------------------------------- CPU baseline
def _cpu_worker(args):
    """One worker: ``n`` vehicles in MuJoCo C, the controller jitted for the CPU and batched over them."""
    plant_name, controller, mode, n, n_steps, barrier = args
    import jax
    import jax.numpy as jnp
    import mujoco

    from mjx_quadarm.loop import metrics
    from mjx_quadarm.loop import scenarios as traj
    from mjx_quadarm.plant.actuators import hover_omega, lag, mix, rotor_thrusts
    from mjx_quadarm.control.attitude import desired_rotation, feedforward_rates
    from mjx_quadarm.control.laws import AttitudeFF, default_gains, law_of, make_controller
    from mjx_quadarm.plant.measurement import cable_length, measure
    from mjx_quadarm.plant.mjcf import MJCFKind
    from mjx_quadarm.model.params import nominal_params
    from mjx_quadarm.plant.mjx_plant import BuiltinPlant
    from mjx_quadarm.loop.rollout import initial_q

    kind = MJCFKind(plant_name)
    p = nominal_params()
    plant = BuiltinPlant(kind, p)
    mj_model = plant.mj_model  # the same model and solver settings as the MJX plant
    datas = [mujoco.MjData(mj_model) for _ in range(n)]
    qpos0, qvel0 = (np.asarray(x) for x in plant.q10_to_mj(p, initial_q(), jnp.zeros(10)))
    for d in datas:
        d.qpos[:], d.qvel[:] = qpos0, qvel0
    control = make_controller(controller, mode)
    gains = default_gains(controller)
    scen = traj.Scenario.FIGURE8
    sp = traj.make_params(scen, 1.5)
    window = traj.window(scen, sp)
    g_vec = jnp.array([0.0, 0.0, p.vehicle.g])
    needs_ff = law_of(controller).feedforward

    def one(qpos, qvel, omega, tau, mc, t):
        q, qd = measure(kind, p.vehicle, qpos, qvel)
        ref = traj.reference(scen, sp, t)
        if needs_ff:
            ff = AttitudeFF(*feedforward_rates(lambda tt: desired_rotation(traj.reference(scen, sp, tt).a + g_vec,
                                                                           0.0), t))
        else:
            ff = AttitudeFF(jnp.zeros(3), jnp.zeros(3))
        u, _ = control(gains, p.vehicle, p.actuator, ref, ff, q, qd)
        mc = metrics.update(scen, mc, t, window, q, qd, ref.p, cable_length(kind, p.vehicle, qpos), p.vehicle.lp)
        cmd = mix(p.vehicle, p.actuator, u)
        omega = lag(omega, cmd.omega_cmd, p.actuator.tau_rotor, p.actuator.dt)
        tau = lag(tau, cmd.tau_joint_cmd, p.actuator.tau_joint_lag, p.actuator.dt)
        return jnp.concatenate([rotor_thrusts(p.actuator, omega), tau]), omega, tau, mc

    step = jax.jit(jax.vmap(one, in_axes=(0, 0, 0, 0, 0, None)))
    omega = np.broadcast_to(np.asarray(hover_omega(p.vehicle, p.actuator)) * np.ones(4), (n, 4)).astype(np.float32)
    tau = np.zeros((n, 2), np.float32)
    mc = jax.tree_util.tree_map(lambda x: np.repeat(np.asarray(x)[None], n, axis=0), metrics.init())
    qpos = np.stack([d.qpos for d in datas]).astype(np.float32)
    qvel = np.stack([d.qvel for d in datas]).astype(np.float32)

    def run(k0, steps, omega, tau, mc):
        for k in range(k0, k0 + steps):
            ctrl, omega, tau, mc = step(qpos, qvel, omega, tau, mc, np.float32(k * p.actuator.dt))
            ctrl = np.asarray(ctrl, np.float64)
            for i, d in enumerate(datas):
                d.ctrl[:] = ctrl[i]
                mujoco.mj_step(mj_model, d)
                qpos[i], qvel[i] = d.qpos, d.qvel
        return omega, tau, mc

    omega, tau, mc = run(0, 5, omega, tau, mc)  # compile and warm up
    barrier.wait()
    t0 = time.perf_counter()
    run(5, n_steps, omega, tau, mc)
    return n * n_steps, time.perf_counter() - t0


def cpu_baseline_rate(plant_name: str, controller: str, mode: str, batch: int, n_steps: int,
                      workers: int | None = None):
    """Aggregate steps/s of ``workers`` processes (default: one per core) sharing ``batch`` vehicles."""
    workers = workers or os.cpu_count() or 1
    per = [batch // workers + (i < batch % workers) for i in range(workers)]
    per = [n for n in per if n > 0]
    env = {"JAX_PLATFORMS": "cpu", "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false --xla_force_host_platform_device_count=1",
           "OMP_NUM_THREADS": "1"}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        ctx = mp.get_context("spawn")
        with ctx.Manager() as manager:
            barrier = manager.Barrier(len(per))
            with ctx.Pool(len(per)) as pool:
                res = pool.map(_cpu_worker, [(plant_name, controller, mode, n, n_steps, barrier) for n in per])
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    steps = sum(r[0] for r in res)
    return steps / max(r[1] for r in res), len(per)


# ---------------------------------------------------------------------------------------------- the bench
def bench(plants=("tendon", "rigid", "model"), batches=None, controller: str = "mcg", mode: str = "coop",
          n_steps: int | None = None, repeats: int = 2, cpu_baseline: bool = True, cpu_batches=None,
          cpu_steps: int = 100, workers: int | None = None, out: str | Path = "results/bench", progress=print,
          proxies_only: bool = False, proxy_batches=None, gradient: bool = False, gradient_steps: int = 200,
          batchings=None):
    """Python API of ``quadarm bench``; returns the table (a DataFrame) and writes Parquet and a plot.

    Every closed-loop and physics row carries the cost proxies of its step (``step_proxies``:
    flops and bytes per vehicle-step, fusions, custom calls, while loops, carry bytes);
    ``proxies_only`` records them without timing (rates NaN, no CPU baseline). ``gradient`` adds the
    tuner's reverse-mode gradient (``gradient_rate``: two windows of ``gradient_steps`` per vehicle). ``proxy_batches``
    limits the proxies to those batch sizes (each costs two compiles of its own; on a GPU the
    default is the smallest batch only, since the counts per vehicle-step hardly move with it).
    ``batchings``: how the program is batched (``sweep.program.BATCHINGS``), each measured side by
    side (default: vmap and soa on a GPU, vmap on the CPU); every row also gives its time per step."""
    import jax
    import mujoco

    from mjx_quadarm import __version__
    from mjx_quadarm.plant.registry import make_plant

    dev = jax.devices()[0]
    on_gpu = dev.platform != "cpu"
    batches = tuple(batches or (GPU_BATCHES if on_gpu else CPU_BATCHES))
    n_steps = n_steps or (1000 if on_gpu else 200)
    cpu_batches = tuple(cpu_batches or ((1024,) if on_gpu else (64,)))
    if proxy_batches is None:
        proxy_batches = (min(batches),) if on_gpu and not proxies_only else batches
    batchings = tuple(batchings or (("vmap", "soa") if on_gpu else ("vmap",)))
    common = {"controller": f"{controller}/{mode}", "device": f"{dev.platform}:{dev.device_kind}",
              "cpu": cpu_model(), "n_cpu": os.cpu_count(), "jax_version": jax.__version__,
              "mujoco_version": mujoco.__version__, "package_version": __version__,
              "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    records = []
    for plant_name in plants:
        plant = make_plant(plant_name)
        for batching in batchings:
            for b in batches:
                records += _bench_point(plant, plant_name, controller, mode, b, n_steps, repeats, batching, common,
                                        b in proxy_batches, proxies_only, gradient, gradient_steps, progress)
                _write_partial(records, out, on_gpu, proxies_only)  # what a call cut short still keeps
        if cpu_baseline and not proxies_only and hasattr(plant, "mj_model"):  # MuJoCo C: the MJCF plants
            for b in cpu_batches:
                rate, nw = cpu_baseline_rate(plant_name, controller, mode, b, cpu_steps, workers)
                progress(f"{plant_name:6s} {'cpu_mujoco_c':12s} batch {b:>7d}: {rate:.3g} steps/s ({nw} workers)")
                records.append({**common, "kind": "cpu_mujoco_c", "plant": plant_name, "batching": "", "batch": b,
                                "n_steps": cpu_steps, "steps_per_s": rate, "compile_s": np.nan, "trace_s": np.nan,
                                "workers": nw,
                                "error": ""})
                _write_partial(records, out, on_gpu, proxies_only)
    df = _write_partial(records, out, on_gpu, proxies_only)
    if not proxies_only:
        plot_bench(df, Path(out) / f"bench-{'gpu' if on_gpu else 'cpu'}.png")
    return df


def _bench_point(plant, plant_name, controller, mode, b, n_steps, repeats, batching, common, with_proxies,
                 proxies_only, gradient, gradient_steps, progress) -> list:
    """The rows of one (plant, batching, batch): closed loop, physics and (optionally) the gradient."""
    tag = f"{plant_name:6s} {batching:4s}"
    try:
        prox = step_proxies(plant, plant_name, controller, mode, b, batching) if with_proxies else {}
    except Exception as e:  # out of memory at the largest batches: record and go on
        progress(f"{tag} proxies      batch {b:>7d}: failed ({type(e).__name__})")
        prox = {}
    kinds = [("closed_loop", lambda: closed_loop_rate(plant, plant_name, controller, mode, b, n_steps, repeats,
                                                      batching)),
             ("physics_mjx", lambda: physics_rate(plant, b, n_steps, repeats, batching))]
    if gradient and batching == "vmap":  # the tuner batches its windows with jax.vmap
        kinds.append(("gradient", lambda: gradient_rate(plant, b, gradient_steps, repeats)))
    records = []
    for kind, fn in kinds:
        p = prox.get(kind, dict.fromkeys(PROXY_COLUMNS, np.nan))
        if kind in prox:
            progress(f"{tag} {kind:12s} batch {b:>7d}: {p['flops_per_vstep']:.3g} flops, "
                     f"{p['bytes_per_vstep']:.3g} bytes per vehicle-step, {p['n_fusions']} fusions, "
                     f"{p['n_custom_calls']} custom calls, {p['n_while']} while loops, "
                     f"carry {p['carry_bytes_per_vehicle']:.0f} bytes")
        rate, t_compile, t_trace, error = np.nan, np.nan, np.nan, ""
        if not proxies_only:
            try:
                rate, t_compile, t_trace = fn()
                progress(f"{tag} {kind:12s} batch {b:>7d}: {rate:.3g} steps/s, {b / rate * 1e6:.1f} us a step "
                         f"(compile {t_compile:.1f} s, of it tracing {t_trace:.1f} s)")
            except Exception as e:  # out of memory at the largest batches: record and go on
                progress(f"{tag} {kind:12s} batch {b:>7d}: failed ({type(e).__name__})")
                error = str(e)[:200]
        records.append({**common, "kind": kind, "plant": plant_name, "batching": batching, "batch": b,
                        "n_steps": n_steps, "steps_per_s": rate, "us_per_step": b / rate * 1e6,
                        "compile_s": t_compile, "trace_s": t_trace, "workers": 0, "error": error, **p})
    return records


def _write_partial(records, out, on_gpu: bool, proxies_only: bool):
    """The table so far, written to ``out/bench-{cpu,gpu}[-proxies].parquet``."""
    import pandas as pd

    df = pd.DataFrame(records)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    df.to_parquet(out / f"bench-{'gpu' if on_gpu else 'cpu'}{'-proxies' if proxies_only else ''}.parquet", index=False)
    return df


def ratios(df):
    """Closed loop / physics per (plant, batch); best MJX closed loop / best CPU baseline per plant."""
    import pandas as pd

    df = df.assign(batching=df["batching"].fillna("vmap")) if "batching" in df else df.assign(batching="vmap")
    piv = df[df["kind"] != "cpu_mujoco_c"].pivot_table(index=["plant", "batching", "batch"], columns="kind",
                                                       values="steps_per_s")
    rows = []
    for (plant, batching, b), r in piv.iterrows():
        if np.isnan(r.get("closed_loop", np.nan)) and np.isnan(r.get("physics_mjx", np.nan)):
            continue  # a batch of the CPU baseline alone
        rows.append({"plant": plant, "batching": batching, "batch": b, "closed_loop": r.get("closed_loop", np.nan),
                     "us_per_step closed": b / r.get("closed_loop", np.nan) * 1e6,
                     "physics_mjx": r.get("physics_mjx", np.nan),
                     "closed/physics": r.get("closed_loop", np.nan) / r.get("physics_mjx", np.nan),
                     **({"gradient": r["gradient"]} if "gradient" in r else {})})
    per_batch = pd.DataFrame(rows)
    best = df.groupby(["plant", "kind"])["steps_per_s"].max().unstack()
    if "cpu_mujoco_c" in best and "closed_loop" in best:
        best["mjx/cpu"] = best["closed_loop"] / best["cpu_mujoco_c"]
    return per_batch, best.reset_index()


def proxy_table(df):
    """Per (plant, batch): the proxies of the closed-loop and physics steps and the controller side
    (closed minus physics) side by side."""
    import pandas as pd

    rows = []
    df = df.assign(batching=df["batching"].fillna("vmap")) if "batching" in df else df.assign(batching="vmap")
    for (plant, batching, b), g in df[df["kind"].isin(["closed_loop", "physics_mjx"])].groupby(
            ["plant", "batching", "batch"]):
        k = g.set_index("kind")
        if not {"closed_loop", "physics_mjx"} <= set(k.index) or "flops_per_vstep" not in k \
                or k["flops_per_vstep"].isna().all():  # no proxies measured at this batch
            continue
        c, p = k.loc["closed_loop"], k.loc["physics_mjx"]
        rows.append({"plant": plant, "batching": batching, "batch": b, "flops closed": c["flops_per_vstep"], "flops physics": p["flops_per_vstep"],
                     "bytes closed": c["bytes_per_vstep"], "bytes physics": p["bytes_per_vstep"],
                     "bytes controller": c["bytes_per_vstep"] - p["bytes_per_vstep"],
                     "fusions closed": c["n_fusions"], "fusions physics": p["n_fusions"],
                     "custom calls closed": c["n_custom_calls"], "while closed": c["n_while"],
                     "while physics": p["n_while"], "carry bytes": c["carry_bytes_per_vehicle"]})
    return pd.DataFrame(rows)


def plot_bench(df, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    styles = {"closed_loop": "-o", "physics_mjx": "--s", "cpu_mujoco_c": ":^", "gradient": "-.x"}
    df = df.assign(batching=df["batching"].fillna("")) if "batching" in df else df.assign(batching="")
    for (plant, kind, batching), g in df.dropna(subset=["steps_per_s"]).groupby(["plant", "kind", "batching"]):
        g = g.sort_values("batch")
        label = f"{plant}: {kind}" + (f" ({batching})" if batching else "")
        ax.plot(g["batch"], g["steps_per_s"], styles.get(kind, "-"), label=label)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("batch size [vehicles]")
    ax.set_ylabel("vehicle-steps per second [1/s]")
    first = df.iloc[0]
    ax.set_title(f"{first['controller']} closed loop vs physics vs MuJoCo C\n{first['device']} | {first['cpu']}",
                 fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


