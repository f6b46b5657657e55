"""Console summaries of a sweep's rows (the table ``quadarm sweep`` prints) and Markdown formatting."""

from __future__ import annotations


def summary(rows):
    """Per experiment and controller: rollouts, status counts, mean rms error and max swing."""
    import pandas as pd

    if rows.empty:
        return pd.DataFrame()
    keys = ["experiment", "controller", "mode", "k_coup"] + (["estimator"] if "estimator" in rows else [])
    g = rows.groupby(keys, sort=False)
    table = pd.DataFrame({
        "rollouts": g.size(),
        "ok": g["status"].agg(lambda s: int((s == "ok").sum())),
        "left_domain": g["status"].agg(lambda s: int((s == "left_domain").sum())),
        "diverged": g["status"].agg(lambda s: int((s == "diverged").sum())),
        "rms_error_m": g["rms_error_m"].mean(),
        "max_swing_deg": g["max_swing_deg"].mean(),
    })
    return table.reset_index()


def format_table(df, floatfmt: str = ".4g") -> str:
    """A DataFrame as a Markdown table."""
    cols = list(df.columns)
    cell = lambda v: format(v, floatfmt) if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join(" --- " for _ in cols) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)
