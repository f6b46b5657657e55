"""Robustness heatmaps over (m_p, l_p) and (speed, k_coup), and Monte-Carlo distributions (matplotlib).

Every cell is the Monte-Carlo mean over the seeds, diverged rollouts left out; a cell with
diverged rollouts is marked ``×n`` and one with none usable is left blank (grey). Panels of one
figure share one colour scale and one colour bar.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pandas as pd

METRICS = {  # column: (label with unit, number format)
    "max_swing_deg": ("max swing angle [deg]", ".1f"),
    "rms_error_m": ("rms tracking error [m]", ".3f"),
    "settling_time_s": ("swing settling time [s]", ".1f"),
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


SCENARIO_WORDS = {"step": "position step", "figure8": "figure-8 path", "square": "square path",
                  "accel_brake": "accelerate-brake run"}
MODE_WORDS = {"none": "no swing compensation", "arm": "arm channel", "uav": "platform channel",
              "coop": "arm + platform (coop)", "wls": "eq. 31 as printed (wls)"}


def variant(controller: str, mode: str, k_coup: float | None = None) -> str:
    """A controller variant in words, for titles and labels (``k_coup``: the coupling gain shown)."""
    if controller == "pd":
        return "PD, no swing compensation"
    law = "MCG" if controller == "mcg" else "MCG, tuned gains"
    if mode == "none":
        return f"{law}, {MODE_WORDS['none']}"
    return f"{law}, {MODE_WORDS.get(mode, mode)}" + ("" if k_coup is None else f", k_coup = {k_coup:g}")


def scenario_words(scenario: str) -> str:
    return SCENARIO_WORDS.get(scenario, scenario)


def _variants(rows: pd.DataFrame, one_k: bool):
    """(label, rows) per controller/mode; with ``one_k`` coupling modes keep k_coup = 1 (or their largest)."""
    out = []
    est = rows["estimator"] if "estimator" in rows else pd.Series("none", index=rows.index)
    for (c, m, e), r in rows.assign(_est=est).groupby(["controller", "mode", "_est"], sort=False):
        suffix = "" if e == "none" else (" + RLS payload-mass estimate" if e == "rls" else f" + {e}")
        if one_k and c == "mcg" and m != "none":
            k = 1.0 if np.isclose(r["k_coup"], 1.0).any() else float(r["k_coup"].max())
            r = r[np.isclose(r["k_coup"], k)]
            out.append((variant(c, m, k) + suffix, r))
        else:
            out.append((variant(c, m) + suffix, r))
    return out


def _grid(r: pd.DataFrame, ycol: str, xcol: str, metric: str):
    ys, xs = np.sort(r[ycol].unique()), np.sort(r[xcol].unique())
    mean = np.full((len(ys), len(xs)), np.nan)
    ndiv = np.zeros_like(mean, dtype=int)
    for (y, x), g in r.groupby([ycol, xcol]):
        i, j = int(np.searchsorted(ys, y)), int(np.searchsorted(xs, x))
        ok = g.loc[g["status"] != "diverged", metric].astype(float)
        ok = ok[np.isfinite(ok)]
        mean[i, j] = ok.mean() if len(ok) else np.nan
        ndiv[i, j] = int((g["status"] == "diverged").sum())
    return ys, xs, mean, ndiv


def heatmap_figure(panels, ycol, xcol, ylabel, xlabel, metric, title, path):
    """One figure: a heatmap panel per (label, rows), shared colour scale and colour bar."""
    plt = _plt()
    label, fmt = METRICS[metric]
    grids = [(name,) + _grid(r, ycol, xcol, metric) for name, r in panels]
    finite = np.concatenate([g[3][np.isfinite(g[3])] for g in grids])
    if finite.size == 0:
        return None
    vmin, vmax = float(finite.min()), float(finite.max())
    if vmax == vmin:
        vmax = vmin + 1e-9
    n = len(grids)
    fig, axes = plt.subplots(1, n, figsize=(max(3.3 * n + 1.2, 6.0), 3.8), squeeze=False, constrained_layout=True)
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.85")
    im = None
    for ax, (name, ys, xs, mean, ndiv) in zip(axes[0], grids):
        im = ax.imshow(np.ma.masked_invalid(mean), origin="lower", cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
        ax.set_xticks(range(len(xs)), [f"{x:.3g}" for x in xs])
        ax.set_yticks(range(len(ys)), [f"{y:.3g}" for y in ys])
        ax.set_xlabel(xlabel)
        ax.set_title(textwrap.fill(name, 30), fontsize=9)
        for i in range(len(ys)):
            for j in range(len(xs)):
                txt = "" if not np.isfinite(mean[i, j]) else format(mean[i, j], fmt)
                if ndiv[i, j]:
                    txt += f"\n×{ndiv[i, j]}"
                if txt:
                    bright = np.isfinite(mean[i, j]) and (mean[i, j] - vmin) / (vmax - vmin) > 0.6
                    ax.text(j, i, txt, ha="center", va="center", fontsize=8, color="black" if bright else "white")
    axes[0][0].set_ylabel(ylabel)
    fig.colorbar(im, ax=list(axes[0]), label=label, shrink=0.9)
    fig.suptitle(f"{label[0].upper()}{label[1:]}: {title}", fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def heatmaps(rows: pd.DataFrame, out: str | Path) -> list[Path]:
    """Heatmaps over (m_p, l_p) and over (speed, k_coup) of every experiment that spans such a grid."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for exp, r in rows.groupby("experiment", sort=False):
        metrics = [m for m in METRICS if r[m].notna().any()]
        scen = r["scenario"].iloc[0]
        for v, rv in r.groupby("speed"):
            if rv["m_p"].nunique() >= 2 and rv["l_p"].nunique() >= 2:
                for m in metrics:
                    p = heatmap_figure(_variants(rv, one_k=True), "m_p", "l_p", "payload mass m_p [kg]",
                                       "cable length l_p [m]", m,
                                       f"{scenario_words(scen)} at {v:g} m/s (experiment {exp})\nMonte-Carlo "
                                       f"mean over {rv['seed'].nunique()} seed(s); ×n: diverged rollouts left out",
                                       out / f"heatmap_{exp}_mass_length_{m}.png")
                    paths += [p] if p else []
        coupled = r[(r["controller"] == "mcg") & (r["mode"] != "none")]
        tuned = r[r["controller"] == "tuned"]
        for (mp, lp), rp in coupled.groupby(["m_p", "l_p"]):
            if rp["speed"].nunique() >= 2 and rp["k_coup"].nunique() >= 2:
                rt = tuned[np.isclose(tuned["m_p"], mp) & np.isclose(tuned["l_p"], lp)]
                panels = [(variant("mcg", md), g) for md, g in rp.groupby("mode", sort=False)]
                panels += [(variant("tuned", md) + " (its own k_coup)", g) for md, g in rt.groupby("mode", sort=False)]
                for m in metrics:
                    p = heatmap_figure(panels,
                                       "speed", "k_coup", "speed v [m/s]", "coupling gain k_coup [-]", m,
                                       f"{scenario_words(scen)}, m_p = {mp:g} kg, l_p = {lp:g} m (experiment "
                                       f"{exp})\nMonte-Carlo mean over {rp['seed'].nunique()} seed(s); ×n: "
                                       f"diverged rollouts left out",
                                       out / f"heatmap_{exp}_speed_coupling_{m}.png")
                    paths += [p] if p else []
    return paths


