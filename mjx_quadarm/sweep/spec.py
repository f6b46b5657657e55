"""Sweep specifications in TOML: parsing, validation, and expansion into one row per rollout.

A spec has a ``[sweep]`` table (plant, seeds, chunking), an optional ``[montecarlo]`` table
(parameter perturbations, ``[montecarlo.noise]``, ``[montecarlo.gust]``) and one or more
``[[experiment]]`` tables, each a grid::

    [[experiment]]
    name = "table7"
    scenario = "figure8"
    controllers = ["pd", "mcg/uav", "mcg/coop"]
    m_p = [0.24]           # payload masses [kg]
    l_p = [1.15]           # cable lengths [m]
    speed = [1.5]          # path or cruise speed [m/s]; default per scenario
    k_coup = [0.5, 1.0]    # coupling gains in [0, 1]
    # points = [[0.24, 1.15, 3.0], ...]  # explicit (m_p, l_p, speed) rows instead of the three grids
    # seeds = 8            # overrides [sweep] seeds
    # horizon_s = 10.0     # stop early (cuts the evaluation window)

An experiment expands to controllers x (m_p, l_p, speed) x k_coup x seeds. ``k_coup`` only
matters for ``mcg`` with swing mode ``arm``, ``uav`` or ``coop``; ``pd`` and ``mcg/none`` get
one row per point and seed with ``k_coup = 0``. The controller variant ``tuned/<mode>`` (the
mcg law with tuned gains) needs either a ``[tune]`` section (the sweep tunes first; see
``TuneSpec`` and docs/tuning.md) or ``sweep.gains`` (a gains TOML, path relative to the spec);
its rows carry the tuned gains' own ``k_coup`` (one row per point and seed, the ``k_coup`` grid
does not apply). Every error names its field as a dotted path (``experiment.table7.m_p``) and
is raised as ``SpecError`` (a ``ValueError``).
"""

from __future__ import annotations

import itertools
import math
import tomllib

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import trajectories as traj
from ..controllers import VARIANTS, SwingMode, controller_names, law_of
from ..errors import SpecError
from ..estimation import ACCELERATIONS
from ..mjcf import PlantKind
from ..montecarlo import Gust, Perturbation, SensorNoise
from ..params import nominal_params

ESTIMATORS = ("none", "rls")
MODELS = ("nominal", "identified", "hybrid")
MAX_ROWS = 5_000_000  # the expanded row table itself must fit in host memory
L_P_MAX = 5.0  # [m] longest cable a spec or run may ask for (the paper's grid: 0.5-2.0 m)
MAX_SEED = 2**31 - 1  # seeds and base seeds are int32 leaves of the batch (no aliasing)


@dataclass(frozen=True)
class Experiment:
    name: str
    scenario: traj.Scenario
    controllers: tuple[tuple[str, SwingMode], ...]  # (registered controller or variant, swing mode)
    points: tuple[tuple[float, float, float], ...]  # (m_p [kg], l_p [m], speed [m/s])
    k_coup: tuple[float, ...]
    seeds: tuple[int, ...]
    horizon_s: float | None = None
    estimator: str = "none"  # "rls": payload-mass RLS in the loop of the mcg-law rows (pd rows keep "none")
    model: str = "nominal"  # the controllers' model: nominal | identified | hybrid (needs sweep.sysid)
    estimator_acceleration: str = "rates"  # the RLS's q_ddot: rate differences | position second differences


