"""The sweep engine: a spec's rows, batched by ``vmap``, sharded over local devices, to Parquet chunks.

``sweep(spec, out)`` expands the spec (``spec.expand``) and splits its rows, longest horizons
first, into chunks of ``chunk_size`` rows that mix experiments, scenarios and controllers. Every
row is data (``program.RowInputs``), so one program, compiled once per plant for one batch shape
(``program.Program``), runs every chunk: a chunk is padded to that shape, sharded over the local
devices along its batch axis (``jax.sharding``), advanced segment by segment until its longest
row ends (shorter rollouts freeze after their own ``n_steps``), reduced to one row per rollout
(``metrics.finalize``) and written as ``out/rows/chunk-NNNNN.parquet`` through an atomic rename. The chunk plan depends only on the spec, so a rerun after an
interruption (even ``kill -9``) computes exactly the chunks whose files are missing;
``out/manifest.json`` holds the spec's config hash, and a different spec is refused.

Several processes (hosts) split the chunks: process ``i`` of ``n`` runs chunks ``c`` with
``c % n == i`` on its own devices and writes its own files (``init_distributed``).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .io import config_hash, git_commit, true_param_columns
from .spec import SpecError, SweepSpec

ROWS_DIR = "rows"
MANIFEST = "manifest.json"
EXCLUDE_FROM_EQUALITY = ("wall_time_s", "chunk_wall_time_s")  # provenance that differs between identical runs


class Chunk(NamedTuple):
    index: int
    rows: np.ndarray  # row ids (positions in the expanded table)


def plan_chunks(rows, chunk_size: int) -> list[Chunk]:
    """Chunks of at most ``chunk_size`` rows, longest horizons first (rows of every experiment,
    scenario and controller mix: one program serves them all, and a chunk costs its longest
    horizon, so rows of similar length share a chunk). Depends only on the spec."""
    order = np.lexsort((rows["row"].to_numpy(), -rows["n_steps"].to_numpy()))
    ids = rows.index.to_numpy()[order]
    return [Chunk(i, ids[start:start + chunk_size]) for i, start in enumerate(range(0, len(ids), chunk_size))]


def chunk_path(out: Path, index: int) -> Path:
    return out / ROWS_DIR / f"chunk-{index:05d}.parquet"


def _pad(tree, size: int):
    import jax

    def pad(x):
        x = np.asarray(x)
        if len(x) == size:
            return x
        return np.concatenate([x, np.repeat(x[-1:], size - len(x), axis=0)])

    return jax.tree_util.tree_map(pad, tree)


def _slice(tree, lo: int, hi: int):
    import jax

    return jax.tree_util.tree_map(lambda x: x[lo:hi], tree)


def _device_memory_budget(devices) -> float:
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


def _plant(spec: SweepSpec):
    from .plant import Plant

    key = (spec.plant, spec.solver_iterations, spec.ls_iterations)
    if key not in _PLANTS:
        _PLANTS[key] = Plant(spec.plant, solver_iterations=spec.solver_iterations, ls_iterations=spec.ls_iterations)
    return _PLANTS[key]


class _Compiled(NamedTuple):
    fn: object
    program: object  # program.Program
    batch: int  # rollouts per call (a multiple of the device count)
    sharding: object
    replicated: object
    bytes: int
    compile_s: float
    new: bool  # compiled by this call (not found in this process's cache)


def compile_program(plant, spec: SweepSpec, sample, devices, batch: int, budget_bytes: float) -> _Compiled:
    """Compile the sweep's one program for ``batch`` rollouts, halving the batch until it fits the budget.

    ``sample``: ``RowInputs`` of at least one row (shapes and dtypes only)."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from .controllers import LAWS
    from .program import Program, monte_carlo
    from .trajectories import SCENARIOS

    mesh = Mesh(np.asarray(devices), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    replicated = NamedSharding(mesh, PartitionSpec())
    nd = len(devices)
    # what changes the traced program (the Monte-Carlo numbers, rows and gains are its arguments)
    structure = (spec.plant, spec.solver_iterations, spec.ls_iterations, spec.noise_on, spec.gust_on,
                 LAWS.signature(), SCENARIOS.signature(), tuple(d.id for d in devices))
    gpu = devices[0].platform != "cpu"
    mc = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype,
                                                               sharding=replicated), monte_carlo(spec))
    t0 = time.perf_counter()
    new = False
    while True:
        batch = max(nd, -(-batch // nd) * nd)
        key = structure + (batch,)
        hit = _COMPILED.get(key)
        if hit is None:
            new = True
            prog = Program(plant, spec.noise_on, spec.gust_on)
            args = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct((batch,) + x.shape[1:], x.dtype,
                                                                         sharding=sharding), sample)
            # empty leaves of MJX data (shape (batch, 0)) cannot be split: XLA keeps them replicated
            carry = jax.tree_util.tree_map(
                lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=replicated if 0 in x.shape else sharding),
                prog.carry_shape(mc, args))
            k0 = jax.ShapeDtypeStruct((), np.int32)
            fn = jax.jit(prog.__call__, donate_argnums=(2,) if gpu else ()).lower(mc, args, carry, k0).compile()
            hit = _COMPILED[key] = (fn, prog)
        fn, prog = hit
        ma = fn.memory_analysis()  # per device for a sharded program
        per_device = 0 if ma is None else (ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes)
        if per_device <= budget_bytes:
            return _Compiled(fn, prog, batch, sharding, replicated, int(per_device), time.perf_counter() - t0, new)
        if batch <= nd:
            raise SpecError(f"sweep.memory_budget_mb: one rollout per device needs {per_device / 2**20:.1f} MB, more "
                            f"than the budget of {budget_bytes / 2**20:.1f} MB")
        batch = max(nd, batch // 2)


def run_batch(comp: _Compiled, mc, inputs) -> tuple:
    """Run one padded batch of ``RowInputs`` to its longest row's end: ``(MetricsCarry, true, gust draw)``
    as NumPy (one program call per ``SEGMENT_STEPS`` steps). ``mc``: ``program.MonteCarlo``."""
    import jax
    import jax.numpy as jnp

    mc = jax.device_put(mc, comp.replicated)
    args = jax.device_put(inputs, comp.sharding)
    n_max = int(np.max(inputs.row.n_active))
    shapes = comp.program.carry_shape(mc, args)
    carry_shardings = comp.fn.input_shardings[0][2]  # made on the devices with the layout the program expects
    carry = jax.jit(lambda: jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes),
                    out_shardings=carry_shardings)()
    out = None
    for k0 in range(0, max(n_max, 1), comp.program.segment_steps):
        out = comp.fn(mc, args, carry, np.int32(k0))
        carry = out.carry
    out = jax.device_get(out)
    return out.carry.metrics, out.true, out.gust_draw


