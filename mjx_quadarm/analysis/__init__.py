"""Analysis of sweep results: Tables 5-9 beside the paper, robustness heatmaps, the report.

``load(DIR)`` reads a sweep folder (rows and manifest); ``tables.build_tables`` rebuilds the
paper's tables; ``plots`` draws the heatmaps and distributions; ``report.write_report`` writes
``DIR/REPORT.md``. The CLI: ``quadarm tables``, ``quadarm heatmaps``, ``quadarm report``.
"""

from __future__ import annotations

import json
from pathlib import Path


def load(out: str | Path):
    """``(rows, manifest)`` of a sweep folder; ``ValueError`` naming the folder if it holds no rows."""
    from mjx_quadarm.sweep.store import MANIFEST, load_rows

    out = Path(out)
    rows = load_rows(out)
    if rows.empty:
        raise ValueError(f"dir: {out} holds no sweep rows (expected {out}/rows/chunk-*.parquet)")
    man = out / MANIFEST
    manifest = json.loads(man.read_text()) if man.exists() else None
    return rows, manifest
