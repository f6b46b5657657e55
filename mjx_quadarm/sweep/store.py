"""The sweep folder: ``manifest.json`` (config hash, row and chunk counts, the normalized spec),
``spec.toml``, and the result rows as ``rows/chunk-NNNNN.parquet``; ``load_rows`` reads them back.

Safe against every interruption: files are written to a hidden temporary (a leading ``_``, which
pandas, pyarrow datasets and polars skip) in the same folder and renamed atomically; stale
temporaries are removed when a sweep starts; a chunk counts as finished only if its Parquet
footer reads and its rows and config hash are the plan's (``finished_chunks``), else it is moved
to ``rows/_bad/`` with a one-line warning and computed again. One process at a time holds the
folder (``lock``, an OS file lock released on any exit). A folder holding another spec's
results is refused (``check_out`` compares the folder's ``Manifest``: the store takes that
part of a spec, not the spec). Column units live in each Parquet field's metadata (``UNITS``).
"""

from __future__ import annotations

import contextlib
import fcntl
import importlib.metadata as md
import json
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import mujoco
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from mjx_quadarm import __version__
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.outdir import check_writable
from mjx_quadarm.core.provenance import git_commit

ROWS_DIR = "rows"
BAD_DIR = "_bad"  # under ROWS_DIR: chunk files that failed the check, kept for inspection
MANIFEST = "manifest.json"
LOCK = ".lock"
#: Units of the result columns, written into each Parquet field's metadata (key ``unit``; "1" for a
#: pure number). Metric names end in their unit (``_m``, ``_deg``, ``_s``, ``_pct``, ``_cm``);
#: inputs keep the SPEC's names (``m_p``, ``l_p``, ``speed``, ...) with the unit in the metadata.
UNITS = {"k_coup": "1", "m_p": "kg", "l_p": "m", "speed": "m/s", "accel": "m/s^2", "horizon_s": "s", "n_steps": "1",
         **{f"true_{k}": "kg" for k in ("m0", "m1", "m2", "mp")}, **{f"true_{k}": "m" for k in ("l1", "l2", "lp")},
         **{f"true_I{b}_{a}": "kg m^2" for b in range(3) for a in ("xx", "yy", "zz")},
         "rms_error_m": "m", "rms_swing_deg": "deg", "max_swing_deg": "deg", "max_swing_all_deg": "deg",
         "max_roll_deg": "deg", "max_pitch_deg": "deg", "max_yaw_deg": "deg", "settling_time_s": "s",
         "overshoot_pct": "%", "steady_state_error_cm": "cm", "tendon_stretch_max": "m", "slack_fraction": "1",
         "window_s": "s", "mp_hat_final": "kg", "mp_hat_min": "kg", "mp_hat_max": "kg", "rls_convergence_time_s": "s",
         "rls_convergence_time_effective_s": "s", "mp_effective_kg": "kg",
         "max_alpha2_rad": "rad", "max_tau_a1_nm": "N m", "max_tau_a2_nm": "N m",
         "status_time_s": "s", "gust_t_start_s": "s", "gust_heading_rad": "rad", "entry_max_swing_deg": "deg",
         "entry_max_error_m": "m", "wall_time_s": "s", "chunk_wall_time_s": "s"}
EXCLUDE_FROM_EQUALITY = ("wall_time_s", "chunk_wall_time_s")  # provenance that differs between identical runs


def chunk_path(out: Path, index: int) -> Path:
    return out / ROWS_DIR / f"chunk-{index:05d}.parquet"


def provenance(spec_hash: str, devices) -> dict:
    try:
        mjx_version = md.version("mujoco-mjx")
    except md.PackageNotFoundError:  # pragma: no cover
        mjx_version = "unknown"
    return {"config_hash": spec_hash, "package_version": __version__, "git_commit": git_commit(),
            "jax_version": jax.__version__, "mujoco_version": mujoco.__version__, "mjx_version": mjx_version,
            "device_kind": f"{devices[0].platform}:{devices[0].device_kind}", "n_devices": len(devices)}


class Manifest(NamedTuple):
    """What a sweep folder records of its spec (``manifest.json`` and ``spec.toml``), all the store
    needs of it: built from the spec by ``sweep.plan.manifest_of``."""

    config_hash: str  # of the normalized spec and the package version (``plan.spec_hash``)
    name: str
    n_rows: int
    n_chunks: int
    spec: dict  # the normalized spec
    source: str  # the spec's TOML text


