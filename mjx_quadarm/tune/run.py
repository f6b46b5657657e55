"""``quadarm tune``: gradient-based tuning of the mcg gains in parallel time, and its held-out evaluation.

A spec's ``[tune]`` section (``spec.TuneSpec``) says what to train on. The training takes that part
of the spec (``TuneJob``: the spec's name, its ``[tune]`` section and its Monte-Carlo perturbation),
and the choice between a front's weightings a ``Validation`` (the candidates flown on the sweep's
plant with its noise, ``validation_of``), so the sweep spec itself does not travel through the
training. ``tune`` builds the training
fleet (training points x Monte-Carlo seeds, ``windows.make_fleet``), compiles the objective
once (``windows.Windows``: reverse mode over truncated windows anchored on a forward
reference rollout, all windows of all vehicles in one batch; or forward mode over the whole span),
and runs optax's clipped Adam (``descent.optimize``) through the stability-preserving
parameterization (``objective.to_gains``: every iterate satisfies Assumption 2). With a front
(``tune.front``: several swing weights) it tunes once per weighting on the same compiled objective
(the weights are an argument), flies every weighting's gains and Table 4's on *validation* pairs
(the training points on the first ``VALIDATION_SEEDS`` training vehicles, on the sweep's plant with its noise:
``front.evaluate``) and keeps the weighting that improves most on Table 4 there (``front.select``).

Its output folder ``OUT/tuning/`` holds ``gains.toml`` (the chosen gains, readable by ``quadarm run
--gains`` and ``sweep.gains``), ``initial.toml`` (the start), ``front/w<i>.toml`` (each weighting's
gains), ``history.parquet`` (per optimizer step: loss, gradient norm, terms, windows left out,
wall times), ``validation.parquet``, ``tune.json`` and ``loss_curve.png``. A second call with the
same ``[tune]`` reuses them.

``tune_and_evaluate`` (``commands.tune`` adds the report): tune, sweep the spec's experiments with
the chosen gains as the controller variant ``tuned`` (held-out points and seeds: the sweep's
Monte-Carlo keys come from ``sweep.base_seed``, the training's from ``tune.base_seed``) and, with a
front, fly pd, Table 4 at several ``k_coup`` and every weighting's gains on the held-out pairs
(``heldout_front.parquet``, the Pareto plot). Choices: docs/tuning.md.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import optax
import pandas as pd
from tqdm import tqdm

from mjx_quadarm import __version__
from mjx_quadarm.control.gains_file import read_gains, write_gains
from mjx_quadarm.control.laws import mcg_gains
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.numerics import MATMUL_PRECISION
from mjx_quadarm.core.provenance import config_hash, git_commit
from mjx_quadarm.loop import scenarios as traj
from mjx_quadarm.loop.montecarlo import Perturbation
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.plant.registry import make_plant
from mjx_quadarm.sweep import engine
from mjx_quadarm.sweep.loading import load_inputs
from mjx_quadarm.sweep.spec import SweepSpec, load
from mjx_quadarm.sweep.tune_spec import TuneSpec
from mjx_quadarm.sweep.plan import check_out_for
from mjx_quadarm.tune import front as F
from mjx_quadarm.tune.descent import optimize
from mjx_quadarm.tune.objective import from_gains, project, violations
from mjx_quadarm.tune.resume import Checkpoint
from mjx_quadarm.tune.search import SEARCHES, default_population, search
from mjx_quadarm.tune.windows import Fleet, Windows, compiler_options, make_fleet, n_reals, resolve_batching

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

TUNING_DIR = "tuning"
RESUME_DIR = "resume"  # under TUNING_DIR: each weighting's optimizer state after its last step (tune.resume)
VALIDATION_SEEDS = 8  # training vehicles per training point that choose a front's weighting


class TuneResult(NamedTuple):
    gains: object  # MCGGains (numpy), the chosen tuned gains
    initial: object  # MCGGains, the start (Table 4 projected into Assumption 2)
    history: object  # DataFrame, one row per evaluated iterate (column ``weighting``)
    info: dict  # what tune.json holds
    reused: bool  # True when an earlier identical tuning was loaded
    front: tuple = ()  # MCGGains of every weighting (``spec.tune.weightings`` order)
    validation: object = None  # DataFrame of the validation flights (a front only)


class TuneJob(NamedTuple):
    """What the training needs of a spec: ``name`` (for the files' metadata), ``tune`` (its
    ``[tune]`` section) and ``perturbation`` (the Monte-Carlo model of the training vehicles)."""

    name: str
    tune: TuneSpec
    perturbation: Perturbation

    @classmethod
    def of(cls, spec: SweepSpec) -> "TuneJob":
        if spec.tune is None:
            raise SpecError("tune: the spec has no [tune] section")
        return cls(spec.name, spec.tune, spec.perturbation)


class Validation(NamedTuple):
    """A front's validation flights, on the sweep's plant with its noise (``validation_of``)."""

    pair_rows: Callable  # (scenario, points, seeds) -> rows of the sweep's columns (front.pair_rows)
    evaluate: Callable  # (candidates, rows, base_seed) -> one result row per candidate and row (front.evaluate)


def validation_of(spec: SweepSpec) -> Validation:
    """``spec``'s plant, noise and batch for the validation flights of a front."""
    return Validation(lambda scenario, points, seeds: F.pair_rows(spec, scenario, points, seeds),
                      lambda candidates, rows, base_seed: F.evaluate(spec, candidates, rows, base_seed=base_seed))


