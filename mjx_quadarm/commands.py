"""The subcommands of ``quadarm`` as Python functions: each chains the layers below it.

``sweep`` is tune (when the spec has a ``[tune]`` section and tuned rows) -> sweep; ``tune`` is
tune -> held-out sweep -> ``TUNING.md``; ``sysid`` is identify -> ``SYSID.md``. The other
subcommands are one call each (``validation.validate``, ``one_run.run``, ``tables`` here on
``analysis.tables``, ``analysis.plots``, ``analysis.report.write_report``, ``bench.bench``).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import pandas as pd

from mjx_quadarm import analysis
from mjx_quadarm.analysis.codesign import write_codesign_report
from mjx_quadarm.analysis.fidelity import write_index
from mjx_quadarm.analysis.sysid import write_sysid_report
from mjx_quadarm.analysis.tables import build_tables, write_tables
from mjx_quadarm.analysis.tuning import write_tuning_report
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.outdir import check_writable
from mjx_quadarm.core.provenance import write_parquet_atomic
from mjx_quadarm.sweep import engine, hosts
from mjx_quadarm.sweep.plan import check_out_for, plan_chunks, spec_hash
from mjx_quadarm.sweep.codesign_spec import Study, load_study
from mjx_quadarm.sweep.rows import expand
from mjx_quadarm.sweep.loading import load_inputs
from mjx_quadarm.sweep.spec import VARIANTS_DIR, SweepSpec, load, variants_of
from mjx_quadarm.sweep.store import finished_chunks, lock
from mjx_quadarm.sysid.pipeline import run_sysid
from mjx_quadarm.sysid.spec import SysidSpec, load_spec
from mjx_quadarm.tune import run as tuner
from mjx_quadarm.tune import sensitivity
from mjx_quadarm.tune.codesign_run import run_study


def sweep(spec: SweepSpec | str | Path, out: str | Path, devices: int | None = None, progress: bool = True,
          process_index: int | None = None, process_count: int | None = None) -> engine.SweepResult:
    """``quadarm sweep``: run (or resume) a spec into ``out`` and return its rows (``engine.SweepResult``).

    A spec with a ``[tune]`` section and tuned rows is tuned first (or the tuning under
    ``out/tuning`` is reused), then swept with the tuned gains. A ``[sensitivity]`` section is
    computed after the rows (``out/sensitivity.parquet``, kept once written; ``tune.sensitivity``).
    ``devices``, ``process_index`` and ``process_count`` as in ``engine.sweep``.
    """
    out = check_writable(out)  # a bad folder is one SpecError, before the spec is read or anything runs
    if not isinstance(spec, SweepSpec):
        spec = load(spec)
    spec = load_inputs(spec)  # the files it names, read once here (sweep.loading)
    if spec.variants:
        return _sweep_variants(spec, out, devices, progress, process_index, process_count)
    procs = hosts.processes(process_index, process_count)
    tunes = spec.has_tuned and spec.tuned_gains is None and spec.tune is not None
    tuned, sensed = procs.step("tuning"), procs.step("sensitivity")
    with hosts.owned(out, procs) as out:  # process 0's, from the tuning to the last chunk (hosts)
        if tunes and procs.first:
            with procs.announcing(tuned):
                check_out_for(spec, out)  # refuse another spec's folder before spending time on tuning
                # a finished tuning is always loaded (cheap): a chunk file that exists but is bad is rerun
                # by the engine, and needs the gains too
                if _missing_chunks(spec, out) or (out / tuner.TUNING_DIR / "tune.json").exists():
                    spec = replace(spec, tuned_gains=tuner.tune(tuner.TuneJob.of(spec), out, progress,
                                                                     tuner.validation_of(spec)).gains)
        elif tunes:
            procs.wait(tuned)  # then the tuning is there to load (process 0 tuned only if work was left)
            if (Path(out) / tuner.TUNING_DIR / "tune.json").exists():
                spec = replace(spec, tuned_gains=tuner.tune(tuner.TuneJob.of(spec), out, progress,
                                                                     tuner.validation_of(spec)).gains)
        res = engine.sweep(spec, out, devices=devices, progress=progress, process_index=procs.index,
                           process_count=procs.count)
        if spec.sensitivity is not None and procs.first:
            with procs.announcing(sensed):
                if not (out / sensitivity.FILE).exists():
                    t0 = time.perf_counter()
                    df = sensitivity.sensitivities(spec.sensitivity, progress=print if progress else None)
                    df["wall_time_s"] = time.perf_counter() - t0
                    write_parquet_atomic(df, out / sensitivity.FILE)
        elif spec.sensitivity is not None:
            procs.wait(sensed)  # every process stays until process 0 is done (the runtime's exit barrier)
        return res


def _sweep_variants(spec: SweepSpec, out, devices, progress, process_index, process_count) -> engine.SweepResult:
    """A spec with ``[variants]``: each variant (its plant options) swept into ``out/variants/<name>``, a
    sweep folder of its own (manifest, rows, one program); the rows returned carry a ``variant`` column
    (``analysis.fidelity`` reads the study back)."""
    if spec.tune is not None:
        raise SpecError("variants: a [tune] section would tune once per variant; give sweep.gains instead")
    variants = variants_of(spec)
    write_index(out, [n for n, _ in variants])
    results = []
    for name, sub in variants:
        res = sweep(sub, Path(out) / VARIANTS_DIR / name, devices, progress, process_index, process_count)
        results.append(res._replace(rows=res.rows.assign(variant=name)))
    rows = pd.concat([r.rows for r in results], ignore_index=True)
    total = lambda f: sum(getattr(r, f) for r in results)  # noqa: E731
    return engine.SweepResult(rows, total("n_rows"), total("n_computed"), total("wall_time_s"), total("steps"),
                              total("sim_time_s"), total("n_programs"))


def _missing_chunks(spec: SweepSpec, out) -> bool:
    """Whether some chunk of the plan has no file that passes the store's check (a bad file is moved
    aside by the check, as the engine would)."""
    chunks = plan_chunks(expand(spec), spec.chunk_size)
    return len(finished_chunks(Path(out), chunks, spec_hash(spec))) < len(chunks)


def tune(spec: SweepSpec | str | Path, out: str | Path, progress: bool = True, devices: int | None = None):
    """``quadarm tune``: tune, sweep the held-out experiments, write ``out/TUNING.md``.

    Returns ``(TuneResult, SweepResult, held-out loss DataFrame, report path)``.
    """
    out = check_writable(out)
    if not isinstance(spec, SweepSpec):
        spec = load(spec)
    spec = load_inputs(spec)
    with lock(out) as out:
        result, res, held = tuner.tune_and_evaluate(spec, out, progress=progress, devices=devices)
        path = write_tuning_report(out, replace(spec, tuned_gains=result.gains), result, held, res.rows)
    return result, res, held, path


def codesign(spec, out: str | Path, progress: bool = True, devices: int | None = None):
    """``quadarm codesign``: train the co-design study of ``spec`` (a file with ``[codesign]``,
    ``sweep.codesign_spec``), check its gradient, hold its designs out, write ``out/REPORT.md``.

    Returns ``(codesign.json's content, report path)``.
    """
    out = check_writable(out)
    study = spec if isinstance(spec, Study) else load_study(spec)
    with lock(out) as out:
        info = run_study(study, out, progress=progress, devices=devices)
        path = write_codesign_report(out)
    return info, path


def sysid(spec, out: str | Path, progress=print):
    """``quadarm sysid``: identify, write the Parquet files, ``sysid.json`` and ``out/SYSID.md``.

    Returns ``(params, summary, per_dof, base)`` DataFrames.
    """
    out = check_writable(out)
    if not isinstance(spec, SysidSpec):
        spec = load_spec(spec)
    params, summary, per_dof, base, meta = run_sysid(spec, out, progress)
    write_sysid_report(Path(out), spec, params, summary, per_dof, meta, base)
    return params, summary, per_dof, base


def tables(out: str | Path, write_to: str | Path | None = None):
    """``quadarm tables``: the paper's Tables 5-9 rebuilt from the sweep folder ``out`` (those whose
    experiment ``tableN`` it holds), as ``analysis.tables.Table`` objects (``.markdown()``, ``.long``);
    written as Markdown and CSV under ``write_to`` when given. ``ValueError`` if ``out`` holds no rows."""
    rows, manifest = analysis.load(out)
    built = build_tables(rows, manifest)
    if write_to is not None:
        write_tables(built, write_to)
    return built
