"""``quadarm tune``: gradient-based tuning of the mcg gains through batched MJX rollouts (issue 6).

A spec's ``[tune]`` section (``spec.TuneSpec``) says what to train on; ``tune`` runs optax's
Adam with gradient clipping on the truncated-window loss of ``tuning.make_window_loss``,
``vmap``ped over the training vehicles (training points x Monte-Carlo seeds), through the
stability-preserving parameterization ``tuning.to_gains`` (every iterate satisfies Assumption
2). Its output folder ``OUT/tuning/`` holds ``gains.toml`` (the tuned gains, readable by
``quadarm run --gains`` and ``sweep.gains``), ``initial.toml`` (the start), ``history.parquet``
(loss, gradient norm, loss terms and wall time per optimizer step), ``tune.json`` and
``loss_curve.png``. A second call with the same ``[tune]`` reuses them.

``tune_and_evaluate`` (``commands.tune`` adds the report): tune, then run the spec's experiments through
the sweep engine with the tuned gains as the controller variant ``tuned`` (held-out seeds and
points: the sweep's Monte-Carlo keys come from ``sweep.base_seed``, the training's from
``tune.base_seed``), evaluate the tuning loss itself on the same held-out vehicles for Table 4's
gains and the tuned ones (``heldout_loss``); ``commands.tune`` writes ``OUT/TUNING.md``.

Choices (docs/tuning.md): the chosen gains are those of the lowest training loss among the
``steps + 1`` evaluated iterates; training vehicles have perturbed parameters but no sensor
noise and no gust (the evaluation sweep has the spec's noise and gust); the parameterization's
bounds use the nominal vehicle (0.24 kg, 1.15 m); the baseline is Table 4's mcg gains with
``k_coup = 1`` (what the tables use); a tendon training plant runs the sweep's own solver settings
(``plant.TENDON_SOLVER``: one Newton iteration, which reverse mode goes through; MuJoCo's default
solver's ``while_loop`` has no reverse mode, SPEC section 9).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .errors import SpecError
from .sweep.spec import SweepSpec

TUNING_DIR = "tuning"


class TuneResult(NamedTuple):
    gains: object  # MCGGains (numpy), the tuned gains
    initial: object  # MCGGains, the start (Table 4 projected into Assumption 2)
    history: object  # DataFrame, one row per evaluated iterate
    info: dict  # what tune.json holds
    reused: bool  # True when an earlier identical tuning was loaded


def _cast(tree, dtype):
    import jax
    import jax.numpy as jnp

    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), tree)


def _numpy(tree):
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64) if np.ndim(x) else float(x), tree)


def training_rows(spec: SweepSpec):
    """One row per training vehicle: set index, scenario, (m_p, l_p, speed, accel), seed."""
    import pandas as pd

    from . import trajectories as traj

    rows = []
    for i, t in enumerate(spec.tune.train):
        for mp, lp, v in t.points:
            sp = traj.make_params(t.scenario, v)
            for s in spec.tune.seeds:
                rows.append({"set": i, "scenario": t.scenario.value, "m_p": mp, "l_p": lp, "speed": float(sp.speed),
                             "accel": float(sp.accel), "seed": s})
    return pd.DataFrame(rows)


def _reference_vehicle(dtype=None):
    """The nominal vehicle (0.24 kg, 1.15 m) whose mass and inertia set the parameterization's bounds;
    ``dtype=None``: NumPy float64 (no JAX arrays, no x64 needed)."""
    import jax

    from .params import nominal_params

    v = nominal_params().vehicle
    if dtype is None:
        return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), v)
    return _cast(v, dtype)


def start_gains(spec: SweepSpec):
    """Table 4's mcg gains with ``init_k_coup``, projected into Assumption 2 (the tuner's start)."""
    from .controllers import mcg_gains
    from .tuning import project

    return _numpy(project(mcg_gains(spec.tune.init_k_coup), _reference_vehicle()))


def make_objective(spec: SweepSpec, dtype=None):
    """``(objective(raw) -> (mean loss, mean terms), raw0, to_gains(raw))`` over the training vehicles."""
    import jax
    import jax.numpy as jnp

    from . import montecarlo as mcarlo
    from . import trajectories as traj
    from .params import PlantParams, nominal_params
    from .plant import Plant
    from .tuning import LossWeights, from_gains, make_window_loss, to_gains

    ts = spec.tune
    dtype = dtype or jnp.zeros(()).dtype
    plant = Plant(ts.plant)  # the sweep's own solver settings (the tendon's are reverse-differentiable)
    dt = float(nominal_params().actuator.dt)
    window_steps = int(round(ts.window_s / dt))
    start_steps = int(round(ts.start_s / dt))
    ref = _reference_vehicle(dtype)
    act = _cast(nominal_params().actuator, dtype)
    pert = _cast(spec.perturbation, dtype)
    template = _cast(start_gains(spec), dtype)
    raw0 = _cast(from_gains(template, ref), dtype)
    weights = LossWeights(*ts.weights)
    rows = training_rows(spec)
    parts = []
    for i, t in enumerate(ts.train):
        r = rows[rows["set"] == i]
        loss = make_window_loss(plant, ts.mode.value, t.scenario.value, window_steps, ts.n_windows, weights,
                                start_steps=start_steps, param_model=ref)
        inputs = tuple(jnp.asarray(r[c].to_numpy(), dtype) for c in ("m_p", "l_p", "speed", "accel")) + (
            jnp.asarray(r["seed"].to_numpy(), jnp.int32),)
        parts.append((loss, inputs))

    def objective(raw):
        total, terms, n = 0.0, 0.0, 0
        for loss, (mp, lp, v, a, seed) in parts:
            def one(mp, lp, v, a, seed, loss=loss):
                model = ref._replace(mp=mp, lp=lp)
                truth = mcarlo.vehicle_for(ts.base_seed, seed, model, pert, mcarlo.Gust()).true
                return loss(raw, template, PlantParams(truth, act), model, traj.ScenarioParams(v, a))

            values, t = jax.vmap(one)(mp, lp, v, a, seed)
            total, terms, n = total + jnp.sum(values), terms + jnp.sum(t, axis=0), n + len(mp)
        return total / n, terms / n

    return objective, raw0, lambda raw: _numpy(to_gains(raw, template, ref))


def tune_hash(spec: SweepSpec) -> str:
    from . import __version__
    from .io import config_hash

    return config_hash({"tune": spec.tune.normalized(), "perturbation": spec.perturbation._asdict(),
                        "package_version": __version__})


def _load_previous(tdir: Path, h: str):
    import pandas as pd

    from .io import read_gains

    info_path = tdir / "tune.json"
    if not (info_path.exists() and (tdir / "gains.toml").exists() and (tdir / "history.parquet").exists()):
        return None
    try:
        info = json.loads(info_path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if info.get("tune_hash") != h:
        raise SpecError(f"out: {tdir} holds a tuning of another [tune] section (hash {info.get('tune_hash')} != {h}); "
                        f"choose another --out or remove it")
    gains, _ = read_gains(tdir / "gains.toml")
    initial, _ = read_gains(tdir / "initial.toml")
    return TuneResult(gains, initial, pd.read_parquet(tdir / "history.parquet"), info, True)


def tune(spec: SweepSpec, out: str | Path, progress: bool = True) -> TuneResult:
    """Tune the mcg gains of ``spec.tune`` into ``out/tuning`` (or load an identical earlier tuning)."""
    import jax
    import optax
    import pandas as pd
    from tqdm import tqdm

    from . import __version__
    from .io import git_commit, write_gains
    from .tuning import optimize, violations

    if spec.tune is None:
        raise SpecError("tune: the spec has no [tune] section")
    ts = spec.tune
    tdir = Path(out) / TUNING_DIR
    h = tune_hash(spec)
    prev = _load_previous(tdir, h)
    if prev is not None:
        return prev
    objective, raw0, gains_of = make_objective(spec)
    n_vehicles = len(training_rows(spec))
    t0 = time.perf_counter()
    vg = jax.jit(jax.value_and_grad(objective, has_aux=True)).lower(raw0).compile()
    t_compile = time.perf_counter() - t0
    opt = optax.chain(optax.clip_by_global_norm(ts.clip_norm), optax.adam(ts.learning_rate))
    bar = tqdm(total=ts.steps + 1, desc=f"tune {spec.name}", unit="step", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)

    def log(rec):
        bar.update(1)
        bar.set_postfix_str(f"loss {rec['loss']:.4g}, |g| {rec['grad_norm']:.3g}")
        if not progress:
            print(f"tune step {rec['step']}: loss {rec['loss']:.6g}, grad norm {rec['grad_norm']:.3g}, "
                  f"{rec['wall_s']:.2f} s" + ("" if rec["finite"] else " (not finite: skipped)"), file=sys.stderr,
                  flush=True)

    try:
        _, best, history = optimize(vg, raw0, opt, ts.steps, log)
    finally:
        bar.close()
    hist = pd.DataFrame(history)
    gains, initial = gains_of(best), gains_of(raw0)
    dev = jax.devices()[0]
    walls = hist["wall_s"].to_numpy()[1:] if len(hist) > 1 else hist["wall_s"].to_numpy()
    steps_per_eval = n_vehicles * (int(round(ts.start_s * 1000)) + ts.n_windows * int(round(ts.window_s * 1000)))
    best_step = int(hist.loc[hist["finite"], "loss"].idxmin()) if hist["finite"].any() else 0
    info = {"tune_hash": h, "tune": ts.normalized(), "perturbation": spec.perturbation._asdict(),
            "n_vehicles": n_vehicles, "vehicle_steps_per_evaluation": steps_per_eval, "compile_s": t_compile,
            "seconds_per_step_median": float(np.median(walls)), "seconds_total": float(hist["wall_s"].sum()),
            "best_step": best_step, "loss_start": float(hist["loss"].iloc[0]),
            "loss_best": float(hist["loss"].iloc[best_step]), "n_not_finite": int((~hist["finite"]).sum()),
            "violations": violations(gains, _reference_vehicle()),
            "device": f"{dev.platform}:{dev.device_kind}", "jax_version": jax.__version__,
            "package_version": __version__, "git_commit": git_commit(), "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    tdir.mkdir(parents=True, exist_ok=True)
    meta = {"spec": spec.name, "tune_hash": h, "best_step": best_step, "loss_start": info["loss_start"],
            "loss_best": info["loss_best"], "device": info["device"], "git_commit": info["git_commit"]}
    write_gains(tdir / "initial.toml", initial, ts.mode.value, {"spec": spec.name, "what": "Table 4 projected"})
    hist.to_parquet(tdir / "history.parquet", index=False)
    plot_loss_curve(hist, tdir / "loss_curve.png", f"{spec.name}: mcg/{ts.mode.value} on the {ts.plant.value} plant, "
                                                   f"{n_vehicles} vehicles, {info['device']}")
    write_gains(tdir / "gains.toml", gains, ts.mode.value, meta)
    (tdir / "tune.json").write_text(json.dumps(info, indent=1, default=float))  # last: marks the tuning complete
    return TuneResult(gains, initial, hist, info, False)


def plot_loss_curve(hist, path: Path, title: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6))
    a.plot(hist["step"], hist["loss"], "-o", ms=3, label="total")
    for k in ("tracking", "swing", "effort", "domain"):
        col = f"term_{k}"
        if col in hist and np.any(hist[col].to_numpy() > 0):
            a.plot(hist["step"], hist[col], "--", lw=1, label=f"{k} term (unweighted)")
    a.set_yscale("log")
    a.set_xlabel("optimizer step")
    a.set_ylabel("training loss [-]")
    a.legend(fontsize=7)
    a.grid(True, alpha=0.3)
    b.plot(hist["step"], hist["grad_norm"], "-", color="C3")
    b.set_yscale("log")
    b.set_xlabel("optimizer step")
    b.set_ylabel("gradient norm (before clipping)")
    b.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- held-out loss
def heldout_loss(spec: SweepSpec, gains, max_batch: int | None = None):
    """The tuning loss (forward only, on the sweep's plant) of every ``tuned`` row's vehicle, for
    Table 4's gains (``k_coup = 1``) and for ``gains``; one row per (vehicle, gains)."""
    import jax
    import jax.numpy as jnp
    import pandas as pd

    from . import montecarlo as mcarlo
    from . import trajectories as traj
    from .sweep import program as P
    from .sweep import spec as spec_mod
    from .controllers import mcg_gains
    from .params import PlantParams, nominal_params
    from .tuning import LossWeights, make_gain_loss

    ts = spec.tune
    rows = spec_mod.expand(spec)
    rows = rows[rows["controller"] == "tuned"]
    keys = ["experiment", "scenario", "mode", "m_p", "l_p", "speed", "accel", "seed"]
    veh = rows[keys].drop_duplicates().reset_index(drop=True)
    plant = P.plant_for(spec)
    dt = float(nominal_params().actuator.dt)
    start_steps, window_steps = int(round(ts.start_s / dt)), int(round((ts.horizon_s - ts.start_s) / dt))
    f32 = jnp.float32
    ref, act, pert = _reference_vehicle(f32), _cast(nominal_params().actuator, f32), _cast(spec.perturbation, f32)
    table4 = _cast(mcg_gains(1.0), f32)
    tuned = _cast(gains, f32)
    on_cpu = jax.devices()[0].platform == "cpu"
    max_batch = max_batch or (P.CPU_MAX_BATCH if on_cpu else 8192)
    train = {(t.scenario.value, round(p[0], 6), round(p[1], 6), round(p[2], 6)) for t in ts.train for p in t.points}
    out = []
    for (scen, mode), g in veh.groupby(["scenario", "mode"], sort=False):
        loss = make_gain_loss(plant, mode, scen, window_steps, 1, LossWeights(*ts.weights), checkpoint=False,
                              start_steps=start_steps)

        def one(gs, mp, lp, v, a, seed, loss=loss):
            model = ref._replace(mp=mp, lp=lp)
            truth = mcarlo.vehicle_for(spec.base_seed, seed, model, pert, mcarlo.Gust()).true
            return loss(gs, PlantParams(truth, act), model, traj.ScenarioParams(v, a))

        fn = jax.jit(jax.vmap(one))
        both = pd.concat([g.assign(gains="table4"), g.assign(gains="tuned")], ignore_index=True)
        for lo in range(0, len(both), max_batch):
            part = both.iloc[lo:lo + max_batch]
            n = len(part)
            pad = max_batch if len(both) > max_batch else n
            idx = np.r_[np.arange(n), np.full(pad - n, n - 1)]
            gs = jax.tree_util.tree_map(lambda a, b: jnp.stack([a if k == "table4" else b for k in part["gains"]])[idx],
                                        table4, tuned)
            cols = [jnp.asarray(part[c].to_numpy()[idx], f32) for c in ("m_p", "l_p", "speed", "accel")]
            values, terms = jax.device_get(fn(gs, *cols, jnp.asarray(part["seed"].to_numpy()[idx], jnp.int32)))
            rec = part.copy()
            rec["loss"] = np.asarray(values)[:n]
            for j, k in enumerate(LossWeights._fields):
                rec[f"term_{k}"] = np.asarray(terms)[:n, j]
            out.append(rec)
    df = pd.concat(out, ignore_index=True)
    df["in_training"] = [(s, round(a, 6), round(b, 6), round(c, 6)) in train
                         for s, a, b, c in zip(df["scenario"], df["m_p"], df["l_p"], df["speed"])]
    df["plant"] = spec.plant.value
    return df


# ---------------------------------------------------------------------------------------------- the subcommand
def tune_and_evaluate(spec: SweepSpec | str | Path, out: str | Path, progress: bool = True, devices: int | None = None):
    """Tune, then sweep the held-out experiments with the tuned gains (``commands.tune``, the
    Python function of ``quadarm tune``, adds the report).

    Returns ``(TuneResult, SweepResult, held-out loss DataFrame)``.
    """
    from dataclasses import replace

    from .sweep import engine
    from .sweep import spec as spec_mod
    from .sweep.store import check_out_for

    if not isinstance(spec, SweepSpec):
        spec = spec_mod.load(spec)
    if spec.tune is None:
        raise SpecError("tune: the spec has no [tune] section (see sweeps/tune.toml)")
    if not spec.has_tuned:
        raise SpecError("experiment: no experiment lists a 'tuned/<mode>' controller to evaluate the tuned gains on")
    out = Path(out)
    check_out_for(spec, out)  # refuse another spec's folder before spending time on tuning
    result = tune(spec, out, progress)
    spec = replace(spec, tuned_gains=result.gains)
    res = engine.sweep(spec, out, devices=devices, progress=progress)
    held = heldout_loss(spec, result.gains)
    held.to_parquet(out / TUNING_DIR / "heldout_loss.parquet", index=False)
    return result, res, held