def _cast(tree, dtype):
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), tree)


def _numpy(tree):
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64) if np.ndim(x) else float(x), tree)


def training_rows(job: TuneJob) -> pd.DataFrame:
    """One row per training vehicle: set index, scenario, (m_p, l_p, speed, accel), seed."""
    rows = []
    for i, t in enumerate(job.tune.train):
        for mp, lp, v in t.points:
            sp = traj.make_params(t.scenario, v)
            for s in job.tune.seeds:
                rows.append({"set": i, "scenario": t.scenario.value, "m_p": mp, "l_p": lp, "speed": float(sp.speed),
                             "accel": float(sp.accel), "seed": s})
    return pd.DataFrame(rows)


def _reference_vehicle():
    """The nominal vehicle (0.24 kg, 1.15 m) whose mass and inertia set the parameterization's bounds."""
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), nominal_params().vehicle)


def start_gains(job: TuneJob):
    """Table 4's mcg gains with ``init_k_coup``, projected into Assumption 2 (the tuner's start)."""
    return _numpy(project(mcg_gains(job.tune.init_k_coup), _reference_vehicle()))


class Objective(NamedTuple):
    windows: Windows
    fleet: Fleet
    raw0: object  # TunableParams of the start


def make_objective(job: TuneJob | SweepSpec, dtype=jnp.float32) -> Objective:
    """The training span, fleet and start of ``job.tune`` (a spec: its ``TuneJob``)."""
    job = job if isinstance(job, TuneJob) else TuneJob.of(job)
    ts = job.tune
    dt = float(nominal_params().actuator.dt)
    ref = _cast(_reference_vehicle(), dtype)
    template = _cast(start_gains(job), dtype)
    rows = training_rows(job)
    scenarios = [traj.SCENARIOS.index(s) for s in rows["scenario"]]
    one = scenarios[0] if len(set(scenarios)) == 1 else None
    batching = resolve_batching(ts.batching, jax.default_backend(), ts.plant)
    windows = Windows(make_plant(ts.plant), ts.mode.value, int(round(ts.start_s / dt)), int(round(ts.window_s / dt)),
                      ts.n_windows, template, ref, scenario=one, batching=batching)
    fleet = make_fleet(nominal_params().vehicle, nominal_params().actuator, rows["m_p"], rows["l_p"], scenarios,
                       rows["speed"], rows["accel"], rows["seed"], ts.base_seed, job.perturbation, dtype)
    return Objective(windows, fleet, _cast(from_gains(template, ref), dtype))


def tune_hash(job: TuneJob | SweepSpec) -> str:
    """The identity of a tuning: its ``[tune]`` section, perturbation and the package version."""
    job = job if isinstance(job, TuneJob) else TuneJob.of(job)
    return config_hash({"tune": job.tune.normalized(), "perturbation": job.perturbation._asdict(),
                        "package_version": __version__})


