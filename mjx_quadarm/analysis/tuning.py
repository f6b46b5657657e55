"""``DIR/TUNING.md``: what ``quadarm tune`` did and whether the tuned gains beat Table 4 on held-out rollouts.

Everything is measured on the sweep's own Monte-Carlo vehicles (``sweep.base_seed``, not the
training's ``tune.base_seed``), on the sweep's plant with its sensor noise and gusts:

- the front (a ``tune.front``): per loss weighting, its gains against Table 4's mcg gains at
  ``k_coup = 1`` on the validation pairs (the training points on the training's vehicles, where the
  weighting is chosen) and on the held-out pairs (where it is judged), paired by (point, seed);
  the Pareto plot ``tuning/pareto.png`` (mean rms error against mean max swing, pd and Table 4 at
  several ``k_coup`` on the same axes);
- the sweep's metrics (rms tracking error, max swing, status) of the ``tuned`` rows against the
  same experiment's ``mcg/<mode>`` rows at ``k_coup = 1`` (and ``pd`` where present).

Cells are means with 95 % Student-t intervals (``tables.cell``); changes are
``100 (tuned - baseline) / baseline`` (negative: the tuned gains are better).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from mjx_quadarm.analysis.tables import K_COUP_TABLE, cell, markdown_lines
from mjx_quadarm.control.laws import mcg_gains
from mjx_quadarm.tune import front as F

GAIN_FIELDS = ("kp_pos", "kd_pos", "kp_att", "kd_att", "kp_arm", "kd_arm", "swing_stiffness", "swing_damping",
               "k_coup")
POINT = ["m_p", "l_p", "speed"]


def _vec(x) -> str:
    a = np.atleast_1d(np.asarray(x, float))
    return ", ".join(f"{v:.4g}" for v in a)


def _change(base: float, new: float) -> float:
    return 100.0 * (new - base) / base if base and np.isfinite(base) else float("nan")


def gains_table(initial, tuned) -> pd.DataFrame:
    t4 = mcg_gains(K_COUP_TABLE)
    return pd.DataFrame([{"gain": k, "Table 4": _vec(getattr(t4, k)), "start (projected)": _vec(getattr(initial, k)),
                          "tuned": _vec(getattr(tuned, k)),
                          "tuned / Table 4": _vec(np.asarray(getattr(tuned, k), float) / np.asarray(getattr(t4, k),
                                                                                                       float))}
                         for k in GAIN_FIELDS])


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


def _paired_text(p) -> str:
    return (f"rms {p.rms_a:.4f} → {p.rms_b:.4f} m ({100 * p.rms_change:+.1f} %, lower in {p.rms_lower}/{p.n_pairs}); "
            f"max swing {p.swing_a:.2f} → {p.swing_b:.2f} deg ({100 * p.swing_change:+.1f} %, lower in "
            f"{p.swing_lower}/{p.n_pairs}); left domain {p.left_a} → {p.left_b}; diverged {p.diverged_a} → "
            f"{p.diverged_b}")


def front_table(result, held: pd.DataFrame | None) -> pd.DataFrame:
    """One row per weighting: training loss, validation and held-out comparisons with Table 4."""
    info, out = result.info, []
    for i, w in enumerate(info["weightings"]):
        b = info["per_weighting"].get(str(i), info["per_weighting"].get(i, {}))
        rec = {"weighting": f"w{i}" + (" (chosen)" if i == info["chosen"] else ""), "swing weight": f"{w[1]:g}",
               "training loss": f"{b.get('loss_start', float('nan')):.4g} → {b.get('loss_best', float('nan')):.4g}"}
        if result.validation is not None:
            v = F.paired(result.validation, F.TABLE4, f"w{i}")
            rec["validation rms / swing [%]"] = f"{100 * v.rms_change:+.1f} / {100 * v.swing_change:+.1f}"
            rec["validation dominates"] = "yes" if v.dominates else "no"
        if held is not None:
            h = F.paired(held, F.TABLE4, f"w{i}")
            rec["held-out rms / swing [%]"] = f"{100 * h.rms_change:+.1f} / {100 * h.swing_change:+.1f}"
            rec["held-out lower (rms, swing)"] = f"{h.rms_lower}, {h.swing_lower} of {h.n_pairs}"
            rec["held-out left domain"] = f"{h.left_b} (Table 4: {h.left_a})"
            rec["held-out dominates"] = "yes" if h.dominates else "no"
        out.append(rec)
    return pd.DataFrame(out)


def plot_front(held: pd.DataFrame, chosen: str, path: Path, title: str):
    """Mean rms error against mean max swing over the held-out pairs, one point per candidate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = held[held["status"] != "diverged"]
    g = ok.groupby("candidate", sort=False).agg(rms=("rms_error_m", "mean"), swing=("max_swing_deg", "mean"),
                                                 kind=("kind", "first"), k=("k_coup", "first"),
                                                 w=("swing_weight", "first"))
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    t4 = g[g["kind"] == "table4"].sort_values("k")
    ax.plot(t4["swing"], t4["rms"], "s-", color="C0", label="Table 4 mcg gains, k_coup 0 … 1")
    for _, r in t4.iterrows():
        ax.annotate(f"k={r['k']:g}", (r["swing"], r["rms"]), fontsize=7, xytext=(4, 3), textcoords="offset points")
    tu = g[g["kind"] == "tuned"].sort_values("w")
    ax.plot(tu["swing"], tu["rms"], "o-", color="C3", label="tuned, one per swing weight")
    for name, r in tu.iterrows():
        ax.annotate(f"{r['w']:g}", (r["swing"], r["rms"]), fontsize=7, xytext=(4, -9), textcoords="offset points")
    if chosen in g.index:
        ax.plot(g.loc[chosen, "swing"], g.loc[chosen, "rms"], "*", ms=15, color="C3", mec="k", label="chosen")
    if "pd" in g.index:
        ax.plot(g.loc["pd", "swing"], g.loc["pd", "rms"], "^", color="C2", ms=8, label="pd")
    ax.set_xlabel("mean max swing over held-out pairs [deg]")
    ax.set_ylabel("mean rms tracking error [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


REPORT_FILES = (  # listed in TUNING.md where present (a front adds its weightings, validation and held-out rows)
    ("tuning/gains.toml", "the chosen gains: `quadarm run --controller tuned --gains ...`, `sweep.gains = ...`"),
    ("tuning/initial.toml", "the start"), ("tuning/front/", "each weighting's gains and history"),
    ("tuning/history.parquet", "every step"), ("tuning/validation.parquet", "the front on validation pairs"),
    ("tuning/heldout_front.parquet", "the front on held-out pairs"), ("tuning/heldout_metrics.csv", None),
    ("tuning/tune.json", "timings, guards, provenance"), ("rows/", "the held-out sweep's rows"))


def write_tuning_report(out: str | Path, spec, result, held: pd.DataFrame | None, rows: pd.DataFrame) -> Path:
    """Write ``out/TUNING.md`` (``out/tuning/heldout_metrics.csv``, and with a front ``pareto.png``)."""
    out = Path(out)
    info, ts, hist = result.info, spec.tune, result.history
    ch = hist[hist["weighting"] == info["chosen"]] if "weighting" in hist else hist
    rate = info["vehicle_steps_per_evaluation"] / info["seconds_per_step_median"]
    span = (f"{ts.n_windows} windows of {ts.window_s:g} s side by side ({info['n_windows_per_step']} windows per "
            f"step), each from the state of a forward reference rollout, re-anchored every {ts.reanchor_every} "
            f"steps; gradient through each window only (reverse mode, `jax.checkpoint` per step)"
            if ts.gradient == "reverse" else
            f"one unbroken rollout per vehicle from {ts.start_s:g} s to {ts.horizon_s:g} s, differentiated exactly "
            f"by forward mode (`jax.jacfwd`, {info['n_params']} tangents)")
    lines = [f"# Tuning report: {spec.name}", "",
             f"Written {time.strftime('%Y-%m-%d %H:%M')} from `{out}`; tuning on {info['device']} "
             f"(jax {info['jax_version']}, mjx_quadarm {info['package_version']}, commit {info['git_commit']}, "
             f"{info['date']}).", "",
             "## Training", "",
             f"- mcg/{ts.mode.value} on the **{ts.plant}** plant; {info['n_vehicles']} vehicles "
             f"({sum(len(t.points) for t in ts.train)} points x {len(ts.seeds)} Monte-Carlo seeds of base seed "
             f"{ts.base_seed}; perturbed parameters, no sensor noise, no gust); {info['n_params']} tuned reals.",
             "- Points: " + "; ".join(f"{t.scenario.value} " + ", ".join(f"({a:g} kg, {b:g} m, {c:g} m/s)"
                                                                         for a, b, c in t.points) for t in ts.train)
             + ".",
             f"- Span: forward to {ts.start_s:g} s without gradient, then {span}.",
             "- Loss weightings (tracking, swing, effort, domain): "
             + "; ".join(", ".join(f"{x:g}" for x in w) for w in ts.weightings) + ".",
             f"- Adam, learning rate {ts.learning_rate:g}, gradient clipped to global norm {ts.clip_norm:g}, "
             f"{ts.steps} steps per weighting; start: Table 4 projected into Assumption 2 with k_coup "
             f"{ts.init_k_coup:g}.",
             f"- **Time per optimizer step: {info['seconds_per_step_median']:.2f} s** (median, reference rollouts "
             f"included; {rate:.3g} window-steps/s) on {info['device']}; a reference rollout "
             f"{info['seconds_anchor_median']:.2f} s; compile {info['compile_s']:.0f} s; all steps "
             f"{info['seconds_total']:.0f} s; matmul precision {info['matmul_precision']}.",
             f"- Guards: {info['n_not_finite']} non-finite steps, {info['n_windows_left_out']} windows left out as "
             f"not finite (over all steps and weightings).",
             f"- Chosen weighting w{info['chosen']}: training loss {info['loss_start']:.5g} at the start, "
             f"{info['loss_best']:.5g} at its best fresh step {info['best_step']} "
             f"({_change(info['loss_start'], info['loss_best']):+.1f} %).",
             "- Loss terms of the chosen weighting (unweighted means), start → best: " + ", ".join(
                 f"{k} {ch[f'term_{k}'].iloc[0]:.4g} → {ch.loc[ch['step'] == info['best_step'], f'term_{k}'].iloc[0]:.4g}"
                 for k in ("tracking", "swing", "effort", "domain") if f"term_{k}" in ch)
             + " (tracking in m², swing in rad²).", "",
             f"![loss curve]({Path('tuning') / 'loss_curve.png'})", ""]
    if len(ts.weightings) > 1:
        chosen = f"w{info['chosen']}"
        lines += ["## The front", "",
                  "Each weighting tuned from the same start; its gains and Table 4's (k_coup 1) flown on the same "
                  f"pairs ({spec.plant} plant, sensor noise): validation = the training points on their first "
                  f"8 training vehicles (the weighting is chosen there: both means lower, no more domain exits, "
                  f"largest smaller improvement), held-out = the `tuned` rows' points and the sweep's vehicles.",
                  ""] + markdown_lines(front_table(result, held))
        if held is not None:
            plot_front(held, chosen, out / "tuning" / "pareto.png",
                       f"{spec.name}: held-out pairs ({held[held['candidate'] == F.TABLE4].shape[0]}), "
                       f"{spec.plant} plant")
            h = F.paired(held, F.TABLE4, chosen)
            verdict = ("**The chosen gains dominate Table 4 on the held-out pairs.**" if h.dominates else
                       "**The chosen gains do not dominate Table 4 on the held-out pairs** (see the front: no "
                       "weighting lowers both means there without more domain exits)" if not any(
                           F.paired(held, F.TABLE4, f"w{i}").dominates for i in range(len(ts.weightings))) else
                       "**The chosen gains do not dominate Table 4 on the held-out pairs**, though another "
                       "weighting of the front does (the validation pairs chose otherwise)")
            lines += ["", f"Chosen {chosen} against Table 4 over {h.n_pairs} held-out (point, seed) pairs: "
                          + _paired_text(h) + ". " + verdict, "", "![Pareto front](tuning/pareto.png)", ""]
    lines += ["## Gains", ""] + markdown_lines(gains_table(result.initial, result.gains)) + [
        "", "Assumption 2 (violation <= 0 holds): " + ", ".join(f"{k}: {v:+.3g}" for k, v in info["violations"].items())
        + ".", ""]
    metrics, summ = heldout_metrics(rows)
    lines += ["## Held-out sweep metrics", "",
              f"Each experiment's rows from the sweep engine ({spec.plant} plant, the spec's sensor noise and "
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
    lines += ["", "Files: " + ", ".join(f"`{name}`" + (f" ({what})" if what else "") for name, what in REPORT_FILES
                                   if (out / name).exists()) + ".", ""]
    path = out / "TUNING.md"
    path.write_text("\n".join(lines))
    return path
