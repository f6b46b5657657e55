"""results/paper_gpu's rows (one H200) against results/paper's (2 CPU cores): the figures of README.md.

Run from the repository root: ``python results/paper_gpu/compare_rows.py``. The row tolerance is the
tests' (tests/row_tolerance.py: float32 spread measured between CPU code generations)."""

import sys

import numpy as np
import pandas as pd

sys.path.insert(0, "tests")
import row_tolerance  # noqa: E402

KEY = ["experiment", "scenario", "controller", "mode", "k_coup", "m_p", "l_p", "speed", "accel", "seed", "estimator"]
cpu = pd.read_parquet("results/paper/rows").sort_values(KEY).reset_index(drop=True)
gpu = pd.read_parquet("results/paper_gpu/rows").sort_values(KEY).reset_index(drop=True)
assert (cpu[KEY].to_numpy() == gpu[KEY].to_numpy()).all()
drawn = [c for c in cpu.columns if c.startswith("true_")]
off = np.zeros(len(cpu), bool)
for c in drawn:
    off |= cpu[c].to_numpy() != gpu[c].to_numpy()
rel_drawn = max(np.max(np.abs(cpu[c] - gpu[c]) / np.abs(cpu[c])) for c in drawn)
print(f"rows {len(cpu)}; status differs in {(cpu.status != gpu.status).sum()}; "
      f"drawn parameters differ in {off.sum()} rows (at most {rel_drawn:.1e} relative)")
bad = row_tolerance.mismatches(cpu, gpu, KEY)
n_cells = len(cpu) * len([c for c in cpu.columns if c not in row_tolerance.NOT_RESULTS])
rows_bad = cpu[KEY].astype(str).agg(", ".join, axis=1).isin({b[1:].split(")")[0] for b in bad}).to_numpy()
inside = (cpu.status == "ok").to_numpy()
print(f"cells beyond the CPU-to-CPU tolerance: {len(bad)} of {n_cells}, in {rows_bad.sum()} rows "
      f"({(rows_bad & inside).sum()} of {inside.sum()} inside the domain, {(rows_bad & ~inside).sum()} of "
      f"{(~inside).sum()} outside; {(rows_bad & ~off).sum()} of {(~off).sum()} rows with bit-equal draws)")
both = inside & (gpu.status == "ok").to_numpy()
print("| column | median | 99th percentile | max |  (relative difference, rows inside the domain)")
for c in ["rms_error_m", "max_swing_deg", "settling_time_s", "max_yaw_deg", "max_tau_a1_nm", "tendon_stretch_max"]:
    a, b = cpu[c].to_numpy(float)[both], gpu[c].to_numpy(float)[both]
    m = np.isfinite(a) & np.isfinite(b) & (a != 0)
    r = np.abs(a[m] - b[m]) / np.abs(a[m])
    print(f"| {c} | {np.median(r):.1e} | {np.quantile(r, 0.99):.1e} | {r.max():.1e} |")