def _front_path(tdir: Path, i: int) -> Path:
    return tdir / "front" / f"w{i}.toml"


def _save_weighting(tdir: Path, i: int, gains, hist: pd.DataFrame, job: TuneJob):
    """One finished weighting of a front (a rerun after an interruption goes on from it)."""
    _front_path(tdir, i).parent.mkdir(parents=True, exist_ok=True)
    write_gains(_front_path(tdir, i), gains, job.tune.mode.value, {"spec": job.name, "weighting": i,
                                                                    "weights": list(job.tune.weightings[i])})
    hist.to_parquet(_front_path(tdir, i).with_suffix(".parquet"), index=False)  # last: marks it finished


def _load_weighting(tdir: Path, i: int, h: str):
    path = _front_path(tdir, i).with_suffix(".parquet")
    if not (path.exists() and _front_path(tdir, i).exists()):
        return None
    hist = pd.read_parquet(path)
    if hist.empty or hist["tune_hash"].iloc[0] != h:
        return None
    return read_gains(_front_path(tdir, i))[0], hist


def _load_previous(tdir: Path, h: str, job: TuneJob):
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
    n = len(job.tune.weightings)
    front = tuple(read_gains(_front_path(tdir, i))[0] for i in range(n)) if n > 1 else (gains,)
    val = pd.read_parquet(tdir / "validation.parquet") if (tdir / "validation.parquet").exists() else None
    return TuneResult(gains, initial, pd.read_parquet(tdir / "history.parquet"), info, True, front, val)


def compile_objective(obj: Objective, gradient: str, precision: str = MATMUL_PRECISION):
    """``(anchor(raw), estimate(raw, weights, anchors), compile seconds)``, compiled once with
    float32 products at ``precision`` (``numerics``: full float32 unless a diagnosis asks otherwise)."""
    w = obj.windows
    t0 = time.perf_counter()
    shapes = jax.eval_shape(w.anchors, obj.raw0, obj.fleet)
    weights = jax.ShapeDtypeStruct((4,), jnp.float32)
    platform = jax.default_backend()
    with jax.default_matmul_precision(precision):
        anchor = jax.jit(w.anchors).lower(obj.raw0, obj.fleet).compile(
            compiler_options=compiler_options(platform, "anchors", w.batching))
        estimate = jax.jit(w.reverse if gradient == "reverse" else w.forward).lower(
            obj.raw0, weights, obj.fleet, shapes).compile(compiler_options=compiler_options(platform, gradient,
                                                                                            w.batching))
    return anchor, estimate, time.perf_counter() - t0


def compile_population(obj: Objective, population: int, precision: str = MATMUL_PRECISION):
    """``(evaluate(raws, weights), compile seconds)``: ``population + 1`` candidates (the search's
    centre first, ``tune.search``) on every training vehicle as one forward program, compiled once."""
    w = obj.windows
    t0 = time.perf_counter()
    raws = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct((population + 1, *np.shape(x)), x.dtype), obj.raw0)
    weights = jax.ShapeDtypeStruct((4,), jnp.float32)
    with jax.default_matmul_precision(precision):
        fn = jax.jit(w.population).lower(raws, weights, obj.fleet).compile(
            compiler_options=compiler_options(jax.default_backend(), "anchors", w.batching))
    return (lambda r, wts: fn(r, wts, obj.fleet)), time.perf_counter() - t0


def population_of(ts: TuneSpec, raw0) -> int:
    """Candidates a generation of a search: ``[tune] population``, or CMA-ES's default for the reals."""
    return ts.population or default_population(n_reals(raw0))