# ---------------------------------------------------------------------------------------------- rows out
def _finalize_rows(rows, mc, true_v, draw, spec: SweepSpec):
    from . import metrics
    from . import trajectories as traj
    from .params import PlantParams, nominal_params
    from .rollout import index_tree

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


def _provenance(spec_hash: str, devices) -> dict:
    import importlib.metadata as md

    import jax
    import mujoco

    from . import __version__

    try:
        mjx_version = md.version("mujoco-mjx")
    except md.PackageNotFoundError:  # pragma: no cover
        mjx_version = "unknown"
    return {"config_hash": spec_hash, "package_version": __version__, "git_commit": git_commit(),
            "jax_version": jax.__version__, "mujoco_version": mujoco.__version__, "mjx_version": mjx_version,
            "device_kind": f"{devices[0].platform}:{devices[0].device_kind}", "n_devices": len(devices)}


def spec_hash(spec: SweepSpec) -> str:
    from . import __version__

    return config_hash({"spec": spec.normalized(), "package_version": __version__})


# ---------------------------------------------------------------------------------------------- manifest
def check_out_for(spec: SweepSpec, out: str | Path, _rows=None):
    """Refuse ``out`` if it holds another spec's results, else write its manifest; return the rows."""
    from . import spec as spec_mod

    rows = spec_mod.expand(spec) if _rows is None else _rows
    _check_out(Path(out), spec, spec_hash(spec), len(rows), len(plan_chunks(rows, spec.chunk_size)))
    return rows


