"""``quadarm codesign``: the co-design study (``tune.codesign``) trained from several starts, its
gradient checked at the optimum, its designs held out on the sweep's plant.

Every start trains at once (``tune.codesign.Lanes``: all starts, both modes and every training
vehicle side by side, one chain of steps for all). Output folder (a rerun of the same study reuses
what is finished): ``spec.toml``; ``training.parquet`` (per optimizer step and start: the
objective, both modes' soft and true peak swings, rms errors and penalties on the training
vehicles, the design) and ``training.npz`` (each start's best reals, stacked);
``gains/<name>_<mode>.toml`` (each start's best gains per mode, readable by ``quadarm run --gains``);
``designs.parquet`` (each start's best design and which bounds bind); ``gradcheck.parquet``
(autodiff against central differences at the best design); ``heldout/<name>-<mode>/`` (a sweep
folder per design and mode on the ``[sweep]`` plant); ``codesign.json`` (last: the study is complete).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pandas as pd
from tqdm import tqdm

from mjx_quadarm import __version__
from mjx_quadarm.control.gains_file import write_gains
from mjx_quadarm.control.laws import mcg_gains
from mjx_quadarm.core import interrupt
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.outdir import check_writable
from mjx_quadarm.core.provenance import config_hash, git_commit
from mjx_quadarm.loop import scenarios as traj
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.plant.registry import make_plant
from mjx_quadarm.sweep import engine
from mjx_quadarm.sweep.codesign_spec import (ALPHA2_JOINT_RANGE, Study, effective_bounds, heldout_spec_text,
                                             l2_thrust_limit, load_study)
from mjx_quadarm.sweep.loading import load_inputs
from mjx_quadarm.sweep.spec import parse as parse_sweep
from mjx_quadarm.tune import codesign as C
from mjx_quadarm.tune import codesign_search as CS
from mjx_quadarm.tune.objective import project
from mjx_quadarm.tune.resume import Checkpoint
from mjx_quadarm.tune.search import SEARCHES
from mjx_quadarm.tune.windows import compiler_options, resolve_batching

FD_STEP = 1e-2  # central-difference step on the reals of the gradient check
ACTIVE = 0.01  # a design value within this fraction of its range from a bound counts as at the bound


class Programs(NamedTuple):
    codesign: C.Codesign
    lanes: C.Lanes
    starts: tuple  # (name, (l2, tau_arm_max, alpha2_max), design trained) of each start
    template: object
    anchors: object  # compiled anchors(theta, lanes)
    gradients: object  # compiled gradients(theta, lanes, carries, coefs)
    compile_s: float
    dtype: object

    @property
    def n_starts(self) -> int:
        return len(self.starts)

    def theta(self):
        """Every start's reals (``codesign.initial_theta``) stacked, in the programs' dtype."""
        one = [C.initial_theta(self.codesign, s, self.template) for _, s, _ in self.starts]
        return jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack(xs), self.dtype), *one)


def study_hash(study: Study, perturbation) -> str:
    return config_hash({"codesign": study.codesign.normalized(), "perturbation": perturbation._asdict(),
                        "package_version": __version__})


def _perturbation(study: Study):
    s = study.codesign.starts[0]
    text = heldout_spec_text(study, [("check", s[0], s[1], {"coop": "c.toml"})])
    return parse_sweep(text, study.path).perturbation


def starts_of(study: Study):
    """``(name, (l2, tau_arm_max, alpha2_max), design trained)`` of each start: the spec's, then
    (``gains_only``) Table 3's arm with its design frozen."""
    cs = study.codesign
    out = [(f"s{i}", tuple(s), True) for i, s in enumerate(cs.starts)]
    if cs.gains_only:
        v, a = nominal_params()
        out.append(("table3_gains", (float(v.l2), float(a.tau_joint_max), float(mcg_gains().alpha2_max)), False))
    return tuple(out)


_PROGRAMS: dict = {}  # this process's compiled studies: (study hash, dtype, starts, backend, programs) -> Programs


