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
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mjx_quadarm.control.estimation import ACCELERATIONS
from mjx_quadarm.sweep import deadlines
from mjx_quadarm.control.laws import MCGGains, SwingMode, VARIANTS, controller_names, law_of
from mjx_quadarm.core import spec_fields as F
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.spec_fields import read_spec_text
from mjx_quadarm.loop import scenarios as traj
from mjx_quadarm.loop.montecarlo import Gust, Perturbation, SensorNoise
from mjx_quadarm.model import limits
from mjx_quadarm.plant import options as plant_options
from mjx_quadarm.plant.interface import PlantConfig
from mjx_quadarm.plant.options import PlantOptions
from mjx_quadarm.plant.registry import PLANTS
from mjx_quadarm.sweep import design, tune_spec
from mjx_quadarm.sweep.tune_spec import TuneSpec
from mjx_quadarm.sysid.pipeline import IdentifiedModels

ESTIMATORS = ("none", "rls")
VARIANTS_DIR = "variants"  # a spec with [variants] sweeps each into OUT/variants/<name>
MODELS = ("nominal", "identified", "hybrid")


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
    designs: tuple[design.DesignPoint, ...] = (design.nominal_design(),)  # design axes (``sweep.design``)
    design_keys: dict = field(default_factory=dict, compare=False)  # what of them the spec set (hashed)
    ki_pos: tuple[float, ...] = (0.0,)  # integral gains [1/s^3], the same on x, y, z (0: Table 4's laws)
    corner_radius: tuple[float, ...] = (traj.SQUARE_RADIUS,)  # the square's corner radii [m]
    gains_path: str | None = None  # its own gains TOML for its ``tuned`` rows (instead of sweep.gains / [tune])

    @property
    def n_variants(self) -> int:
        """Rows per (controller, point, k_coup, seed): designs x integral gains x corner radii."""
        return len(self.designs) * len(self.ki_pos) * len(self.corner_radius)


