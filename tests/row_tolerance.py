"""Rows that must agree to float32 rounding: one comparison, its tolerance measured, not guessed.

Used by the tests that compare sweep rows computed two ways: with stored rows
(``test_same_numbers.py``), on 1 and 4 CPU devices (``test_sweep.py``), by 1 and 2 processes
(``test_multihost.py``). float32 rows are not bit-for-bit functions of their inputs: XLA's CPU
backend vectorizes across the batch, so a row's last bits depend on its lane (its position in
the batch) and on the code generation (LLVM target features, FMA contraction, vector widths).
Measured on this project's loop: two identical mcg/coop rows side by side in one batch of 2 differ
by 4.6e-7 relative in ``max_yaw_deg`` and 4.3e-7 in ``max_swing_deg``; a 10-s closed loop with
saturations, gates and a tendon limit amplifies such differences to the spread in the table of
``test_same_numbers.py`` (8.5e-5 at most across code generations and CPU models). The relative
tolerance ``RTOL`` is 2.9x that spread; below it an absolute floor per unit (``FLOOR``: metrics
near zero or made of differences, a stretch of ~1e-5 m) and, for columns that count steps,
one step (``STEP_COLUMNS``). Rows outside the working domain amplify rounding further
(``RTOL_OUTSIDE_DOMAIN``). A change of 1e-3 in one gain fails the comparison
(``test_same_numbers.test_a_changed_gain_fails``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

RTOL = 2.5e-4  # 2.9x the largest spread measured across code generations and CPUs (test_same_numbers)
RTOL_OUTSIDE_DOMAIN = 1e-2
FLOOR = {"tendon_stretch_max": 2e-6, "_deg": 1e-4, "_m": 1e-6, "mp_hat": 1e-5, "_s": 1e-3, "_pct": 1e-3,
         "_cm": 1e-4}  # absolute floors by column name, suffix or prefix (units in the column names)
FLOOR_OUTSIDE_DOMAIN = {"tendon_stretch_max": 2e-5}
STEP_COLUMNS = {"slack_fraction": "n_steps"}  # a fraction of a row's steps: one step is 1 / n_steps
NOT_RESULTS = {"baseline", "row", "wall_time_s", "chunk_wall_time_s", "chunk", "git_commit", "config_hash",
               "package_version", "jax_version", "mujoco_version", "mjx_version", "device_kind", "n_devices"}


def floor(column: str) -> float:
    """The absolute floor of a result column, by its name, prefix or suffix (0 when none applies)."""
    for key, v in FLOOR.items():
        if column == key or column.startswith(key) or column.endswith(key):
            return v
    return 0.0


def close(a, b, rtol, floor_) -> np.ndarray:
    """Elementwise: equal, both NaN, or within ``max(rtol * max(|a|, |b|), floor_)``."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    both_nan = np.isnan(a) & np.isnan(b)
    tol = np.maximum(rtol * np.maximum(np.abs(a), np.abs(b)), floor_)
    return both_nan | (np.abs(a - b) <= tol) | (a == b)


def mismatches(before: pd.DataFrame, now: pd.DataFrame, key: list[str], not_results=NOT_RESULTS) -> list[str]:
    """The result cells of ``now`` that differ from ``before`` beyond the tolerance, one line each.

    Rows are matched on ``key`` (unique per row); the status of ``before`` picks the tolerance."""
    before = before.sort_values(key).reset_index(drop=True)
    now = now.sort_values(key).reset_index(drop=True)
    assert len(now) == len(before), (len(now), len(before))
    assert (now[key].to_numpy() == before[key].to_numpy()).all()
    cols = [c for c in before.columns if c not in not_results]
    assert set(cols) <= set(now.columns), set(cols) - set(now.columns)
    inside = (before["status"] == "ok").to_numpy()
    rtol = np.where(inside, RTOL, RTOL_OUTSIDE_DOMAIN)
    bad = []
    for c in cols:
        a, b = before[c], now[c]
        if pd.api.types.is_numeric_dtype(a) and not pd.api.types.is_bool_dtype(a):
            fl = np.where(inside, floor(c), FLOOR_OUTSIDE_DOMAIN.get(c, floor(c)))
            if c in STEP_COLUMNS:
                fl = np.maximum(fl, 1.0 / before[STEP_COLUMNS[c]].to_numpy(float))
            ok = close(a, b, rtol, fl)
        else:
            ok = ((a.isna() & b.isna()) | (a.astype(object) == b.astype(object)).fillna(False)).to_numpy(bool)
        for i in np.flatnonzero(~ok):
            label = ", ".join(str(before[k][i]) for k in key)
            bad.append(f"({label}) {c}: {a[i]!r} before, {b[i]!r} now")
    return bad