def make_programs(study: Study, dtype=jnp.float32, starts=None, gradients: bool = True,
                  anchors: bool = True) -> Programs:
    """The study's plant, lanes (every start x mode x training vehicle) and its two compiled
    programs, in ``dtype`` (float64 inside ``core.numerics.float64``); ``starts``: ``starts_of``'s
    (default) or a subset; ``gradients=False``: the forward program only (``gradients`` None);
    ``anchors=False`` too: nothing compiled (the lanes and the study's functions alone).
    Compiled once per process for the same study, dtype, starts and programs."""
    starts = starts_of(study) if starts is None else tuple(starts)
    key = (study_hash(study, _perturbation(study)), str(jnp.dtype(dtype)), starts, jax.default_backend(), gradients,
           anchors)
    if key not in _PROGRAMS:
        _PROGRAMS[key] = _compile(study, dtype, starts, gradients, anchors)
    return _PROGRAMS[key]


def _compile(study: Study, dtype, starts, gradients: bool = True, anchors: bool = True) -> Programs:
    cs = study.codesign
    cast = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), t)  # noqa: E731
    nom = nominal_params()
    template = cast(project(mcg_gains(cs.init_k_coup), nom.vehicle))
    dt = float(nom.actuator.dt)
    cd = C.Codesign(make_plant(cs.plant), cs.scenario.value, int(round(cs.start_s / dt)), int(round(cs.window_s / dt)),
                    cs.n_windows, effective_bounds(cs), template, cast(nom.vehicle), cast(nom.actuator),
                    cast(_perturbation(study)), cs.base_seed, cs.weights, cs.rms_error_max_m, cs.peak_power,
                    ALPHA2_JOINT_RANGE, cs.points[0][:2],
                    batching=resolve_batching(cs.batching, jax.default_backend(), cs.plant))
    lanes = [(i, coop, p, s) for i in range(len(starts)) for coop in (True, False) for p in cs.points for s in cs.seeds]
    sps = [traj.make_params(cs.scenario, p[2]) for _, _, p, _ in lanes]
    lanes = C.Lanes(jnp.asarray([x[0] for x in lanes], jnp.int32), jnp.asarray([x[1] for x in lanes]),
                    jnp.asarray([x[2][0] for x in lanes], dtype), jnp.asarray([x[2][1] for x in lanes], dtype),
                    jnp.asarray([x[3] for x in lanes], jnp.int32),
                    traj.ScenarioParams(*(jnp.asarray([float(getattr(sp, f)) for sp in sps], dtype)
                                          for f in traj.ScenarioParams._fields)))
    pr = Programs(cd, lanes, starts, template, None, None, 0.0, dtype)
    if not anchors:
        return pr
    theta = pr.theta()
    t0 = time.perf_counter()
    fn = jax.jit(cd.anchors)
    shapes = jax.eval_shape(fn, theta, lanes)
    platform = jax.default_backend()
    anchors = fn.lower(theta, lanes).compile(compiler_options(platform, "anchors", cd.batching)
                                             if cd.batching == "soa" else None)
    grads = jax.jit(cd.gradients).lower(theta, lanes, shapes.carries, shapes.coefs).compile(
        compiler_options(platform, "reverse", cd.batching)) if gradients else None
    return pr._replace(anchors=anchors, gradients=grads, compile_s=time.perf_counter() - t0)


def _records(pr: Programs, theta, a, step: int) -> list[dict]:
    """One optimizer step's numbers per start, from the fresh forward rollouts ``a``."""
    a = jax.device_get(a)
    designs = jax.device_get(jax.vmap(pr.codesign.design)(theta.design))
    start, coop = np.asarray(pr.lanes.start), np.asarray(pr.lanes.coop, bool)
    e_max, recs = pr.codesign.e_max, []
    for s, (name, _, _) in enumerate(pr.starts):
        c, u = (start == s) & coop, (start == s) & ~coop
        j = np.asarray(a.loss)[c] - np.asarray(a.log_s)[u]
        rec = {"start": name, "step": step, "objective": float(np.mean(j)),
               "soft_reduction_pct": float(100 * (1 - np.exp(np.mean(np.asarray(a.log_s)[c] - np.asarray(a.log_s)[u])))),
               "peak_reduction_pct": float(np.mean(100 * (1 - np.asarray(a.peak_rad)[c] / np.asarray(a.peak_rad)[u]))),
               **{k: float(np.asarray(getattr(designs, k))[s]) for k in C.Design._fields}}
        for m, sel in (("coop", c), ("uav", u)):
            means = np.asarray(a.means)[sel]
            rec |= {f"peak_swing_deg_{m}": float(np.degrees(np.mean(np.asarray(a.peak_rad)[sel]))),
                    f"rms_error_m_{m}": float(np.max(np.sqrt(means[:, C.ERROR]))),
                    f"domain_{m}": float(np.max(means[:, C.DOMAIN])), f"range_{m}": float(np.max(means[:, C.RANGE])),
                    f"loss_{m}": float(np.mean(np.asarray(a.loss)[sel]))}
        rec["feasible"] = bool(np.isfinite(rec["objective"]) and all(
            rec[f"rms_error_m_{m}"] <= e_max and rec[f"domain_{m}"] == 0 and rec[f"range_{m}"] == 0 for m in C.MODES))
        recs.append(rec)
    return recs


