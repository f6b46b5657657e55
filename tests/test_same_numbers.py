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

Tolerance, measured rather than guessed. float32 rows differ between code generations of XLA's CPU
backend (LLVM target features, FMA contraction, vector widths) and between CPU models, and a 10-s
closed loop with saturations, gates and a tendon limit amplifies last-bit differences. The rows of
this spec, on one 2-core AMD EPYC (AVX2, FMA, no AVX-512), jax 0.10.2, largest relative difference
over the 13 rows (all inside the working domain) per column:

=====================  ======================  =========================  ==============================
column                 default vs SSE4_2 [*]_  Intel-stored vs this AMD   float64 vs float64 with SSE4_2
=====================  ======================  =========================  ==============================
max_tau_a2_nm          8.2e-5                  8.5e-5                     4.3e-5
max_alpha2_rad         5.8e-5                  6.3e-5                     3.3e-5
max_tau_a1_nm          4.6e-5                  6.4e-5                     3.1e-5
max_yaw_deg            4.3e-5                  5.9e-5                     8.0e-6
mp_hat_final           2.7e-5                  9.7e-5                     8e-16
max_roll_deg           1.6e-5                  8.6e-5                     1.1e-5
rms_error_m            1.5e-5                  1.3e-5                     1.1e-5
max_swing_deg          1.8e-5                  1.5e-5                     1.9e-5
tendon_stretch_max     9e-7 m absolute         9e-7 m absolute            0
=====================  ======================  =========================  ==============================

.. [*] ``XLA_FLAGS=--xla_cpu_max_isa=SSE4_2``; ``--xla_cpu_max_isa=AVX2`` equals the default here
   bit for bit. Every other result column agrees to better than 3e-5 in every pair.

float64 does not help: under two code generations it differs by as much as float32 does (the
loop's switches amplify a last-bit difference of either precision), and its Monte-Carlo draws are
not float32's, so it cannot be compared with rows that were stored in float32. The stored rows
cannot be recomputed (they come from engines that no longer exist), so the test compares float32
with them at ``row_tolerance.RTOL`` = 2.5e-4 relative, 2.9x the largest spread measured (8.5e-5), with an absolute
floor per unit for metrics near zero or made of differences (``row_tolerance.FLOOR``). The margin is bounded from
above by what the test must still see: a change of 1e-3 (relative) in one tuned gain moves the tuned
row's metrics by at most 1.1e-4 (kp_pos[0]: rms_error_m), 5.1e-4 (kd_pos[0]: entry_max_error_m),
6.7e-4 (kp_att[0]: max_yaw_deg), 1.3e-4 (swing_damping[0]: max_yaw_deg), 6.0e-4 (k_coup:
max_tau_a2_nm), so at 2.5e-4 the changes of kd_pos, kp_att and k_coup fail it
(``test_a_changed_gain_fails`` changes kd_pos[0]) and one of kp_pos does not. Rows that left the
working domain amplify rounding further and are compared to 1e-2 relative. ``.ci/run`` runs this
module a second time under ``--xla_cpu_max_isa=SSE4_2``. ``python tests/same_numbers_spread.py``
remeasures the table on a machine.
"""

from pathlib import Path

import pandas as pd
import pytest

from mjx_quadarm.sweep import engine, program, spec

import row_tolerance
from row_tolerance import NOT_RESULTS  # noqa: F401  (tests/same_numbers_spread.py reads it here)

pytestmark = pytest.mark.numbers  # .ci/run reruns these under --xla_cpu_max_isa=SSE4_2

DATA = Path(__file__).parent / "data"
KEY = ["experiment", "controller", "mode", "estimator"]


def mismatches(before: pd.DataFrame, now: pd.DataFrame) -> list[str]:
    """The result cells of ``now`` that differ from ``before`` beyond the tolerance (``row_tolerance``)."""
    return row_tolerance.mismatches(before, now, KEY)


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("same") / "out"
    program._COMPILED.clear()
    return engine.sweep(spec.load(DATA / "same_numbers.toml"), out, progress=False)


def test_every_row_equals_the_stored_rows(result):
    before = pd.read_parquet(DATA / "same_numbers.parquet")
    assert len(result.rows) == len(before) == 13
    bad = mismatches(before, result.rows)
    assert not bad, "\n".join(bad[:20])


def test_a_changed_gain_fails(result, tmp_path):
    """The comparison can fail: the tuned gains' kd_pos[0] changed by 1e-3 (relative) moves the
    tuned row beyond the tolerance (the same compiled program: gains are row data)."""
    gains = (DATA / "tuned_gains.toml").read_text()
    old = "kd_pos = [5.13070011138916,"
    assert old in gains
    (tmp_path / "tuned_gains.toml").write_text(gains.replace(old, f"kd_pos = [{5.13070011138916 * 1.001!r},"))
    text = (DATA / "same_numbers.toml").read_text()
    (tmp_path / "same_numbers.toml").write_text(text)
    changed = engine.sweep(spec.load(tmp_path / "same_numbers.toml"), tmp_path / "out", progress=False)
    assert changed.n_programs == 0  # the fixture's compiled program, reused
    bad = mismatches(result.rows, changed.rows)
    assert bad, "a 1e-3 change of a gain went unnoticed"
    assert all("tuned" in b for b in bad), bad  # only the tuned row flies the changed gains


def test_one_program_served_every_row(result):
    """13 rows of 4 scenarios, 2 laws, 5 swing modes, tuned gains and the RLS (8 variants): one program."""
    rows = result.rows
    assert rows["scenario"].nunique() == 4
    assert rows["mode"].nunique() == 5
    assert rows[["controller", "mode", "estimator"]].drop_duplicates().shape[0] == 8
    assert result.n_programs == 1
