"""Adam, CMA-ES and random search on one training set, side by side: results/tuning_methods/REPORT.md.

Each method is one `quadarm tune` of sweeps/tuning_methods.toml (its `[tune] method` and `steps`
replaced) in a process of its own, so compile and wall times are its own; then the losses against
rollouts and against wall time (one figure each) and the held-out paired comparison are written.

  python sweeps/tuning_methods.py OUT [--adam-steps 90] [--generations 40] [--methods adam,cmaes,random]
                                      [--spec sweeps/tuning_methods.toml] [--report-only]

Counting rollouts: a search's generation flies every candidate and its centre on every training
vehicle from the start (`population + 1` rollouts a vehicle); an Adam step flies the windows once
(one span a vehicle, forward and back) and, when it re-anchors, the reference rollout once more.
The backward pass is in the wall time, not in the count.
"""
from __future__ import annotations

import argparse
import json
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import matplotlib
import pandas as pd

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COLOURS = {"adam": "tab:blue", "cmaes": "tab:orange", "random": "tab:grey"}
METRICS = (("rms_error_m", "rms error [m]", ".4f"), ("max_swing_deg", "max swing [deg]", ".2f"))


def spec_for(text: str, method: str, steps: int) -> str:
    text = re.sub(r'^method = "[a-z]+"', f'method = "{method}"', text, count=1, flags=re.M)
    return re.sub(r"^steps = \d+", f"steps = {steps}", text, count=1, flags=re.M)


