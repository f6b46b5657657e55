"""REPORT.md's section "What the paper's claims need", from a design study (``sweeps/design.toml``).

Three readings where our reproduction disagrees with the paper, each answered by the study's
experiments:

1. **The arm** (``arm_*`` experiments): the coop-vs-uav reduction of max swing (and, on the
   accelerate-brake points, of swing settling time), paired on the same design, point and
   Monte-Carlo seed, over link 2's length x the joint torque limit. Cells at or above the paper's
   21 % are marked.
2. **Sensitivities** (``sensitivity.parquet``, ``tune.sensitivity``): which design parameter the
   swing and tracking claims move with most (elasticities), autodiff checked by finite differences.
3. **Integral action** (``table5_ki``): Table 5 with ``ki_pos`` 0 (Table 4's laws) and above.
4. **The square's corners** (``square_corners``): max swing against corner radius and path speed,
   beside Table 8's 10-50 deg.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from mjx_quadarm.analysis.tables import load_paper, markdown_lines, mean_ci_text, paper_value
from mjx_quadarm.model.params import ActuatorParams, nominal_vehicle, thrust_bounds
from mjx_quadarm.tune import sensitivity

ARM_EXPERIMENTS = ("arm_figure8", "arm_brake")
EXPERIMENTS = ARM_EXPERIMENTS + ("table5_ki", "square_corners")
PAPER_ARM_REDUCTION = 21.0  # [%] the arm's swing reduction over uav the paper reports (Table 7, 21.23 vs 17.19 deg)
PAIR_KEY = ["experiment", "m_p", "l_p", "speed", "l2", "tau_arm_max", "seed"]


def has_design(rows: pd.DataFrame) -> bool:
    return bool(set(rows["experiment"]) & set(EXPERIMENTS))


def hover_margin(m_p: float, l_p: float, m1: float, m2: float) -> float:
    """Largest total thrust over the design's nominal weight (below 1: it cannot hover)."""
    v = nominal_vehicle(m_p, l_p)._replace(m1=m1, m2=m2)
    _, f_hi = thrust_bounds(v, ActuatorParams())
    return float(f_hi) / (v.m_total * v.g)


def paired(rows: pd.DataFrame) -> pd.DataFrame:
    """One row per (design, point, seed): uav and coop side by side, with the reductions [%]."""
    a = rows[rows["experiment"].isin(ARM_EXPERIMENTS)]
    cols = ["max_swing_deg", "settling_time_s", "settled", "max_alpha2_rad", "max_tau_a1_nm", "max_tau_a2_nm", "status",
            "m1", "m2"]
    uav = a[a["mode"] == "uav"].set_index(PAIR_KEY)[cols]
    coop = a[a["mode"] == "coop"].set_index(PAIR_KEY)[cols]
    p = uav.merge(coop, left_index=True, right_index=True, suffixes=("_uav", "_coop")).reset_index()
    ok = (p["status_uav"] != "diverged") & (p["status_coop"] != "diverged")
    p["swing_reduction_pct"] = np.where(ok, 100 * (p["max_swing_deg_uav"] - p["max_swing_deg_coop"])
                                        / p["max_swing_deg_uav"], np.nan)
    settled = ok & p["settled_uav"].fillna(False).astype(bool) & p["settled_coop"].fillna(False).astype(bool)
    p["settling_reduction_pct"] = np.where(settled, 100 * (p["settling_time_s_uav"] - p["settling_time_s_coop"])
                                           / p["settling_time_s_uav"], np.nan)
    p["usable"] = ok
    p["exits"] = (p["status_uav"] != "ok").astype(int) + (p["status_coop"] != "ok").astype(int)
    return p


