"""Tables 5-9 of the paper rebuilt from a sweep's rows, side by side with the paper's values.

Each of our cells is the Monte-Carlo mean over the seeds of one (experiment, controller, mode,
k_coup, grid point) with its 95 % confidence interval (Student t, ``mean +- t * sd / sqrt(n)``).
Diverged rollouts are left out of the mean and counted; so are missing ones (fewer rows than
the spec's seeds): such a cell shows ``[used/expected]``. ``left_domain`` rollouts are averaged
(the domain is informational, SPEC section 7) and counted in each table's ``health`` line.

Table N is built from the experiment named ``tableN`` (as in ``sweeps/paper.toml``); a table
whose experiment is absent is skipped. Modes with a coupling gain use ``k_coup = 1`` (the
paper's setting); a table of several k_coup values shows only that one. Rows of the controller
variant ``tuned`` (our gradient-tuned gains, with their own k_coup) get their own row or
column, marked "(ours)" / "Tuned", with no paper value. Improvement columns are the paper's:
``100 (baseline - ours) / baseline`` of the two means.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

PAPER_CSV = Path(__file__).with_name("paper_tables.csv")
K_COUP_TABLE = 1.0

# two-sided 95 % Student t quantiles, degrees of freedom 1..30
_T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042]


def t975(dof: int) -> float:
    """Two-sided 95 % quantile of Student's t (table to 30, Cornish-Fisher beyond)."""
    if dof < 1:
        return float("nan")
    if dof <= 30:
        return _T975[dof - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * dof) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * dof**2)


@dataclass
class Cell:
    """One of our table cells: Monte-Carlo mean, 95 % half-width, and what went into it."""

    mean: float = float("nan")
    ci95: float = float("nan")
    n_used: int = 0
    n_expected: int = 0
    n_diverged: int = 0
    n_left_domain: int = 0

    def text(self, fmt: str) -> str:
        if self.n_used == 0:
            return f"— [0/{self.n_expected}]" if self.n_expected else "—"
        s = format(self.mean, fmt)
        if self.n_used > 1 and np.isfinite(self.ci95):
            s += " ± " + format(self.ci95, fmt)
        if self.n_used < self.n_expected:
            s += f" [{self.n_used}/{self.n_expected}]"
        return s


def cell(rows: pd.DataFrame, metric: str, n_expected: int | None = None) -> Cell:
    """Mean and 95 % interval of ``metric`` over ``rows`` (one cell's rollouts), diverged ones left out."""
    n_exp = len(rows) if n_expected is None else n_expected
    if metric not in rows:  # rows of an older sweep without this column
        return Cell(n_expected=max(n_exp, len(rows)))
    ok = rows[rows["status"] != "diverged"]
    vals = ok[metric].astype(float).to_numpy()
    vals = vals[np.isfinite(vals)]
    c = Cell(n_used=len(vals), n_expected=max(n_exp, len(rows)), n_diverged=int((rows["status"] == "diverged").sum()),
             n_left_domain=int((rows["status"] == "left_domain").sum()))
    if len(vals):
        c.mean = float(vals.mean())
        c.ci95 = float(t975(len(vals) - 1) * vals.std(ddof=1) / math.sqrt(len(vals))) if len(vals) > 1 else float("nan")
    return c


def mean_ci_text(x, fmt: str = ".4g", ci_fmt: str = ".2g") -> str:
    """``mean ± 95 % half-width`` of the finite values of ``x`` (``—`` if none)."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not len(x):
        return "—"
    if len(x) == 1:
        return format(x[0], fmt)
    return f"{format(x.mean(), fmt)} ± {format(t975(len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)), ci_fmt)}"


def markdown_lines(df: pd.DataFrame) -> list[str]:
    """A DataFrame as the lines of a Markdown table."""
    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join(" --- " for _ in cols) + "|"]
    return lines + ["| " + " | ".join(str(v) for v in r) + " |" for r in df.itertuples(index=False)]


def improvement(baseline: float, ours: float) -> float:
    """The paper's improvement column [%]: ``100 (baseline - ours) / baseline``."""
    return 100.0 * (baseline - ours) / baseline if baseline and np.isfinite(baseline) else float("nan")


def load_paper(path: Path = PAPER_CSV) -> pd.DataFrame:
    df = pd.read_csv(path)
    df["mode"] = df["mode"].fillna("")
    return df