@dataclass(frozen=True)
class TrainSet:
    """Training rollouts of ``[[tune.train]]``: one scenario, its (m_p [kg], l_p [m], speed [m/s]) points."""

    scenario: traj.Scenario
    points: tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class TuneSpec:
    """The ``[tune]`` section: what ``quadarm tune`` (and a sweep with this section) optimizes.

    The mcg law with swing ``mode`` is trained on ``plant`` (rigid by default: smooth, reverse-mode
    differentiable) over ``train`` points x ``seeds`` Monte-Carlo vehicles (perturbed truth, no
    sensor noise, no gust; keys from ``base_seed``, distinct from the sweep's). Each rollout flies
    the scenario forward (no gradient) to ``start_s`` [s], then ``n_windows`` windows of ``window_s``
    [s] to ``horizon_s``. ``gradient``: ``reverse`` runs all windows of all vehicles side by side
    from the states of a forward reference rollout, re-anchored every ``reanchor_every`` steps
    (``parallel_time``); ``forward`` differentiates the whole span exactly (``jax.jacfwd``).
    ``steps`` Adam steps of ``learning_rate`` after clipping the gradient's global norm to
    ``clip_norm``; the start is Table 4's gains (projected into Assumption 2) with ``init_k_coup``.
    ``front``: swing weights, one tuning each (``weightings``), the best on validation kept.
    """

    mode: SwingMode
    plant: PlantKind
    steps: int
    learning_rate: float
    clip_norm: float
    start_s: float
    horizon_s: float
    window_s: float
    seeds: tuple[int, ...]
    base_seed: int
    init_k_coup: float
    weights: tuple[float, float, float, float]  # tuning.LossWeights: tracking, swing, effort, domain
    train: tuple[TrainSet, ...]
    gradient: str = "reverse"  # reverse: parallel-time truncated windows; forward: jacfwd over the whole span
    reanchor_every: int = 5  # optimizer steps between forward reference rollouts (reverse mode)
    front: tuple[float, ...] = ()  # swing weights of a Pareto front (the other weights as ``weights``)

    @property
    def weightings(self) -> tuple[tuple[float, float, float, float], ...]:
        """The loss weightings tuned: ``weights``, or one per ``front`` swing weight."""
        if not self.front:
            return (tuple(self.weights),)
        return tuple((self.weights[0], w, self.weights[2], self.weights[3]) for w in self.front)

    @property
    def n_windows(self) -> int:
        return int(round((self.horizon_s - self.start_s) / self.window_s))

    def normalized(self) -> dict:
        return {"mode": self.mode.value, "plant": self.plant.value, "steps": self.steps,
                "learning_rate": self.learning_rate, "clip_norm": self.clip_norm, "start_s": self.start_s,
                "horizon_s": self.horizon_s, "window_s": self.window_s, "seeds": list(self.seeds),
                "base_seed": self.base_seed, "init_k_coup": self.init_k_coup, "weights": list(self.weights),
                "train": [{"scenario": t.scenario.value, "points": [list(p) for p in t.points]} for t in self.train],
                "gradient": self.gradient, "reanchor_every": self.reanchor_every, "front": list(self.front)}


@dataclass(frozen=True)
class SweepSpec:
    name: str
    plant: PlantKind
    base_seed: int
    chunk_size: int
    memory_budget_mb: float  # 0: automatic
    solver_iterations: int | None
    ls_iterations: int | None
    perturbation: Perturbation
    noise: SensorNoise
    gust: Gust
    experiments: tuple[Experiment, ...]
    source: str = field(default="", compare=False)
    tune: TuneSpec | None = None  # a [tune] section: tune first, then sweep (controller variant ``tuned``)
    gains_path: str | None = None  # sweep.gains: a gains TOML for ``tuned`` rows (instead of [tune])
    tuned_gains: object = field(default=None, compare=False)  # MCGGains of ``tuned`` rows, once known
    sysid_path: str | None = None  # sweep.sysid: a quadarm sysid folder (identified / hybrid models)
    sysid_models: object = field(default=None, compare=False)  # sysid.IdentifiedModels

    @property
    def has_tuned(self) -> bool:
        return any(c in VARIANTS for e in self.experiments for c, _ in e.controllers)

    @property
    def noise_on(self) -> bool:
        return any(float(x) > 0 for x in self.noise)

    @property
    def gust_on(self) -> bool:
        return float(self.gust.force_n) > 0

    def normalized(self) -> dict:
        """Everything that determines the results, as plain JSON types (hashed into ``config_hash``)."""
        return {
            "name": self.name, "plant": self.plant.value, "base_seed": self.base_seed, "chunk_size": self.chunk_size,
            "solver_iterations": self.solver_iterations, "ls_iterations": self.ls_iterations,
            "perturbation": self.perturbation._asdict(), "noise": self.noise._asdict(), "gust": self.gust._asdict(),
            "experiments": [{"name": e.name, "scenario": e.scenario.value,
                             "controllers": [f"{c}/{m.value}" for c, m in e.controllers],
                             "points": [list(p) for p in e.points], "k_coup": list(e.k_coup), "seeds": list(e.seeds),
                             "horizon_s": e.horizon_s, "estimator": e.estimator, "model": e.model,
                             **({"estimator_acceleration": e.estimator_acceleration}
                                if e.estimator_acceleration != "rates" else {})}
                            for e in self.experiments],
            **({"tune": self.tune.normalized()} if self.tune else {}),
            **({"gains": {k: np.asarray(v, float).tolist() for k, v in self.tuned_gains._asdict().items()}}
               if self.gains_path and self.tuned_gains is not None else {}),
            **({"sysid": {f"{s}/{k}": np.asarray(v, float).tolist() for (s, k), v in
                          sorted(self.sysid_models.factors.items())}} if self.sysid_models is not None else {}),
        }


