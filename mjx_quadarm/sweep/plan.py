"""The chunk plan of a sweep: its rows split, longest horizons first, into chunks that mix
experiments, scenarios and controllers (one program serves them all). Depends only on the spec,
so a rerun computes exactly the chunks whose files are missing."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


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