def arm_cells(rows: pd.DataFrame) -> pd.DataFrame:
    """Per (experiment, point, l2, tau_arm_max): the mean reductions with their 95 % intervals (over
    the pairs where neither rollout diverged; settling over those where both settled), the coop
    arm's envelope (means of per-rollout maxima of those pairs), rollouts that diverged or left the
    working domain (both modes), the hover margin."""
    p = paired(rows)
    out = []
    for key, g in p.groupby(["experiment", "m_p", "l_p", "speed", "l2", "tau_arm_max"]):
        swing, settle = g["swing_reduction_pct"].to_numpy(float), g["settling_reduction_pct"].to_numpy(float)
        u = g[g["usable"]]
        out.append({**dict(zip(["experiment", "m_p", "l_p", "speed", "l2", "tau_arm_max"], key)),
                    "m2": float(g["m2_coop"].iloc[0]),
                    "hover_margin": hover_margin(key[1], key[2], float(g["m1_coop"].iloc[0]), float(g["m2_coop"].iloc[0])),
                    "swing_reduction_pct": np.nanmean(swing) if np.isfinite(swing).any() else np.nan,
                    "swing_reduction": mean_ci_text(swing, ".1f", ".1f"),
                    "settling_reduction_pct": np.nanmean(settle) if np.isfinite(settle).any() else np.nan,
                    "settling_reduction": mean_ci_text(settle, ".1f", ".1f"),
                    "max_alpha2_rad": float(u["max_alpha2_rad_coop"].mean()) if len(u) else np.nan,
                    "max_tau_nm": float(np.maximum(u["max_tau_a1_nm_coop"], u["max_tau_a2_nm_coop"]).mean())
                    if len(u) else np.nan,
                    "exits": int(g["exits"].sum()), "pairs": f"{len(u)}/{len(g)}"})
    return pd.DataFrame(out)


def _point_name(r) -> str:
    scen = "figure-8" if r["experiment"] == "arm_figure8" else "accel-brake"
    return f"{scen} (m_p {r['m_p']:g} kg, l_p {r['l_p']:g} m, {r['speed']:g} m/s)"