def tune(job: TuneJob, out: str | Path, progress: bool = True, validate: Validation | None = None) -> TuneResult:
    """Tune the mcg gains of ``job.tune`` into ``out/tuning`` (or load an identical earlier tuning).
    ``validate`` (``validation_of(spec)``) chooses between a front's weightings; a front needs one."""
    ts = job.tune
    tdir = Path(out) / TUNING_DIR
    h = tune_hash(job)
    prev = _load_previous(tdir, h, job)
    if prev is not None:
        return prev
    if len(ts.weightings) > 1 and validate is None:
        raise ValueError("tune: a front of several weightings needs a validation (validation_of(spec))")
    obj = make_objective(job)
    weightings = ts.weightings
    done = {i: _load_weighting(tdir, i, h) for i in range(len(weightings))} if len(weightings) > 1 else {}
    done = {i: d for i, d in done.items() if d is not None}
    t_compile, searching = 0.0, ts.method in SEARCHES
    population = population_of(ts, obj.raw0) if searching else 0
    if len(done) < len(weightings):
        if searching:
            population_fn, t_compile = compile_population(obj, population)
        else:
            anchor_fn, estimate_fn, t_compile = compile_objective(obj, ts.gradient)
    every = 1 if ts.gradient == "forward" else ts.reanchor_every
    bar = tqdm(total=len(weightings) * (ts.steps + 1), desc=f"tune {job.name}", unit="step", disable=not progress,
               file=sys.stderr, dynamic_ncols=True)
    histories, front = [], []
    try:
        for i, wts in enumerate(weightings):
            if i in done:  # a weighting finished by an earlier, interrupted call
                histories.append(done[i][1])
                front.append(done[i][0])
                bar.update(ts.steps + 1)
                continue
            w = jnp.asarray(wts, jnp.float32)

            def log(rec, i=i):
                bar.update(1)
                bar.set_postfix_str(f"w{i} loss {rec['loss']:.4g}, |g| {rec['grad_norm']:.3g}" if not searching
                                    else f"w{i} loss {rec['loss']:.4g}, best {rec['best_loss']:.4g}")
                if not progress and searching:
                    print(f"tune w{i} generation {rec['step']}: centre loss {rec['loss']:.6g}, "
                          f"best {rec['best_loss']:.6g}, {rec['wall_s']:.2f} s", file=sys.stderr, flush=True)
                elif not progress:
                    print(f"tune w{i} step {rec['step']}: loss {rec['loss']:.6g}, grad norm {rec['grad_norm']:.3g}, "
                          f"{rec['wall_s']:.2f} s" + ("" if rec["finite"] else " (not finite: skipped)")
                          + (f", {rec['n_bad']} windows left out" if rec["n_bad"] else ""), file=sys.stderr,
                          flush=True)

            ck = Checkpoint(tdir / RESUME_DIR / f"w{i}.pkl", f"{h}:{i}")  # a stopped call goes on from here
            if searching:
                _, best, hist = search(lambda raws, w=w: population_fn(raws, w), obj.raw0, ts.method, population,
                                       ts.sigma, ts.steps, ts.base_seed, log, ck)
            else:
                opt = optax.chain(optax.clip_by_global_norm(ts.clip_norm), optax.adam(ts.learning_rate))
                _, best, hist = optimize(lambda raw, a, w=w: estimate_fn(raw, w, obj.fleet, a),
                                         lambda raw: anchor_fn(raw, obj.fleet), obj.raw0, opt, ts.steps, every, log,
                                         ck)
            hist = pd.DataFrame(hist).assign(weighting=i, swing_weight=wts[1], tune_hash=h)
            gains = _numpy(obj.windows.gains(best))
            if len(weightings) > 1:
                _save_weighting(tdir, i, gains, hist, job)
            histories.append(hist)
            front.append(gains)
    finally:
        bar.close()
    hist = pd.concat(histories, ignore_index=True)
    front = tuple(front)
    initial = _numpy(obj.windows.gains(obj.raw0))
    chosen, validation, comps = 0, None, []
    if len(front) > 1:
        names = [f"w{i}" for i in range(len(front))]
        cands = F.baselines(ts.mode.value, (1.0,), with_pd=False) + [
            F.tuned(n, g, ts.mode.value, wts[1]) for n, g, wts in zip(names, front, weightings)]
        seeds = ts.seeds[:VALIDATION_SEEDS]
        pairs = pd.concat([validate.pair_rows(t.scenario, t.points, seeds) for t in ts.train], ignore_index=True)
        validation = validate.evaluate(cands, pairs, ts.base_seed)
        chosen, comps = F.select(validation, names)
    info = _info(job, h, hist, chosen, comps, t_compile, len(obj.fleet.scenario), n_reals(obj.raw0),
                 violations(front[chosen], _reference_vehicle())) | {"batching": obj.windows.batching,
                                                                        "method": ts.method, "population": population}
    _write(tdir, job, hist, initial, front, chosen, validation, info)
    shutil.rmtree(tdir / RESUME_DIR, ignore_errors=True)  # the tuning is complete (tune.json written)
    return TuneResult(front[chosen], initial, hist, info, False, front, validation)