@dataclass(frozen=True)
class SweepSpec:
    name: str
    plant: str  # a name in plant.registry.PLANTS
    base_seed: int
    chunk_size: int
    memory_budget_mb: float  # 0: automatic
    plant_config: PlantConfig  # the plant's own settings ([plant] and its [sweep] keys), typed by the plant
    perturbation: Perturbation
    noise: SensorNoise
    gust: Gust
    experiments: tuple[Experiment, ...]
    source: str = field(default="", compare=False)
    tune: TuneSpec | None = None  # a [tune] section: tune first, then sweep (controller variant ``tuned``)
    gains_path: str | None = None  # sweep.gains: a gains TOML for ``tuned`` rows (instead of [tune])
    # what the run reads from disk where it starts (``sweep.loading.load_inputs``; ``parse`` reads no file):
    tuned_gains: MCGGains | None = field(default=None, compare=False)  # of ``tuned`` rows, once known
    sysid_path: str | None = None  # sweep.sysid: a quadarm sysid folder (identified / hybrid models)
    sysid_models: IdentifiedModels | None = field(default=None, compare=False)
    # [sensitivity]: derivatives at one design point after the sweep (``tune.sensitivity``); they do
    # not change the rows, so they stay out of the config hash
    sensitivity: design.SensitivityPoint | None = field(default=None, compare=False)
    # [variants]: named option sets, one sub-sweep each (``variants_of``); empty for a plain spec
    variants: tuple[tuple[str, PlantOptions], ...] = ()
    # [sweep] batching: how the one-vehicle program is batched (``sweep.program.BATCHINGS``): "auto"
    # (``sweep.program.resolve_batching``: the element form on a GPU for plant "model", ``jax.vmap``
    # otherwise), "vmap" or "soa"; rows agree to float rounding (docs/performance.md)
    batching: str = "auto"
    loaded: bool = field(default=False, compare=False)  # the files above are read (``sweep.loading``)
    # experiments with gains of their own (``Experiment.gains_path``): (name, MCGGains), once read
    experiment_gains: tuple = field(default=(), compare=False)

    @property
    def needs_files(self) -> bool:
        """The spec names files a run reads where it starts (gains, a sysid folder, the plant's)."""
        return bool(self.gains_path or self.sysid_path or self.plant_config.needs_files
                    or any(e.gains_path for e in self.experiments))

    def gains_for(self, experiment: str) -> MCGGains | None:
        """The gains of an experiment's ``tuned`` rows: its own (``Experiment.gains_path``) or the sweep's."""
        return dict(self.experiment_gains).get(experiment, self.tuned_gains)

    @property
    def has_tuned(self) -> bool:
        """Some experiment has ``tuned`` rows that take the sweep's gains (``sweep.gains`` or ``[tune]``)."""
        return any(c in VARIANTS for e in self.experiments if e.gains_path is None for c, _ in e.controllers)

    @property
    def noise_on(self) -> bool:
        return any(float(x) > 0 for x in self.noise)

    @property
    def gust_on(self) -> bool:
        return float(self.gust.force_n) > 0

    @property
    def design_on(self) -> bool:
        """Some experiment sets a design axis (``sweep.design``): the program takes the arm as row data."""
        return any(e.design_keys for e in self.experiments)

    def normalized(self) -> dict:
        """Everything that determines the results, as plain JSON types (hashed into ``config_hash``);
        of a spec whose files are read (``sweep.loading.load_inputs``) when it names any."""
        if self.needs_files and not self.loaded:
            raise RuntimeError("spec: its files are not read yet (sweep.loading.load_inputs)")
        return {
            # the solver keys stay where they were (so a folder's hash holds), the plant's other settings
            # follow the experiments (PlantConfig.hashed)
            "name": self.name, "plant": self.plant, "base_seed": self.base_seed, "chunk_size": self.chunk_size,
            "solver_iterations": getattr(self.plant_config, "solver_iterations", None),
            "ls_iterations": getattr(self.plant_config, "ls_iterations", None),
            "perturbation": self.perturbation._asdict(), "noise": self.noise._asdict(), "gust": self.gust._asdict(),
            "experiments": [{"name": e.name, "scenario": e.scenario.value,
                             "controllers": [f"{c}/{m.value}" for c, m in e.controllers],
                             "points": [list(p) for p in e.points], "k_coup": list(e.k_coup), "seeds": list(e.seeds),
                             "horizon_s": e.horizon_s, "estimator": e.estimator, "model": e.model,
                             **({"estimator_acceleration": e.estimator_acceleration}
                                if e.estimator_acceleration != "rates" else {}),
                             **({"design": e.design_keys} if e.design_keys else {}),
                             **({"ki_pos": list(e.ki_pos)} if e.ki_pos != (0.0,) else {}),
                             **({"corner_radius": list(e.corner_radius)}
                                if e.corner_radius != (traj.SQUARE_RADIUS,) else {}),
                             **({"gains": {k: np.asarray(v, float).tolist() for k, v in
                                           dict(self.experiment_gains)[e.name]._asdict().items()}}
                                if e.gains_path else {})}
                            for e in self.experiments],
            **self.plant_config.hashed(),
            **({"variants": {n: o.as_dict() for n, o in self.variants}} if self.variants else {}),
            **({"batching": self.batching} if self.batching != "auto" else {}),
            **({"tune": self.tune.normalized()} if self.tune else {}),
            **({"gains": {k: np.asarray(v, float).tolist() for k, v in self.tuned_gains._asdict().items()}}
               if self.gains_path and self.tuned_gains is not None else {}),
            **({"sysid": {f"{s}/{k}": np.asarray(v, float).tolist() for (s, k), v in
                          sorted(self.sysid_models.factors.items())}} if self.sysid_models is not None else {}),
        }


def _has_coupling(controller: str, mode: SwingMode) -> bool:
    """Rows of this controller and mode get the experiment's k_coup grid (variants carry their own)."""
    return controller not in VARIANTS and mode is not SwingMode.NONE


def _k_coup(x, path):
    v = F.number(x, path)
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


def _acceleration(x, path: str) -> str:
    if x not in ACCELERATIONS:
        raise SpecError(f"{path}: unknown acceleration {x!r}; choose from {', '.join(ACCELERATIONS)}")
    return x


def _corner_radius(x, path):
    v = F.nonneg(x, path)
    if v > 0.5 * traj.SQUARE_SIDE:
        raise SpecError(f"{path}: a {v:g} m corner does not fit the {traj.SQUARE_SIDE:g}-m square (at most "
                        f"{0.5 * traj.SQUARE_SIDE:g} m)")
    return v


