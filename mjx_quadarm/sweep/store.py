"""The sweep folder: ``manifest.json`` (config hash, row and chunk counts, the normalized spec),
``spec.toml``, and the result rows as ``rows/chunk-NNNNN.parquet``, each written through an atomic
rename; ``load_rows`` reads them back. A folder holding another spec's results is refused."""

from __future__ import annotations

import importlib.metadata as md
import json
import os
from pathlib import Path

import jax
import mujoco
import pandas as pd

from .. import __version__
from ..errors import SpecError
from ..io import config_hash, git_commit
from .plan import plan_chunks
from .spec import SweepSpec, expand

ROWS_DIR = "rows"
MANIFEST = "manifest.json"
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


def spec_hash(spec: SweepSpec) -> str:
    return config_hash({"spec": spec.normalized(), "package_version": __version__})


def check_out_for(spec: SweepSpec, out: str | Path, _rows=None):
    """Refuse ``out`` if it holds another spec's results, else write its manifest; return the rows."""
    rows = expand(spec) if _rows is None else _rows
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


def write_chunk(df, path: Path):
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    df.to_parquet(tmp, index=False)
    os.replace(tmp, path)


def load_rows(out: str | Path):
    """Every finished row of a sweep folder as one DataFrame, in spec order."""
    files = sorted((Path(out) / ROWS_DIR).glob("chunk-*.parquet"))
    if not files:
        return pd.DataFrame()
    return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True).sort_values("row").reset_index(drop=True)
