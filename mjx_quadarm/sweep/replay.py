"""One row of a sweep folder flown again with its time series recorded (``quadarm render DIR --row N``).

The folder's own spec (``spec.toml``) is expanded into its row table and the row's inputs are built
as the sweep builds them (``program.row_inputs``): its Monte-Carlo vehicle, sensor noise and gust
(keys from the base seed and the row's seed), its gains, design and controller model. The row is then
flown by the sweep's own one-vehicle functions (``program.Program.vehicle`` and the closed loop's
``Loop.run``) from the start to its horizon, a sample kept every ``one_run.RECORD_EVERY`` steps,
and its metrics are recomputed from that flight (``metrics.finalize``) beside the stored ones: a
replay is the row's flight when they agree (``metrics_agree``). The result is a ``quadarm run``
folder (``metrics.parquet``: the stored row with the replay's metrics as ``replay_*`` columns;
``timeseries.parquet``), which ``analysis.render`` draws like any other.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pandas as pd

from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.numerics import precise
from mjx_quadarm.core.provenance import write_parquet_atomic
from mjx_quadarm.loop.closed_loop import sample_observer
from mjx_quadarm.sweep import program as P
from mjx_quadarm.sweep.loading import load_inputs
from mjx_quadarm.sweep.one_run import RECORD_EVERY, timeseries_frame, write_plant_file
from mjx_quadarm.sweep.plan import spec_hash
from mjx_quadarm.sweep.rows import expand
from mjx_quadarm.sweep.spec import load
from mjx_quadarm.sweep.store import load_rows

#: Metrics compared between the stored row and its replay (``metrics_agree``).
COMPARED = ("rms_error_m", "max_swing_deg", "rms_swing_deg", "max_alpha2_rad")


def replay_row(folder: str | Path, row: int, out: str | Path) -> Path:
    """Fly row ``row`` of the sweep folder ``folder`` again into the run folder ``out`` (returned).

    ``SpecError`` naming ``dir`` or ``row`` for a folder that is not a sweep's or a row it lacks."""
    folder = Path(folder)
    source = folder / "spec.toml"
    if not source.is_file():
        raise SpecError(f"dir: {folder} is not a sweep folder (no spec.toml)")
    try:
        stored = load_rows(folder)
    except (OSError, ValueError) as e:
        raise SpecError(f"dir: {folder}'s rows do not read ({str(e).splitlines()[0]})") from None
    if stored.empty:
        raise SpecError(f"dir: {folder} has no computed rows yet")
    if isinstance(row, bool) or not isinstance(row, (int, np.integer)) or row not in set(stored["row"]):
        raise SpecError(f"row: {row!r} is not a computed row of {folder} ({len(stored)} rows, "
                        f"numbered {int(stored['row'].min())}..{int(stored['row'].max())})")
    try:
        spec = load_inputs(load(source))
    except SpecError as e:
        raise SpecError(f"dir: {folder}'s spec.toml does not load from here ({e})") from None
    table = expand(spec)
    r = table[table["row"] == row]
    inp = P.row_inputs(r, spec.tuned_gains, spec.sysid_models, experiment_gains=spec.experiment_gains)
    one = jax.tree_util.tree_map(lambda x: x[0], inp)
    mc = P.monte_carlo(spec)
    n_active = int(r["n_steps"].iloc[0])
    n = n_active + (-n_active) % RECORD_EVERY
    fly = _flight(spec, n)
    with precise():
        carry_metrics, samples, true_v, draw = jax.device_get(fly(mc, one))
    expand_one = lambda t: jax.tree_util.tree_map(lambda x: np.asarray(x)[None], t)  # noqa: E731
    again = P.finalize_rows(r, expand_one(carry_metrics), expand_one(true_v), expand_one(draw), spec)[0]
    kept = stored[stored["row"] == row].iloc[0].to_dict()
    kept.update({"plant": str(spec.plant), "replayed_from": str(folder),
                 **{f"replay_{k}": again[k] for k in COMPARED if k in again}})
    ts = timeseries_frame(samples)
    out = Path(out)
    write_parquet_atomic(pd.DataFrame([kept]), out / "metrics.parquet")
    write_parquet_atomic(ts.iloc[: n_active // RECORD_EVERY + 1], out / "timeseries.parquet")
    write_plant_file(out, str(spec.plant), source)  # what draws it again builds the plant from it
    return out


_FLIGHTS: dict = {}  # jitted replays of this process, by spec and length: rows of one folder share them


def _flight(spec, n: int):
    """``fly(mc, inp) -> (metrics carry, samples, true vehicle, gust draw)`` of one row for ``n`` steps."""
    key = (spec_hash(spec), n)
    if key not in _FLIGHTS:
        prog = P.Program(P.plant_for(spec), spec.noise_on, spec.gust_on, design_on=spec.design_on)

        def fly(mc, inp):
            pp, model, extras, v = prog.vehicle(mc, inp)
            carry, samples = prog.loop.run(pp, model, inp.row, extras, n, observe=sample_observer(prog.plant, pp),
                                           every=RECORD_EVERY)
            return carry.metrics, samples, v.true, v.gust_draw

        _FLIGHTS[key] = jax.jit(fly)
    return _FLIGHTS[key]


def metrics_agree(run_folder: str | Path, rtol: float = 1e-3) -> dict[str, tuple[float, float]]:
    """The compared metrics of a replayed run folder whose replay differs from the stored row by more
    than ``rtol`` (relative): ``{metric: (stored, replayed)}``; empty when the replay is the row's flight."""
    m = pd.read_parquet(Path(run_folder) / "metrics.parquet").iloc[0]
    bad = {}
    for k in COMPARED:
        if f"replay_{k}" in m and k in m:
            a, b = float(m[k]), float(m[f"replay_{k}"])
            if not (np.isclose(a, b, rtol=rtol, atol=1e-9) or (np.isnan(a) and np.isnan(b))):
                bad[k] = (a, b)
    return bad

