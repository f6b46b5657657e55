"""A fidelity study (a spec with ``[variants]``, e.g. ``sweeps/fidelity.toml``): what each modeling
choice of the plant changes in the numbers behind the paper's claims.

The study's folder holds one sweep folder per variant (``OUT/variants/<name>``, ``variants.json``
naming them in the spec's order). Every variant flies the same rows with the same Monte-Carlo
draws (keys per row), so a variant's effect is a *paired* difference: variant minus ``ours`` (the
tendon plant of SPEC section 3), seed by seed, with its 95 % interval (Student t over the seeds).
An effect whose interval excludes zero is marked ``*``.
"""

from __future__ import annotations

import json
import os
import math
from pathlib import Path

import numpy as np
import pandas as pd

from mjx_quadarm.analysis import load
from mjx_quadarm.analysis.tables import markdown_lines, mean_ci_text, t975
from mjx_quadarm.plant.options import PlantOptions
from mjx_quadarm.sweep.spec import VARIANTS_DIR

REFERENCE = "ours"
INDEX_FILE = "variants.json"
# (column, label, format) of the metrics the study reports
METRICS = (("max_swing_deg", "max swing [deg]", ".3g"), ("rms_swing_deg", "rms swing [deg]", ".3g"),
           ("rms_error_m", "rms error [m]", ".3g"), ("settling_time_s", "settling [s]", ".3g"))
_PAIR = ["experiment", "controller", "mode", "m_p", "l_p", "speed", "k_coup", "seed"]


def is_study(out: str | Path) -> bool:
    """Whether ``out`` is a study folder (a sweep of a spec with ``[variants]``)."""
    return (Path(out) / INDEX_FILE).is_file()


def write_index(out: str | Path, names) -> Path:
    """``OUT/variants.json``: the variants' names in the spec's order."""
    path = Path(out) / INDEX_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".json.{os.getpid()}.tmp")  # the processes of one study each write it
    tmp.write_text(json.dumps({"variants": list(names)}, indent=1) + "\n")
    tmp.replace(path)
    return path


def load_study(out: str | Path):
    """``(rows with a variant column, {variant: manifest})`` of a study folder."""
    out = Path(out)
    names = json.loads((out / INDEX_FILE).read_text())["variants"]
    frames, manifests = [], {}
    for n in names:
        rows, manifests[n] = load(out / VARIANTS_DIR / n)
        frames.append(rows.assign(variant=n))
    return pd.concat(frames, ignore_index=True), manifests


def _point(r) -> str:
    return f"{r['experiment']} ({r['m_p']:g} kg, {r['l_p']:g} m, {r['speed']:g} m/s)"


def _labelled(rows: pd.DataFrame) -> pd.DataFrame:
    d = rows.copy()
    d["point"] = d.apply(_point, axis=1)
    d["law"] = d["controller"] + "/" + d["mode"]
    return d[d["status"] != "diverged"]


def _paired(a: pd.DataFrame, b: pd.DataFrame, metric: str):
    """Seed-paired ``a - b`` of ``metric``: (mean, 95 % half-width, n)."""
    j = a.set_index(_PAIR)[metric].astype(float) - b.set_index(_PAIR)[metric].astype(float)
    x = j.to_numpy()
    x = x[np.isfinite(x)]
    if len(x) < 2:
        return (float(x.mean()) if len(x) else float("nan")), float("nan"), len(x)
    return float(x.mean()), float(t975(len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x))), len(x)


def _diff_text(mean: float, ci: float, fmt: str) -> str:
    if not np.isfinite(mean):
        return "—"
    mark = " *" if np.isfinite(ci) and abs(mean) > ci else ""
    return f"{mean:+{fmt}} ± {ci:.2g}{mark}" if np.isfinite(ci) else f"{mean:+{fmt}}"


def means_table(rows: pd.DataFrame, metric: str, fmt: str, names) -> pd.DataFrame:
    """Rows (point, law), one column per variant: Monte-Carlo mean ± 95 % interval."""
    d = _labelled(rows)
    out = []
    for (pt, law), g in d.groupby(["point", "law"], sort=False):
        out.append({"point": pt, "law": law,
                    **{n: mean_ci_text(g.loc[g["variant"] == n, metric], fmt) for n in names}})
    return pd.DataFrame(out)


def effects_table(rows: pd.DataFrame, metric: str, fmt: str, names) -> pd.DataFrame:
    """Rows (point, law), one column per variant other than ``ours``: paired difference to ``ours``."""
    d = _labelled(rows)
    out = []
    for (pt, law), g in d.groupby(["point", "law"], sort=False):
        ref = g[g["variant"] == REFERENCE]
        out.append({"point": pt, "law": law,
                    **{n: _diff_text(*_paired(g[g["variant"] == n], ref, metric)[:2], fmt)
                       for n in names if n != REFERENCE}})
    return pd.DataFrame(out)


