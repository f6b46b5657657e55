"""The subcommands of ``quadarm`` as Python functions: each chains the layers below it.

``sweep`` is tune (when the spec has a ``[tune]`` section and tuned rows) -> sweep; ``tune`` is
tune -> held-out sweep -> ``TUNING.md``; ``sysid`` is identify -> ``SYSID.md``. The other
subcommands are one call each (``validation.validate``, ``single.run``, ``analysis.tables``,
``analysis.plots``, ``analysis.report.write_report``, ``bench.bench``).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from analysis.sysid import write_sysid_report
from analysis.tuning import write_tuning_report

from . import sysid as sysid_mod
from . import tuner
from .sweep import engine
from .sweep.spec import SweepSpec, expand, load
from .sweep.plan import plan_chunks
from .sweep.store import check_out_for, chunk_path, lock


def sweep(spec: SweepSpec | str | Path, out: str | Path, devices: int | None = None, progress: bool = True,
          process_index: int | None = None, process_count: int | None = None) -> engine.SweepResult:
    """``quadarm sweep``: run (or resume) a spec into ``out`` and return its rows (``engine.SweepResult``).

    A spec with a ``[tune]`` section and tuned rows is tuned first (or the tuning under
    ``out/tuning`` is reused), then swept with the tuned gains. ``devices``, ``process_index`` and
    ``process_count`` as in ``engine.sweep``.
    """
    if not isinstance(spec, SweepSpec):
        spec = load(spec)
    with lock(out) as out:  # the folder is this process's from the tuning to the last chunk
        if spec.has_tuned and spec.tuned_gains is None and spec.tune is not None:
            check_out_for(spec, out)  # refuse another spec's folder before spending time on tuning
            # a finished tuning is always loaded (cheap): a chunk file that exists but is bad is rerun
            # by the engine, and needs the gains too
            if _missing_chunks(spec, out) or (out / tuner.TUNING_DIR / "tune.json").exists():
                spec = replace(spec, tuned_gains=tuner.tune(spec, out, progress).gains)
        return engine.sweep(spec, out, devices=devices, progress=progress, process_index=process_index,
                            process_count=process_count)


def _missing_chunks(spec: SweepSpec, out) -> bool:
    rows = expand(spec)
    return any(not chunk_path(Path(out), c.index).exists() for c in plan_chunks(rows, spec.chunk_size))


def tune(spec: SweepSpec | str | Path, out: str | Path, progress: bool = True, devices: int | None = None):
    """``quadarm tune``: tune, sweep the held-out experiments, write ``out/TUNING.md``.

    Returns ``(TuneResult, SweepResult, held-out loss DataFrame, report path)``.
    """
    if not isinstance(spec, SweepSpec):
        spec = load(spec)
    with lock(out) as out:
        result, res, held = tuner.tune_and_evaluate(spec, out, progress=progress, devices=devices)
        path = write_tuning_report(out, replace(spec, tuned_gains=result.gains), result, held, res.rows)
    return result, res, held, path


def sysid(spec, out: str | Path, progress=print):
    """``quadarm sysid``: identify, write the Parquet files, ``sysid.json`` and ``out/SYSID.md``.

    Returns ``(params, summary, per_dof, base)`` DataFrames.
    """
    if not isinstance(spec, sysid_mod.SysidSpec):
        spec = sysid_mod.load_spec(spec)
    params, summary, per_dof, base, meta = sysid_mod.run_sysid(spec, out, progress)
    write_sysid_report(Path(out), spec, params, summary, per_dof, meta, base)
    return params, summary, per_dof, base
