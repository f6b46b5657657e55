"""The co-design study's report (``quadarm codesign``; ``REPORT.md`` in its folder): the section
"What the paper's claims need: the most a cooperative arm can do".

From the study folder (``tune.codesign_run``): each start's best design and which bound binds,
the objective along each start's path (figure), the held-out reductions (coop against uav, each
with its own gains, paired on point and Monte-Carlo seed, on the sweep's plant), and the gradient
check at the optimum.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from mjx_quadarm.analysis.tables import markdown_lines, mean_ci_text
from mjx_quadarm.sweep.codesign_spec import heldout_name, heldout_tables, load_study
from mjx_quadarm.sweep.store import load_rows
from mjx_quadarm.tune.codesign_run import FD_STEP, HELDOUT_DIR

PAPER_ARM_REDUCTION = 21.0  # [%] Table 7: 21.23 (uav) against 17.19 deg (coop)
PAIR_KEY = ["experiment", "m_p", "l_p", "speed", "seed"]
MODES = ("coop", "uav")


def paired(rows: pd.DataFrame, study_tables, start: str) -> pd.DataFrame:
    """One row per (held-out experiment, point, seed) of a design: both modes' rows side by side
    and the max-swing reduction [%] (NaN where either diverged)."""
    cols = ["max_swing_deg", "rms_error_m", "max_alpha2_rad", "status"]
    out = []
    for exp in study_tables:
        parts = {}
        for m in MODES:
            r = rows[rows["experiment"] == heldout_name(exp, start, m)].assign(experiment=exp)
            parts[m] = r.set_index(PAIR_KEY)[cols]
        if any(p.empty for p in parts.values()):
            continue
        out.append(parts["uav"].merge(parts["coop"], left_index=True, right_index=True,
                                      suffixes=("_uav", "_coop")).reset_index())
    if not out:
        return pd.DataFrame()
    p = pd.concat(out, ignore_index=True)
    ok = (p["status_uav"] != "diverged") & (p["status_coop"] != "diverged")
    p["swing_reduction_pct"] = np.where(ok, 100 * (p["max_swing_deg_uav"] - p["max_swing_deg_coop"])
                                        / p["max_swing_deg_uav"], np.nan)
    p["exits"] = (p["status_uav"] != "ok").astype(int) + (p["status_coop"] != "ok").astype(int)
    return p.assign(start=start)


def heldout_cells(out: Path, designs: pd.DataFrame) -> pd.DataFrame:
    """Per (design, held-out experiment): the mean reduction with its 95 % interval over the
    experiment's points and seeds, both modes' mean max swing and rms error, exits."""
    rows = load_rows(Path(out) / HELDOUT_DIR)
    if rows.empty:
        return pd.DataFrame()
    tables = [name for name, _ in heldout_tables(load_study(Path(out) / "spec.toml"))]
    recs = []
    for start in designs["start"]:
        p = paired(rows, tables, start)
        if p.empty:
            continue
        for (exp,), g in p.groupby(["experiment"]):
            x = g["swing_reduction_pct"].to_numpy(float)
            recs.append({"start": start, "experiment": exp, "points": g[["m_p", "l_p", "speed"]].drop_duplicates().shape[0],
                         "pairs": f"{int(np.isfinite(x).sum())}/{len(x)}",
                         "reduction_pct": float(np.nanmean(x)) if np.isfinite(x).any() else np.nan,
                         "reduction": mean_ci_text(x, ".1f", ".1f"),
                         "max_swing_deg_uav": float(g["max_swing_deg_uav"].mean()),
                         "max_swing_deg_coop": float(g["max_swing_deg_coop"].mean()),
                         "rms_error_m_uav": float(g["rms_error_m_uav"].mean()),
                         "rms_error_m_coop": float(g["rms_error_m_coop"].mean()), "exits": int(g["exits"].sum())})
    return pd.DataFrame(recs)


def plot_paths(hist: pd.DataFrame, path: Path, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for start, g in hist.groupby("start", sort=False):
        line, = axes[0].plot(g["step"], g["objective"], "-", lw=1.2, label=start)
        bad = g[~g["feasible"]]
        axes[0].plot(bad["step"], bad["objective"], "x", ms=4, color=line.get_color())
        axes[1].plot(g["step"], g["peak_reduction_pct"], "-", lw=1.2, color=line.get_color())
        axes[2].plot(g["l2"], g["tau_arm_max"], "-o", ms=2, lw=1, color=line.get_color())
    axes[0].set_ylabel("objective J = L_coop - log S_uav [-]")
    axes[1].set_ylabel("peak-swing reduction, coop vs uav [%]\n(training vehicles, model plant)")
    axes[1].axhline(PAPER_ARM_REDUCTION, color="k", ls="--", lw=0.8, label="paper, Table 7")
    for a in axes[:2]:
        a.set_xlabel("optimizer step or generation (its best member; x: infeasible)")
        a.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    axes[2].set_xlabel("link 2 length l2 [m]")
    axes[2].set_ylabel("joint torque limit [N m]")
    axes[2].grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


GAIN_ROWS = ("k_coup", "swing_stiffness", "swing_damping", "kp_pos", "kd_pos", "kp_att", "kd_att", "k_arm",
             "arm_stiffness", "arm_damping", "kp_hold", "kd_hold", "alpha2_max")


def gains_table(out: Path, start: str) -> pd.DataFrame:
    """A design's coop and uav gains beside Table 4's (projected into Assumption 2: the start)."""
    from mjx_quadarm.control.gains_file import read_gains
    from mjx_quadarm.control.laws import mcg_gains

    g = {m: read_gains(Path(out) / "gains" / f"{start}_{m}.toml")[0] for m in MODES}
    t4 = mcg_gains()
    fmt = lambda v: ", ".join(f"{x:.3g}" for x in np.atleast_1d(np.asarray(v, float)))  # noqa: E731
    return pd.DataFrame([{"gain": k, "coop": fmt(getattr(g["coop"], k)),
                          "uav": fmt(getattr(g["uav"], k)) if k not in ("k_arm", "arm_stiffness", "arm_damping",
                                                                        "kp_hold", "kd_hold", "alpha2_max") else "—",
                          "Table 4": fmt(getattr(t4, k))} for k in GAIN_ROWS])


BINDING = 0.02  # a constraint within 2 % of its limit counts as binding


def binding(designs: pd.DataFrame, cs: dict) -> pd.DataFrame:
    """Per design, which constraint binds at its best step: the design reals' bounds (``*_bound``:
    within 1 % of their range, ``codesign_run.ACTIVE``), thrust / weight within ``BINDING`` of its
    minimum, each mode's rms tracking error within ``BINDING`` of its bound."""
    recs = []
    for r in designs.itertuples():
        on = [f"{k} ({getattr(r, f'{k}_bound')})" for k in ("l2", "tau_arm_max", "alpha2_max") if getattr(r, f"{k}_bound")]
        if r.thrust_weight <= cs["thrust_weight_min"] * (1 + BINDING):
            on.append(f"thrust / weight ({r.thrust_weight:.3f} >= {cs['thrust_weight_min']:g})")
        for m in MODES:
            e = getattr(r, f"rms_error_m_{m}")
            if e >= cs["rms_error_max_m"] * (1 - BINDING):
                on.append(f"{m} tracking ({e:.3f} <= {cs['rms_error_max_m']:g} m)")
        recs.append({"start": r.start, "binding": ", ".join(on) if on else "none"})
    return pd.DataFrame(recs)