def coop_minus_uav(rows: pd.DataFrame, names, metric: str = "max_swing_deg") -> pd.DataFrame:
    """Rows: points; columns: variants; cells: seed-paired ``mcg/coop - mcg/uav`` of ``metric``."""
    d = _labelled(rows)
    out = []
    for pt, g in d.groupby("point", sort=False):
        row = {"point": pt}
        for n in names:
            v = g[g["variant"] == n]
            coop, uav = (v[v["law"] == law].assign(mode="x") for law in ("mcg/coop", "mcg/uav"))
            row[n] = _diff_text(*_paired(coop, uav, metric)[:2], ".3g")
        out.append(row)
    return pd.DataFrame(out)


def _largest_effects(rows: pd.DataFrame, names) -> list[str]:
    """One line per variant: its largest relative paired effects (intervals excluding zero)."""
    d = _labelled(rows)
    lines = []
    for n in names:
        if n == REFERENCE:
            continue
        found = []
        for metric, label, fmt in METRICS:
            for (pt, law), g in d.groupby(["point", "law"], sort=False):
                ref = g[g["variant"] == REFERENCE]
                m, ci, _ = _paired(g[g["variant"] == n], ref, metric)
                base = float(ref[metric].astype(float).mean())
                if np.isfinite(ci) and abs(m) > ci and base:
                    found.append((abs(m / base), f"{label} of {law} at {pt} {m:+{fmt}} ({100 * m / base:+.0f} %)"))
        found.sort(key=lambda t: -t[0])
        if not found:
            lines.append(f"- **{n}**: no effect whose interval excludes zero.")
        else:
            lines.append(f"- **{n}**: {len(found)} effects whose interval excludes zero; the largest: "
                         + "; ".join(t for _, t in found[:3]) + ".")
    return lines


def section(rows: pd.DataFrame, names, options: dict | None = None) -> list[str]:
    """Markdown lines of the study's report section "What the modeling choices change"."""
    lines = ["## What the modeling choices change", "",
             f"Each variant flies the same {rows[rows['variant'] == names[0]].shape[0]} rollouts (same rows, seeds and "
             "Monte-Carlo draws); the effects are seed-paired differences to `ours` (the tendon plant of SPEC "
             "section 3) with 95 % intervals, `*` where the interval excludes zero. The controllers' model is "
             "Table 3's in every variant, so a variant that moves the plant away from it is also a model error "
             "the laws must tolerate.", ""]
    if options:
        lines += ["| variant | plant options |", "| --- | --- |"]
        default = PlantOptions().as_dict()

        def changed(o):  # the options a variant sets (the rest are the tendon plant's)
            return ", ".join(f"{k} = {v}" for k, v in (o or {}).items() if default.get(k) != v) or "none (SPEC section 3)"

        lines += [f"| {n} | {changed(options.get(n))} |" for n in names]
        lines.append("")
    lines += ["### The largest effects", "", *_largest_effects(rows, names), "",
              "### mcg/coop − mcg/uav (the coupling's own benefit), max swing [deg]", "",
              "Negative: coop swings less than uav. The paper's ordering coop < uav holds where the interval is "
              "below zero.", "", *markdown_lines(coop_minus_uav(rows, names)), ""]
    for metric, label, fmt in METRICS:
        lines += [f"### {label}: means", "", *markdown_lines(means_table(rows, metric, fmt, names)), "",
                  f"### {label}: variant − ours (seed-paired)", "",
                  *markdown_lines(effects_table(rows, metric, fmt, names)), ""]
    return lines


def write_study_report(out: str | Path, extra: list[str] | None = None) -> Path:
    """``OUT/REPORT.md`` of a study folder: its variants, status, and the section above."""
    out = Path(out)
    rows, manifests = load_study(out)
    names = list(manifests)
    opts = {n: (m or {}).get("spec", {}).get("plant_options") for n, m in manifests.items()}
    first = rows.iloc[0]
    status = rows.groupby("variant", sort=False)["status"].value_counts().unstack(fill_value=0)
    lines = [f"# Fidelity study: {out.name}", "",
             f"{len(names)} variants × {len(rows) // max(len(names), 1)} rollouts; commit `{first['git_commit']}`, "
             f"jax {first['jax_version']}, mujoco {first['mujoco_version']}, device `{first['device_kind']}` "
             f"({int(first['n_devices'])}).", "", "Status per variant:", "",
             *markdown_lines(status.reset_index()), "", *section(rows, names, opts), *(extra or [])]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path
