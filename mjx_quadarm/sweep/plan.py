"""The chunk plan of a sweep: its rows split, longest horizons first, into chunks that mix
experiments, scenarios and controllers (one program serves them all). Depends only on the spec,
so a rerun computes exactly the chunks whose files are missing. The spec's identity in its folder
(``manifest_of``, ``spec_hash``) is made here, the one place that turns a spec into what the store
records (``store.Manifest``)."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from mjx_quadarm import __version__
from mjx_quadarm.core.provenance import config_hash
from mjx_quadarm.sweep.rows import expand
from mjx_quadarm.sweep.spec import SweepSpec
from mjx_quadarm.sweep.store import Manifest, check_out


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


def spec_hash(spec: SweepSpec) -> str:
    """The config hash of a spec's rows: its normalized form and the package version."""
    return config_hash({"spec": spec.normalized(), "package_version": __version__})


def manifest_of(spec: SweepSpec, rows=None) -> Manifest:
    """What the sweep folder records of ``spec`` (``rows``: its expanded rows, if already made)."""
    rows = expand(spec) if rows is None else rows
    return Manifest(spec_hash(spec), spec.name, len(rows), len(plan_chunks(rows, spec.chunk_size)),
                    spec.normalized(), spec.source)


def check_out_for(spec: SweepSpec, out: str | Path, rows=None):
    """Refuse ``out`` if it holds another spec's results, else write its manifest; return the rows."""
    rows = expand(spec) if rows is None else rows
    check_out(out, manifest_of(spec, rows))
    return rows