def direction(pr: Programs, theta, a):
    """``(update direction, stacked over starts; windows left out per start)`` from fresh rollouts ``a``."""
    values, grads = jax.device_get(pr.gradients(theta, pr.lanes, a.carries, a.coefs))
    return C.reduce(values, grads, pr.lanes, pr.n_starts, pr.codesign.n_windows)


def _clip(g, clip: float):
    """Each start's direction clipped to global norm ``clip`` on its own (as separate optimizers would)."""
    leaves = jax.tree_util.tree_leaves(g)
    norm = np.sqrt(sum(np.sum(np.square(x).reshape(x.shape[0], -1), axis=1) for x in leaves))
    scale = np.minimum(1.0, clip / np.maximum(norm, 1e-30))
    return jax.tree_util.tree_map(lambda x: x * scale.reshape((-1,) + (1,) * (x.ndim - 1)), g), norm


def train(pr: Programs, study: Study, log=None, checkpoint: Checkpoint | None = None):
    """Adam from every start at once (elementwise, so the same as one optimizer per start; each
    start's direction clipped on its own); returns ``(best theta stacked over starts, history)``:
    each start's best is its lowest objective among feasible steps (else its lowest).
    ``checkpoint``: the loop's state saved after every step, and resumed from where it holds one."""
    cs = study.codesign
    theta = pr.theta()
    masks = [C.free_mask(jax.tree_util.tree_map(lambda x: x[0], theta), cs.parameters, free)
             for _, _, free in pr.starts]
    mask = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *masks)
    opt = optax.adam(cs.learning_rate)
    state = opt.init(theta)
    hist, best, first = [], theta, 0
    best_key = [(True, np.inf)] * pr.n_starts
    saved = checkpoint.load() if checkpoint is not None else None
    if saved is not None:
        theta, state, best = jax.tree_util.tree_map(lambda x: jnp.asarray(x), (saved["theta"], saved["state"],
                                                                                saved["best"]))
        best_key = [(bool(b), float(v)) for b, v in zip(saved["best_infeasible"], saved["best_objective"])]
        hist, first = [dict(r) for r in saved["history"]], int(saved["next"])
    for i in range(first, cs.steps + 1):
        interrupt.check()  # a Ctrl-C stops between optimizer steps
        t0 = time.perf_counter()
        a = pr.anchors(theta, pr.lanes)
        recs = _records(pr, theta, a, i)
        take = np.zeros(pr.n_starts, bool)
        for s, rec in enumerate(recs):
            key = (not rec["feasible"], rec["objective"])
            if np.isfinite(rec["objective"]) and key < best_key[s]:
                best_key[s], take[s] = key, True
        best = jax.tree_util.tree_map(lambda b, t: jnp.where(take.reshape((-1,) + (1,) * (t.ndim - 1)), t, b), best, theta)
        n_bad, norm = np.zeros(pr.n_starts, int), np.full(pr.n_starts, np.nan)
        if i < cs.steps:
            g, n_bad = direction(pr, theta, a)
            g = jax.tree_util.tree_map(lambda x, m: np.nan_to_num(x * m, nan=0.0, posinf=0.0, neginf=0.0), g, mask)
            g, norm = _clip(g, cs.clip_norm)
            updates, state = opt.update(jax.tree_util.tree_map(lambda x: jnp.asarray(x, pr.dtype), g), state, theta)
            theta = optax.apply_updates(theta, updates)
        wall = time.perf_counter() - t0
        for s, rec in enumerate(recs):
            rec |= {"n_bad": int(n_bad[s]), "grad_norm": float(norm[s]), "wall_s": wall}
            hist.append(rec)
        if checkpoint is not None:
            checkpoint.save({"next": i + 1, "theta": theta, "state": state, "best": best, "history": hist,
                             "best_infeasible": np.array([k[0] for k in best_key]),
                             "best_objective": np.array([k[1] for k in best_key])})
        if log is not None:
            for rec in recs:
                log(rec)
    return best, pd.DataFrame(hist)


