"""Candidate gains flown through the sweep's program, compared in pairs: the tuner's Pareto front.

``evaluate(spec, candidates, rows)`` flies every candidate (pd, Table 4's mcg gains at several
``k_coup``, tuned gains of each loss weighting) on the same (scenario, point, Monte-Carlo vehicle)
pairs with the sweep's one compiled program (``sweep.program``: the sweep's plant, sensor noise
and gust), so a candidate's row and Table 4's row of a pair differ only in the gains.

``paired(df, a, b)`` compares two candidates over their common pairs: mean rms tracking error,
mean max swing, how many pairs each lowers, working-domain exits and divergences. ``dominates``
is the acceptance of a tuning: both means lower and no more domain exits or divergences.
``select`` picks the weighting of a front on *validation* pairs (the training points on the
training's Monte-Carlo vehicles), never on the held-out pairs it is then judged on.
"""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

import jax
import numpy as np
import pandas as pd

from mjx_quadarm.control.laws import SwingMode
from mjx_quadarm.sweep import program as P
from mjx_quadarm.sweep.rows import expand
from mjx_quadarm.sweep.spec import Experiment, SweepSpec

PAIR = ["scenario", "m_p", "l_p", "speed", "seed"]
TABLE4 = "table4"  # the candidate name of Table 4's mcg gains at k_coup 1 (the baseline)


class Candidate(NamedTuple):
    """One controller to fly: ``controller`` (pd, mcg or tuned), its swing ``mode``, ``k_coup``
    (mcg) and ``gains`` (tuned: ``MCGGains``), ``kind`` (pd, table4 or tuned) and the tuned
    loss weighting's swing weight (NaN otherwise)."""

    name: str
    controller: str
    mode: str
    k_coup: float
    gains: object = None
    kind: str = "table4"
    swing_weight: float = float("nan")


def baselines(mode: str, k_values=(0.0, 0.25, 0.5, 0.75, 1.0), with_pd: bool = True) -> list[Candidate]:
    """pd and Table 4's mcg gains at each ``k_coup`` (the one at 1 named ``TABLE4``)."""
    out = [Candidate("pd", "pd", "none", 0.0, kind="pd")] if with_pd else []
    for k in k_values:
        out.append(Candidate(TABLE4 if k == 1.0 else f"table4_k{k:g}", "mcg", mode, float(k)))
    return out


def tuned(name: str, gains, mode: str, swing_weight: float) -> Candidate:
    return Candidate(name, "tuned", mode, float(np.asarray(gains.k_coup)), gains, "tuned", float(swing_weight))


def pair_rows(spec: SweepSpec, scenario, points, seeds, name: str = "validation"):
    """Rows (``spec.expand``'s columns) of one scenario at ``points`` x ``seeds``."""
    e = Experiment(name, scenario, (("mcg", SwingMode.COOP),), tuple(points), (1.0,), tuple(seeds))
    return expand(replace(spec, experiments=(e,), tune=None))


def heldout_pairs(spec: SweepSpec):
    """The (scenario, point, seed) pairs of the spec's ``tuned`` rows: what a tuning is judged on."""
    rows = expand(spec)
    rows = rows[rows["controller"] == "tuned"]
    return rows.drop_duplicates(subset=["experiment"] + PAIR).reset_index(drop=True)


