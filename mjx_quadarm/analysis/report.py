"""``DIR/REPORT.md``: the rebuilt tables, the figures, and where the paper's claims hold in our numbers.

The claims are checked from our table cells only (Monte-Carlo means); a claim whose table is
not in the sweep is listed as not measured. Verdicts: ``agrees`` (our range lies inside the
claimed one), ``partly`` (the ranges overlap), ``disagrees`` (they do not).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from mjx_quadarm.analysis import design, load, plots
from mjx_quadarm.analysis.summary import format_table, summary
from mjx_quadarm.analysis.tables import Table, build_tables, improvement, write_tables

ARM_L2 = 0.0589  # link 2 [m] (Table 3): the arm's reach at the hook


def _verdict(lo: float, hi: float, c_lo: float, c_hi: float) -> str:
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "not measured"
    if lo >= c_lo and hi <= c_hi:
        return "agrees"
    if hi >= c_lo and lo <= c_hi:
        return "partly"
    return "disagrees"


def _ours(t: Table, column_prefix: str = "", column: str | None = None) -> pd.DataFrame:
    d = t.long[t.long["source"] == "ours"]
    if column is not None:
        return d[d["column"] == column]
    return d[d["column"].str.startswith(column_prefix)]


def _reduction_vs_pd(tables: dict[int, Table], t6_column: str, t7_column: str, claim: str, where: str,
                     c_lo: float, c_hi: float) -> str:
    """Our reductions vs pd: Table 6's advantage column and Table 7's mcg rows against its pd row."""
    red = []
    if 6 in tables:
        red += [("Table 6 mcg/none", x) for x in _ours(tables[6], column=t6_column)["mean"]]
    if 7 in tables:
        d = _ours(tables[7], column=t7_column).set_index("row")["mean"]
        if "PD No Arm" in d:
            red += [(f"Table 7 {k}", improvement(d["PD No Arm"], d[k])) for k in ("MCG-FBL No Arm", "MCG-FBL With Arm")
                    if k in d]
    vals = np.array([x for _, x in red], float)
    vals = vals[np.isfinite(vals)]
    if not len(vals):
        return f"{claim}:** not measured (no experiment `table6` or `table7`)."
    detail = "; ".join(f"{k} {x:.1f} %" for k, x in red)
    return (f"{claim}{where}:** ours {vals.min():.1f} to {vals.max():.1f} % ({detail}) — "
            f"{_verdict(vals.min(), vals.max(), c_lo, c_hi)}.")


def claims(tables: dict[int, Table]) -> list[str]:
    """One factual line per claim of the paper, from our numbers."""
    lines = []
    # 1. settling-time reduction of coop vs none, Table 9
    if 9 in tables:
        v = _ours(tables[9], column="Settling [s] Coop vs None")["mean"].to_numpy(float)
        v = v[np.isfinite(v)]
        lo, hi = (v.min(), v.max()) if len(v) else (np.nan, np.nan)
        lines.append(f"**44–70 % settling-time reduction (cooperative vs none, Table 9):** ours {lo:.0f} to {hi:.0f} % "
                     f"over {len(v)} rows — {_verdict(lo, hi, 44, 70)}.")
    else:
        lines.append("**44–70 % settling-time reduction (Table 9):** not measured (no experiment `table9`).")
    # 2. peak-swing and 2b. tracking-error reduction vs pd, Tables 6 and 7
    lines.append(_reduction_vs_pd(tables, "Advantage Swing", "Max swing [deg]", "**40–57 % peak-swing reduction vs pd",
                                  "", 40, 57))
    lines.append(_reduction_vs_pd(tables, "Advantage RMS", "RMS error [m]",
                                  "**22.8–28.8 % rms tracking-error reduction vs pd", " (Tables 6, 7)", 22.8, 28.8))
    # 3. ordering coop < uav < arm
    order = []
    if 9 in tables:
        for short in ("Settling [s]", "Max swing [deg]"):
            d = _ours(tables[9], column_prefix=short).pivot_table(index="row", columns="column", values="mean")
            cols = {m: f"{short} {m}" for m in ("Coop", "UAV", "ARM")}
            if all(c in d for c in cols.values()):
                ok = (d[cols["Coop"]] < d[cols["UAV"]]) & (d[cols["UAV"]] < d[cols["ARM"]])
                order.append(f"Table 9 {short.split(' [')[0].lower()}: coop < uav < arm in {int(ok.sum())} of {len(d)} rows")
    if 7 in tables:
        d = _ours(tables[7], column="Max swing [deg]").set_index("row")["mean"]
        names = {"coop": "MCG-FBL With Arm", "uav": "MCG-FBL No Arm", "none": "MCG-FBL no compensation"}
        if set(names.values()) <= set(d.index):
            v = {k: d[n] for k, n in names.items()}
            sign = lambda a, b: "≈" if abs(a - b) < 0.005 else ("<" if a < b else ">")  # noqa: E731
            order.append(f"Table 7 max swing: coop {v['coop']:.2f} deg {sign(v['coop'], v['uav'])} uav "
                         f"{v['uav']:.2f} deg {sign(v['uav'], v['none'])} none {v['none']:.2f} deg (coop − uav "
                         f"{v['coop'] - v['uav']:+.2g} deg, {improvement(v['uav'], v['coop']):.1f} % below uav; the "
                         f"paper: 21 %)")
    lines.append("**Cooperative better than UAV-only better than arm-only:** " +
                 ("; ".join(order) + "." if order else "not measured (no experiment `table7` or `table9`)."))
    # 3b. arm-only feasibility, Table 7's arm row (Fig. 5e/f's envelope)
    if 7 in tables:
        d = _ours(tables[7], column_prefix="max_").set_index(["row", "column"])["mean"]
        rows = [r for r in ("MCG-FBL arm only", "MCG-FBL With Arm") if (r, "max_alpha2_rad") in d.index
                and np.isfinite(d[(r, "max_alpha2_rad")])]
        if not rows:
            lines.append("**Arm channel feasible within ±0.4 rad and ±0.2 N·m (Fig. 5e/f):** not measured (no arm "
                         "columns in Table 7's rows).")
        else:
            parts = [f"{r}: |α2| ≤ {d[(r, 'max_alpha2_rad')]:.3f} rad, |τ1| ≤ {d[(r, 'max_tau_a1_nm')]:.3f}, "
                     f"|τ2| ≤ {d[(r, 'max_tau_a2_nm')]:.3f} N·m" for r in rows]
            inside = all(d[(r, "max_alpha2_rad")] <= 0.4 and max(d[(r, "max_tau_a1_nm")], d[(r, "max_tau_a2_nm")]) <= 0.2
                         for r in rows)
            reach = ARM_L2 * np.sin(0.4)
            lines.append("**Arm channel feasible within ±0.4 rad and ±0.2 N·m (Fig. 5e/f):** " + "; ".join(parts)
                         + f" (means of the per-rollout maxima) — {'agrees' if inside else 'disagrees'}. At 0.4 rad "
                         f"the 5.9-cm link moves the hook {100 * reach:.1f} cm.")
    # 4. mass invariance of mcg, Table 8 at l_p = 1.15
    if 8 in tables:
        d = _ours(tables[8], column_prefix="")
        d = d[d["row"].str.endswith(", 1.15)")]
        spread = {}
        for ctrl in ("PD", "MCG-FBL"):
            v = d.loc[d["column"] == f"{ctrl} RMS [m]", "mean"].to_numpy(float)
            spread[ctrl] = 100 * (v.max() - v.min()) / v.mean() if len(v) >= 2 else np.nan
        lines.append(f"**Mass-invariant mcg performance (Table 8, l_p = 1.15 m):** rms error spread over m_p "
                     f"(max − min)/mean: mcg/coop {spread['MCG-FBL']:.0f} %, pd {spread['PD']:.0f} % (paper: about 4 % "
                     f"and 27 %) — " + ("mcg varies less than pd." if spread["MCG-FBL"] < spread["PD"]
                                       else "mcg does not vary less than pd."))
    else:
        lines.append("**Mass-invariant mcg performance (Table 8):** not measured (no experiment `table8`).")
    return lines


def write_report(sweep_dir: str | Path, extra_claims: list[str] | None = None, extra: list[str] | None = None) -> Path:
    """Tables (Markdown, CSV), figures (PNG) and ``REPORT.md`` under ``sweep_dir``. ``extra_claims``:
    Markdown lines after the claims (``analysis.compare.comparison``: another folder's claims beside
    these); ``extra``: lines at the end (a run's wall time, say)."""
    d = Path(sweep_dir)
    rows, manifest = load(d)
    tables = build_tables(rows, manifest)
    write_tables(tables, d / "tables")
    figs = plots.heatmaps(rows, d / "figures") + plots.distributions(rows, d / "figures")
    status = rows["status"].value_counts().to_dict()
    first = rows.iloc[0]
    n_expected = manifest.get("n_rows", len(rows)) if manifest else len(rows)
    lines = [f"# Sweep report: {manifest.get('name', d.name) if manifest else d.name}", "",
             f"Rows: {len(rows)} of {n_expected} ({n_expected - len(rows)} missing); status: "
             + ", ".join(f"{k} {v}" for k, v in sorted(status.items())) + ".",
             f"Config hash `{first['config_hash']}`, package {first['package_version']}, commit `{first['git_commit']}`, "
             f"jax {first['jax_version']}, mujoco {first['mujoco_version']}, mjx {first['mjx_version']}, device "
             f"`{first['device_kind']}` ({int(first['n_devices'])}), plant `{first['plant']}`; "
             f"report written {time.strftime('%Y-%m-%d')}.", "",
             "Cells: our Monte-Carlo mean ± 95 % interval (Student t over the seeds), the paper's value beside it. "
             "Diverged rollouts are left out of the means and counted; `[used/expected]` marks a cell with fewer "
             "rollouts than seeds.", "",
             "## Where the paper's claims hold in these numbers", ""]
    lines += [f"- {c}" for c in claims({t.number: t for t in tables})]
    lines += ["", "Our readings where the paper is silent, and the likely causes of the disagreements (gains the "
              "paper does not give, the arm's reach, the literal WLS that puts the correction on the platform), "
              "are in `docs/controllers.md`, claim by claim; the Monte-Carlo model is in `docs/sweeps.md`."]
    if extra_claims:
        lines += ["", *extra_claims]
    if design.has_design(rows):
        lines += ["", *design.section(rows, d)]
    lines += ["", "## Tables", ""]
    if not tables:
        lines.append("No experiment named `table5` … `table9` in this sweep.")
    for t in tables:
        lines += [t.markdown(), ""]
    lines += ["## All experiments", "", format_table(summary(rows)), "", "## Figures", ""]
    for f in figs:
        lines += [f"![{f.stem}](figures/{f.name})", ""]
    lines += list(extra or [])
    path = d / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path