# ---------------------------------------------------------------------------------------------- the gradient check
CHECKED = (("design.l2", ("design", "l2"), None, "design"), ("design.tau_arm_max", ("design", "tau_arm_max"), None, "design"),
           ("design.alpha2_max", ("design", "alpha2_max"), None, "design"), ("coop.k_coup", ("coop", "k_coup"), None, "coop"),
           ("coop.swing_damping[0]", ("coop", "swing_damping"), 0, "coop"), ("arm.arm_damping", ("arm", "arm_damping"), None, "coop"),
           ("arm.k_arm", ("arm", "k_arm"), None, "coop"), ("uav.k_coup", ("uav", "k_coup"), None, "uav"),
           ("uav.swing_damping[0]", ("uav", "swing_damping"), 0, "uav"))


def _get(theta, path, idx, s=None):
    x = np.asarray(getattr(getattr(theta, path[0]), path[1]))
    x = x if s is None else x[s]
    return float(x[idx] if idx is not None else x)


def _shifted(theta, path, idx, h, s=None):
    """``theta`` with one real moved by ``h`` (of start ``s`` where it is stacked)."""
    group = getattr(theta, path[0])
    x = np.array(getattr(group, path[1]))
    where = (() if s is None else (s,)) + (() if idx is None else (idx,))
    if where:
        x[where] += h
    else:
        x = (x + h).astype(x.dtype)
    return theta._replace(**{path[0]: group._replace(**{path[1]: jnp.asarray(x, x.dtype)})})


def gradcheck(pr: Programs, theta, s: int) -> pd.DataFrame:
    """Autodiff against central differences at start ``s`` of ``theta``: of the windowed objective its
    gradient differentiates (anchors and coefficients held), and, for the design reals, of the
    full-span objective itself (the windows' truncation shows as the gap; none with one window)."""
    a = pr.anchors(theta, pr.lanes)
    g, _ = direction(pr, theta, a)
    start, coop, nw = np.asarray(pr.lanes.start), np.asarray(pr.lanes.coop, bool), pr.codesign.n_windows
    c, u = np.repeat((start == s) & coop, nw), np.repeat((start == s) & ~coop, nw)
    values = jax.jit(pr.codesign.window_values).lower(theta, pr.lanes, a.carries, a.coefs).compile()

    def windowed(th):
        v = np.asarray(jax.device_get(values(th, pr.lanes, a.carries, a.coefs)), float)
        return {"design": v[c, 1].mean() + v[u, 1].mean(), "coop": v[c, 0].mean(), "uav": v[u, 0].mean()}

    def full(th):
        b = jax.device_get(pr.anchors(th, pr.lanes))
        cl, ul = (start == s) & coop, (start == s) & ~coop
        return float(np.mean(np.asarray(b.loss)[cl] - np.asarray(b.log_s)[ul]))

    recs = []
    for name, path, idx, which in CHECKED:
        plus, minus = _shifted(theta, path, idx, FD_STEP, s), _shifted(theta, path, idx, -FD_STEP, s)
        fd = (windowed(plus)[which] - windowed(minus)[which]) / (2 * FD_STEP)
        ad = _get(g, path, idx, s)
        rec = {"real": name, "value": _get(theta, path, idx, s), "autodiff": ad, "fd_windowed": fd,
               "rel_diff_windowed": abs(ad - fd) / max(abs(fd), abs(ad), 1e-12)}
        if which == "design":
            fdf = (full(plus) - full(minus)) / (2 * FD_STEP)
            rec |= {"fd_full": fdf, "rel_diff_full": abs(ad - fdf) / max(abs(fdf), abs(ad), 1e-12)}
        recs.append(rec)
    return pd.DataFrame(recs)