def _gains_path(x, path: str, source: str) -> str:
    """A gains TOML's path (``sweep.gains``, an experiment's ``gains``), relative to the spec's folder."""
    if not isinstance(x, str):
        raise SpecError(f"{path}: must be the path of a gains TOML, got {x!r}")
    gp = Path(x)
    if not gp.is_absolute() and source != "<string>":
        gp = Path(source).parent / gp
    return str(gp)


def _experiment(t: dict, path: str, default_seeds, default_acceleration: str = "rates",
                source: str = "<string>") -> Experiment:
    allowed = {"name", "scenario", "controllers", "m_p", "l_p", "speed", "k_coup", "points", "seeds", "horizon_s",
               "estimator", "model", "estimator_acceleration", "ki_pos", "corner_radius", "link_mass", "gains",
               *design.KEYS}
    F.check_keys(t, path, allowed)
    for req in ("scenario", "controllers"):
        if req not in t:
            raise SpecError(f"{path}.{req}: missing")
    try:
        scenario = traj.Scenario(t["scenario"])
    except ValueError:
        raise SpecError(f"{path}.scenario: unknown scenario {t['scenario']!r}; choose from "
                        f"{', '.join(s.value for s in traj.Scenario)}") from None
    controllers = tuple(F.grid(t["controllers"], f"{path}.controllers", _controller))
    if len(set(controllers)) != len(controllers):
        raise SpecError(f"{path}.controllers: a controller repeats")
    if "points" in t:
        for k in ("m_p", "l_p", "speed"):
            if k in t:
                raise SpecError(f"{path}.{k}: give either points or the m_p, l_p, speed grids, not both")

        points = limits.points(t["points"], f"{path}.points")
    else:
        masses = F.grid(t.get("m_p", [0.24]), f"{path}.m_p", limits.payload_mass)
        lengths = F.grid(t.get("l_p", [1.15]), f"{path}.l_p", limits.cable_length)
        if "speed" in t:
            if scenario is traj.Scenario.STEP:
                raise SpecError(f"{path}.speed: the step scenario has no speed")
            speeds = F.grid(t["speed"], f"{path}.speed", limits.speed)
        else:
            speeds = [traj.default_speed(scenario)]
        if len(masses) * len(lengths) * len(speeds) > F.MAX_ROWS:  # before building the grid
            raise SpecError(f"experiment: the grid expands to more than the {F.MAX_ROWS:,} rollouts one sweep may hold "
                            f"in memory ({path}: {len(masses)} x {len(lengths)} x {len(speeds)} points); split it "
                            f"into several specs")
        points = tuple(itertools.product(masses, lengths, speeds))
    k_coup = tuple(F.grid(t.get("k_coup", [1.0]), f"{path}.k_coup", _k_coup))
    seeds = F.seeds(t["seeds"], f"{path}.seeds") if "seeds" in t else default_seeds
    designs, design_keys = design.parse(t, path)
    ki_pos = tuple(F.grid(t.get("ki_pos", [0.0]), f"{path}.ki_pos", F.nonneg))
    if "corner_radius" in t and scenario is not traj.Scenario.SQUARE:
        raise SpecError(f"{path}.corner_radius: only the square scenario has corners")
    corners = tuple(F.grid(t.get("corner_radius", [traj.SQUARE_RADIUS]), f"{path}.corner_radius", _corner_radius))
    horizon = None
    if "horizon_s" in t:
        horizon = F.number(t["horizon_s"], f"{path}.horizon_s")
        for v, r in sorted({(p[2], r) for p in points for r in corners}):
            t0, t1 = (float(x) for x in traj.window(scenario, traj.make_params(scenario, v, corner_radius=r)))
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
    gains = None
    if "gains" in t:
        if not any(c in VARIANTS for c, _ in controllers):
            raise SpecError(f"{path}.gains: only 'tuned' rows take gains; the experiment lists none")
        gains = _gains_path(t["gains"], f"{path}.gains", source)
    return Experiment(str(t.get("name", "")), scenario, controllers, points, k_coup, seeds, horizon, estimator, model,
                      acc, designs, design_keys, ki_pos, corners, gains)


def _sysid_path(sw: dict, source: str, experiments) -> str | None:
    """``sweep.sysid``: the path of a quadarm sysid folder (read by ``sweep.loading``), required by
    experiments whose controllers use an identified model."""
    users = [e for e in experiments if e.model != "nominal"]
    if "sysid" not in sw:
        if users:
            raise SpecError(f"experiment.{users[0].name}.model: {users[0].model!r} needs sweep.sysid (a quadarm sysid "
                            f"folder)")
        return None
    if not isinstance(sw["sysid"], str):
        raise SpecError(f"sweep.sysid: must be the path of a quadarm sysid folder, got {sw['sysid']!r}")
    folder = Path(sw["sysid"])
    if not folder.is_absolute() and source != "<string>":
        folder = Path(source).parent / folder
    return str(folder)


