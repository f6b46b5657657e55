"""The one-program engine reproduces stored rows (``tests/data/same_numbers.parquet``).

The stored rows of ``tests/data/same_numbers.toml`` come from two baselines (column ``baseline``):

- ``e098573``, the engine before the one-program engine (one compiled program per scenario,
  controller and mode, each row in a batch of one), for the square and brake experiments. Their
  ``mcg/wls`` rows are that engine's ``mcg/coop`` (the literal eq. 31 on all eight columns with one
  shaping scale), so these rows also show that ``wls`` is the first implementation's ``coop``;
- ``arm-channel``, computed when the mcg law gained its arm channel and the scenarios the
  figure-8's speed ramp and the step's 5-s maneuver (SPEC 5-6), for the fig8 and step experiments
  (their earlier rows flew other references).

Columns the old engine did not have (inputs and metrics added since) hold this commit's values in the
old rows. Today's engine computes all 13 rows in one program. Rows are matched on (experiment, controller,
mode, estimator).

Tolerance. 1e-5 relative cannot hold in float32 even between the old engine and itself: given
the same rows in batches of two instead of one, it moved the brake row's ``max_swing_deg`` by
2.4e-5 relative, its ``rms_error_m`` by 1.7e-5, its ``max_roll_deg`` by 1.8e-5 deg (2.1e-4
relative of 0.083 deg) and its ``tendon_stretch_max`` by 5.4e-7 m (3.9 % of 1.4e-5 m; a
difference of two lengths near l_p). So rows in the working domain are compared to 5e-5
relative, with an absolute floor per unit for metrics near zero or made of differences; the
measured differences of the one-program engine are 1e-6 to 2e-5 relative (docs/architecture.md).
Rows that left the working domain amplify rounding further and are compared to 1e-2 relative and
a 2e-5 m stretch floor.
"""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mjx_quadarm.sweep import engine, program, spec

DATA = Path(__file__).parent / "data"
RTOL = 5e-5
RTOL_OUTSIDE_DOMAIN = 1e-2
FLOOR = {"tendon_stretch_max": 2e-6, "_deg": 1e-4, "_m": 1e-6, "mp_hat": 1e-5, "_s": 1e-3, "_pct": 1e-3,
         "_cm": 1e-4}  # absolute floors by column name, suffix or prefix (units in the column names)
FLOOR_OUTSIDE_DOMAIN = {"tendon_stretch_max": 2e-5}
KEY = ["experiment", "controller", "mode", "estimator"]
NOT_RESULTS = {"baseline", "row", "wall_time_s", "chunk_wall_time_s", "chunk", "git_commit", "config_hash", "package_version",
               "jax_version", "mujoco_version", "mjx_version", "device_kind", "n_devices"}


def _floor(column: str) -> float:
    for key, v in FLOOR.items():
        if column == key or column.startswith(key) or column.endswith(key):
            return v
    return 0.0


def _close(a, b, rtol, floor) -> np.ndarray:
    a, b = np.asarray(a, float), np.asarray(b, float)
    both_nan = np.isnan(a) & np.isnan(b)
    tol = np.maximum(rtol * np.maximum(np.abs(a), np.abs(b)), floor)
    return both_nan | (np.abs(a - b) <= tol) | (a == b)


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("same") / "out"
    program._COMPILED.clear()
    return engine.sweep(spec.load(DATA / "same_numbers.toml"), out, progress=False)


def test_every_row_equals_the_stored_rows(result):
    before = pd.read_parquet(DATA / "same_numbers.parquet").sort_values(KEY).reset_index(drop=True)
    now = result.rows.sort_values(KEY).reset_index(drop=True)
    assert len(now) == len(before) == 13
    assert (now[KEY].to_numpy() == before[KEY].to_numpy()).all()
    cols = [c for c in before.columns if c not in NOT_RESULTS]
    assert set(cols) <= set(now.columns), set(cols) - set(now.columns)
    rtol = np.where(before["status"] == "ok", RTOL, RTOL_OUTSIDE_DOMAIN)
    bad = []
    for c in cols:
        a, b = before[c], now[c]
        if pd.api.types.is_numeric_dtype(a) and not pd.api.types.is_bool_dtype(a):
            floor = np.where(before["status"] == "ok", _floor(c), FLOOR_OUTSIDE_DOMAIN.get(c, _floor(c)))
            ok = _close(a, b, rtol, floor)
        else:
            ok = ((a.isna() & b.isna()) | (a.astype(object) == b.astype(object)).fillna(False)).to_numpy(bool)
        for i in np.flatnonzero(~ok):
            bad.append(f"({before['baseline'][i]}: {before['experiment'][i]}, {before['controller'][i]}/"
                       f"{before['mode'][i]}) {c}: {a[i]!r} before, {b[i]!r} now")
    assert not bad, "\n".join(bad[:20])


def test_one_program_served_every_row(result):
    """13 rows of 4 scenarios, 2 laws, 5 swing modes, tuned gains and the RLS (8 variants): one program."""
    rows = result.rows
    assert rows["scenario"].nunique() == 4
    assert rows["mode"].nunique() == 5
    assert rows[["controller", "mode", "estimator"]].drop_duplicates().shape[0] == 8
    assert result.n_programs == 1