def _info(job: TuneJob, h, hist, chosen, comps, t_compile, n_vehicles, n_params, viol) -> dict:
    ts = job.tune
    dev = jax.devices()[0]
    steps = hist[hist["step"] > 0]
    fresh = hist[hist["fresh"] & hist["finite"]]
    best = {}
    for i, g in fresh.groupby("weighting"):
        # a search's best may be a candidate, not a centre: its running best (``tune.search``)
        col = "best_loss" if "best_loss" in g else "loss"
        j = g[col].idxmin()
        best[int(i)] = {"best_step": int(hist.loc[j, "step"]), "loss_best": float(hist.loc[j, col]),
                        "loss_start": float(g["loss"].iloc[0])}
    window_steps = int(round(ts.window_s * 1000))
    n_windows = ts.n_windows if ts.gradient == "reverse" else 1
    return {"tune_hash": h, "tune": ts.normalized(), "perturbation": job.perturbation._asdict(),
            "n_vehicles": n_vehicles, "n_windows_per_step": n_vehicles * n_windows, "n_params": n_params,
            "vehicle_steps_per_evaluation": n_vehicles * ts.n_windows * window_steps, "compile_s": t_compile,
            "seconds_per_step_median": float(np.median(steps["wall_s"])) if len(steps) else float("nan"),
            "seconds_anchor_median": float(np.median(hist.loc[hist["anchor_s"] > 0, "anchor_s"]))
            if (hist["anchor_s"] > 0).any() else 0.0,
            "seconds_total": float(hist["wall_s"].sum()), "chosen": chosen, "weightings": [list(w) for w in ts.weightings],
            "per_weighting": best, "best_step": best.get(chosen, {}).get("best_step", 0),
            "loss_start": best.get(chosen, {}).get("loss_start", float("nan")),
            "loss_best": best.get(chosen, {}).get("loss_best", float("nan")),
            "n_not_finite": int((~hist["finite"]).sum()), "n_windows_left_out": int(hist["n_bad"].sum()),
            "validation": [p._asdict() | {"dominates": p.dominates, "score": F.score(p)} for p in comps],
            "violations": viol, "matmul_precision": MATMUL_PRECISION,
            "device": f"{dev.platform}:{dev.device_kind}", "jax_version": jax.__version__,
            "package_version": __version__, "git_commit": git_commit(), "date": time.strftime("%Y-%m-%d %H:%M:%S")}


def _write(tdir: Path, job: TuneJob, hist, initial, front, chosen, validation, info):
    ts = job.tune
    tdir.mkdir(parents=True, exist_ok=True)
    meta = {"spec": job.name, "tune_hash": info["tune_hash"], "weighting": chosen, "best_step": info["best_step"],
            "device": info["device"], "git_commit": info["git_commit"]}
    write_gains(tdir / "initial.toml", initial, ts.mode.value, {"spec": job.name, "what": "Table 4 projected"})
    if validation is not None:
        validation.to_parquet(tdir / "validation.parquet", index=False)
    hist.to_parquet(tdir / "history.parquet", index=False)
    plot_loss_curve(hist, tdir / "loss_curve.png", f"{job.name}: mcg/{ts.mode.value} on the {ts.plant} plant, "
                                                   f"{info['n_vehicles']} vehicles ({ts.gradient} mode), "
                                                   f"{info['device']}")
    write_gains(tdir / "gains.toml", front[chosen], ts.mode.value, meta)
    (tdir / "tune.json").write_text(json.dumps(info, indent=1, default=float))  # last: marks the tuning complete