def check_out(out: str | Path, manifest: Manifest):
    """Refuse an ``out`` folder that holds another spec's results; write the manifest otherwise."""
    out = Path(out)
    h = manifest.config_hash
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
    doc = {"config_hash": h, "name": manifest.name, "n_rows": manifest.n_rows, "n_chunks": manifest.n_chunks,
           "spec": manifest.spec}
    write_atomic_text(man, json.dumps(doc, indent=1))
    write_atomic_text(out / "spec.toml", manifest.source)


def _tmp_for(path: Path) -> Path:
    """A hidden temporary beside ``path`` (same folder, so the rename is atomic)."""
    return path.with_name(f"_{path.name}.{os.getpid()}.tmp")


def write_atomic_text(path: Path, text: str):
    tmp = _tmp_for(path)
    tmp.write_text(text)
    os.replace(tmp, path)


BOOLEAN_COLUMNS = ("settled", "rls_converged", "rls_converged_effective")  # null where not applicable


def write_chunk(df, path: Path):
    """Write a chunk's rows (units in the field metadata, ``UNITS``) through a hidden temporary.

    The yes/no metrics are written as nullable booleans whatever the chunk holds: a chunk whose rows
    all lack the estimator would otherwise type ``rls_converged_effective`` as Arrow's null type, and
    ``pandas.read_parquet(DIR/rows)`` then fails to merge the chunks' schemas (seen on the paper-size
    sweep: "Unsupported cast from bool to null")."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_for(path)
    df = df.astype({c: "boolean" for c in BOOLEAN_COLUMNS if c in df})
    table = pa.Table.from_pandas(df, preserve_index=False)
    fields = [f.with_metadata({b"unit": UNITS[f.name].encode()}) if f.name in UNITS else f for f in table.schema]
    table = table.cast(pa.schema(fields, metadata=table.schema.metadata))
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def remove_stale_temporaries(out: Path) -> int:
    """Remove temporaries left by an interrupted writer (call with the folder's lock held)."""
    n = 0
    for folder in (out, out / ROWS_DIR):
        if folder.is_dir():
            for f in set(folder.glob("_*.tmp")) | set(folder.glob("*.parquet.*.tmp")):  # (and the old names)
                f.unlink(missing_ok=True)
                n += 1
    return n


def finished_chunks(out: Path, chunks, h: str) -> set[int]:
    """Indices of the chunks whose files are complete: the footer reads, and the rows and config
    hash are the plan's. Any other chunk file is moved to ``rows/_bad/`` with a warning."""
    done = set()
    for c in chunks:
        path = chunk_path(out, c.index)
        if not path.exists():
            continue
        why = None
        try:
            if pq.ParquetFile(path).metadata.num_rows != len(c.rows):
                why = "row count"
            else:
                t = pq.read_table(path, columns=["row", "config_hash"])
                if set(t.column("config_hash").to_pylist()) != {h}:
                    why = "config hash"
                elif sorted(t.column("row").to_pylist()) != sorted(int(r) for r in c.rows):
                    why = "rows"
        except Exception as e:  # a truncated or foreign file: pyarrow raises several kinds
            why = f"unreadable ({type(e).__name__})"
        if why is None:
            done.add(c.index)
            continue
        bad = out / ROWS_DIR / BAD_DIR
        bad.mkdir(exist_ok=True)
        dest = bad / f"{path.name}.{time.strftime('%Y%m%d-%H%M%S')}.{os.getpid()}"
        os.replace(path, dest)
        print(f"quadarm: warning: {path} failed its check ({why}); moved to {dest} and computed again",
              file=sys.stderr, flush=True)
    return done


def load_rows(out: str | Path):
    """Every finished row of a sweep folder as one DataFrame, in spec order."""
    files = sorted((Path(out) / ROWS_DIR).glob("chunk-*.parquet"))
    if not files:
        return pd.DataFrame()
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True).sort_values("row").reset_index(drop=True)


# ---------------------------------------------------------------------------------------------- the folder
_HELD: dict = {}  # folder -> open lock file of this process


@contextlib.contextmanager
def lock(out: str | Path):
    """Hold ``out`` for this process (``fcntl.flock`` on ``out/.lock``, released on any exit, even
    ``kill -9``); another process gets ``SpecError("out: DIR is in use by pid N")`` at once.
    Re-entrant within a process."""
    out = check_writable(out)
    key = str(out.resolve())
    if key in _HELD:
        yield out
        return
    f = open(out / LOCK, "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.seek(0)
        pid = f.read().strip() or "?"
        f.close()
        raise SpecError(f"out: {out} is in use by pid {pid}") from None
    f.seek(0)
    f.truncate()
    f.write(str(os.getpid()))
    f.flush()
    _HELD[key] = f
    try:
        yield out
    finally:
        del _HELD[key]
        f.close()  # releases the lock
