"""The paper's claims in two sweep folders side by side (``quadarm report DIR --compare OTHER``).

Each claim line of ``report.claims`` is split into its title (the bold part), our figures and
its verdict (``agrees``, ``partly``, ``disagrees``, or none where the line states an ordering or
a spread); the table says, claim by claim, whether the conclusion is the same in both folders.
Made for the question "do 32 seeds change what 4 seeds said?" (results/paper against
results/claims), so it also lists the widest 95 % intervals of both.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from mjx_quadarm.analysis import load
from mjx_quadarm.analysis.report import claims
from mjx_quadarm.analysis.tables import build_tables

_VERDICT = re.compile(r"— (agrees|partly|disagrees)\b")
_TITLE = re.compile(r"^\*\*(.+?)\*\*\s*")


def _split(line: str) -> tuple[str, str, str]:
    title = _TITLE.match(line)
    name = (title.group(1).rstrip(":") if title else line[:40]).split(" (")[0]  # the claim, not where it is read
    body = line[title.end():] if title else line
    verdict = _VERDICT.search(body)
    return name, body.strip(), verdict.group(1) if verdict else ""


def claim_records(sweep_dir: str | Path) -> tuple[pd.DataFrame, dict]:
    """``(records, tables)``: one record per claim (title, text, verdict) of a sweep folder."""
    rows, manifest = load(Path(sweep_dir))
    tables = {t.number: t for t in build_tables(rows, manifest)}
    recs = [dict(zip(("claim", "text", "verdict"), _split(c))) for c in claims(tables)]
    return pd.DataFrame(recs), tables


def widest_intervals(tables: dict, n: int = 3) -> list[str]:
    """The ``n`` widest 95 % intervals of our cells relative to their means, as ``"Table N row / column: m ± h"``."""
    out = []
    for t in tables.values():
        df = t.long[(t.long["source"] == "ours")] if "ci95" in t.long else t.long.iloc[:0]
        for _, r in df.iterrows():
            m, h = r["mean"], r.get("ci95", np.nan)
            if np.isfinite(m) and np.isfinite(h) and abs(m) > 1e-9:
                out.append((abs(h / m), f"Table {t.number} {r['row']} / {r['column']}: {m:.3g} ± {h:.2g}"))
    return [s for _, s in sorted(out, reverse=True)[:n]]


def seeds(rows) -> str:
    """The Monte-Carlo seeds per point of a sweep's table experiments (a range if they differ)."""
    t = rows[rows["experiment"].astype(str).str.startswith("table")]
    n = t.groupby(["experiment", "controller", "mode", "k_coup", "m_p", "l_p", "speed"])["seed"].nunique()
    return str(int(n.max())) if n.min() == n.max() else f"{int(n.min())}-{int(n.max())}"


def comparison(this_dir: str | Path, other_dir: str | Path) -> list[str]:
    """Markdown lines, a heading first: the claims of ``other_dir`` and ``this_dir`` side by side."""
    a, ta = claim_records(other_dir)
    b, tb = claim_records(this_dir)
    this_label = f"this sweep ({seeds(load(Path(this_dir))[0])} seeds)"
    other_label = f"`{other_dir}` ({seeds(load(Path(other_dir))[0])} seeds)"
    m = a.merge(b, on="claim", how="outer", suffixes=("_other", "_this"))
    lines = [f"## The claims here against `{other_dir}`", "",
             f"| claim | {other_label} | {this_label} | conclusion |", "| --- | --- | --- | --- |"]
    text = lambda x: x if isinstance(x, str) else ""  # noqa: E731  (a claim one folder lacks: NaN)
    for _, r in m.iterrows():
        ta_, tb_ = text(r.get("text_other")), text(r.get("text_this"))
        va, vb = text(r.get("verdict_other")), text(r.get("verdict_this"))
        if ta_.startswith("not measured") or tb_.startswith("not measured") or not ta_ or not tb_:
            same = "not measured in both"
        elif va or vb:
            same = "same" if va == vb else f"changed ({va or '—'} → {vb or '—'})"
        else:
            same = "an ordering or spread: compare the figures"
        cell = lambda x: x.replace("|", "\\|") if x else "not measured"  # noqa: E731
        lines.append(f"| {r['claim']} | {cell(ta_)} | {cell(tb_)} | {same} |")
    lines += ["", f"Widest 95 % intervals (relative to the mean), {other_label}: "
              + "; ".join(widest_intervals(ta)) + f". {this_label}: " + "; ".join(widest_intervals(tb)) + "."]
    return lines