def run_method(out: Path, spec_text: str, method: str, steps: int) -> float:
    path = out / "specs" / f"{method}.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(spec_for(spec_text, method, steps))
    t0 = time.perf_counter()
    log = (out / f"{method}.log").open("w")
    rc = subprocess.call([sys.executable, "-m", "mjx_quadarm.cli", "tune", str(path), "--out", str(out / method),
                          "--no-progress"], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    if rc:
        sys.exit(f"tuning_methods: {method} exited {rc} (see {out / f'{method}.log'})")
    return time.perf_counter() - t0


def curve(out: Path, method: str) -> pd.DataFrame:
    """Per evaluation: cumulative rollouts (vehicle-rollouts of the span), wall seconds (compile
    apart), the best fresh finite loss so far."""
    tdir = out / method / "tuning"
    h = pd.read_parquet(tdir / "history.parquet")
    info = json.loads((tdir / "tune.json").read_text())
    n_v = int(info["n_vehicles"])
    if method == "adam":
        per = n_v * (1 + h["fresh"].astype(int))
        best = h["loss"].where(h["fresh"] & h["finite"]).cummin().ffill()
    else:
        per = n_v * (info["population"] + 1) + 0 * h["step"]
        best = h["best_loss"]
    return pd.DataFrame({"step": h["step"], "rollouts": per.cumsum(), "wall_s": h["wall_s"].cumsum(), "best": best,
                         "loss": h["loss"]}).assign(method=method, compile_s=info["compile_s"])


def at_budget(c: pd.DataFrame, col: str, budget: float) -> float:
    """The best loss a method had reached once ``col`` was at most ``budget``."""
    inside = c[c[col] <= budget * (1 + 1e-9)]
    return float(inside["best"].iloc[-1]) if len(inside) else float("nan")


def heldout(out: Path, methods) -> pd.DataFrame:
    from mjx_quadarm.sweep.store import load_rows

    keys = ["m_p", "l_p", "speed", "seed"]
    frames = []
    for m in methods:
        rows = load_rows(out / m)
        tuned = rows[rows["controller"].str.startswith("tuned")].set_index(keys)
        table4 = rows[rows["controller"].str.startswith("mcg")].set_index(keys)
        frames.append(pd.DataFrame({f"{k}_{m}": tuned[k] for k, _, _ in METRICS}
                                   | {f"status_{m}": tuned["status"]}))
        if m == methods[0]:
            frames.append(pd.DataFrame({f"{k}_table4": table4[k] for k, _, _ in METRICS}
                                       | {"status_table4": table4["status"]}))
    return pd.concat(frames, axis=1).reset_index()


def machine() -> str:
    import jax

    d = jax.devices()[0]
    cpu = ""
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    import os

    return (f"{d.platform}: {d.device_kind}" + (f" ({cpu}, {os.cpu_count()} cores)" if d.platform == "cpu" else "")
            + f", jax {jax.__version__}, Python {platform.python_version()}")


def report(out: Path, methods, walls: dict) -> Path:
    from mjx_quadarm.analysis.tables import mean_ci_text

    curves = {m: curve(out, m) for m in methods}
    where = machine()
    for col, label, name in (("rollouts", "vehicle rollouts of the span (cumulative)", "loss_vs_rollouts.png"),
                             ("wall_s", "wall time of the optimizer steps [s] (compile apart)", "loss_vs_wall.png")):
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        for m, c in curves.items():
            ax.step(c[col], c["best"], where="post", color=COLOURS[m], label=f"{m} (best so far)")
            ax.plot(c[col], c["loss"], ".", color=COLOURS[m], alpha=0.35, ms=3)
        ax.set_xlabel(label)
        ax.set_ylabel("training loss (whole span, fresh)")
        ax.set_title(f"training loss, {where.split(' (')[0].split(', ')[0]}", fontsize=9)
        ax.legend(fontsize=8)
        fig.text(0.01, 0.01, where, fontsize=6)
        fig.tight_layout()
        fig.savefig(out / name, dpi=120)
        plt.close(fig)
    lines = ["# Adam, CMA-ES and random search on one training set", "",
             f"`python sweeps/tuning_methods.py {out.name}` on {where}; spec `sweeps/tuning_methods.toml` "
             f"(each method's as run: `specs/`). Written {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}.", "",
             "## Training", "", "| method | evaluations | rollouts | compile [s] | steps' wall [s] | command's wall [s] "
             "| loss at the start | best loss |", "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for m, c in curves.items():
        lines.append(f"| {m} | {len(c)} | {int(c['rollouts'].iloc[-1])} | {c['compile_s'].iloc[0]:.1f} | "
                     f"{c['wall_s'].iloc[-1]:.1f} | {walls.get(m, float('nan')):.0f} | {c['loss'].iloc[0]:.5g} | "
                     f"{c['best'].iloc[-1]:.5g} |")
    r_min = min(float(c["rollouts"].iloc[-1]) for c in curves.values())
    w_min = min(float(c["wall_s"].iloc[-1]) for c in curves.values())
    lines += ["", f"At equal budgets (the smallest method's total): best loss after {int(r_min)} rollouts and after "
              f"{w_min:.0f} s of optimizer steps.", "", "| method | at equal rollouts | at equal wall time |",
              "| --- | --- | --- |"]
    for m, c in curves.items():
        lines.append(f"| {m} | {at_budget(c, 'rollouts', r_min):.5g} | {at_budget(c, 'wall_s', w_min):.5g} |")
    lines += ["", "![loss against rollouts](loss_vs_rollouts.png) ![loss against wall time](loss_vs_wall.png)", ""]
    held = heldout(out, methods)
    lines += ["## Held out (tendon plant, sensor noise, 4 points x 4 seeds)", "",
              "Differences paired over the (point, seed) pairs, mean ± 95 % interval; negative is better.", "",
              "| comparison | pairs | " + " | ".join(f"Δ {label}" for _, label, _ in METRICS) + " |",
              "| --- | --- | " + " | ".join("---" for _ in METRICS) + " |"]
    pairs = [(m, "table4") for m in methods] + [(a, b) for i, a in enumerate(methods) for b in methods[i + 1:]]
    for a, b in pairs:
        ok = (held[f"status_{a}"] != "diverged") & (held[f"status_{b}"] != "diverged")
        cells = [mean_ci_text(held.loc[ok, f"{k}_{a}"] - held.loc[ok, f"{k}_{b}"], "+.3g") for k, _, _ in METRICS]
        lines.append(f"| {a} - {b} | {int(ok.sum())} | " + " | ".join(cells) + " |")
    lines += ["", "| gains | " + " | ".join(label for _, label, _ in METRICS) + " | diverged | left domain |",
              "| --- | " + " | ".join("---" for _ in METRICS) + " | --- | --- |"]
    for m in ["table4", *methods]:
        cells = [mean_ci_text(held[f"{k}_{m}"], fmt, fmt) for k, _, fmt in METRICS]
        st = held[f"status_{m}"]
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {int((st == 'diverged').sum())} | "
                     f"{int((st == 'left_domain').sum())} |")
    held.to_csv(out / "heldout_pairs.csv", index=False)
    path = out / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--spec", default=str(ROOT / "sweeps" / "tuning_methods.toml"))
    p.add_argument("--adam-steps", type=int, default=90)
    p.add_argument("--generations", type=int, default=40)
    p.add_argument("--methods", default="adam,cmaes,random")
    p.add_argument("--report-only", action="store_true")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    methods = a.methods.split(",")
    text = Path(a.spec).read_text()
    walls_path = out / "walls.json"
    walls = json.loads(walls_path.read_text()) if walls_path.exists() else {}
    if not a.report_only:
        for m in methods:
            if m not in walls:
                walls[m] = run_method(out, text, m, a.adam_steps if m == "adam" else a.generations)
                walls_path.write_text(json.dumps(walls, indent=1))
    print(report(out, methods, walls))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