# ---------------------------------------------------------------------------------------------- designs
def design_row(pr: Programs, study: Study, name: str, theta, hist: pd.DataFrame) -> dict:
    """A start's best design (``theta``: its reals) and which bounds bind."""
    cs = study.codesign
    d = jax.tree_util.tree_map(float, pr.codesign.design(theta.design))
    bounds = effective_bounds(cs)
    b = hist.loc[hist["objective"].idxmin()] if not hist["feasible"].any() else \
        hist[hist["feasible"]].loc[hist[hist["feasible"]]["objective"].idxmin()]
    row = {"start": name, "best_step": int(b["step"]), "feasible": bool(b["feasible"]), "objective": float(b["objective"]),
           "soft_reduction_pct": float(b["soft_reduction_pct"]), "peak_reduction_pct": float(b["peak_reduction_pct"]),
           **{k: getattr(d, k) for k in C.Design._fields},
           "thrust_weight": thrust_weight(d.m2, max(p[0] for p in cs.points)),
           "rms_error_m_coop": float(b["rms_error_m_coop"]), "rms_error_m_uav": float(b["rms_error_m_uav"])}
    for k in C.DesignReals._fields:
        lo, hi = bounds[k]
        v = getattr(d, k)
        at = "lower" if v - lo <= ACTIVE * (hi - lo) else "upper" if hi - v <= ACTIVE * (hi - lo) else ""
        if k == "l2" and at == "upper" and hi < cs.bound("l2")[1]:
            at = "thrust/weight"
        row[f"{k}_bound"] = at
    return row


def thrust_weight(m2: float, m_p: float) -> float:
    """Thrust over weight of the vehicle with link 2 of mass ``m2`` [kg] carrying ``m_p`` [kg]."""
    v, a = nominal_params()
    f_max = min(a.thrust_cap, 4 * a.kf * a.omega_max ** 2)
    return f_max / ((v.m0 + v.m1 + m2 + m_p) * v.g)


def gains_of(pr: Programs, theta) -> dict:
    """Each mode's gains of one start's reals."""
    d = pr.codesign.design(theta.design)
    return {m: jax.tree_util.tree_map(lambda x: np.asarray(x, float), pr.codesign.gains(theta, m, d))
            for m in C.MODES}