def paper_value(paper: pd.DataFrame, table: int, controller: str, mode: str, metric: str, m_p=None, l_p=None,
                speed=None) -> float:
    sel = (paper["table"] == table) & (paper["controller"] == controller) & (paper["mode"] == mode) & (
        paper["metric"] == metric)
    for col, v in (("m_p", m_p), ("l_p", l_p), ("speed", speed)):
        if v is not None:
            sel &= np.isclose(paper[col].astype(float), float(v))
    vals = paper.loc[sel, "value"]
    return float(vals.iloc[0]) if len(vals) else float("nan")


@dataclass
class Table:
    """A rebuilt table: display frame (strings), long numeric frame, and a health line."""

    number: int
    title: str
    display: pd.DataFrame
    long: pd.DataFrame
    health: str
    notes: list[str] = field(default_factory=list)

    def markdown(self) -> str:
        cols = [str(c) for c in self.display.columns]
        lines = [f"### Table {self.number}: {self.title}", "", "| " + " | ".join(cols) + " |",
                 "|" + "|".join(" --- " for _ in cols) + "|"]
        lines += ["| " + " | ".join(str(v) for v in r) + " |" for r in self.display.itertuples(index=False)]
        lines += ["", f"Rollouts: {self.health}"] + [f"{n}" for n in self.notes]
        return "\n".join(lines)


class _Builder:
    """Collects cells of one table into a display frame and a long numeric frame."""

    def __init__(self, number: int, rows: pd.DataFrame, paper: pd.DataFrame, n_seeds: int | None):
        self.number, self.rows, self.paper, self.n_seeds = number, rows, paper, n_seeds
        self.long: list[dict] = []
        self.groups: dict = {}  # (controller, mode, grid) -> (expected rollouts, row ids)

    def has_estimator(self, controller: str, mode: str, estimator: str) -> bool:
        r = self.rows
        return "estimator" in r and bool(((r["controller"] == controller) & (r["mode"] == mode)
                                          & (r["estimator"] == estimator)).any())

    def select(self, controller: str, mode: str, estimator: str | None = None, **grid) -> pd.DataFrame:
        r = self.rows[(self.rows["controller"] == controller) & (self.rows["mode"] == mode)]
        if "estimator" in r and len(r):  # one estimator per cell: the asked one, else "none" where present
            want = estimator or ("none" if (r["estimator"] == "none").any() else str(r["estimator"].iloc[0]))
            r = r[r["estimator"] == want]
        if controller == "mcg" and mode != "none":
            r = r[np.isclose(r["k_coup"], K_COUP_TABLE)]
        for col, v in grid.items():
            r = r[np.isclose(r[col].astype(float), float(v))]
        return r

    def has(self, controller: str, mode: str) -> bool:
        return bool(((self.rows["controller"] == controller) & (self.rows["mode"] == mode)).any())

    def ours(self, row: str, column: str, controller: str, mode: str, metric: str, estimator: str | None = None,
             **grid) -> Cell:
        sel = self.select(controller, mode, estimator, **grid)
        c = cell(sel, metric, self.n_seeds)
        self.groups[(controller, mode, estimator, tuple(sorted(grid.items())))] = (c.n_expected, set(sel["row"]))
        self.long.append({"table": self.number, "row": row, "column": column, "source": "ours", "mean": c.mean,
                          "ci95": c.ci95, "n_used": c.n_used, "n_expected": c.n_expected,
                          "n_diverged": c.n_diverged, "n_left_domain": c.n_left_domain})
        return c

    def theirs(self, row: str, column: str, value: float):
        self.long.append({"table": self.number, "row": row, "column": column, "source": "paper", "mean": value})
        return value

    def derived(self, row: str, column: str, value: float):
        self.long.append({"table": self.number, "row": row, "column": column, "source": "ours", "mean": value})
        return value

    def health(self) -> str:
        """Every rollout behind the table, each counted once."""
        expected = sum(n for n, _ in self.groups.values())
        ids = set().union(*(i for _, i in self.groups.values())) if self.groups else set()
        r = self.rows[self.rows["row"].isin(ids)]
        div, left = int((r["status"] == "diverged").sum()), int((r["status"] == "left_domain").sum())
        return (f"{len(r)} of {expected} expected present, {expected - len(r)} missing; {div} diverged (left out "
                f"of the means), {left} left the working domain (averaged)")


def _fmt(v: float, fmt: str) -> str:
    return "—" if v is None or not np.isfinite(v) else format(v, fmt)


