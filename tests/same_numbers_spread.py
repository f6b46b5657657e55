"""Measure how far the same-numbers rows move between XLA CPU code generations on this machine.

    python tests/same_numbers_spread.py [OUT_DIR]

Runs ``tests/data/same_numbers.toml`` (float32) in a fresh process per code generation (default
flags, ``--xla_cpu_max_isa=AVX2``, ``--xla_cpu_max_isa=SSE4_2``) and float64 under the default and
SSE4_2, then prints, per result column, the largest relative difference between pairs, inside and
outside the working domain, beside the stored rows. tests/test_same_numbers.py's tolerance is taken
from this table (its docstring holds the last measurement).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).parent
RUNS = {"default": ("", False), "avx2": ("--xla_cpu_max_isa=AVX2", False), "sse42": ("--xla_cpu_max_isa=SSE4_2", False),
        "f64": ("", True), "f64_sse42": ("--xla_cpu_max_isa=SSE4_2", True)}
PAIRS = [("default", "avx2"), ("default", "sse42"), ("stored", "default"), ("f64", "f64_sse42")]
ONE = """import sys, jax
from mjx_quadarm.sweep import engine, spec
with jax.enable_x64(sys.argv[3] == "1"):
    engine.sweep(spec.load(sys.argv[1]), sys.argv[2], progress=False).rows.to_parquet(sys.argv[2] + ".parquet")
"""


def main(out: Path):
    sys.path.insert(0, str(HERE))
    from test_same_numbers import KEY, NOT_RESULTS

    out.mkdir(parents=True, exist_ok=True)
    rows = {"stored": pd.read_parquet(HERE / "data" / "same_numbers.parquet")}
    for tag, (flag, x64) in RUNS.items():
        env = {**os.environ, "XLA_FLAGS": f"--xla_cpu_multi_thread_eigen=false {flag}".strip(), "QUADARM_CACHE_DIR": ""}
        subprocess.run([sys.executable, "-c", ONE, str(HERE / "data" / "same_numbers.toml"), str(out / tag),
                        "1" if x64 else "0"], env=env, check=True)
        rows[tag] = pd.read_parquet(out / f"{tag}.parquet")
    rows = {k: v.sort_values(KEY).reset_index(drop=True) for k, v in rows.items()}
    table = {}
    for a, b in PAIRS:
        A, B = rows[a], rows[b]
        inside = (A["status"] == "ok").to_numpy()
        for c in A.columns:
            if c in NOT_RESULTS or not pd.api.types.is_numeric_dtype(A[c]) or pd.api.types.is_bool_dtype(A[c]):
                continue
            x, y = A[c].to_numpy(float), B[c].to_numpy(float)
            same = (np.isnan(x) & np.isnan(y)) | (x == y)
            rel = np.where(same, 0.0, np.abs(x - y) / np.maximum(np.maximum(np.abs(x), np.abs(y)), 1e-300))
            for where, m in (("in", inside), ("out", ~inside)):
                if m.any():
                    table.setdefault(c, {})[f"{a} vs {b} ({where})"] = rel[m].max()
    df = pd.DataFrame(table).T
    df = df.loc[(df.fillna(0) > 0).any(axis=1)]
    print(df.to_string(float_format=lambda v: f"{v:.1e}"))
    df.to_csv(out / "spread.csv")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "out/spread"))
