"""The sweep engine: a spec's rows, batched by ``vmap``, sharded over local devices, to Parquet chunks.

``sweep(spec, out)`` expands the spec (``spec.expand``), groups the rows by structure (scenario,
controller, swing mode: what changes the traced program), and splits each group into chunks of
``chunk_size`` rows. A group is compiled once, for one batch shape and the longest horizon in
the group (shorter rollouts freeze after their own ``n_steps``); a chunk is padded to that
shape, sharded over the local devices along its batch axis (``jax.sharding``), run, reduced to
one row per rollout (``metrics.finalize``) and written as ``out/rows/chunk-NNNNN.parquet``
through an atomic rename. The chunk plan depends only on the spec, so a rerun after an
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
    group: str
    rows: np.ndarray  # row ids (positions in the expanded table)


def plan_chunks(rows, chunk_size: int) -> list[Chunk]:
    """Chunks of at most ``chunk_size`` rows of one group, groups in order of first appearance."""
    chunks = []
    for group in dict.fromkeys(rows["group"]):
        ids = rows.index[rows["group"] == group].to_numpy()
        for start in range(0, len(ids), chunk_size):
            chunks.append(Chunk(len(chunks), group, ids[start:start + chunk_size]))
    return chunks


def chunk_path(out: Path, index: int) -> Path:
    return out / ROWS_DIR / f"chunk-{index:05d}.parquet"


# ---------------------------------------------------------------------------------------------- batch inputs
class RowInputs(NamedTuple):
    """The per-rollout leaves a chunk is batched over (leading axis: rollouts)."""

    seed: np.ndarray  # int32
    m_p: np.ndarray  # [kg], the grid point (the controller's model; the truth is perturbed around it)
    l_p: np.ndarray  # [m]
    speed: np.ndarray  # [m/s]
    accel: np.ndarray  # [m/s^2]
    n_active: np.ndarray  # int32, steps of this rollout
    gains: object  # the controller's gains pytree
    model_factors: np.ndarray  # (13,) the controller's masses and inertias relative to the nominal (sysid)


def row_inputs(rows, controller: str, tuned_gains=None, sysid_models=None) -> RowInputs:
    """A chunk's inputs; ``tuned`` rows all get ``tuned_gains``, the others Table 4's with their k_coup."""
    from .controllers import ControllerName, default_gains

    f32 = lambda c: rows[c].to_numpy(np.float32)  # noqa: E731
    if ControllerName(controller) is ControllerName.TUNED:
        if tuned_gains is None:
            raise SpecError("controller: 'tuned' rows need tuned gains ([tune] or sweep.gains)")
        gains = [tuned_gains] * len(rows)
    else:
        gains = [default_gains(controller, float(k)) for k in rows["k_coup"]]
    import jax

    stacked = jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x, np.float32) for x in xs]), *gains)
    factors = np.ones((len(rows), 13), np.float32)
    if "model" in rows:
        for i, (s, m) in enumerate(zip(rows["seed"], rows["model"])):
            if m != "nominal":
                if sysid_models is None:
                    raise SpecError(f"model: {m!r} rows need sweep.sysid")
                try:
                    factors[i] = sysid_models.model_factors(int(s), m)
                except ValueError as e:
                    raise SpecError(f"model: {e}") from None
    return RowInputs(rows["seed"].to_numpy(np.int32), f32("m_p"), f32("l_p"), f32("speed"), f32("accel"),
                     rows["n_steps"].to_numpy(np.int32), stacked, factors)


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


# ---------------------------------------------------------------------------------------------- the traced program
def make_batch_fn(plant, spec: SweepSpec, scenario: str, controller: str, mode: str, n_steps: int,
                  estimator: str = "none"):
    """``f(RowInputs batch) -> (MetricsCarry, true VehicleParams, GustDraw)``, vmapped, not yet jitted."""
    import jax
    import jax.numpy as jnp

    from . import montecarlo as mcarlo
    from . import trajectories as traj
    from . import estimation
    from .params import PlantParams, nominal_params
    from .rollout import RolloutExtras, make_rollout
    from .sysid import scale_vehicle

    roll = make_rollout(plant, controller, mode, scenario, n_steps, noise=spec.noise_on, gusts=spec.gust_on,
                        estimator=estimator)
    nominal = nominal_params()
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    act = jax.tree_util.tree_map(f32, nominal.actuator)
    base = jax.tree_util.tree_map(f32, nominal.vehicle)
    pert = jax.tree_util.tree_map(f32, spec.perturbation)
    noise = jax.tree_util.tree_map(f32, spec.noise)
    gust = jax.tree_util.tree_map(f32, spec.gust)
    rls = estimation.cast(estimation.RLSParams(), jnp.float32)

    def one(inp: RowInputs):
        keys = mcarlo.row_keys(spec.base_seed, inp.seed)
        nominal_v = base._replace(mp=inp.m_p, lp=inp.l_p)  # the grid point's nominal vehicle
        true_v = mcarlo.perturb(keys.perturb, nominal_v, pert)
        model = scale_vehicle(nominal_v, inp.model_factors)  # the controller's model (nominal: factors 1)
        draw = mcarlo.draw_gust(keys.gust, gust)
        extras = RolloutExtras(inp.n_active, keys.noise, noise, gust, draw, rls)
        mc, _ = roll(PlantParams(true_v, act), model, inp.gains, traj.ScenarioParams(inp.speed, inp.accel), extras)
        return mc, true_v, draw

    return jax.vmap(one)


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
_COMPILED: dict = {}  # compiled programs of this process, by structure and batch shape
_PLANTS: dict = {}


def _plant(spec: SweepSpec):
    from .plant import Plant

    key = (spec.plant, spec.solver_iterations, spec.ls_iterations)
    if key not in _PLANTS:
        _PLANTS[key] = Plant(spec.plant, solver_iterations=spec.solver_iterations, ls_iterations=spec.ls_iterations)
    return _PLANTS[key]


class _Compiled(NamedTuple):
    fn: object
    batch: int  # rollouts per call (a multiple of the device count)
    sharding: object
    bytes: int


def compile_group(plant, spec: SweepSpec, rows, devices, batch: int, budget_bytes: float) -> _Compiled:
    """Compile a group's program for ``batch`` rollouts, halving the batch until it fits the budget."""
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from .controllers import ControllerName

    first = rows.iloc[0]
    n_steps = int(rows["n_steps"].max())
    mesh = Mesh(np.asarray(devices), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    nd = len(devices)
    sample = row_inputs(rows.iloc[:1], first["controller"], spec.tuned_gains, spec.sysid_models)
    estimator = str(first.get("estimator", "none"))
    law = ControllerName(first["controller"]).law.value  # tuned and mcg rows share one program (gains are inputs)
    structure = (spec.plant, spec.solver_iterations, spec.ls_iterations, spec.base_seed, spec.perturbation,
                 spec.noise, spec.gust, first["scenario"], law, first["mode"], estimator, n_steps,
                 tuple(d.id for d in devices))
    while True:
        batch = max(nd, -(-batch // nd) * nd)
        key = structure + (batch,)
        compiled = _COMPILED.get(key)
        if compiled is None:
            fn = make_batch_fn(plant, spec, first["scenario"], law, first["mode"], n_steps, estimator)
            args = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct((batch,) + x.shape[1:], x.dtype,
                                                                         sharding=sharding), sample)
            compiled = _COMPILED[key] = jax.jit(fn).lower(args).compile()
        ma = compiled.memory_analysis()  # per device for a sharded program
        per_device = 0 if ma is None else (ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes)
        if per_device <= budget_bytes:
            return _Compiled(compiled, batch, sharding, int(per_device))
        if batch <= nd:
            raise SpecError(f"sweep.memory_budget_mb: one rollout per device needs {per_device / 2**20:.1f} MB, more "
                            f"than the budget of {budget_bytes / 2**20:.1f} MB")
        batch = max(nd, batch // 2)


# ---------------------------------------------------------------------------------------------- rows out
def _finalize_rows(rows, mc, true_v, draw, spec: SweepSpec):
    from . import metrics
    from . import trajectories as traj
    from .params import PlantParams, nominal_params
    from .rollout import index_tree

    out = []
    act = nominal_params().actuator
    for i, (_, r) in enumerate(rows.iterrows()):
        scenario = traj.Scenario(r["scenario"])
        m = metrics.finalize(scenario, index_tree(mc, i), (r["window_start_s"], r["horizon_s"]), act.dt)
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


def sweep(spec: SweepSpec | str | Path, out: str | Path, devices: int | None = None, progress: bool = True,
          process_index: int | None = None, process_count: int | None = None, _rows=None) -> SweepResult:
    """Python API of ``quadarm sweep``: run (or resume) a spec into ``out`` and return its rows.

    ``devices``: use the first that many local devices (default: all). ``process_index`` and
    ``process_count`` split the chunks between processes (default: ``jax.process_index()`` and
    ``jax.process_count()``). ``_rows`` (tests only) replaces the expanded row table.
    """
    import jax

    from . import spec as spec_mod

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
        compiled: dict[str, _Compiled] = {}
        by_group = {g: r for g, r in rows.groupby("group", sort=False)}
        t_sim = 0.0  # seconds spent running chunks (compilation excluded)
        try:
            for c in mine:
                group_rows = by_group[c.group]
                t_compile = 0.0
                if c.group not in compiled:
                    bar.set_description(f"{spec.name} {c.group} compiling")
                    want = min(spec.chunk_size, len(group_rows))
                    if local[0].platform == "cpu":
                        want = min(want, CPU_MAX_BATCH * len(local))
                    t0 = time.perf_counter()
                    compiled[c.group] = compile_group(plant, spec, group_rows, local, want, budget)
                    t_compile = time.perf_counter() - t0
                bar.set_description(f"{spec.name} {c.group}")
                t0 = time.perf_counter()
                n_steps = _run_chunk(compiled[c.group], rows.loc[c.rows], spec, prov, out, c)
                dt = time.perf_counter() - t0
                steps_done, t_sim = steps_done + n_steps, t_sim + dt
                if not progress:  # a log line per chunk instead of the bar
                    print(f"chunk {c.index}: {c.group}, {len(c.rows)} rollouts, batch {compiled[c.group].batch}, "
                          f"compile {t_compile:.1f} s, run {dt:.1f} s, {n_steps / dt:.3g} steps/s", file=sys.stderr,
                          flush=True)
                bar.update(len(c.rows))
                bar.set_postfix_str(f"{steps_done / t_sim:.3g} steps/s")
        finally:
            bar.close()
        sim_time = t_sim
    else:
        sim_time = 0.0
    return SweepResult(load_rows(out), len(rows), n_todo, time.perf_counter() - t_start, steps_done, sim_time)


def _run_chunk(comp: _Compiled, rows, spec: SweepSpec, prov: dict, out: Path, chunk: Chunk) -> int:
    import jax
    import pandas as pd

    t0 = time.perf_counter()
    inputs = row_inputs(rows, rows["controller"].iloc[0], spec.tuned_gains, spec.sysid_models)
    parts = []
    for lo in range(0, len(rows), comp.batch):
        hi = min(lo + comp.batch, len(rows))
        args = jax.device_put(_pad(_slice(inputs, lo, hi), comp.batch), comp.sharding)
        res = jax.device_get(comp.fn(args))
        parts.append(_slice(res, 0, hi - lo))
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