# ---------------------------------------------------------------------------------------------- the study
def run_study(study: Study | str | Path, out: str | Path, progress: bool = True, devices: int | None = None,
              dtype=jnp.float32) -> dict:
    """Train every start (or reuse the training), check the gradient at the best, hold the designs
    out; returns ``codesign.json``'s content. ``dtype``: the training's (float64 inside
    ``core.numerics.float64``, as the tests compare)."""
    out = check_writable(out)
    if not isinstance(study, Study):
        study = load_study(study)
    cs = study.codesign
    h = study_hash(study, _perturbation(study))
    info_path = out / "codesign.json"
    if info_path.exists():
        info = json.loads(info_path.read_text())
        if info.get("study_hash") == h:
            return info
        raise SpecError(f"out: {out} holds another co-design study (hash {info.get('study_hash')} != {h}); choose "
                        f"another --out or remove it")
    out.mkdir(parents=True, exist_ok=True)
    (out / "spec.toml").write_text(study.source)
    searching = cs.method in SEARCHES
    if searching:  # the forward program of one start's population (tune.codesign_search)
        pr = make_programs(study, dtype, gradients=False, anchors=False)
        members = make_programs(study, dtype, CS.member_starts(pr, CS.population_of(cs, pr) + 1), gradients=False)
    else:
        pr = members = make_programs(study, dtype)
    hp, tp = out / "training.parquet", out / "training.npz"
    if hp.exists() and tp.exists() and pd.read_parquet(hp)["study_hash"].iloc[0] == h:  # an interrupted study
        hist = pd.read_parquet(hp)
        flat = np.load(tp)
        best = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(pr.theta()),
                                            [jnp.asarray(flat[f"a{i}"]) for i in range(len(flat.files))])
    else:
        bar = tqdm(total=(cs.steps + 1) * (pr.n_starts if searching else 1), desc=f"codesign {study.name}",
                   unit="generation" if searching else "step", disable=not progress, file=sys.stderr,
                   dynamic_ncols=True)

        def log(rec):
            if searching or rec["start"] == pr.starts[-1][0]:
                bar.update(1)
            bar.set_postfix_str(f"{rec['start']} J {rec['objective']:.4f}")
            if not progress:
                print(f"codesign {rec['start']} step {rec['step']}: objective {rec['objective']:.5f}, peak reduction "
                      f"{rec['peak_reduction_pct']:.2f} %, l2 {rec['l2']:.4f} m, tau {rec['tau_arm_max']:.3f} N m, "
                      f"alpha2 {rec['alpha2_max']:.3f} rad, {rec['wall_s']:.1f} s"
                      + ("" if rec["feasible"] else " (infeasible)"), file=sys.stderr, flush=True)

        ck = Checkpoint(out / "training.ckpt", h)
        try:
            if searching:
                best, hist = CS.search_starts(pr, members, study, lambda p_, t_, a_: _records(p_, t_, a_, 0),
                                              log, out, h)
            else:
                best, hist = train(pr, study, log, ck)
        finally:
            bar.close()
        hist = hist.assign(study_hash=h)
        np.savez(tp, **{f"a{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(best))})
        hist.to_parquet(hp, index=False)  # last: the training is finished
        ck.clear()
        CS.clear(out, pr)
    one = lambda s: jax.tree_util.tree_map(lambda x: x[s], best)  # noqa: E731
    rows = [design_row(pr, study, name, one(s), hist[hist["start"] == name]) for s, (name, _, _) in enumerate(pr.starts)]
    designs = pd.DataFrame(rows)
    for s, r in enumerate(rows):
        for m, g in gains_of(pr, one(s)).items():
            write_gains(out / "gains" / f"{r['start']}_{m}.toml", g, m, {"study": study.name, "start": r["start"],
                                                                          "study_hash": h})
    trained = designs[[free for _, _, free in pr.starts]]
    pool = trained[trained["feasible"]] if trained["feasible"].any() else trained
    chosen = str(pool.loc[pool["objective"].idxmin(), "start"])
    t0 = time.perf_counter()
    if not searching:  # a search has no gradient to check
        check = gradcheck(pr, best, [n for n, _, _ in pr.starts].index(chosen)).assign(start=chosen)
        check.to_parquet(out / "gradcheck.parquet", index=False)
    t_check = time.perf_counter() - t0
    designs.to_parquet(out / "designs.parquet", index=False)
    t0 = time.perf_counter()
    heldout(study, out, designs, progress, devices)
    t_held = time.perf_counter() - t0
    dev = jax.devices()[0]
    per_step = hist.groupby("step")["wall_s"].sum() if searching else hist.drop_duplicates("step")["wall_s"]
    n_lanes_member = int(members.lanes.seed.shape[0]) // members.n_starts
    info = {"study_hash": h, "codesign": cs.normalized(), "starts": [n for n, _, _ in pr.starts], "chosen": chosen,
            "method": cs.method, **({"population": members.n_starts - 1} if searching else {}),
            "compile_s": members.compile_s, "batching": pr.codesign.batching,
            "seconds_per_step_median": float(np.median(per_step)), "seconds_training": float(per_step.sum()),
            "rollouts": int(n_lanes_member * (hist.groupby("start")["candidates"].max().sum() if searching
                                              else pr.n_starts * (cs.steps + 1))),
            "seconds_gradcheck": t_check, "seconds_heldout": t_held,
            "n_lanes": int(pr.lanes.seed.shape[0]), "n_vehicles": len(cs.points) * len(cs.seeds),
            "n_windows_per_step": int(pr.lanes.seed.shape[0] * cs.n_windows),
            "l2_thrust_limit_m": l2_thrust_limit(cs), "device": f"{dev.platform}:{dev.device_kind}",
            "jax_version": jax.__version__, "package_version": __version__, "git_commit": git_commit(),
            "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    info_path.write_text(json.dumps(info, indent=1, default=float))  # last: the study is complete
    return info


HELDOUT_DIR = "heldout"


def heldout(study: Study, out: Path, designs: pd.DataFrame, progress: bool, devices: int | None):
    """Every design with each mode's gains, swept on the study's ``[sweep]`` plant as one sweep
    (``out/heldout``: one compiled program, every rollout side by side; resumable)."""
    ds = [(r.start, r.l2, r.tau_arm_max, {m: (out / "gains" / f"{r.start}_{m}.toml").resolve() for m in C.MODES})
          for r in designs.itertuples()]
    spec = load_inputs(parse_sweep(heldout_spec_text(study, ds), str(out / "spec.toml")))
    engine.sweep(spec, out / HELDOUT_DIR, devices=devices, progress=progress)
