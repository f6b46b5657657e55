"""A sweep spec expanded into its row table, one row per rollout (SPEC section 8)."""

from __future__ import annotations

import pandas as pd

from mjx_quadarm.control.laws import law_of
from mjx_quadarm.loop import scenarios as traj
from mjx_quadarm.loop.rollout import n_steps_for
from mjx_quadarm.sweep import design
from mjx_quadarm.sweep.spec import SweepSpec, TUNED_K, rows_of


def expand(spec: SweepSpec, dt: float = 1e-3):
    """One row per rollout (a DataFrame), in spec order, with its evaluation window and horizon."""
    rows = []
    for e in spec.experiments:
        tuned = spec.gains_for(e.name)
        for c, m, mp, lp, v, d, ki, r, k, s in rows_of(e):
            if k == TUNED_K:  # the tuned gains carry their own k_coup; NaN until they exist
                k = float(tuned.k_coup) if tuned is not None else float("nan")
            sp = traj.make_params(e.scenario, v, corner_radius=r)
            t0, t1 = (float(x) for x in traj.window(e.scenario, sp))
            if e.horizon_s is not None:
                t1 = min(t1, e.horizon_s)
            est = e.estimator if law_of(c).estimator else "none"
            rows.append({"experiment": e.name, "scenario": e.scenario.value, "controller": c, "mode": m.value,
                         "k_coup": k, "m_p": mp, "l_p": lp, "speed": float(sp.speed), "accel": float(sp.accel),
                         "seed": s, "model": e.model, "estimator": est,
                         "rls_acceleration": e.estimator_acceleration if est == "rls" else "",
                         **design.columns(d), "ki_pos": ki, "corner_radius": float(sp.corner_radius),
                         "window_start_s": t0, "horizon_s": t1,
                         "n_steps": n_steps_for(t1, dt)})
    df = pd.DataFrame(rows)
    df.insert(0, "row", range(len(df)))
    return df