def parse(text: str, source: str = "<string>") -> SweepSpec:
    """Parse and validate a spec from TOML text; raise ``SpecError`` naming the first bad field."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{source}: malformed TOML: {e}") from None
    F.check_keys(doc, "spec", {"sweep", "montecarlo", "experiment", "tune", "estimator", "sensitivity", "plant",
                               "variants", "processes"})
    deadlines.parse_table(doc.get("processes", {}))  # read by the CLI before the processes join (deadlines)
    est_doc = doc.get("estimator", {})
    if not isinstance(est_doc, dict):
        raise SpecError("estimator: must be a table [estimator]")
    F.check_keys(est_doc, "estimator", {"acceleration"})
    default_acc = _acceleration(est_doc.get("acceleration", "rates"), "estimator.acceleration")
    sw = doc.get("sweep", {})
    if not isinstance(sw, dict):
        raise SpecError("sweep: must be a table [sweep]")
    F.check_keys(sw, "sweep", {"name", "plant", "seeds", "base_seed", "chunk_size", "memory_budget_mb",
                        "solver_iterations", "ls_iterations", "gains", "sysid", "batching"})
    batching = sw.get("batching", "auto")
    if batching not in ("auto", "vmap", "soa"):
        raise SpecError(f"sweep.batching: must be one of auto, vmap, soa; got {batching!r}")
    plant = sw.get("plant", "tendon")
    if not isinstance(plant, str) or plant not in PLANTS:
        raise SpecError(f"sweep.plant: unknown plant {plant!r}; choose from {', '.join(PLANTS.names())}")
    seeds = F.seeds(sw.get("seeds", 1), "sweep.seeds")
    chunk = F.integer(sw.get("chunk_size", 4096), "sweep.chunk_size", 1)
    budget = F.nonneg(sw.get("memory_budget_mb", 0), "sweep.memory_budget_mb")

    mc = doc.get("montecarlo", {})
    F.check_keys(mc, "montecarlo", set(Perturbation._fields) | {"noise", "gust"})
    pert = Perturbation(**{k: F.nonneg(mc.get(k, d), f"montecarlo.{k}") for k, d in Perturbation()._asdict().items()})
    for k, v in pert._asdict().items():
        if v >= 1 / 3:
            raise SpecError(f"montecarlo.{k}: must be below 1/3 (draws are truncated at 3 sigma), got {v}")
    nz = mc.get("noise", {})
    F.check_keys(nz, "montecarlo.noise", set(SensorNoise._fields))
    noise = SensorNoise(**{k: F.nonneg(nz.get(k, 0.0), f"montecarlo.noise.{k}") for k in SensorNoise._fields})
    gt = mc.get("gust", {})
    F.check_keys(gt, "montecarlo.gust", {"force_n", "duration_s", "start_s"})
    force = F.nonneg(gt.get("force_n", 0.0), "montecarlo.gust.force_n")
    duration = F.number(gt.get("duration_s", 2.0), "montecarlo.gust.duration_s")
    if duration <= 0:
        raise SpecError(f"montecarlo.gust.duration_s: must be positive, got {duration}")
    start = F.grid(gt.get("start_s", [4.0, 10.0]), "montecarlo.gust.start_s", F.nonneg, allow_scalar=False)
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
        experiments.append(_experiment({**t, "name": name}, path, seeds, default_acc, source))
    base_seed = F.base_seed(sw.get("base_seed", 0), "sweep.base_seed")
    tune = tune_spec.parse(doc["tune"], base_seed) if "tune" in doc else None
    gains_path = None
    if "gains" in sw:
        if tune is not None:
            raise SpecError("sweep.gains: give either a gains file or a [tune] section, not both")
        gains_path = _gains_path(sw["gains"], "sweep.gains", source)
    sysid_path = _sysid_path(sw, source, experiments)
    plant_config, variants = _plant_config(doc, plant, sw, source)
    name = sw.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise SpecError(f"sweep.name: must be a non-empty string, got {name!r}")
    spec = SweepSpec(name, plant, base_seed, chunk, budget, plant_config, pert, noise, gust,
                     tuple(experiments), text, tune, gains_path, None, sysid_path, None,
                     design.parse_sensitivity(doc["sensitivity"]) if "sensitivity" in doc else None,
                     variants=variants, batching=batching)
    own = [e for e in experiments if any(c in VARIANTS for c, _ in e.controllers) and e.gains_path is None]
    if own and tune is None and gains_path is None:
        e = own[0]
        raise SpecError(f"experiment.{e.name}.controllers: 'tuned' rows need a [tune] section or sweep.gains "
                        f"(a gains TOML from quadarm tune)")
    n = n_rows(spec)
    if n > F.MAX_ROWS:
        raise SpecError(f"experiment: the grid expands to {n:,} rollouts, more than the {F.MAX_ROWS:,} one sweep may "
                        f"hold in memory; split it into several specs")
    return spec


def _options(table, path: str) -> PlantOptions:
    if not isinstance(table, dict):
        raise SpecError(f"{path}: must be a table of plant options")
    try:
        return plant_options.from_table(table, path)
    except ValueError as e:
        raise SpecError(str(e)) from None


PLANT_SWEEP_KEYS = ("solver_iterations", "ls_iterations")  # the [sweep] keys that belong to a plant


def _plant_config(doc: dict, plant: str, sw: dict, source: str):
    """The plant's config (its ``PlantConfig.from_spec`` reads ``[plant]`` and its ``[sweep]`` keys)
    and ``[variants]`` (named option sets on top of ``[plant]``, for a plant whose config has
    ``with_options``; ``"authors"`` names the authors' set, ``plant.options.AUTHORS``)."""
    table = doc.get("plant", {})
    if not isinstance(table, dict):
        raise SpecError("plant: must be a table [plant]")
    entry = PLANTS.get(plant)
    for k in PLANT_SWEEP_KEYS:
        if k in sw and k not in entry.config.SWEEP_KEYS:
            raise SpecError(f"sweep.{k}: the {plant!r} plant has no constraint solver")
    try:
        config = entry.config.from_spec(table, sw, source, plant)
    except ValueError as e:
        raise SpecError(str(e)) from None
    vt = doc.get("variants", {})
    if not isinstance(vt, dict):
        raise SpecError("variants: must be a table [variants] of name = { options } entries")
    if vt and not hasattr(config, "with_options"):
        raise SpecError(f"variants: options are the tendon plant's; sweep.plant is {plant!r}")
    variants = []
    for name, table in vt.items():
        path = f"variants.{name}"
        if table == "authors":
            variants.append((name, plant_options.AUTHORS))
            continue
        variants.append((name, _options({**config.options.as_dict(), **table} if isinstance(table, dict) else table,
                                        path)))
    return config, tuple(variants)


def variants_of(spec: SweepSpec):
    """``(name, spec)`` of each variant of a spec with ``[variants]`` (each a plain spec with that
    variant's options, named ``<spec>-<variant>``), or ``[(None, spec)]`` for a plain spec."""
    if not spec.variants:
        return [(None, spec)]
    return [(n, replace(spec, name=f"{spec.name}-{n}", plant_config=spec.plant_config.with_options(o), variants=()))
            for n, o in spec.variants]


def load(path: str | Path) -> SweepSpec:
    """Read and validate a spec file."""
    return parse(read_spec_text(path), str(path))


TUNED_K = -1.0  # placeholder k_coup of ``tuned`` rows until the tuned gains are known (``expand`` fills it)


def rows_of(e: Experiment):
    """``(controller, mode, m_p, l_p, speed, design, ki_pos, corner_radius, k_coup, seed)`` of each row."""
    for c, m in e.controllers:
        ks = e.k_coup if _has_coupling(c, m) else (TUNED_K, ) if c in VARIANTS else (0.0,)
        for (mp, lp, v), d, ki, r, k, s in itertools.product(e.points, e.designs, e.ki_pos, e.corner_radius, ks,
                                                              e.seeds):
            yield c, m, mp, lp, v, d, ki, r, k, s


def n_rows(spec: SweepSpec) -> int:
    total = 0
    for e in spec.experiments:
        for c, m in e.controllers:
            total += len(e.points) * e.n_variants * (len(e.k_coup) if _has_coupling(c, m) else 1) * len(e.seeds)
    return total