def _check_out(out: Path, spec: SweepSpec, h: str, n_rows: int, n_chunks: int):
    """Refuse an ``out`` folder that holds another spec's results; write the manifest otherwise."""
    man = out / MANIFEST
    if man.exists():
        try:
            old = json.loads(man.read_text())
        except (OSError, json.JSONDecodeError):
            raise SpecError(f"out: {man} is unreadable; choose another --out") from None
        if old.get("config_hash") != h:
            raise SpecError(f"out: {out} holds results of another spec (config hash {old.get('config_hash')} != {h}); "
                            f"choose another --out or remove it")
        return
    if (out / ROWS_DIR).exists() and any((out / ROWS_DIR).glob("chunk-*.parquet")):
        raise SpecError(f"out: {out} holds chunk files but no {MANIFEST}; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    doc = {"config_hash": h, "name": spec.name, "n_rows": n_rows, "n_chunks": n_chunks, "spec": spec.normalized()}
    tmp = man.with_name(f"{MANIFEST}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, man)
    (out / "spec.toml").write_text(spec.source)


def _write_chunk(df, path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    df.to_parquet(tmp, index=False)
    os.replace(tmp, path)


def load_rows(out: str | Path):
    """Every finished row of a sweep folder as one DataFrame, in spec order."""
    import pandas as pd

    files = sorted((Path(out) / ROWS_DIR).glob("chunk-*.parquet"))
    if not files:
        return pd.DataFrame()
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True).sort_values("row").reset_index(drop=True)


# ---------------------------------------------------------------------------------------------- the sweep
class SweepResult(NamedTuple):
    rows: object  # DataFrame of every finished row under out
    n_rows: int
    n_computed: int  # rollouts computed by this call
    wall_time_s: float
    steps: int  # active vehicle-steps computed by this call
    sim_time_s: float  # of which running the chunks (compilation excluded)
    n_programs: int = 0  # sweep programs this call compiled (at most one per plant; 0: reused or nothing to do)


def sweep(spec: SweepSpec | str | Path, out: str | Path, devices: int | None = None, progress: bool = True,
          process_index: int | None = None, process_count: int | None = None, _rows=None) -> SweepResult:
    """Python API of ``quadarm sweep``: run (or resume) a spec into ``out`` and return its rows.

    ``devices``: use the first that many local devices (default: all). ``process_index`` and
    ``process_count`` split the chunks between processes (default: ``jax.process_index()`` and
    ``jax.process_count()``). ``_rows`` (tests only) replaces the expanded row table.
    """
    import jax

    from . import spec as spec_mod
    from .program import row_inputs

    t_start = time.perf_counter()
    if not isinstance(spec, SweepSpec):
        spec = spec_mod.load(spec)
    out = Path(out)
    rows = check_out_for(spec, out, _rows)
    chunks = plan_chunks(rows, spec.chunk_size)
    h = spec_hash(spec)
    pid = jax.process_index() if process_index is None else process_index
    npr = jax.process_count() if process_count is None else process_count
    mine = [c for c in chunks if c.index % npr == pid and not chunk_path(out, c.index).exists()]
    n_todo = int(sum(len(c.rows) for c in mine))
    steps_done = 0
    if mine and spec.has_tuned and spec.tuned_gains is None:  # a [tune] section: tune first (or reuse out/tuning)
        from dataclasses import replace

        from .tuner import tune

        spec = replace(spec, tuned_gains=tune(spec, out, progress).gains)
        if _rows is None:
            rows = spec_mod.expand(spec)  # the tuned rows' k_coup column is known now
    sim_time, n_programs = 0.0, 0
    if mine:
        local = jax.local_devices()
        if devices is not None:
            if not 1 <= devices <= len(local):
                raise SpecError(f"devices: {devices} requested, {len(local)} local devices present")
            local = local[:devices]
        budget = spec.memory_budget_mb * 2**20 if spec.memory_budget_mb > 0 else _device_memory_budget(local)
        plant = _plant(spec)
        prov = _provenance(h, local)
        bar = _progress(n_todo, spec.name, progress)
        want = min(spec.chunk_size, max(len(c.rows) for c in mine))
        if local[0].platform == "cpu":
            want = min(want, CPU_MAX_BATCH * len(local))
        bar.set_description(f"{spec.name} compiling")
        comp = compile_program(plant, spec, row_inputs(rows.iloc[:1], spec.tuned_gains, spec.sysid_models), local,
                               want, budget)
        n_programs = 1 if comp.new else 0
        msg = (f"{spec.name}: {n_programs} sweep program compiled for the {spec.plant.value} plant "
               f"({len(rows)} rows of {rows['scenario'].nunique()} scenarios and "
               f"{rows[['controller', 'mode', 'estimator']].drop_duplicates().shape[0]} controller variants; batch "
               f"{comp.batch}, {comp.compile_s:.1f} s)" if comp.new else
               f"{spec.name}: reusing this process's sweep program for the {spec.plant.value} plant (batch {comp.batch})")
        print(msg, file=sys.stderr, flush=True)
        bar.set_description(spec.name)
        try:
            for c in mine:
                t0 = time.perf_counter()
                n_steps = _run_chunk(comp, rows.loc[c.rows], spec, prov, out, c)
                dt = time.perf_counter() - t0
                steps_done, sim_time = steps_done + n_steps, sim_time + dt
                if not progress:  # a log line per chunk instead of the bar
                    print(f"chunk {c.index}: {len(c.rows)} rollouts, batch {comp.batch}, run {dt:.1f} s, "
                          f"{n_steps / dt:.3g} steps/s", file=sys.stderr, flush=True)
                bar.update(len(c.rows))
                bar.set_postfix_str(f"{steps_done / sim_time:.3g} steps/s")
        finally:
            bar.close()
    return SweepResult(load_rows(out), len(rows), n_todo, time.perf_counter() - t_start, steps_done, sim_time,
                       n_programs)


def _run_chunk(comp: _Compiled, rows, spec: SweepSpec, prov: dict, out: Path, chunk: Chunk) -> int:
    import jax
    import pandas as pd

    from .program import monte_carlo, row_inputs

    t0 = time.perf_counter()
    inputs = row_inputs(rows, spec.tuned_gains, spec.sysid_models)
    mc = monte_carlo(spec)
    parts = []
    for lo in range(0, len(rows), comp.batch):
        hi = min(lo + comp.batch, len(rows))
        parts.append(_slice(run_batch(comp, mc, _pad(_slice(inputs, lo, hi), comp.batch)), 0, hi - lo))
    mc, true_v, draw = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *parts)
    metrics_rows = _finalize_rows(rows, mc, true_v, draw, spec)
    wall = time.perf_counter() - t0
    df = pd.concat([rows.drop(columns=["group", "window_start_s"]).reset_index(drop=True),
                    pd.DataFrame(metrics_rows)], axis=1)
    df.insert(df.columns.get_loc("seed") + 1, "plant", spec.plant.value)
    df["settled"] = df["settled"].astype("boolean")  # null where the scenario has no settling time
    df["rls_converged"] = df["rls_converged"].astype("boolean")  # null without an estimator
    for k, v in prov.items():
        df[k] = v
    df["chunk"] = chunk.index
    df["wall_time_s"] = wall / len(rows)
    df["chunk_wall_time_s"] = wall
    _write_chunk(df, chunk_path(out, chunk.index))
    return int(rows["n_steps"].sum())


def summary(rows):
    """Per experiment and controller: rollouts, status counts, mean rms error and max swing."""
    import pandas as pd

    if rows.empty:
        return pd.DataFrame()
    keys = ["experiment", "controller", "mode", "k_coup"] + (["estimator"] if "estimator" in rows else [])
    g = rows.groupby(keys, sort=False)
    table = pd.DataFrame({
        "rollouts": g.size(),
        "ok": g["status"].agg(lambda s: int((s == "ok").sum())),
        "left_domain": g["status"].agg(lambda s: int((s == "left_domain").sum())),
        "diverged": g["status"].agg(lambda s: int((s == "diverged").sum())),
        "rms_error_m": g["rms_error_m"].mean(),
        "max_swing_deg": g["max_swing_deg"].mean(),
    })
    return table.reset_index()


def format_table(df, floatfmt: str = ".4g") -> str:
    """A DataFrame as a Markdown table."""
    cols = list(df.columns)
    cell = lambda v: format(v, floatfmt) if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join(" --- " for _ in cols) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def _progress(total: int, name: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=name, unit="rollout", disable=not enabled, file=sys.stderr, dynamic_ncols=True)


def init_distributed(coordinator: str | None = None, num_processes: int | None = None,
                     process_id: int | None = None) -> bool:
    """Join a multi-host run through ``jax.distributed.initialize`` (before any JAX computation).

    Arguments left ``None`` come from the environment (``QUADARM_COORDINATOR``,
    ``QUADARM_NUM_PROCESSES``, ``QUADARM_PROCESS_ID``), or else from JAX's own cluster
    detection (SLURM, Open MPI, Kubernetes, Cloud TPU). Returns whether it initialized.
    """
    import jax

    env = os.environ
    coordinator = coordinator or env.get("QUADARM_COORDINATOR")
    if num_processes is None and "QUADARM_NUM_PROCESSES" in env:
        num_processes = int(env["QUADARM_NUM_PROCESSES"])
    if process_id is None and "QUADARM_PROCESS_ID" in env:
        process_id = int(env["QUADARM_PROCESS_ID"])
    if coordinator is None and num_processes is None and process_id is None:
        return False
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
    return True


def enable_compile_cache() -> str | None:
    """Turn on JAX's persistent compilation cache (``QUADARM_CACHE_DIR``, default ``~/.cache/mjx_quadarm``).

    Left alone when ``JAX_COMPILATION_CACHE_DIR`` is set; ``QUADARM_CACHE_DIR=""`` turns it off.
    """
    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    path = os.environ.get("QUADARM_CACHE_DIR", str(Path.home() / ".cache" / "mjx_quadarm" / "xla"))
    if not path:
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path