def _pct(v: float) -> str:
    return _fmt(v, ".1f") + ("%" if v is not None and np.isfinite(v) else "")


TABLE_SPECS = {
    5: "step response (0.24 kg, 1.15 m)",
    6: "figure-8 without active swing suppression (pd vs mcg/none)",
    7: "figure-8 at 1.5 m/s with active swing suppression",
    8: "square trajectory over (m_p, l_p)",
    9: "accelerate-brake swing suppression",
}


def table5(b: _Builder) -> pd.DataFrame:
    out = []
    for metric, label, fmt in (("settling_time_s", "Settling time (5%) [s]", ".2f"),
                               ("overshoot_pct", "Overshoot [%]", ".1f"),
                               ("max_swing_deg", "Max swing angle [deg]", ".2f"),
                               ("steady_state_error_cm", "Steady-state error [cm]", ".2f")):
        pd_c, mcg_c = b.ours(label, "PD", "pd", "none", metric), b.ours(label, "MCG-FBL", "mcg", "none", metric)
        p_pd, p_mcg = (b.theirs(label, k, paper_value(b.paper, 5, c, "none", metric))
                       for k, c in (("PD", "pd"), ("MCG-FBL", "mcg")))
        imp = b.derived(label, "Improvement", improvement(pd_c.mean, mcg_c.mean))
        p_imp = b.theirs(label, "Improvement", paper_value(b.paper, 5, "improvement", "", metric))
        out.append({"Metric": label, "PD (ours)": pd_c.text(fmt), "PD (paper)": _fmt(p_pd, "g"),
                    "MCG-FBL (ours)": mcg_c.text(fmt), "MCG-FBL (paper)": _fmt(p_mcg, "g"),
                    "Improvement (ours)": _pct(imp), "Improvement (paper)": _pct(p_imp)})
    return pd.DataFrame(out)


def table6(b: _Builder) -> pd.DataFrame:
    out = []
    for v in sorted(b.rows["speed"].unique()):
        row = f"{v:.2f}"
        rec = {"Speed [m/s]": row}
        means = {}
        for metric, short, fmt in (("rms_error_m", "RMS [m]", ".3f"), ("max_swing_deg", "Max swing [deg]", ".2f")):
            for col, c, m in (("PD", "pd", "none"), ("MCG-FBL", "mcg", "none")):
                cc = b.ours(row, f"{col} {short}", c, m, metric, speed=v)
                means[(col, metric)] = cc.mean
                rec[f"{col} {short} (ours)"] = cc.text(fmt)
                rec[f"{col} {short} (paper)"] = _fmt(b.theirs(row, f"{col} {short}",
                                                              paper_value(b.paper, 6, c, m, metric, speed=v)), "g")
        for metric, short in (("rms_error_m", "RMS"), ("max_swing_deg", "Swing")):
            imp = b.derived(row, f"Advantage {short}", improvement(means[("PD", metric)], means[("MCG-FBL", metric)]))
            rec[f"Advantage {short} (ours)"] = _pct(imp)
            rec[f"Advantage {short} (paper)"] = _pct(b.theirs(row, f"Advantage {short}", paper_value(
                b.paper, 6, "improvement", "", metric, speed=v)))
        out.append(rec)
    return pd.DataFrame(out)


TABLE7_ROWS = (("PD No Arm", "pd", "none"), ("MCG-FBL no compensation", "mcg", "none"),
               ("MCG-FBL No Arm", "mcg", "uav"), ("MCG-FBL With Arm", "mcg", "coop"),
               ("MCG-FBL literal eq. 31 (wls)", "mcg", "wls"), ("MCG-FBL arm only", "mcg", "arm"))
OPTIONAL_ROWS = (("mcg", "wls"), ("mcg", "arm"))  # shown when the sweep has them
TABLE7_PAPER = {("mcg", "none"): 6}  # the paper's Table 6 row at 1.5 m/s is the same setting