def arm_heatmaps(cells: pd.DataFrame, out: Path) -> list[Path]:
    """Heatmaps over (l2, tau_arm_max), a panel per point: the reductions, marked where >= 21 %."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for metric, label, which in (("swing_reduction_pct", "max-swing reduction, coop vs uav [%]", None),
                                 ("settling_reduction_pct", "swing settling-time reduction, coop vs uav [%]",
                                  "arm_brake")):
        c = cells if which is None else cells[cells["experiment"] == which]
        points = list(c.groupby(["experiment", "m_p", "l_p", "speed"], sort=False))
        if not points or not np.isfinite(c[metric]).any():
            continue
        fig, axes = plt.subplots(1, len(points), figsize=(3.6 * len(points) + 1.2, 3.9), squeeze=False,
                                 constrained_layout=True)
        lim = 2.5 * PAPER_ARM_REDUCTION  # a fixed scale: outliers of a pair or two do not wash out the rest
        cmap = plt.get_cmap("RdBu").with_extremes(bad="0.8")
        im = None
        for ax, (_, g) in zip(axes[0], points):
            ls, ts = np.sort(g["l2"].unique()), np.sort(g["tau_arm_max"].unique())
            grid = np.full((len(ls), len(ts)), np.nan)
            for r in g.itertuples():
                i, j = int(np.searchsorted(ls, r.l2)), int(np.searchsorted(ts, r.tau_arm_max))
                grid[i, j] = getattr(r, metric) if r.hover_margin >= 1 else np.nan
                txt = "no hover" if r.hover_margin < 1 else ("" if not np.isfinite(grid[i, j]) else
                                                             f"{grid[i, j]:.1f}" + (" ★" if grid[i, j] >= PAPER_ARM_REDUCTION else ""))
                if r.exits and r.hover_margin >= 1:
                    txt += f"\nnot ok {r.exits}"
                used, total = (int(x) for x in r.pairs.split("/"))
                if used < total and r.hover_margin >= 1 and used:
                    txt += f"\n{used}/{total} pairs"
                ax.text(j, i, txt, ha="center", va="center", fontsize=7.5)
            im = ax.imshow(np.ma.masked_invalid(np.clip(grid, -lim, lim)), origin="lower", cmap=cmap, vmin=-lim, vmax=lim,
                           aspect="auto")
            ax.set_xticks(range(len(ts)), [f"{x:g}" for x in ts])
            ax.set_yticks(range(len(ls)), [f"{y:g}" for y in ls])
            ax.set_xlabel("joint torque limit [N m]")
            ax.set_title(_point_name(g.iloc[0]), fontsize=8.5)
        axes[0][0].set_ylabel("link 2 length [m] (same section)")
        fig.colorbar(im, ax=list(axes[0]), label="reduction [%]", shrink=0.9)
        fig.suptitle(f"{label}; ★ at or above the paper's {PAPER_ARM_REDUCTION:g} %; colour clipped at ±{lim:g} %; "
                     "grey: no hover or no usable pair", fontsize=9.5)
        path = out / f"design_{metric.replace('_pct', '')}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths


def _arm_lines(rows: pd.DataFrame, figures: list[Path]) -> list[str]:
    cells = arm_cells(rows)
    if cells.empty:
        return ["No `arm_*` experiment in this sweep."]
    feasible = cells[cells["hover_margin"] >= 1]
    hits = feasible[feasible["swing_reduction_pct"] >= PAPER_ARM_REDUCTION]
    clean = feasible[(feasible["exits"] == 0) & np.isfinite(feasible["swing_reduction_pct"])]
    best = clean.loc[clean["swing_reduction_pct"].idxmax()] if len(clean) else None
    top = feasible.loc[feasible["swing_reduction_pct"].idxmax()] if np.isfinite(feasible["swing_reduction_pct"]).any() else None
    nominal = feasible[np.isclose(feasible["l2"], 0.0589) & np.isclose(feasible["tau_arm_max"], 0.2)
                       & (feasible["experiment"] == "arm_figure8")]
    here = f"; this study's Table 3 arm at Table 7's point: {nominal['swing_reduction_pct'].iloc[0]:.1f} %" if len(
        nominal) else ""
    lines = ["**The arm's swing reduction over the platform channel alone** (coop vs uav, paired on the design, "
             f"point and seed; the paper reads 21 % at Table 7's point{here}). A cell's reduction is "
             "100 (uav − coop) / uav of the max swing angle, averaged over the pairs where neither rollout diverged; "
             "'not ok' counts rollouts that diverged or left the working domain."]
    if best is not None:
        lines.append(f"Among the cells where every rollout stayed in the working domain, the largest mean reduction is "
                     f"{best['swing_reduction']} % at {_point_name(best)}, l2 = {best['l2']:g} m, torque limit "
                     f"{best['tau_arm_max']:g} N·m (arm envelope |α2| ≤ {best['max_alpha2_rad']:.2f} rad, |τ| ≤ "
                     f"{best['max_tau_nm']:.2f} N·m).")
    if top is not None and (best is None or top.name != best.name):
        lines.append(f"Counting cells with exits, the largest is {top['swing_reduction']} % at {_point_name(top)}, "
                     f"l2 = {top['l2']:g} m, {top['tau_arm_max']:g} N·m, over {top['pairs']} pairs with {top['exits']} "
                     f"rollouts not ok: not a design that flies.")
    if len(hits):
        lines.append(f"{len(hits)} of {len(feasible)} hoverable cells reach {PAPER_ARM_REDUCTION:g} %: "
                     + "; ".join(f"{_point_name(r)} l2 {r['l2']:g} m, {r['tau_arm_max']:g} N·m "
                                 f"({r['swing_reduction_pct']:.1f} %)" for _, r in hits.iterrows()) + ".")
    else:
        lines.append(f"No hoverable cell of this grid reaches {PAPER_ARM_REDUCTION:g} %.")
    nohover = cells[cells["hover_margin"] < 1]
    if len(nohover):
        lines.append(f"{len(nohover)} cells cannot hover (the scaled link makes the vehicle heavier than its thrust "
                     f"bound): l2 = {', '.join(f'{x:g}' for x in sorted(nohover['l2'].unique()))} m.")
    show = cells.assign(point=cells.apply(_point_name, axis=1))[
        ["point", "l2", "m2", "tau_arm_max", "hover_margin", "swing_reduction", "settling_reduction", "max_alpha2_rad",
         "max_tau_nm", "exits", "pairs"]]
    num = lambda f: (lambda x: "—" if not np.isfinite(x) else format(x, f))  # noqa: E731
    show = show.assign(m2=show["m2"].map(num(".3f")), hover_margin=show["hover_margin"].map(num(".2f")),
                       max_alpha2_rad=show["max_alpha2_rad"].map(num(".3f")), max_tau_nm=show["max_tau_nm"].map(num(".3f")))
    lines += ["", *markdown_lines(show.rename(columns={
        "l2": "l2 [m]", "m2": "m2 [kg]", "tau_arm_max": "τ max [N·m]", "hover_margin": "thrust / weight",
        "swing_reduction": "max-swing reduction [%]", "settling_reduction": "settling reduction [%]",
        "max_alpha2_rad": "coop max \\|α2\\| [rad]", "max_tau_nm": "coop max \\|τ\\| [N·m]", "exits": "not ok (both modes)",
        "pairs": "pairs used"})), ""]
    lines += [f"![{f.stem}](figures/{f.name})" for f in figures] + [""]
    return lines


def _sensitivity_lines(folder: Path) -> list[str]:
    path = folder / sensitivity.FILE
    if not path.exists():
        return ["No sensitivity file (the spec has no `[sensitivity]` section, or it has not run)."]
    df = pd.read_parquet(path)
    at = df.iloc[0]
    lines = [f"**Sensitivities at {at['at_scenario']} (m_p {at['at_m_p']:g} kg, l_p {at['at_l_p']:g} m, "
             f"{at['at_speed']:g} m/s), mcg/{at['at_mode']}, k_coup {at['at_k_coup']:g}, {at['at_plant']} plant, "
             f"window {at['at_start_s']:g}-{at['at_horizon_s']:g} s** (reverse mode through the whole span; "
             f"central differences of relative steps {at['at_fd_step']:g} and {at['at_fd_step'] / 4:g}; computed in "
             f"{at['wall_time_s']:.0f} s). Elasticity: (θ / metric) d metric / dθ. l2 moves link 2's mass and inertia "
             "with it (same section). Where the two finite-difference steps disagree with each other, the measure "
             "is not smooth at that scale (the law's switches), and the derivative holds only locally."]
    for m, g in df.groupby("metric", sort=False):
        top = g.loc[g["elasticity"].abs().idxmax()]
        moving = g[g["d_fd"].abs() > 1e-9]
        good = moving[(moving["rel_diff"] < 0.02) | (moving["rel_diff_quarter_step"] < 0.02)]
        rough = moving[moving["fd_step_spread"] > 0.02]
        lines.append(f"- {m} = {g['metric_value'].iloc[0]:.4g}: most sensitive to **{top['parameter']}** "
                     f"(elasticity {top['elasticity']:+.3f}). Autodiff matches a finite difference within 2 % for "
                     f"{', '.join(good['parameter']) or 'none'}"
                     + (f"; the finite differences themselves move with the step for {', '.join(rough['parameter'])}"
                        if len(rough) else "") + ".")
    show = df[["metric", "parameter", "value", "d_autodiff", "d_fd", "d_fd_quarter_step", "rel_diff",
               "rel_diff_quarter_step", "elasticity"]].copy()
    for c, f in (("value", "{:.4g}"), ("d_autodiff", "{:.4g}"), ("d_fd", "{:.4g}"), ("d_fd_quarter_step", "{:.4g}"),
                 ("rel_diff", "{:.1e}"), ("rel_diff_quarter_step", "{:.1e}"), ("elasticity", "{:+.3f}")):
        show[c] = show[c].map(f.format)
    return lines + ["", *markdown_lines(show.rename(columns={"d_fd": "d_fd (step)", "d_fd_quarter_step":
                                                             "d_fd (step / 4)", "rel_diff": "rel. diff (step)",
                                                             "rel_diff_quarter_step": "rel. diff (step / 4)"})), ""]


def _ki_lines(rows: pd.DataFrame) -> list[str]:
    r = rows[rows["experiment"] == "table5_ki"]
    if r.empty:
        return ["No `table5_ki` experiment in this sweep."]
    paper = load_paper()
    out = []
    for (c, m, ki), g in r.groupby(["controller", "mode", "ki_pos"]):
        ok = g[g["status"] != "diverged"]
        out.append({"controller": f"{c}/{m}", "ki_pos [1/s³]": f"{ki:g}",
                    "settling [s]": mean_ci_text(ok["settling_time_s"], ".2f", ".2f"),
                    "settled": f"{int(ok['settled'].sum())}/{len(g)}",
                    "overshoot [%]": mean_ci_text(ok["overshoot_pct"], ".1f", ".1f"),
                    "steady-state error [cm]": mean_ci_text(ok["steady_state_error_cm"], ".2f", ".2f"),
                    "paper settling / overshoot / error": " / ".join(
                        f"{paper_value(paper, 5, c, m, k):g}" for k in ("settling_time_s", "overshoot_pct",
                                                                        "steady_state_error_cm"))})
    return ["**Table 5 with integral action** (`ki_pos` on x, y, z; 0 is Table 4's laws; anti-windup by clamping "
            "the integral to ±0.5 m·s per axis):", "", *markdown_lines(pd.DataFrame(out)), ""]


def _corner_lines(rows: pd.DataFrame) -> list[str]:
    r = rows[rows["experiment"] == "square_corners"]
    if r.empty:
        return ["No `square_corners` experiment in this sweep."]
    paper = load_paper()
    p8 = paper[(paper["table"] == 8) & (paper["metric"] == "max_swing_deg")]["value"].astype(float)
    out = []
    for (v, rad, c, m), g in r.groupby(["speed", "corner_radius", "controller", "mode"]):
        ok = g[g["status"] != "diverged"]
        out.append({"speed [m/s]": f"{v:g}", "corner radius [m]": f"{rad:g}",
                    "corner accel v²/r [m/s²]": "step" if rad == 0 else f"{v**2 / rad:.2f}",
                    "controller": f"{c}/{m}", "max swing [deg]": mean_ci_text(ok["max_swing_deg"], ".1f", ".1f"),
                    "rms error [m]": mean_ci_text(ok["rms_error_m"], ".3f", ".2g"),
                    "exits": int((g["status"] != "ok").sum())})
    return [f"**The square's corners** (Table 8's square at m_p 0.24 kg, l_p 1.15 m; the paper's Table 8 max swings "
            f"span {p8.min():g}-{p8.max():g} deg). At radius 0 the velocity reference turns by 90° at once "
            "(loop/scenarios.py).", "", *markdown_lines(pd.DataFrame(out)), ""]


def section(rows: pd.DataFrame, folder: Path) -> list[str]:
    """The lines of "What the paper's claims need" (figures written under ``folder/figures``)."""
    figures = arm_heatmaps(arm_cells(rows), folder / "figures") if set(rows["experiment"]) & set(ARM_EXPERIMENTS) else []
    return ["## What the paper's claims need", "",
            "The design study (sweeps/design.toml): what arm, integral gain and square would give the paper's "
            "numbers, and which parameter the claims are most sensitive to. docs/controllers.md gives the readings "
            "these experiments test.", "",
            "### 1. The arm", "", *_arm_lines(rows, figures),
            "### 2. Sensitivities", "", *_sensitivity_lines(folder),
            "### 3. Integral action (Table 5)", "", *_ki_lines(rows),
            "### 4. The square's corners (Table 8)", "", *_corner_lines(rows)]