def distributions(rows: pd.DataFrame, out: str | Path) -> list[Path]:
    """Per experiment: each metric's Monte-Carlo distribution per controller (box plot and the rollouts)."""
    plt = _plt()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for exp, r in rows.groupby("experiment", sort=False):
        metrics = [m for m in METRICS if r[m].notna().any()]
        vs = _variants(r, one_k=True)
        width = max(1.0 * len(vs), 3.6)  # an inch a controller variant: its label in words fits
        fig, axes = plt.subplots(1, len(metrics), figsize=(max(width * len(metrics) + 0.6, 6.0), 4.2), squeeze=False,
                                 constrained_layout=True)
        for ax, m in zip(axes[0], metrics):
            data, labels = [], []
            for name, g in vs:
                ok = g.loc[g["status"] != "diverged", m].astype(float)
                data.append(ok[np.isfinite(ok)].to_numpy())
                ndiv = int((g["status"] == "diverged").sum())
                labels.append(textwrap.fill(name, 16) + (f"\n(×{ndiv} diverged)" if ndiv else ""))
            ax.boxplot([d if len(d) else [np.nan] for d in data], showfliers=False)
            for i, d in enumerate(data):
                jitter = np.linspace(-0.12, 0.12, len(d)) if len(d) > 1 else np.zeros(len(d))
                ax.plot(np.full(len(d), i + 1) + jitter, d, "o", ms=3, alpha=0.6, color="C0")
            if m == "settling_time_s" and "settled" in r:
                never = [int((g["settled"] == False).sum()) for _, g in vs]  # noqa: E712 (nullable booleans)
                labels = [lab + (f"\n{k} never settled:\nwindow length" if k else "") for lab, k in zip(labels, never)]
            ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
            ax.set_ylabel(METRICS[m][0])
            ax.grid(True, axis="y", alpha=0.3)
        n_seeds = r["seed"].nunique()
        fig.suptitle(f"{scenario_words(r['scenario'].iloc[0])} (experiment {exp})\nevery rollout over {n_seeds} "
                     f"seed(s) and the experiment's grid points; diverged rollouts left out", fontsize=10)
        path = out / f"distribution_{exp}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)
    return paths