def _fmt(df: pd.DataFrame, cols: dict) -> pd.DataFrame:
    out = pd.DataFrame()
    for c, (label, f) in cols.items():
        out[label] = [format(v, f) if isinstance(v, (float, np.floating)) and np.isfinite(v) else
                      ("—" if isinstance(v, (float, np.floating)) else str(v)) for v in df[c]]
    return out


def _heldout_text(out: Path, cs: dict) -> str:
    """Which held-out tables fly the training's own scenario and points, and which the training never saw."""
    study = load_study(Path(out) / "spec.toml")
    train = {(cs["scenario"], tuple(p)) for p in cs["points"]}
    seen, unseen = [], []
    for name, t in heldout_tables(study):
        pts = t.get("points") or [[m, l, None] for m in t.get("m_p", [0.24]) for l in t.get("l_p", [1.15])]
        inside = any((t["scenario"], tuple(p)) in train for p in pts)
        (seen if inside else unseen).append(name)
    parts = []
    if seen:
        parts.append(f"{', '.join(seen)} (a training point)")
    if unseen:
        parts.append(f"{', '.join(unseen)} (points or scenarios the training never saw)")
    return " and ".join(parts)


METHOD_NAMES = {"cmaes": "CMA-ES", "random": "random search"}


def write_codesign_report(out: str | Path) -> Path:
    """``out/REPORT.md`` and ``out/figures/codesign_path.png`` from a finished study folder."""
    out = Path(out)
    info = json.loads((out / "codesign.json").read_text())
    designs = pd.read_parquet(out / "designs.parquet")
    hist = pd.read_parquet(out / "training.parquet")
    method = info.get("method", "adam")
    check = pd.read_parquet(out / "gradcheck.parquet") if method == "adam" else None
    cells = heldout_cells(out, designs)
    (out / "figures").mkdir(exist_ok=True)
    cs = info["codesign"]
    plot_paths(hist, out / "figures" / "codesign_path.png",
               f"co-design on the {cs['plant']} plant: {info['n_vehicles']} training vehicles, {info['device']}")
    chosen = info["chosen"]
    lines = ["# Co-design study: the most a cooperative arm can do", "",
             f"Config hash `{info['study_hash']}`, package {info['package_version']}, commit `{info['git_commit']}`, "
             f"jax {info['jax_version']}, device `{info['device']}`; training {info['seconds_training']:.0f} s "
             f"({info['seconds_per_step_median']:.2f} s a {'step' if method == 'adam' else 'generation'}, compile "
             f"{info['compile_s']:.0f} s" + (f"; {info['rollouts']:,} rollouts" if "rollouts" in info else "") + ").", "",
             "## What the paper's claims need: the most a cooperative arm can do", "",
             ("Trained by gradient" if method == "adam" else
              f"Searched by {METHOD_NAMES.get(method, method)} (no gradient; {info.get('population')} candidates a "
              f"generation and start, {cs['steps']} generations, each flown over the whole span, feasible first)")
             + f" on the {cs['plant']} plant ({cs['scenario']} at "
             f"{', '.join(str(tuple(p)) for p in cs['points'])} (m_p kg, l_p m, speed m/s), {info['n_vehicles']} "
             f"Monte-Carlo vehicles, {cs['start_s']:g}-{cs['horizon_s']:g} s"
             + (f" in windows of {cs['window_s']:g} s" if method == "adam" else "") + "): "
             f"link 2's length (mass by the same-section rule), the joint torque limit, the arm channel's joint-2 "
             f"range and {', '.join(p for p in cs['parameters'] if p not in ('l2', 'tau_arm_max', 'alpha2_max'))}, "
             + ("each swing mode (coop, uav) with its own gains" if method == "adam" else
                "coop with its own gains, uav held at the start's gains (Table 4's, not searched: the baseline)")
             + ". Objective: coop's soft peak swing (the "
             f"L_{2 * cs['peak_power']} norm of the swing angle) over uav's, both rms tracking errors at most "
             f"{cs['rms_error_max_m']:g} m, thrust / weight at least {cs['thrust_weight_min']:g} at the heaviest "
             f"training payload (link 2 at most {info['l2_thrust_limit_m']:.4f} m), the working domain and joint "
             f"2's range kept. Held out: each design with both modes' gains on the sweep's plant, with its sensor "
             f"noise and Monte-Carlo vehicles of another base seed than the training's, at "
             f"{_heldout_text(out, cs)}. The paper reads {PAPER_ARM_REDUCTION:g} % at Table 7's point.", ""]
    t7 = cells[(cells["experiment"] == "table7")] if len(cells) else cells
    best = t7.loc[t7["reduction_pct"].idxmax()] if len(t7) and np.isfinite(t7["reduction_pct"]).any() else None
    if best is not None:
        d = designs.set_index("start").loc[best["start"]]
        lines += [f"**Best held-out reduction at Table 7's point: {best['reduction']} %** (design `{best['start']}`: "
                  f"l2 = {d['l2']:.4f} m, m2 = {d['m2']:.3f} kg, torque limit {d['tau_arm_max']:.3f} N·m, "
                  f"arm range {d['alpha2_max']:.3f} rad, thrust / weight {d['thrust_weight']:.2f}; {best['pairs']} pairs)"
                  f"; the paper's {PAPER_ARM_REDUCTION:g} % is "
                  + ("within reach." if best["reduction_pct"] >= PAPER_ARM_REDUCTION else "not reached.")
                  + ("" if method == "adam" else " The baseline is uav at the start's gains, not tuned: against another"
                     " study's tuned uav, compare coop's own max swing (docs/codesign.md)."), ""]
    if best is not None:
        lines += [f"Its gains (`gains/{best['start']}_<mode>.toml`, `quadarm run --controller tuned --gains ...`), "
                  "beside Table 4's mcg gains (every start is their projection into Assumption 2):", ""]
        lines += markdown_lines(gains_table(out, best["start"]))
        lines += [""]
    lines += ["### Designs (each start's best step; a bound is active within 1 % of its range)", ""]
    lines += markdown_lines(_fmt(designs, {
        "start": ("start", ""), "best_step": ("best step", "d"), "feasible": ("feasible", ""),
        "l2": ("l2 [m]", ".4f"), "m2": ("m2 [kg]", ".3f"), "tau_arm_max": ("τ max [N·m]", ".3f"),
        "alpha2_max": ("arm range [rad]", ".3f"), "thrust_weight": ("thrust / weight", ".2f"),
        "l2_bound": ("l2 bound", ""), "tau_arm_max_bound": ("τ bound", ""), "alpha2_max_bound": ("range bound", ""),
        "peak_reduction_pct": ("training peak reduction [%]", ".1f"),
        "rms_error_m_coop": ("coop rms error [m]", ".3f"), "rms_error_m_uav": ("uav rms error [m]", ".3f")}))
    lines += ["", "Which constraint binds at each design (a design bound within 1 % of its range, thrust / weight "
              f"or a tracking error within {100 * BINDING:g} % of its limit):", ""]
    lines += markdown_lines(binding(designs, cs))
    lines += ["", "![codesign_path](figures/codesign_path.png)", ""]
    if len(cells):
        lines += ["### Held out (coop vs uav, paired on point and seed; mean ± 95 % interval over points x seeds)", ""]
        lines += markdown_lines(_fmt(cells, {
            "start": ("design", ""), "experiment": ("experiment", ""), "points": ("points", "d"),
            "reduction": ("max-swing reduction [%]", ""), "max_swing_deg_uav": ("uav max swing [deg]", ".2f"),
            "max_swing_deg_coop": ("coop max swing [deg]", ".2f"), "rms_error_m_uav": ("uav rms error [m]", ".3f"),
            "rms_error_m_coop": ("coop rms error [m]", ".3f"), "exits": ("not ok", "d"), "pairs": ("pairs", "")}))
        lines += [""]
    if check is None:
        path = out / "REPORT.md"
        path.write_text("\n".join(lines) + "\n")
        return path
    lines += [f"### Gradient check at the best design (`{chosen}`; central differences of step {FD_STEP:g} "
              f"on the reals)", "",
              "`fd_windowed`: the objective the gradient differentiates (anchors held); `fd_full`: the full-span "
              "objective, whose gap to autodiff is the windows' truncation.", ""]
    cols = {"real": ("real", ""), "value": ("value", ".4g"), "autodiff": ("autodiff", ".4g"),
            "fd_windowed": ("fd (windowed)", ".4g"), "rel_diff_windowed": ("rel. diff", ".1e")}
    if "fd_full" in check:
        cols |= {"fd_full": ("fd (full span)", ".4g"), "rel_diff_full": ("rel. diff (full)", ".1e")}
    lines += markdown_lines(_fmt(check, cols))
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path