def plot_loss_curve(hist, path: Path, title: str):
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.6))
    for i, g in hist.groupby("weighting"):
        f = g[g["fresh"]]
        label = f"swing weight {g['swing_weight'].iloc[0]:g}"
        line, = a.plot(g["step"], g["loss"], "-", lw=1, alpha=0.6)
        a.plot(f["step"], f["loss"], "o", ms=3, color=line.get_color(), label=label)
        b.plot(g["step"], g["grad_norm"], "-", color=line.get_color(), lw=1)
    a.set_yscale("log")
    a.set_xlabel("optimizer step (dots: fresh anchors)")
    a.set_ylabel("training loss [-]")
    a.legend(fontsize=7)
    a.grid(True, alpha=0.3)
    b.set_yscale("log")
    b.set_xlabel("optimizer step")
    b.set_ylabel("gradient norm (before clipping)")
    b.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------- the subcommand
def heldout_front(spec: SweepSpec, result: TuneResult) -> pd.DataFrame:
    """pd, Table 4 at ``k_coup`` 0 ... 1 and every weighting's gains on the held-out pairs."""
    mode = spec.tune.mode.value
    cands = F.baselines(mode) + [F.tuned(f"w{i}", g, mode, w[1])
                                 for i, (g, w) in enumerate(zip(result.front, spec.tune.weightings))]
    return F.evaluate(spec, cands, F.heldout_pairs(spec))


def tune_and_evaluate(spec: SweepSpec | str | Path, out: str | Path, progress: bool = True, devices: int | None = None):
    """Tune, then sweep the held-out experiments with the tuned gains (``commands.tune``, the
    Python function of ``quadarm tune``, adds the report).

    Returns ``(TuneResult, SweepResult, held-out front DataFrame or None)``.
    """
    if not isinstance(spec, SweepSpec):
        spec = load(spec)
    spec = load_inputs(spec)
    if spec.tune is None:
        raise SpecError("tune: the spec has no [tune] section (see sweeps/tune.toml)")
    if not spec.has_tuned:
        raise SpecError("experiment: no experiment lists a 'tuned/<mode>' controller to evaluate the tuned gains on")
    out = Path(out)
    check_out_for(spec, out)  # refuse another spec's folder before spending time on tuning
    result = tune(TuneJob.of(spec), out, progress, validation_of(spec))
    spec = replace(spec, tuned_gains=result.gains)
    res = engine.sweep(spec, out, devices=devices, progress=progress)
    held = None
    if len(result.front) > 1:
        path = out / TUNING_DIR / "heldout_front.parquet"
        if result.reused and path.exists():
            held = pd.read_parquet(path)
        else:
            held = heldout_front(spec, result)
            held.to_parquet(path, index=False)
    return result, res, held


# ---------------------------------------------------------------------------------------------- diagnosis
def precision_check(spec: SweepSpec, precisions=("default", MATMUL_PRECISION)) -> pd.DataFrame:
    """The reverse-mode objective of ``spec.tune`` at its start, fresh anchors, compiled once per
    matmul precision (``default``: TF32 on recent NVIDIA GPUs): loss, gradient norm, windows left
    out as not finite, and each gradient's relative distance from the last precision's."""
    if spec.tune is None:
        raise SpecError("tune: the spec has no [tune] section")
    obj = make_objective(spec)
    w = jnp.asarray(spec.tune.weights, jnp.float32)
    recs, grads = [], []
    for p in precisions:
        anchor, estimate, t_compile = compile_objective(obj, "reverse", p)
        e = jax.device_get(estimate(obj.raw0, w, obj.fleet, anchor(obj.raw0, obj.fleet)))
        grads.append(np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(e.grads)]))
        recs.append({"precision": p, "loss": float(e.loss), "grad_norm": float(np.linalg.norm(grads[-1])),
                     "n_windows": int(obj.fleet.scenario.shape[0] * obj.windows.n_windows),
                     "n_not_finite": int(e.n_bad), "compile_s": t_compile})
    for r, g in zip(recs, grads):
        r["grad_rel_diff"] = float(np.linalg.norm(g - grads[-1]) / max(np.linalg.norm(grads[-1]), 1e-30))
    dev = jax.devices()[0]
    return pd.DataFrame(recs).assign(device=f"{dev.platform}:{dev.device_kind}")
