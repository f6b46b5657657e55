"""``DIR/TUNING.md``: what ``quadarm tune`` did and whether the tuned gains beat Table 4 on held-out rollouts.

Two held-out measures, both on the sweep's own Monte-Carlo vehicles (``sweep.base_seed``, not the
training's ``tune.base_seed``) and on the sweep's plant:

- the tuning loss itself (forward only, no sensor noise, over the training time span), Table 4's
  mcg gains at ``k_coup = 1`` against the tuned gains, paired by vehicle;
- the sweep's metrics (rms tracking error, max swing, status) of the ``tuned`` rows against the
  same experiment's ``mcg/<mode>`` rows at ``k_coup = 1`` (and ``pd`` where present), with the
  spec's sensor noise and gusts, paired by (point, seed).

Cells are means with 95 % Student-t intervals (``tables.cell``); changes are
``100 (tuned - baseline) / baseline`` (negative: the tuned gains are better).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from .tables import K_COUP_TABLE, cell, markdown_lines, mean_ci_text

GAIN_FIELDS = ("kp_pos", "kd_pos", "kp_att", "kd_att", "kp_arm", "kd_arm", "swing_stiffness", "swing_damping",
               "k_coup")
POINT = ["m_p", "l_p", "speed"]


def _vec(x) -> str:
    a = np.atleast_1d(np.asarray(x, float))
    return ", ".join(f"{v:.4g}" for v in a)


def _change(base: float, new: float) -> float:
    return 100.0 * (new - base) / base if base and np.isfinite(base) else float("nan")


def gains_table(initial, tuned) -> pd.DataFrame:
    from mjx_quadarm.controllers import mcg_gains

    t4 = mcg_gains(K_COUP_TABLE)
    return pd.DataFrame([{"gain": k, "Table 4": _vec(getattr(t4, k)), "start (projected)": _vec(getattr(initial, k)),
                          "tuned": _vec(getattr(tuned, k)),
                          "tuned / Table 4": _vec(np.asarray(getattr(tuned, k), float) / np.asarray(getattr(t4, k),
                                                                                                       float))}
                         for k in GAIN_FIELDS])


def heldout_loss_table(held: pd.DataFrame) -> pd.DataFrame:
    """Per experiment: mean held-out loss of Table 4 and tuned gains, paired change, vehicles improved."""
    out = []
    key = ["experiment", "scenario", "mode", "m_p", "l_p", "speed", "seed"]
    for exp, g in held.groupby("experiment", sort=False):
        piv = g.pivot_table(index=key, columns="gains", values="loss")
        base, new = piv["table4"].to_numpy(float), piv["tuned"].to_numpy(float)
        ok = np.isfinite(base) & np.isfinite(new)
        out.append({"experiment": exp, "vehicles": int(len(piv)),
                    "of which training points": int(g[g["gains"] == "tuned"]["in_training"].sum()),
                    "Table 4 loss": mean_ci_text(base), "tuned loss": mean_ci_text(new),
                    "change [%]": f"{_change(base[ok].mean(), new[ok].mean()):+.1f}" if ok.any() else "—",
                    "vehicles improved": f"{int((new[ok] < base[ok]).sum())}/{int(ok.sum())}",
                    "non-finite": int((~ok).sum())})
    return pd.DataFrame(out)


def _baseline_rows(rows: pd.DataFrame, mode: str) -> pd.DataFrame:
    r = rows[(rows["controller"] == "mcg") & (rows["mode"] == mode)]
    return r[np.isclose(r["k_coup"], K_COUP_TABLE)]


def heldout_metrics(rows: pd.DataFrame) -> tuple[pd.DataFrame, dict]:
    """Per experiment and controller: rms and max swing cells, status counts; and overall paired changes."""
    recs, pairs = [], []
    tuned_all = rows[rows["controller"] == "tuned"]
    for exp in dict.fromkeys(tuned_all["experiment"]):
        r = rows[rows["experiment"] == exp]
        for mode in dict.fromkeys(r.loc[r["controller"] == "tuned", "mode"]):
            groups = [("pd", r[r["controller"] == "pd"]), (f"mcg/{mode} (Table 4, k_coup 1)", _baseline_rows(r, mode)),
                      (f"tuned/{mode}", r[(r["controller"] == "tuned") & (r["mode"] == mode)])]
            for label, g in groups:
                if g.empty:
                    continue
                rms, sw = cell(g, "rms_error_m"), cell(g, "max_swing_deg")
                recs.append({"experiment": exp, "controller": label, "rollouts": len(g),
                             "rms error [m]": rms.text(".4f"), "max swing [deg]": sw.text(".2f"),
                             "diverged": rms.n_diverged, "left domain": rms.n_left_domain})
            b, t = _baseline_rows(r, mode), r[(r["controller"] == "tuned") & (r["mode"] == mode)]
            if not b.empty:
                m = t.merge(b, on=POINT + ["seed"], suffixes=("_t", "_b"))
                m["experiment"] = exp
                pairs.append(m)
    summary = {}
    if pairs:
        m = pd.concat(pairs, ignore_index=True)
        fin = (m["status_t"] != "diverged") & (m["status_b"] != "diverged")
        for metric in ("rms_error_m", "max_swing_deg"):
            b, t = m.loc[fin, f"{metric}_b"].mean(), m.loc[fin, f"{metric}_t"].mean()
            summary[metric] = (b, t, _change(b, t), int((m.loc[fin, f"{metric}_t"] < m.loc[fin, f"{metric}_b"]).sum()),
                               int(fin.sum()))
        summary["new_divergences"] = int(((m["status_t"] == "diverged") & (m["status_b"] != "diverged")).sum())
        summary["baseline_divergences"] = int((m["status_b"] == "diverged").sum())
        summary["new_left_domain"] = int(((m["status_t"] == "left_domain") & (m["status_b"] == "ok")).sum())
        summary["pairs"] = len(m)
    return pd.DataFrame(recs), summary


def write_tuning_report(out: str | Path, spec, result, held: pd.DataFrame, rows: pd.DataFrame) -> Path:
    """Write ``out/TUNING.md`` (and ``out/tuning/heldout_metrics.csv``); return its path."""
    out = Path(out)
    info, ts, hist = result.info, spec.tune, result.history
    rate = info["vehicle_steps_per_evaluation"] / info["seconds_per_step_median"]
    lines = [f"# Tuning report: {spec.name}", "",
             f"Written {time.strftime('%Y-%m-%d %H:%M')} from `{out}`; tuning on {info['device']} "
             f"(jax {info['jax_version']}, mjx_quadarm {info['package_version']}, commit {info['git_commit']}, "
             f"{info['date']}).", "",
             "## Training", "",
             f"- mcg/{ts.mode.value} on the **{ts.plant.value}** plant; {info['n_vehicles']} vehicles "
             f"({sum(len(t.points) for t in ts.train)} points x {len(ts.seeds)} Monte-Carlo seeds of base seed "
             f"{ts.base_seed}; perturbed parameters, no sensor noise, no gust).",
             "- Points: " + "; ".join(f"{t.scenario.value} " + ", ".join(f"({a:g} kg, {b:g} m, {c:g} m/s)"
                                                                         for a, b, c in t.points) for t in ts.train)
             + ".",
             f"- Span: forward to {ts.start_s:g} s without gradient, then {ts.n_windows} windows of {ts.window_s:g} s "
             f"to {ts.horizon_s:g} s (gradient stopped between windows, `jax.checkpoint` per step).",
             f"- Loss weights (tracking, swing, effort, domain): {', '.join(f'{w:g}' for w in ts.weights)}.",
             f"- Adam, learning rate {ts.learning_rate:g}, gradient clipped to global norm {ts.clip_norm:g}, "
             f"{ts.steps} steps; start: Table 4 projected into Assumption 2 with k_coup {ts.init_k_coup:g}.",
             f"- **Time per optimizer step: {info['seconds_per_step_median']:.2f} s** (median; {rate:.3g} "
             f"vehicle-steps/s forward and backward) on {info['device']}; compile {info['compile_s']:.0f} s; "
             f"all steps {info['seconds_total']:.0f} s.",
             f"- Training loss {info['loss_start']:.5g} at the start, {info['loss_best']:.5g} at the best step "
             f"{info['best_step']} ({_change(info['loss_start'], info['loss_best']):+.1f} %); "
             f"{info['n_not_finite']} non-finite steps.",
             "- Loss terms (unweighted means over the training vehicles), start → best: " + ", ".join(
                 f"{k} {hist[f'term_{k}'].iloc[0]:.4g} → {hist[f'term_{k}'].iloc[info['best_step']]:.4g}"
                 for k in ("tracking", "swing", "effort", "domain") if f"term_{k}" in hist)
             + " (tracking in m², swing in rad²).", "",
             f"![loss curve]({Path('tuning') / 'loss_curve.png'})", "",
             "## Gains", ""] + markdown_lines(gains_table(result.initial, result.gains)) + [
             "", "Assumption 2 (violation <= 0 holds): " + ", ".join(f"{k}: {v:+.3g}"
                                                                       for k, v in info["violations"].items()) + ".",
             "", "## Held-out tuning loss", "",
             f"The training loss (forward only, {spec.plant.value} plant, no sensor noise) on the vehicles of the "
             f"`tuned` rows: the sweep's Monte-Carlo seeds (base seed {spec.base_seed}), Table 4 (k_coup 1) vs tuned.",
             ""] + markdown_lines(heldout_loss_table(held))
    metrics, summ = heldout_metrics(rows)
    lines += ["", "## Held-out sweep metrics", "",
              f"Each experiment's rows from the sweep engine ({spec.plant.value} plant, the spec's sensor noise and "
              f"gusts), mean ± 95 % interval over seeds and points.", ""] + markdown_lines(metrics)
    if summ:
        rb, rt, rc, rn, n = summ["rms_error_m"]
        sb, st, sc, sn, _ = summ["max_swing_deg"]
        lines += ["", f"**Paired over {n} (point, seed) pairs (tuned vs Table 4 mcg, neither diverged):** rms error "
                      f"{rb:.4f} → {rt:.4f} m ({rc:+.1f} %, lower in {rn}/{n}); max swing {sb:.2f} → {st:.2f} deg "
                      f"({sc:+.1f} %, lower in {sn}/{n}). New divergences (tuned diverged where Table 4 did not): "
                      f"{summ['new_divergences']} of {summ['pairs']}; Table 4 divergences: "
                      f"{summ['baseline_divergences']}; pairs where only the tuned gains left the working domain: "
                      f"{summ['new_left_domain']}."]
        (out / "tuning").mkdir(parents=True, exist_ok=True)
        metrics.to_csv(out / "tuning" / "heldout_metrics.csv", index=False)
    lines += ["", "Files: `tuning/gains.toml` (the tuned gains: `quadarm run --controller tuned --gains ...`, "
                  "`sweep.gains = ...`), `tuning/initial.toml`, `tuning/history.parquet`, "
                  "`tuning/heldout_loss.parquet`, `tuning/tune.json`, the sweep rows under `rows/`.", ""]
    path = out / "TUNING.md"
    path.write_text("\n".join(lines))
    return path
