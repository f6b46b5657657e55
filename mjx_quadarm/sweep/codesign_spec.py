"""A spec's ``[codesign]`` section (docs/codesign.md): what the co-design study trains, within which
bounds, and where its designs are held out; one-line errors naming the field.

The study trains, by gradient on ``plant`` (default ``model``), the parameters it names: the
vehicle's link 2 (``l2`` [m], its mass by the same-section rule), the joint torque limit
(``tau_arm_max`` [N m]), the arm channel's joint-2 range (``alpha2_max`` [rad], the range guard of
``laws.MCGGains``), ``k_coup``, the arm channel's gains (``arm``: k_arm, arm_stiffness,
arm_damping, kp_hold, kd_hold) and the platform channel's gains (``platform``: Table 4's fields and
the swing stiffness and damping), each of the two swing modes (coop, uav) with gains of its own
(``tune.codesign``). Its designs are then flown on the spec's ``[sweep]`` plant at the
``[[codesign.heldout]]`` points (experiment tables without controllers: the study adds
``tuned/coop`` and ``tuned/uav`` with each design's gains).
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path

from mjx_quadarm.core import spec_fields as F
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.spec_fields import read_spec_text
from mjx_quadarm.loop import scenarios as traj
from mjx_quadarm.model import limits
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.plant.registry import default_plants
from mjx_quadarm.sweep.spec import parse as parse_sweep
from mjx_quadarm.sweep.tune_spec import batching_of, search_of, window_span

#: What ``[codesign] parameters`` may name: the design reals and the gain groups (``tune.codesign``).
PARAMETERS = ("l2", "tau_arm_max", "alpha2_max", "k_coup", "arm", "platform")
DESIGN = ("l2", "tau_arm_max", "alpha2_max")
ALPHA2_JOINT_RANGE = nominal_params().actuator.alpha2_max  # [rad] joint 2's range on the MJX plants (pi/3)
DEFAULT_BOUNDS = {"l2": (0.03, 0.20), "tau_arm_max": (0.1, 2.0), "alpha2_max": (0.1, 1.0)}


@dataclass(frozen=True)
class Weights:
    """Penalty weights of each swing mode's loss (``tune.codesign``): tracking [-] per squared
    relative excess of the rms tracking error over its bound; domain [-] per squared excess over
    the working domain (``loop.loss``); range [1/rad^2] per squared excess of |alpha2| over the
    joint's range; effort [-] as the tuner's."""

    tracking: float = 100.0
    domain: float = 100.0
    range: float = 1000.0
    effort: float = 0.01


@dataclass(frozen=True)
class CodesignSpec:
    """The ``[codesign]`` section (units SI; docs/codesign.md).

    Training: the ``scenario`` at ``points`` (m_p [kg], l_p [m], speed [m/s]) x ``seeds``
    Monte-Carlo vehicles (the sweep's perturbation, no sensor noise or gust; keys from
    ``base_seed``), each flown forward to ``start_s``, then ``(horizon_s - start_s) / window_s``
    windows differentiated side by side from a fresh forward rollout every step (``tune.windows``'s
    scheme). ``steps`` Adam steps of ``learning_rate`` (global norm clipped to ``clip_norm``) from each
    of ``starts`` (l2 [m], tau_arm_max [N m], alpha2_max [rad]); ``gains_only``: one more start on
    Table 3's arm with the design frozen (the gains' share of what the design reaches).
    Objective: the mean over vehicles of log(coop's soft peak swing / uav's), the soft peak the
    ``peak_power``-th power mean of the squared swing (an L_{2p} norm of the swing angle); each
    mode's rms tracking error over the span at most ``rms_error_max_m`` (penalty); thrust / weight
    at least ``thrust_weight_min`` at the heaviest training payload (a bound on l2, held by
    construction). ``heldout``: experiment tables (without controllers) flown on the sweep's plant.
    ``method``: "adam" (the gradient, as above), "cmaes" or "random" (``tune.codesign_search``: no
    gradient; from each start ``steps`` generations of ``population`` candidates, 0 for CMA-ES's
    default ``4 + 3 ln n`` of the start's free reals, each flown over the whole span and ranked
    feasible first, then by the objective; ``sigma``: the initial standard deviation in the reals).
    """

    plant: str
    scenario: traj.Scenario
    points: tuple[tuple[float, float, float], ...]
    seeds: tuple[int, ...]
    base_seed: int
    start_s: float
    horizon_s: float
    window_s: float
    steps: int
    learning_rate: float
    clip_norm: float
    peak_power: int
    rms_error_max_m: float
    thrust_weight_min: float
    parameters: tuple[str, ...]
    bounds: tuple[tuple[str, float, float], ...]  # (name, lo, hi) of each design real
    starts: tuple[tuple[float, float, float], ...]
    gains_only: bool
    init_k_coup: float
    weights: Weights
    heldout: tuple[dict, ...]  # experiment tables without controllers (parsed by the held-out sweep)
    batching: str = "auto"  # how the lanes are batched, as ``[tune] batching`` (auto, vmap or soa)
    method: str = "adam"  # adam, cmaes or random (``tune.codesign_search``; ``[tune] method``)
    population: int = 0  # candidates a generation and start (cmaes, random); 0: CMA-ES's default
    sigma: float = 0.5  # the search's initial standard deviation in the unconstrained reals

    @property
    def n_windows(self) -> int:
        return int(round((self.horizon_s - self.start_s) / self.window_s))

    def bound(self, name: str) -> tuple[float, float]:
        return next((lo, hi) for n, lo, hi in self.bounds if n == name)

    def normalized(self) -> dict:
        return {"plant": self.plant, "scenario": self.scenario.value, "points": [list(p) for p in self.points],
                "seeds": list(self.seeds), "base_seed": self.base_seed, "start_s": self.start_s,
                "horizon_s": self.horizon_s, "window_s": self.window_s, "steps": self.steps,
                "learning_rate": self.learning_rate, "clip_norm": self.clip_norm, "peak_power": self.peak_power,
                "rms_error_max_m": self.rms_error_max_m, "thrust_weight_min": self.thrust_weight_min,
                "parameters": list(self.parameters), "bounds": [list(b) for b in self.bounds],
                "starts": [list(s) for s in self.starts], "gains_only": self.gains_only,
                "init_k_coup": self.init_k_coup, "weights": vars(self.weights),
                **({"batching": self.batching} if self.batching != "auto" else {}),
                **({"method": self.method, "population": self.population, "sigma": self.sigma}
                   if self.method != "adam" else {})}


DEFAULTS = {"plant": "model", "scenario": "figure8", "points": [[0.24, 1.15, 1.5]], "seeds": 2, "start_s": 4.0,
            "horizon_s": 12.0, "window_s": 2.0, "steps": 20, "learning_rate": 0.05, "clip_norm": 1.0,
            "peak_power": 4, "rms_error_max_m": 0.10, "thrust_weight_min": 1.3, "parameters": list(PARAMETERS),
            "starts": [[0.0589, 0.2, 0.4]], "gains_only": False, "init_k_coup": 0.9,
            "batching": "auto", "method": "adam", "population": 0, "sigma": 0.5}


def parse(t, sweep_base_seed: int) -> CodesignSpec:
    if not isinstance(t, dict):
        raise SpecError("codesign: must be a table [codesign]")
    F.check_keys(t, "codesign", set(DEFAULTS) | {"base_seed", "bounds", "weights", "heldout"})
    g = {**DEFAULTS, **t}
    if g["plant"] not in default_plants():
        raise SpecError(f"codesign.plant: unknown plant {g['plant']!r}; the study trains on {', '.join(default_plants())}")
    try:
        scenario = traj.Scenario(g["scenario"])
    except ValueError:
        raise SpecError(f"codesign.scenario: unknown scenario {g['scenario']!r}; choose from "
                        f"{', '.join(s.value for s in traj.Scenario)}") from None
    points = limits.points(g["points"], "codesign.points")
    start, horizon, window = window_span(g, "codesign")
    for v in sorted({p[2] for p in points}):
        t1 = float(traj.window(scenario, traj.make_params(scenario, v))[1])
        if horizon > t1 + 1e-9:
            raise SpecError(f"codesign.horizon_s: {horizon} s is past the end of the {scenario.value} scenario "
                            f"({t1:g} s at {v:g} m/s)")
    lr, clip = F.positive(g["learning_rate"], "codesign.learning_rate"), F.positive(g["clip_norm"], "codesign.clip_norm")
    power = F.integer(g["peak_power"], "codesign.peak_power", 1)
    e_max = F.positive(g["rms_error_max_m"], "codesign.rms_error_max_m")
    tw = F.positive(g["thrust_weight_min"], "codesign.thrust_weight_min")
    params = g["parameters"]
    if not isinstance(params, list) or not params:
        raise SpecError(f"codesign.parameters: must be a non-empty list from {', '.join(PARAMETERS)}")
    for p in params:
        if p not in PARAMETERS:
            raise SpecError(f"codesign.parameters: unknown parameter {p!r}; choose from {', '.join(PARAMETERS)}")
    if len(set(params)) != len(params):
        raise SpecError("codesign.parameters: a parameter repeats")
    bt = t.get("bounds", {})
    if not isinstance(bt, dict):
        raise SpecError("codesign.bounds: must be a table [codesign.bounds]")
    F.check_keys(bt, "codesign.bounds", set(DESIGN))
    bounds = []
    for name in DESIGN:
        b = bt.get(name, list(DEFAULT_BOUNDS[name]))
        if not (isinstance(b, list) and len(b) == 2):
            raise SpecError(f"codesign.bounds.{name}: must be [lower, upper], got {b!r}")
        lo, hi = (F.positive(x, f"codesign.bounds.{name}") for x in b)
        if hi <= lo:
            raise SpecError(f"codesign.bounds.{name}: the upper bound {hi:g} must exceed the lower {lo:g}")
        bounds.append((name, lo, hi))
    bounds = tuple(bounds)
    a2_hi = dict((n, h) for n, _, h in bounds)["alpha2_max"]
    if a2_hi > ALPHA2_JOINT_RANGE + 1e-12:
        raise SpecError(f"codesign.bounds.alpha2_max: {a2_hi:g} rad is past joint 2's range "
                        f"({ALPHA2_JOINT_RANGE:.4g} rad)")
    if not isinstance(g["starts"], list) or not g["starts"]:
        raise SpecError("codesign.starts: must be a list of [l2, tau_arm_max, alpha2_max] starts")
    starts = []
    for i, s in enumerate(g["starts"]):
        path = f"codesign.starts[{i}]"
        if not (isinstance(s, list) and len(s) == 3):
            raise SpecError(f"{path}: must be [l2 m, tau_arm_max N m, alpha2_max rad], got {s!r}")
        vals = tuple(F.positive(x, path) for x in s)
        for (name, lo, hi), v in zip(bounds, vals):
            if not lo < v < hi:
                raise SpecError(f"{path}: {name} = {v:g} is not strictly inside its bounds [{lo:g}, {hi:g}]")
        starts.append(vals)
    if not isinstance(g["gains_only"], bool):
        raise SpecError(f"codesign.gains_only: must be true or false, got {g['gains_only']!r}")
    k0 = F.number(g["init_k_coup"], "codesign.init_k_coup")
    if not 0.0 < k0 < 1.0:
        raise SpecError(f"codesign.init_k_coup: must be strictly inside (0, 1), got {k0}")
    wt = t.get("weights", {})
    if not isinstance(wt, dict):
        raise SpecError("codesign.weights: must be a table [codesign.weights]")
    F.check_keys(wt, "codesign.weights", set(vars(Weights())))
    weights = Weights(**{k: F.nonneg(wt.get(k, d), f"codesign.weights.{k}") for k, d in vars(Weights()).items()})
    held = t.get("heldout", [])
    if not isinstance(held, list) or not held:
        raise SpecError("codesign.heldout: give at least one [[codesign.heldout]] table (an experiment without "
                        "controllers)")
    for i, h in enumerate(held):
        if not isinstance(h, dict):
            raise SpecError(f"codesign.heldout[{i}]: must be a table")
        for k in ("controllers", "l2", "tau_arm_max", "alpha2_guard", "link_mass", "m2"):
            if k in h:
                raise SpecError(f"codesign.heldout[{i}].{k}: the study sets it (each design's own arm and gains)")
    spec = CodesignSpec(g["plant"], scenario, points, F.seeds(g["seeds"], "codesign.seeds"),
                        F.base_seed(t.get("base_seed", (sweep_base_seed + 2) % (F.MAX_SEED + 1)), "codesign.base_seed"),
                        start, horizon, window, F.integer(g["steps"], "codesign.steps", 1), lr, clip, power, e_max, tw,
                        tuple(params), bounds, tuple(starts), g["gains_only"], k0, weights, tuple(held),
                        batching_of(g, "codesign"), *search_of(g, "codesign"))
    check_thrust(spec)
    return spec


def l2_thrust_limit(spec: CodesignSpec) -> float:
    """The longest link 2 [m] whose vehicle (link mass by the same-section rule) keeps thrust / weight
    at least ``thrust_weight_min`` at the heaviest training payload: total thrust is capped at
    ``min(thrust_cap, 4 kf omega_max^2)`` (``params.thrust_bounds``; the ratio bound scales with the
    weight and never binds), so the mass the vehicle may weigh is fixed and link 2 takes what is left."""
    v, a = nominal_params()
    f_max = min(a.thrust_cap, 4 * a.kf * a.omega_max ** 2)
    mp_max = max(p[0] for p in spec.points)
    m2_max = f_max / (spec.thrust_weight_min * v.g) - (v.m0 + v.m1 + mp_max)
    return m2_max * v.l2 / v.m2


def check_thrust(spec: CodesignSpec) -> None:
    lim = l2_thrust_limit(spec)
    lo, _ = spec.bound("l2")
    if lim <= lo:
        raise SpecError(f"codesign.thrust_weight_min: no link 2 within [{lo:g}, ...] m keeps thrust / weight >= "
                        f"{spec.thrust_weight_min:g} at the heaviest training payload "
                        f"({max(p[0] for p in spec.points):g} kg; the longest is {max(lim, 0):.4g} m)")
    for i, s in enumerate(spec.starts):
        if s[0] >= lim:
            raise SpecError(f"codesign.starts[{i}]: l2 = {s[0]:g} m leaves thrust / weight under "
                            f"{spec.thrust_weight_min:g} at {max(p[0] for p in spec.points):g} kg "
                            f"(the longest link 2 that keeps it is {lim:.4g} m)")


def effective_bounds(spec: CodesignSpec) -> dict:
    """Each design real's (lo, hi) as trained: l2's upper bound lowered to the thrust limit."""
    out = {n: (lo, hi) for n, lo, hi in spec.bounds}
    lo, hi = out["l2"]
    out["l2"] = (lo, min(hi, l2_thrust_limit(spec)))
    return out


def same_section_m2(l2: float) -> float:
    """Link 2's mass [kg] at length ``l2`` [m]: Table 3's link, same section."""
    v = nominal_params().vehicle
    return v.m2 * l2 / v.l2



# ---------------------------------------------------------------------------------------------- the study file
@dataclass(frozen=True)
class Study:
    """A co-design study file: ``[sweep]`` and ``[montecarlo]`` (the held-out sweeps' and the
    training's perturbation), ``[codesign]``; ``source`` its text, ``path`` where it was read."""

    name: str
    codesign: CodesignSpec
    sweep_table: dict
    montecarlo_table: dict
    source: str
    path: str


def load_study(path, text: str | None = None) -> Study:
    """Read and validate a study file (``SpecError`` naming the first bad field); its held-out
    experiments are checked by parsing the held-out sweep of its first start (``heldout_spec_text``)."""
    text = read_spec_text(path) if text is None else text
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: malformed TOML: {e}") from None
    F.check_keys(doc, "spec", {"sweep", "montecarlo", "codesign"})
    if "codesign" not in doc:
        raise SpecError("codesign: the spec has no [codesign] section (see sweeps/codesign.toml)")
    sw, mc = doc.get("sweep", {}), doc.get("montecarlo", {})
    if not isinstance(sw, dict):
        raise SpecError("sweep: must be a table [sweep]")
    if "gains" in sw:
        raise SpecError("sweep.gains: the study sets each held-out sweep's gains (its designs')")
    cs = parse(doc["codesign"], F.base_seed(sw.get("base_seed", 0), "sweep.base_seed"))
    study = Study(str(sw.get("name", Path(str(path)).stem)), cs, sw, mc, text, str(path))
    s = cs.starts[0]
    try:
        parse_sweep(heldout_spec_text(study, [("check", s[0], s[1], {"coop": "c.toml"})]), str(path))
    except SpecError as e:  # an error in a held-out table names the table the user wrote
        msg = str(e)
        for i, (name, _) in enumerate(heldout_tables(study)):
            msg = msg.replace(f"experiment.{heldout_name(name, 'check', 'coop')}", f"codesign.heldout[{i}]")
        raise SpecError(msg) from None
    return study


def heldout_name(experiment: str, design: str, mode: str) -> str:
    """The held-out sweep's experiment of one ``[[codesign.heldout]]`` table, design and mode."""
    return f"{experiment}-{design}-{mode}"


def heldout_tables(study: Study) -> list[tuple[str, dict]]:
    return [(h.get("name", f"heldout{i}"), {k: v for k, v in h.items() if k != "name"})
            for i, h in enumerate(study.codesign.heldout)]


def heldout_spec_text(study: Study, designs) -> str:
    """The one sweep spec (TOML) that flies every design with each mode's gains (``tuned/<mode>``,
    an experiment's own ``gains``) at the study's held-out points on its ``[sweep]`` plant, link 2's
    mass by the same-section rule. ``designs``: ``(name, l2 [m], tau_arm_max [N m], {mode: gains path})``."""
    sw = {**study.sweep_table, "name": f"{study.name}-heldout"}
    exps = []
    for name, l2, tau, gains in designs:
        for mode, path in gains.items():
            for exp, table in heldout_tables(study):
                exps.append({"name": heldout_name(exp, name, mode), **table, "controllers": [f"tuned/{mode}"],
                             "gains": str(path), "l2": [float(l2)], "tau_arm_max": [float(tau)],
                             "link_mass": "same_section"})
    return to_toml({"sweep": sw, "montecarlo": study.montecarlo_table, "experiment": exps})


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise SpecError(f"spec: cannot write {v!r} as TOML")


def to_toml(doc: dict, prefix: str = "") -> str:
    """TOML text of ``doc`` (tables, arrays of tables, numbers, strings, booleans and lists of them)."""
    lines, tables, arrays = [], [], []
    for k, v in doc.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            arrays.append((k, v))
        else:
            lines.append(f"{k} = {_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v in tables:
        out += f"\n[{prefix}{k}]\n" + to_toml(v, f"{prefix}{k}.")
    for k, items in arrays:
        for item in items:
            out += f"\n[[{prefix}{k}]]\n" + to_toml(item, f"{prefix}{k}.")
    return out