def table7(b: _Builder) -> pd.DataFrame:
    """Table 7's three rows plus mcg/none (Table 6's MCG row at 1.5 m/s, SPEC 5) and mcg/wls (the literal
    eq. 31 on all eight columns, the first implementation's coop), then any tuned rows; the figure-8's
    entry peaks (the 2-s speed ramp, SPEC 6) beside the window's."""
    out = []
    variants = [v for v in TABLE7_ROWS if v[1:] not in OPTIONAL_ROWS or b.has(*v[1:])]
    variants += [(f"Tuned MCG-FBL {m} (ours)", "tuned", m) for m in ("uav", "coop") if b.has("tuned", m)]
    for label, c, m in variants:
        rec = {"Control approach": label}
        table = TABLE7_PAPER.get((c, m), 7)
        for metric, short, fmt in (("rms_error_m", "RMS error [m]", ".3f"), ("max_swing_deg", "Max swing [deg]", ".2f")):
            rec[f"{short} (ours)"] = b.ours(label, short, c, m, metric).text(fmt)
            pv = paper_value(b.paper, table, c, m, metric, speed=1.5 if table == 6 else None)
            rec[f"{short} (paper)"] = _fmt(b.theirs(label, short, pv), "g")
        for metric, short, fmt in (("entry_max_swing_deg", "Entry max swing [deg]", ".2f"),
                                   ("entry_max_error_m", "Entry max error [m]", ".3f")):
            rec[f"{short} (ours)"] = b.ours(label, short, c, m, metric).text(fmt)
        arm = [b.ours(label, k, c, m, k) for k in ("max_alpha2_rad", "max_tau_a1_nm", "max_tau_a2_nm")]
        rec["max (|α2| [rad], |τ1|, |τ2| [N·m]) (ours)"] = "(" + ", ".join(_fmt(a.mean, ".3f") for a in arm) + ")"
        att = [b.ours(label, k, c, m, k) for k in ("max_roll_deg", "max_pitch_deg", "max_yaw_deg")]
        rec["(φ, θ, ψ) max [deg] (ours)"] = "(" + ", ".join(_fmt(a.mean, ".2f") for a in att) + ")"
        rec["(φ, θ, ψ) max [deg] (paper)"] = "(" + ", ".join(
            _fmt(b.theirs(label, k, paper_value(b.paper, 7, c, m, k)), "g")
            for k in ("max_roll_deg", "max_pitch_deg", "max_yaw_deg")) + ")"
        out.append(rec)
    return pd.DataFrame(out)


def table8(b: _Builder) -> pd.DataFrame:
    out = []
    pairs = sorted(set(zip(b.rows["m_p"].round(4), b.rows["l_p"].round(4))))
    for mp, lp in pairs:
        row = f"({mp:.2f}, {lp:.2f})"
        rec = {"(m_p, l_p) [kg, m]": row}
        for metric, short, fmt in (("rms_error_m", "RMS [m]", ".3f"), ("max_swing_deg", "Max swing [deg]", ".2f")):
            for col, c, m in (("PD", "pd", "none"), ("MCG-FBL", "mcg", "coop")):
                est = "rls" if c == "mcg" and b.has_estimator(c, m, "rls") else None  # the paper's Table 8 uses RLS
                rec[f"{col} {short} (ours)"] = b.ours(row, f"{col} {short}", c, m, metric, est, m_p=mp,
                                                      l_p=lp).text(fmt)
                rec[f"{col} {short} (paper)"] = _fmt(b.theirs(row, f"{col} {short}", paper_value(
                    b.paper, 8, c, m, metric, m_p=mp, l_p=lp)), "g")
            if b.has("tuned", "coop"):
                est = "rls" if b.has_estimator("tuned", "coop", "rls") else None
                rec[f"Tuned {short} (ours)"] = b.ours(row, f"Tuned {short}", "tuned", "coop", metric, est, m_p=mp,
                                                      l_p=lp).text(fmt)
        out.append(rec)
    return pd.DataFrame(out)