def _has_coupling(controller: str, mode: SwingMode) -> bool:
    """Rows of this controller and mode get the experiment's k_coup grid (variants carry their own)."""
    return controller not in VARIANTS and mode is not SwingMode.NONE


def _keys(table: dict, path: str, allowed: set[str]):
    for k in table:
        if k not in allowed:
            raise SpecError(f"{path}.{k}: unknown key (known: {', '.join(sorted(allowed))})")


def _number(x, path: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise SpecError(f"{path}: must be a number, got {x!r}")
    if not math.isfinite(x):
        raise SpecError(f"{path}: must be finite, got {x!r}")
    return float(x)


def _int(x, path: str, lo: int = 0) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise SpecError(f"{path}: must be an integer, got {x!r}")
    if x < lo:
        raise SpecError(f"{path}: must be at least {lo}, got {x}")
    return x


def _list(x, path: str, item, allow_scalar=True) -> list:
    if not isinstance(x, list):
        if allow_scalar:
            x = [x]
        else:
            raise SpecError(f"{path}: must be a list, got {x!r}")
    if not x:
        raise SpecError(f"{path}: empty grid")
    vals = [item(v, f"{path}[{i}]") for i, v in enumerate(x)]
    seen = set()
    for i, v in enumerate(vals):
        key = tuple(v) if isinstance(v, list) else v
        if key in seen:
            raise SpecError(f"{path}[{i}]: duplicate value {x[i]!r} (each grid value would run twice)")
        seen.add(key)
    return vals


def _mass(x, path):
    m = _number(x, path)
    if m <= 0:
        raise SpecError(f"{path}: payload mass must be positive, got {m} kg")
    v, a = nominal_params(m)
    mg = v.m_total * v.g
    f_hi = min(a.thrust_max_ratio * mg, a.thrust_cap, 4 * a.kf * a.omega_max**2)  # params.thrust_bounds, in floats
    if mg >= f_hi:
        raise SpecError(f"{path}: a {m} kg payload is too heavy to hover with at most {f_hi:.1f} N of thrust")
    return m


def _length(x, path):
    v = _number(x, path)
    if v <= 0:
        raise SpecError(f"{path}: cable length must be positive, got {v} m")
    if v > L_P_MAX:
        raise SpecError(f"{path}: cable length {v:g} m is longer than the {L_P_MAX:g} m the model is meant for")
    return v


def _speed(x, path):
    v = _number(x, path)
    if v <= 0:
        raise SpecError(f"{path}: speed must be positive, got {v} m/s")
    return v


def _k_coup(x, path):
    v = _number(x, path)
    if not 0.0 <= v <= 1.0:
        raise SpecError(f"{path}: k_coup must be in [0, 1], got {v}")
    return v


def _controller(x, path):
    if not isinstance(x, str):
        raise SpecError(f"{path}: must be a string like 'pd' or 'mcg/coop', got {x!r}")
    name, _, mode = x.partition("/")
    choices = ", ".join(n if law_of(n).modes == ("none",) else f"{n}/<mode>" for n in controller_names())
    try:
        law = law_of(name)
        m = SwingMode(mode or "none")
    except ValueError:
        raise SpecError(f"{path}: unknown controller {x!r}; choose from {choices}") from None
    if law.modes == ("none",) and m is not SwingMode.NONE:
        raise SpecError(f"{path}: controller {name!r} has no swing mode, got {x!r}")
    if law.modes != ("none",) and not mode:
        raise SpecError(f"{path}: say the swing mode of {name!r} ({choices})")
    if m.value not in law.modes:
        raise SpecError(f"{path}: {name!r} has no swing mode {m.value!r}; choose from {', '.join(law.modes)}")
    return name, m


def _seeds(x, path) -> tuple[int, ...]:
    if isinstance(x, list):
        if not x:
            raise SpecError(f"{path}: empty list of seeds")
        seeds = tuple(_int(s, f"{path}[{i}]") for i, s in enumerate(x))
        if max(seeds) > MAX_SEED:
            raise SpecError(f"{path}: seeds must be at most {MAX_SEED}, got {max(seeds)}")
        if len(set(seeds)) != len(seeds):
            raise SpecError(f"{path}: seeds repeat")
        return seeds
    n = _int(x, path)
    if n < 1:
        raise SpecError(f"{path}: the number of seeds must be at least 1, got {n}")
    if n > MAX_ROWS:  # before building the tuple
        raise SpecError(f"{path}: {n:,} seeds exceed the {MAX_ROWS:,} rollouts one sweep may hold in memory")
    return tuple(range(n))


def _base_seed(x, path) -> int:
    v = _int(x, path)
    if v > MAX_SEED:
        raise SpecError(f"{path}: must be at most {MAX_SEED} (an int32 key), got {v}")
    return v


def _nonneg(x, path):
    v = _number(x, path)
    if v < 0:
        raise SpecError(f"{path}: must be >= 0, got {v}")
    return v


def _acceleration(x, path: str) -> str:
    if x not in ACCELERATIONS:
        raise SpecError(f"{path}: unknown acceleration {x!r}; choose from {', '.join(ACCELERATIONS)}")
    return x


def _experiment(t: dict, path: str, default_seeds, default_acceleration: str = "rates") -> Experiment:
    allowed = {"name", "scenario", "controllers", "m_p", "l_p", "speed", "k_coup", "points", "seeds", "horizon_s",
               "estimator", "model", "estimator_acceleration"}
    _keys(t, path, allowed)
    for req in ("scenario", "controllers"):
        if req not in t:
            raise SpecError(f"{path}.{req}: missing")
    try:
        scenario = traj.Scenario(t["scenario"])
    except ValueError:
        raise SpecError(f"{path}.scenario: unknown scenario {t['scenario']!r}; choose from "
                        f"{', '.join(s.value for s in traj.Scenario)}") from None
    controllers = tuple(_list(t["controllers"], f"{path}.controllers", _controller))
    if len(set(controllers)) != len(controllers):
        raise SpecError(f"{path}.controllers: a controller repeats")
    if "points" in t:
        for k in ("m_p", "l_p", "speed"):
            if k in t:
                raise SpecError(f"{path}.{k}: give either points or the m_p, l_p, speed grids, not both")

        points = _points(t["points"], f"{path}.points")
    else:
        masses = _list(t.get("m_p", [0.24]), f"{path}.m_p", _mass)
        lengths = _list(t.get("l_p", [1.15]), f"{path}.l_p", _length)
        if "speed" in t:
            if scenario is traj.Scenario.STEP:
                raise SpecError(f"{path}.speed: the step scenario has no speed")
            speeds = _list(t["speed"], f"{path}.speed", _speed)
        else:
            speeds = [traj.default_speed(scenario)]
        if len(masses) * len(lengths) * len(speeds) > MAX_ROWS:  # before building the grid
            raise SpecError(f"experiment: the grid expands to more than the {MAX_ROWS:,} rollouts one sweep may hold "
                            f"in memory ({path}: {len(masses)} x {len(lengths)} x {len(speeds)} points); split it "
                            f"into several specs")
        points = tuple(itertools.product(masses, lengths, speeds))
    k_coup = tuple(_list(t.get("k_coup", [1.0]), f"{path}.k_coup", _k_coup))
    seeds = _seeds(t["seeds"], f"{path}.seeds") if "seeds" in t else default_seeds
    horizon = None
    if "horizon_s" in t:
        horizon = _number(t["horizon_s"], f"{path}.horizon_s")
        for v in sorted({p[2] for p in points}):
            t0, t1 = (float(x) for x in traj.window(scenario, traj.make_params(scenario, v)))
            if horizon <= t0:
                raise SpecError(f"{path}.horizon_s: {horizon} s ends before the evaluation window starts at {t0:g} s")
            if horizon > t1 + 1e-9:
                raise SpecError(f"{path}.horizon_s: {horizon} s is past the end of the {scenario.value} scenario "
                                f"({t1:g} s at {v:g} m/s)")
    estimator = t.get("estimator", "none")
    if estimator not in ESTIMATORS:
        raise SpecError(f"{path}.estimator: unknown estimator {estimator!r}; choose from {', '.join(ESTIMATORS)}")
    model = t.get("model", "nominal")
    if model not in MODELS:
        raise SpecError(f"{path}.model: unknown model {model!r}; choose from {', '.join(MODELS)}")
    acc = _acceleration(t.get("estimator_acceleration", default_acceleration), f"{path}.estimator_acceleration")
    return Experiment(str(t.get("name", "")), scenario, controllers, points, k_coup, seeds, horizon, estimator, model,
                      acc)


def _points(x, path):
    def point(p, pp):
        if not isinstance(p, list) or len(p) != 3:
            raise SpecError(f"{pp}: a point is [m_p, l_p, speed], got {p!r}")
        return _mass(p[0], f"{pp}.m_p"), _length(p[1], f"{pp}.l_p"), _speed(p[2], f"{pp}.speed")

    return tuple(_list(x, path, point, allow_scalar=False))


TUNE_DEFAULTS = {"mode": "coop", "plant": "rigid", "steps": 40, "learning_rate": 0.05, "clip_norm": 1.0,
                 "start_s": 3.0, "horizon_s": 13.0, "window_s": 2.0, "seeds": 2, "init_k_coup": 0.9,
                 "gradient": "reverse", "reanchor_every": 5, "front": []}
GRADIENTS = ("reverse", "forward")


def _tune(t, sweep_base_seed: int) -> TuneSpec:
    from ..tuning import LossWeights

    if not isinstance(t, dict):
        raise SpecError("tune: must be a table [tune]")
    _keys(t, "tune", set(TUNE_DEFAULTS) | {"base_seed", "weights", "train"})
    g = {**TUNE_DEFAULTS, **t}
    try:
        mode = SwingMode(g["mode"])
    except ValueError:
        raise SpecError(f"tune.mode: unknown swing mode {g['mode']!r}; choose from none, arm, uav, coop") from None
    try:
        plant = PlantKind(g["plant"])
    except ValueError:
        raise SpecError(f"tune.plant: unknown plant {g['plant']!r}; choose from rigid, tendon") from None
    steps = _int(g["steps"], "tune.steps", 1)
    lr, clip = _number(g["learning_rate"], "tune.learning_rate"), _number(g["clip_norm"], "tune.clip_norm")
    for name, v in (("learning_rate", lr), ("clip_norm", clip)):
        if v <= 0:
            raise SpecError(f"tune.{name}: must be positive, got {v}")
    start, horizon, window = (_nonneg(g[k], f"tune.{k}") for k in ("start_s", "horizon_s", "window_s"))
    if window <= 0:
        raise SpecError(f"tune.window_s: must be positive, got {window}")
    if horizon <= start:
        raise SpecError(f"tune.horizon_s: {horizon} s must come after tune.start_s = {start} s")
    n = (horizon - start) / window
    if abs(n - round(n)) > 1e-6:
        raise SpecError(f"tune.window_s: {window} s does not divide horizon_s - start_s = {horizon - start:g} s")
    k0 = _number(g["init_k_coup"], "tune.init_k_coup")
    if not 0.0 < k0 < 1.0:
        raise SpecError(f"tune.init_k_coup: must be strictly inside (0, 1), got {k0}")
    w = g.get("weights", {})
    if not isinstance(w, dict):
        raise SpecError("tune.weights: must be a table [tune.weights]")
    _keys(w, "tune.weights", set(LossWeights._fields))
    weights = tuple(_nonneg(w.get(k, d), f"tune.weights.{k}") for k, d in LossWeights()._asdict().items())
    if not any(weights[:3]):
        raise SpecError("tune.weights: tracking, swing and effort are all zero; nothing to tune for")
    train = g.get("train")
    if not train or not isinstance(train, list):
        raise SpecError("tune.train: give at least one [[tune.train]] table (scenario and points)")
    sets = []
    for i, tr in enumerate(train):
        path = f"tune.train[{i}]"
        if not isinstance(tr, dict):
            raise SpecError(f"{path}: must be a table")
        _keys(tr, path, {"scenario", "points"})
        try:
            scen = traj.Scenario(tr.get("scenario"))
        except ValueError:
            raise SpecError(f"{path}.scenario: unknown scenario {tr.get('scenario')!r}; choose from "
                            f"{', '.join(s.value for s in traj.Scenario)}") from None
        if "points" not in tr:
            raise SpecError(f"{path}.points: missing")
        sets.append(TrainSet(scen, _points(tr["points"], f"{path}.points")))
    if g["gradient"] not in GRADIENTS:
        raise SpecError(f"tune.gradient: unknown {g['gradient']!r}; choose from {', '.join(GRADIENTS)}")
    every = _int(g["reanchor_every"], "tune.reanchor_every", 1)
    if not isinstance(g["front"], list):
        raise SpecError("tune.front: must be a list of swing weights, e.g. [0.3, 1, 3, 10, 30]")
    front = tuple(_nonneg(x, "tune.front") for x in g["front"])
    return TuneSpec(mode, plant, steps, lr, clip, start, horizon, window, _seeds(g["seeds"], "tune.seeds"),
                    _base_seed(t.get("base_seed", (sweep_base_seed + 1) % (MAX_SEED + 1)), "tune.base_seed"), k0,
                    weights, tuple(sets), g["gradient"], every, front)


def _sysid_models(sw: dict, source: str, experiments, base_seed: int, pert):
    """``sweep.sysid``: the identified models, checked against the sweep's Monte-Carlo vehicles."""
    users = [e for e in experiments if e.model != "nominal"]
    if "sysid" not in sw:
        if users:
            raise SpecError(f"experiment.{users[0].name}.model: {users[0].model!r} needs sweep.sysid (a quadarm sysid "
                            f"folder)")
        return None, None
    if not isinstance(sw["sysid"], str):
        raise SpecError(f"sweep.sysid: must be the path of a quadarm sysid folder, got {sw['sysid']!r}")
    folder = Path(sw["sysid"])
    if not folder.is_absolute() and source != "<string>":
        folder = Path(source).parent / folder
    from ..sysid import load_models

    try:
        models = load_models(folder)
    except ValueError as e:
        raise SpecError(str(e).replace("sysid:", "sweep.sysid:", 1)) from None
    if models.base_seed != base_seed or not np.allclose(models.perturbation, tuple(pert)):
        raise SpecError(f"sweep.sysid: {folder} identified the vehicles of base seed {models.base_seed} and "
                        f"perturbation {models.perturbation}; this sweep draws base seed {base_seed}, {tuple(pert)}")
    have = {s for s, _ in models.factors}
    for e in users:
        missing = sorted(set(e.seeds) - have)
        if missing:
            raise SpecError(f"experiment.{e.name}.seeds: seed {missing[0]} was not identified in {folder} "
                            f"(it has {sorted(have)})")
        for seed in e.seeds:
            try:
                models.model_factors(seed, e.model)
            except ValueError as err:
                raise SpecError(f"experiment.{e.name}.model: {err}") from None
    return str(folder), models


def parse(text: str, source: str = "<string>") -> SweepSpec:
    """Parse and validate a spec from TOML text; raise ``SpecError`` naming the first bad field."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{source}: malformed TOML: {e}") from None
    _keys(doc, "spec", {"sweep", "montecarlo", "experiment", "tune", "estimator"})
    est_doc = doc.get("estimator", {})
    if not isinstance(est_doc, dict):
        raise SpecError("estimator: must be a table [estimator]")
    _keys(est_doc, "estimator", {"acceleration"})
    default_acc = _acceleration(est_doc.get("acceleration", "rates"), "estimator.acceleration")
    sw = doc.get("sweep", {})
    if not isinstance(sw, dict):
        raise SpecError("sweep: must be a table [sweep]")
    _keys(sw, "sweep", {"name", "plant", "seeds", "base_seed", "chunk_size", "memory_budget_mb",
                        "solver_iterations", "ls_iterations", "gains", "sysid"})
    try:
        plant = PlantKind(sw.get("plant", "tendon"))
    except ValueError:
        raise SpecError(f"sweep.plant: unknown plant {sw.get('plant')!r}; choose from tendon, rigid") from None
    seeds = _seeds(sw.get("seeds", 1), "sweep.seeds")
    chunk = _int(sw.get("chunk_size", 4096), "sweep.chunk_size", 1)
    budget = _nonneg(sw.get("memory_budget_mb", 0), "sweep.memory_budget_mb")
    iters = {k: (_int(sw[k], f"sweep.{k}", 1) if k in sw else None) for k in ("solver_iterations", "ls_iterations")}

    mc = doc.get("montecarlo", {})
    _keys(mc, "montecarlo", set(Perturbation._fields) | {"noise", "gust"})
    pert = Perturbation(**{k: _nonneg(mc.get(k, d), f"montecarlo.{k}") for k, d in Perturbation()._asdict().items()})
    for k, v in pert._asdict().items():
        if v >= 1 / 3:
            raise SpecError(f"montecarlo.{k}: must be below 1/3 (draws are truncated at 3 sigma), got {v}")
    nz = mc.get("noise", {})
    _keys(nz, "montecarlo.noise", set(SensorNoise._fields))
    noise = SensorNoise(**{k: _nonneg(nz.get(k, 0.0), f"montecarlo.noise.{k}") for k in SensorNoise._fields})
    gt = mc.get("gust", {})
    _keys(gt, "montecarlo.gust", {"force_n", "duration_s", "start_s"})
    force = _nonneg(gt.get("force_n", 0.0), "montecarlo.gust.force_n")
    duration = _number(gt.get("duration_s", 2.0), "montecarlo.gust.duration_s")
    if duration <= 0:
        raise SpecError(f"montecarlo.gust.duration_s: must be positive, got {duration}")
    start = _list(gt.get("start_s", [4.0, 10.0]), "montecarlo.gust.start_s", _nonneg, allow_scalar=False)
    if len(start) != 2 or start[1] < start[0]:
        raise SpecError(f"montecarlo.gust.start_s: must be [earliest, latest] start [s], got {start}")
    gust = Gust(force, duration, start[0], start[1])

    exps = doc.get("experiment")
    if not exps:
        raise SpecError("experiment: the spec has no [[experiment]] tables")
    if not isinstance(exps, list):
        raise SpecError("experiment: write each experiment as an [[experiment]] table")
    experiments, names = [], set()
    for i, t in enumerate(exps):
        name = t.get("name", f"exp{i}") if isinstance(t, dict) else f"exp{i}"
        path = f"experiment.{name}"
        if not isinstance(t, dict):
            raise SpecError(f"{path}: must be a table")
        if not isinstance(name, str) or not name:
            raise SpecError(f"experiment[{i}].name: must be a non-empty string")
        if name in names:
            raise SpecError(f"{path}.name: two experiments are named {name!r}")
        names.add(name)
        experiments.append(_experiment({**t, "name": name}, path, seeds, default_acc))
    base_seed = _base_seed(sw.get("base_seed", 0), "sweep.base_seed")
    tune = _tune(doc["tune"], base_seed) if "tune" in doc else None
    gains_path, tuned_gains = None, None
    if "gains" in sw:
        if tune is not None:
            raise SpecError("sweep.gains: give either a gains file or a [tune] section, not both")
        if not isinstance(sw["gains"], str):
            raise SpecError(f"sweep.gains: must be the path of a gains TOML, got {sw['gains']!r}")
        gp = Path(sw["gains"])
        if not gp.is_absolute() and source != "<string>":
            gp = Path(source).parent / gp
        from ..io import read_gains

        try:
            tuned_gains, _ = read_gains(gp, "sweep.gains")
        except ValueError as e:
            raise SpecError(str(e)) from None
        gains_path = str(gp)
    sysid_path, sysid_models = _sysid_models(sw, source, experiments, base_seed, pert)
    spec = SweepSpec(str(sw.get("name", Path(source).stem)), plant, base_seed,
                     chunk, budget, iters["solver_iterations"], iters["ls_iterations"], pert, noise, gust,
                     tuple(experiments), text, tune, gains_path, tuned_gains, sysid_path, sysid_models)
    if spec.has_tuned and tune is None and gains_path is None:
        e = next(e for e in experiments if any(c in VARIANTS for c, _ in e.controllers))
        raise SpecError(f"experiment.{e.name}.controllers: 'tuned' rows need a [tune] section or sweep.gains "
                        f"(a gains TOML from quadarm tune)")
    n = n_rows(spec)
    if n > MAX_ROWS:
        raise SpecError(f"experiment: the grid expands to {n:,} rollouts, more than the {MAX_ROWS:,} one sweep may "
                        f"hold in memory; split it into several specs")
    return spec


def read_spec_text(path: str | Path) -> str:
    """The text of a spec file; ``SpecError`` in one line if it cannot be read."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise SpecError(f"spec: cannot read {path}: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise SpecError(f"spec: {path} is not UTF-8 text (byte {e.start}); TOML files are UTF-8") from None


def load(path: str | Path) -> SweepSpec:
    """Read and validate a spec file."""
    return parse(read_spec_text(path), str(path))


TUNED_K = -1.0  # placeholder k_coup of ``tuned`` rows until the tuned gains are known (``expand`` fills it)


def _rows_of(e: Experiment):
    for c, m in e.controllers:
        ks = e.k_coup if _has_coupling(c, m) else (TUNED_K, ) if c in VARIANTS else (0.0,)
        for (mp, lp, v), k, s in itertools.product(e.points, ks, e.seeds):
            yield c, m, mp, lp, v, k, s


def n_rows(spec: SweepSpec) -> int:
    total = 0
    for e in spec.experiments:
        for c, m in e.controllers:
            total += len(e.points) * (len(e.k_coup) if _has_coupling(c, m) else 1) * len(e.seeds)
    return total


def expand(spec: SweepSpec, dt: float = 1e-3):
    """One row per rollout (a DataFrame), in spec order, with its structural group and horizon."""
    import pandas as pd

    from ..rollout import n_steps_for

    rows = []
    for e in spec.experiments:
        for c, m, mp, lp, v, k, s in _rows_of(e):
            if k == TUNED_K:  # the tuned gains carry their own k_coup; NaN until they exist
                k = float(spec.tuned_gains.k_coup) if spec.tuned_gains is not None else float("nan")
            sp = traj.make_params(e.scenario, v)
            t0, t1 = (float(x) for x in traj.window(e.scenario, sp))
            if e.horizon_s is not None:
                t1 = min(t1, e.horizon_s)
            est = e.estimator if law_of(c).estimator else "none"
            rows.append({"experiment": e.name, "scenario": e.scenario.value, "controller": c, "mode": m.value,
                         "k_coup": k, "m_p": mp, "l_p": lp, "speed": float(sp.speed), "accel": float(sp.accel),
                         "seed": s, "model": e.model, "estimator": est,
                         "rls_acceleration": e.estimator_acceleration if est == "rls" else "",
                         "window_start_s": t0, "horizon_s": t1,
                         "n_steps": n_steps_for(t1, dt)})
    df = pd.DataFrame(rows)
    df.insert(0, "row", range(len(df)))
    df["group"] = df["scenario"] + ":" + df["controller"] + "/" + df["mode"] + df["estimator"].map(
        lambda x: "" if x == "none" else f"+{x}")
    return df
