"""The sweep engine: a spec's rows, batched by ``vmap``, sharded over local devices, to Parquet chunks.

``sweep(spec, out)`` expands the spec (``spec.expand``), plans its chunks (``plan``: longest
horizons first, mixing experiments, scenarios and controllers), compiles the plant's one program
(``program.compile_program``) and runs every missing chunk on it (``program.run_batch``: padded,
sharded along the batch axis, segment by segment until its longest row ends; shorter rollouts
freeze after their own ``n_steps``), reduces each to rows (``program.finalize_rows``) and writes
them to the sweep folder (``store``: ``rows/chunk-NNNNN.parquet`` through an atomic rename, beside
``manifest.json``; every run appends its events to ``run_log.jsonl``, ``run_log``). The chunk plan depends only on the spec, so a rerun after an interruption
(even ``kill -9``) computes exactly the chunks whose files are missing; a different spec is
refused. Tuned rows need their gains in the spec: ``commands.sweep`` (``quadarm sweep``) tunes
first when the spec has a ``[tune]`` section.

Several processes (hosts) split the chunks: process ``i`` of ``n`` runs chunks ``c`` with
``c % n == i`` on its own devices and writes its own files; process 0 owns the folder and the
others wait for it through JAX's distributed runtime (``hosts``).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import pandas as pd
from tqdm import tqdm

from mjx_quadarm.core import interrupt
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.outdir import check_writable
from mjx_quadarm.sweep import hosts, run_log
from mjx_quadarm.sweep import program as P
from mjx_quadarm.core.environment import compile_cache_dir
from mjx_quadarm.sweep.plan import Chunk, check_out_for, plan_chunks, spec_hash
from mjx_quadarm.sweep.loading import load_inputs
from mjx_quadarm.sweep.spec import SweepSpec, load
from mjx_quadarm.sweep.store import (chunk_path, finished_chunks, load_rows, provenance, remove_stale_temporaries,
                                     write_chunk)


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
    t_start = time.perf_counter()
    if not isinstance(spec, SweepSpec):
        spec = load(spec)
    spec = load_inputs(spec)  # the files it names, read once where the run starts
    local = jax.local_devices()
    if devices is not None:  # checked before anything is written
        if not 1 <= devices <= len(local):
            raise SpecError(f"devices: {devices} requested, {len(local)} local devices present")
        local = local[:devices]
    procs = hosts.processes(process_index, process_count)
    ready, done = procs.step("manifest"), procs.step("done")
    with hosts.owned(out, procs) as out:
        if procs.first:  # the folder's owner: temporaries, manifest; then the others may start
            with procs.announcing(ready):
                remove_stale_temporaries(out)
                rows = check_out_for(spec, out, _rows)
        else:
            procs.wait(ready)
            out = check_writable(out)
            rows = check_out_for(spec, out, _rows)  # the manifest is there: only compared
        chunks = plan_chunks(rows, spec.chunk_size)
        h = spec_hash(spec)
        with procs.finishing(done):
            done_before = finished_chunks(out, [c for c in chunks if c.index % procs.count == procs.index], h)
            mine = [c for c in chunks if c.index % procs.count == procs.index and c.index not in done_before]
            if mine and spec.has_tuned and spec.tuned_gains is None:
                raise SpecError("tune: the spec's tuned rows need gains: give [sweep] gains, or run it with quadarm "
                                "sweep (mjx_quadarm.commands.sweep), which tunes first")

            def log(event, **fields):
                run_log.append(out, event, procs.index, procs.count, **fields)

            log("started", spec=spec.name, config_hash=h, rows=len(rows), chunks=len(chunks), chunks_todo=len(mine),
                devices=[f"{d.platform}:{d.device_kind}" for d in local], platform=local[0].platform)
            try:
                steps_done, sim_time, n_programs = _run_chunks(spec, rows, mine, h, local, out, progress, log)
            except BaseException as e:
                log("stopped", reason=type(e).__name__, message=str(e).splitlines()[0][:300] if str(e) else "")
                raise
            log("finished", seconds=time.perf_counter() - t_start, rollouts_computed=int(sum(len(c.rows) for c in mine)),
                vehicle_steps=int(steps_done), simulating_s=sim_time, programs=n_programs)
        if procs.shared and procs.first:  # every chunk of the plan, whoever wrote it
            missing = len(chunks) - len(finished_chunks(out, chunks, h))
            if missing:
                raise SpecError(f"out: {missing} of {len(chunks)} chunks missing after every process finished; "
                                f"rerun the same commands to compute them")
    n_todo = int(sum(len(c.rows) for c in mine))
    return SweepResult(load_rows(out), len(rows), n_todo, time.perf_counter() - t_start, steps_done, sim_time,
                       n_programs)


def _run_chunks(spec: SweepSpec, rows, mine, h: str, local, out: Path, progress: bool, log=lambda event, **f: None):
    """Compile the program and run the chunks ``mine``: ``(steps, run seconds, programs compiled)``;
    ``log(event, **fields)`` records the compile and each chunk (``run_log``)."""
    steps_done, sim_time, n_programs = 0, 0.0, 0
    n_todo = int(sum(len(c.rows) for c in mine))
    if mine:
        budget = spec.memory_budget_mb * 2**20 if spec.memory_budget_mb > 0 else P.device_memory_budget(local)
        plant = P.plant_for(spec)
        prov = provenance(h, local)
        bar = _progress(n_todo, spec.name, progress)
        want = min(spec.chunk_size, max(len(c.rows) for c in mine))
        if local[0].platform == "cpu":
            want = min(want, P.CPU_MAX_BATCH * len(local))
        bar.set_description(f"{spec.name} compiling")
        sample = P.row_inputs(rows.iloc[:1], spec.tuned_gains, spec.sysid_models, experiment_gains=spec.experiment_gains)
        comp = P.compile_program(plant, spec, sample, local,
                                 want, budget)
        interrupt.check()  # a SIGINT while compiling stops here, between jit calls
        n_programs = 1 if comp.new else 0
        msg = (f"{spec.name}: {n_programs} sweep program compiled for the {spec.plant} plant "
               f"({len(rows)} rows of {rows['scenario'].nunique()} scenarios and "
               f"{rows[['controller', 'mode', 'estimator']].drop_duplicates().shape[0]} controller variants; batch "
               f"{comp.batch}, {comp.compile_s:.1f} s: {comp.trace_s:.1f} s tracing, "
               f"{comp.compile_s - comp.trace_s:.1f} s XLA)" if comp.new else
               f"{spec.name}: reusing this process's sweep program for the {spec.plant} plant (batch {comp.batch})")
        print(msg, file=sys.stderr, flush=True)
        log("compiled", seconds=comp.compile_s if comp.new else 0.0, trace_s=comp.trace_s if comp.new else 0.0,
            batch=comp.batch, new=bool(comp.new))
        bar.set_description(spec.name)
        try:
            for c in mine:
                interrupt.check()
                t0 = time.perf_counter()
                n_steps = _run_chunk(comp, rows.loc[c.rows], spec, prov, out, c)
                dt = time.perf_counter() - t0
                steps_done, sim_time = steps_done + n_steps, sim_time + dt
                log("chunk", chunk=int(c.index), rollouts=len(c.rows), batch=comp.batch, seconds=dt,
                    vehicle_steps=int(n_steps), steps_per_s=n_steps / dt, rollouts_per_s=len(c.rows) / dt)
                if not progress:  # a log line per chunk instead of the bar
                    print(f"chunk {c.index}: {len(c.rows)} rollouts, batch {comp.batch}, run {dt:.1f} s, "
                          f"{n_steps / dt:.3g} steps/s", file=sys.stderr, flush=True)
                bar.update(len(c.rows))
                bar.set_postfix_str(f"{steps_done / sim_time:.3g} steps/s")
        finally:
            bar.close()
    return steps_done, sim_time, n_programs


def _run_chunk(comp: P.Compiled, rows, spec: SweepSpec, prov: dict, out: Path, chunk: Chunk) -> int:
    t0 = time.perf_counter()
    inputs = P.row_inputs(rows, spec.tuned_gains, spec.sysid_models, experiment_gains=spec.experiment_gains)
    mc = P.monte_carlo(spec)
    mc, true_v, draw = P.run_all(comp, mc, inputs)
    metrics_rows = P.finalize_rows(rows, mc, true_v, draw, spec)
    wall = time.perf_counter() - t0
    df = pd.concat([rows.drop(columns=["window_start_s"]).reset_index(drop=True),
                    pd.DataFrame(metrics_rows)], axis=1)
    df.insert(df.columns.get_loc("seed") + 1, "plant", spec.plant)
    for k, v in prov.items():
        df[k] = v
    df["chunk"] = chunk.index
    df["wall_time_s"] = wall / len(rows)
    df["chunk_wall_time_s"] = wall
    write_chunk(df, chunk_path(out, chunk.index))
    return int(rows["n_steps"].sum())


def _progress(total: int, name: str, enabled: bool):
    return tqdm(total=total, desc=name, unit="rollout", disable=not enabled, file=sys.stderr, dynamic_ncols=True)


def enable_compile_cache() -> str | None:
    """Turn on JAX's persistent compilation cache (``QUADARM_CACHE_DIR``, default ``~/.cache/mjx_quadarm``).

    Left alone when ``JAX_COMPILATION_CACHE_DIR`` is set; ``QUADARM_CACHE_DIR=""`` turns it off.
    """
    path = compile_cache_dir()
    if path is None or os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return path
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return path