def evaluate(spec: SweepSpec, candidates: list[Candidate], pairs, base_seed: int | None = None,
             devices=None) -> pd.DataFrame:
    """Every candidate on every pair (``pairs``: ``expand``-style rows): one result row each, with
    the sweep's metrics and a ``candidate`` column. ``base_seed``: the Monte-Carlo draws (default
    the sweep's)."""
    devices = devices or jax.local_devices()
    tables, inputs = [], []
    for c in candidates:
        r = pairs.copy()
        r["controller"], r["mode"], r["k_coup"] = c.controller, c.mode, c.k_coup
        r["estimator"], r["rls_acceleration"] = "none", ""
        r["candidate"], r["kind"], r["swing_weight"] = c.name, c.kind, c.swing_weight
        tables.append(r)
        inputs.append(P.row_inputs(r, tuned_gains=c.gains))
    rows = pd.concat(tables, ignore_index=True)
    inp = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *inputs)
    run_spec = spec if base_seed is None else replace(spec, base_seed=int(base_seed))
    want = spec.chunk_size  # every call at the spec's batch: one compiled program for all of them
    if devices[0].platform == "cpu":
        want = min(want, P.CPU_MAX_BATCH * len(devices))
    budget = spec.memory_budget_mb * 2**20 if spec.memory_budget_mb > 0 else P.device_memory_budget(devices)
    comp = P.compile_program(P.plant_for(spec), spec, P.take(inp, 0, 1), devices, want, budget)
    mc = P.monte_carlo(run_spec)
    metrics, true_v, draw = P.run_all(comp, mc, inp)
    out = pd.DataFrame(P.finalize_rows(rows, metrics, true_v, draw, run_spec))
    keep = ["experiment", "candidate", "kind", "swing_weight", "controller", "mode", "k_coup"] + PAIR
    return pd.concat([rows[keep].reset_index(drop=True), out], axis=1)


class Paired(NamedTuple):
    """``b`` against ``a`` over their common pairs (neither diverged for the means)."""

    n_pairs: int
    rms_a: float  # mean rms tracking error [m]
    rms_b: float
    swing_a: float  # mean max swing [deg]
    swing_b: float
    rms_lower: int  # pairs where b's rms error is lower
    swing_lower: int
    left_a: int  # pairs that left the working domain
    left_b: int
    diverged_a: int
    diverged_b: int

    @property
    def rms_change(self) -> float:
        return (self.rms_b - self.rms_a) / self.rms_a

    @property
    def swing_change(self) -> float:
        return (self.swing_b - self.swing_a) / self.swing_a

    @property
    def dominates(self) -> bool:
        """Both means lower, no more domain exits and no more divergences than ``a``."""
        return (self.rms_b < self.rms_a and self.swing_b < self.swing_a and self.left_b <= self.left_a
                and self.diverged_b <= self.diverged_a)


def paired(df: pd.DataFrame, a: str, b: str) -> Paired:
    key = ["experiment"] + PAIR
    m = df[df["candidate"] == a].merge(df[df["candidate"] == b], on=key, suffixes=("_a", "_b"))
    fin = (m["status_a"] != "diverged") & (m["status_b"] != "diverged")
    f = m[fin]
    mean = lambda c: float(f[c].mean()) if len(f) else float("nan")  # noqa: E731
    return Paired(len(m), mean("rms_error_m_a"), mean("rms_error_m_b"), mean("max_swing_deg_a"),
                  mean("max_swing_deg_b"), int((f["rms_error_m_b"] < f["rms_error_m_a"]).sum()),
                  int((f["max_swing_deg_b"] < f["max_swing_deg_a"]).sum()),
                  int((m["status_a"] == "left_domain").sum()), int((m["status_b"] == "left_domain").sum()),
                  int((m["status_a"] == "diverged").sum()), int((m["status_b"] == "diverged").sum()))


def score(p: Paired) -> float:
    """The smaller of the two relative improvements (positive: both better), ``-inf`` with more
    domain exits or divergences: what ``select`` maximizes."""
    if p.left_b > p.left_a or p.diverged_b > p.diverged_a or not np.isfinite(p.rms_b + p.swing_b):
        return -np.inf
    return float(min(-p.rms_change, -p.swing_change))


def select(validation: pd.DataFrame, names: list[str]) -> tuple[int, list[Paired]]:
    """The index of the weighting whose gains improve most on Table 4 by ``score`` on the
    validation pairs (dominating it where any does), and every weighting's comparison."""
    comps = [paired(validation, TABLE4, n) for n in names]
    return int(np.argmax([score(p) for p in comps])), comps