def table9(b: _Builder) -> pd.DataFrame:
    out = []
    pts = b.rows[["m_p", "l_p", "speed"]].round(4).drop_duplicates().sort_values(["m_p", "l_p", "speed"])
    for mp, lp, v in pts.itertuples(index=False):
        row = f"({mp:.2f}, {lp:.2f}) {v:g}"
        rec = {"(m_p, l_p) [kg, m], v [m/s]": row}
        for metric, short, fmt in (("settling_time_s", "Settling [s]", ".2f"), ("max_swing_deg", "Max swing [deg]", ".1f")):
            means = {}
            for mode, label in (("none", "None"), ("arm", "ARM"), ("uav", "UAV"), ("coop", "Coop")):
                cc = b.ours(row, f"{short} {label}", "mcg", mode, metric, m_p=mp, l_p=lp, speed=v)
                means[mode] = cc.mean
                pv = b.theirs(row, f"{short} {label}", paper_value(b.paper, 9, "mcg", mode, metric, m_p=mp, l_p=lp,
                                                                   speed=v))
                rec[f"{short} {label}"] = f"{cc.text(fmt)} ({_fmt(pv, 'g')})"
            if b.has("tuned", "coop"):
                rec[f"{short} Tuned coop"] = b.ours(row, f"{short} Tuned coop", "tuned", "coop", metric, m_p=mp,
                                                    l_p=lp, speed=v).text(fmt)
            pv_none = paper_value(b.paper, 9, "mcg", "none", metric, m_p=mp, l_p=lp, speed=v)
            pv_coop = paper_value(b.paper, 9, "mcg", "coop", metric, m_p=mp, l_p=lp, speed=v)
            imp = b.derived(row, f"{short} Coop vs None", improvement(means["none"], means["coop"]))
            p_imp = b.theirs(row, f"{short} Coop vs None", improvement(pv_none, pv_coop))
            rec[f"{short} Coop vs None"] = f"{_pct(imp)} ({_pct(p_imp)})"
        out.append(rec)
    return pd.DataFrame(out)


BUILDERS = {5: table5, 6: table6, 7: table7, 8: table8, 9: table9}


def expected_seeds(manifest: dict | None, experiment: str) -> int | None:
    if not manifest:
        return None
    for e in manifest.get("spec", {}).get("experiments", []):
        if e.get("name") == experiment:
            return len(e.get("seeds", [])) or None
    return None


def _with_table6_none(rows: pd.DataFrame, t7: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    """Table 7's rows, with table6's mcg/none rows at 1.5 m/s on Table 7's points when table7 has none
    of its own (``sweeps/paper.toml`` flies mcg/none once, in table6: the same setting, SPEC 5)."""
    if ((t7["controller"] == "mcg") & (t7["mode"] == "none")).any() or "speed" not in rows:
        return t7, 0
    t6 = rows[(rows["experiment"] == "table6") & (rows["controller"] == "mcg") & (rows["mode"] == "none")
              & np.isclose(rows["speed"].astype(float), 1.5) & (rows["scenario"] == "figure8")]
    points = set(zip(t7["m_p"].round(6), t7["l_p"].round(6)))
    t6 = t6[[p in points for p in zip(t6["m_p"].round(6), t6["l_p"].round(6))]]
    return (pd.concat([t7, t6]), len(t6)) if len(t6) else (t7, 0)


def build_tables(rows: pd.DataFrame, manifest: dict | None = None, paper: pd.DataFrame | None = None) -> list[Table]:
    """Every table whose experiment ``tableN`` is in ``rows``."""
    paper = load_paper() if paper is None else paper
    out = []
    for n, fn in BUILDERS.items():
        name = f"table{n}"
        r = rows[rows["experiment"] == name] if "experiment" in rows else rows.iloc[:0]
        if r.empty:
            continue
        notes = []
        if n == 7:
            r, borrowed = _with_table6_none(rows, r)
            if borrowed:
                notes.append(f"The sweep's table7 has no mcg/none rows: its row is table6's mcg/none at 1.5 m/s "
                             f"({borrowed} rollouts: the same scenario, point and seeds).")
        b = _Builder(n, r, paper, expected_seeds(manifest, name))
        display = fn(b)
        if n == 9:
            notes.append("Each cell: ours (mean ± 95 % interval) and the paper's value in parentheses.")
        if n == 7:
            notes.append("mcg/none's paper values are Table 6's MCG row at 1.5 m/s (the same setting). mcg/wls is the "
                         "literal reading of eq. 31 (all eight columns, W = M_uu^-1): it puts ~98 % of the correction "
                         "on translation, so it shows what the equation does, not the paper's arm. Entry: the 2-s "
                         "speed ramp before the window (SPEC 6); the paper gives no ramp.")
        if n == 8 and "estimator" in r and set(r["estimator"]) == {"none"}:
            notes.append("The paper's Table 8 mcg runs with RLS payload estimation; these rows use the nominal model "
                         "(no estimator).")
        out.append(Table(n, TABLE_SPECS[n], display, pd.DataFrame(b.long), b.health(), notes))
    return out


def write_tables(tables: list[Table], out: str | Path) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for t in tables:
        (out / f"table{t.number}.md").write_text(t.markdown() + "\n")
        t.long.to_csv(out / f"table{t.number}.csv", index=False)
        paths += [out / f"table{t.number}.md", out / f"table{t.number}.csv"]
    return paths
