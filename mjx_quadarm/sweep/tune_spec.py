"""A sweep spec's ``[tune]`` section (docs/tuning.md): the training set, the descent's settings and
the loss weights; one-line errors naming the field.
"""

from __future__ import annotations

from dataclasses import dataclass

from mjx_quadarm.control.laws import SwingMode
from mjx_quadarm.core import spec_fields as F
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.loop import scenarios as traj
from mjx_quadarm.loop.loss import LossWeights
from mjx_quadarm.model import limits
from mjx_quadarm.plant.registry import default_plants


@dataclass(frozen=True)
class TrainSet:
    """Training rollouts of ``[[tune.train]]``: one scenario, its (m_p [kg], l_p [m], speed [m/s]) points."""

    scenario: traj.Scenario
    points: tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class TuneSpec:
    """The ``[tune]`` section: what ``quadarm tune`` (and a sweep with this section) optimizes.

    The mcg law with swing ``mode`` is trained on ``plant`` (default ``model``: the 10-DOF model as a
    plant, equal to the rigid MJX plant to 3.5e-9 m over 10 s of closed loop in float64 and a few
    times cheaper to differentiate; ``rigid`` and ``tendon`` are the MJX plants) over ``train`` points x ``seeds`` Monte-Carlo vehicles (perturbed truth, no
    sensor noise, no gust; keys from ``base_seed``, distinct from the sweep's). Each rollout flies
    the scenario forward (no gradient) to ``start_s`` [s], then ``n_windows`` windows of ``window_s``
    [s] to ``horizon_s``. ``gradient``: ``reverse`` runs all windows of all vehicles side by side
    from the states of a forward reference rollout, re-anchored every ``reanchor_every`` steps
    (``tune.windows``); ``forward`` differentiates the whole span exactly (``jax.jacfwd``).
    ``steps`` Adam steps of ``learning_rate`` after clipping the gradient's global norm to
    ``clip_norm``; the start is Table 4's gains (projected into Assumption 2) with ``init_k_coup``.
    ``front``: swing weights, one tuning each (``weightings``), the best on validation kept.
    ``batching``: how the windows are batched: "vmap", "soa" (the element form, ``core.soa``: its
    reverse mode by ``core.adjoint``) or "auto" (``tune.windows.resolve_batching``: ``jax.vmap`` until
    the element form's gradient is measured faster compile included; docs/performance.md).
    ``method``: "adam" (the gradient, as above), "cmaes" or "random" (``tune.search``: no gradient;
    ``steps`` generations of ``population`` candidates, 0 for CMA-ES's default ``4 + 3 ln n``, each
    flown from the start over the whole span; ``sigma``: the search's initial standard deviation in
    the unconstrained reals).
    """

    mode: SwingMode
    plant: str  # a plant that flies with its defaults (plant.registry.default_plants)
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
    batching: str = "auto"  # auto, vmap or soa (``sweep.program.BATCHINGS``)
    method: str = "adam"  # adam, cmaes or random (``tune.search.METHODS``)
    population: int = 0  # candidates a generation (cmaes, random); 0: CMA-ES's default for the reals
    sigma: float = 0.5  # the search's initial standard deviation in the unconstrained reals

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
        return {"mode": self.mode.value, "plant": self.plant, "steps": self.steps,
                "learning_rate": self.learning_rate, "clip_norm": self.clip_norm, "start_s": self.start_s,
                "horizon_s": self.horizon_s, "window_s": self.window_s, "seeds": list(self.seeds),
                "base_seed": self.base_seed, "init_k_coup": self.init_k_coup, "weights": list(self.weights),
                "train": [{"scenario": t.scenario.value, "points": [list(p) for p in t.points]} for t in self.train],
                "gradient": self.gradient, "reanchor_every": self.reanchor_every, "front": list(self.front),
                **({"batching": self.batching} if self.batching != "auto" else {}),
                **({"method": self.method, "population": self.population, "sigma": self.sigma}
                   if self.method != "adam" else {})}


TUNE_DEFAULTS = {"mode": "coop", "plant": "model", "steps": 40, "learning_rate": 0.05, "clip_norm": 1.0,
                 "start_s": 3.0, "horizon_s": 13.0, "window_s": 2.0, "seeds": 2, "init_k_coup": 0.9,
                 "gradient": "reverse", "reanchor_every": 5, "front": [], "batching": "auto",
                 "method": "adam", "population": 0, "sigma": 0.5}


GRADIENTS = ("reverse", "forward")
BATCHINGS = ("auto", "vmap", "soa")  # ``[tune] batching`` and ``[codesign] batching``
METHODS = ("adam", "cmaes", "random")  # ``[tune] method`` and ``[codesign] method`` (``tune.search``)


def search_of(g: dict, section: str) -> tuple[str, int, float]:
    """``(method, population, sigma)`` of a ``[tune]`` or ``[codesign]`` table, or a one-line error
    naming the field: a known method, a population of 0 (the default) or at least 4, a positive
    finite sigma."""
    method = g.get("method", "adam")
    if method not in METHODS:
        raise SpecError(f"{section}.method: must be one of {', '.join(METHODS)}; got {method!r}")
    population = F.integer(g.get("population", 0), f"{section}.population", 0)
    if 0 < population < 4:  # CMA-ES's recombination needs two parents: mu = population // 2
        raise SpecError(f"{section}.population: must be at least 4 (or 0 for the default), got {population}")
    sigma = F.number(g.get("sigma", 0.5), f"{section}.sigma")
    if not (sigma > 0 and sigma < float("inf")):
        raise SpecError(f"{section}.sigma: must be positive and finite, got {sigma}")
    return method, population, sigma


def batching_of(g: dict, section: str) -> str:
    """``section.batching``: one of ``BATCHINGS``, or a one-line error naming the field."""
    b = g.get("batching", "auto")
    if b not in BATCHINGS:
        raise SpecError(f"{section}.batching: must be one of {', '.join(BATCHINGS)}; got {b!r}")
    return b


def window_span(g: dict, section: str) -> tuple[float, float, float]:
    """``(start_s, horizon_s, window_s)`` [s] of a ``[tune]`` or ``[codesign]`` table: the windows
    after ``start_s`` fill the span to ``horizon_s`` exactly; errors name ``section.<key>``."""
    start, horizon, window = (F.nonneg(g[k], f"{section}.{k}") for k in ("start_s", "horizon_s", "window_s"))
    if window <= 0:
        raise SpecError(f"{section}.window_s: must be positive, got {window}")
    if horizon <= start:
        raise SpecError(f"{section}.horizon_s: {horizon} s must come after {section}.start_s = {start} s")
    n = (horizon - start) / window
    if abs(n - round(n)) > 1e-6:
        raise SpecError(f"{section}.window_s: {window} s does not divide horizon_s - start_s = {horizon - start:g} s")
    return start, horizon, window


def parse(t, sweep_base_seed: int) -> TuneSpec:
    if not isinstance(t, dict):
        raise SpecError("tune: must be a table [tune]")
    F.check_keys(t, "tune", set(TUNE_DEFAULTS) | {"base_seed", "weights", "train"})
    g = {**TUNE_DEFAULTS, **t}
    try:
        mode = SwingMode(g["mode"])
    except ValueError:
        raise SpecError(f"tune.mode: unknown swing mode {g['mode']!r}; choose from none, arm, uav, coop") from None
    plant = g["plant"]
    if plant not in default_plants():
        raise SpecError(f"tune.plant: unknown plant {plant!r}; the tuner trains on {', '.join(default_plants())}")
    steps = F.integer(g["steps"], "tune.steps", 1)
    lr, clip = F.number(g["learning_rate"], "tune.learning_rate"), F.number(g["clip_norm"], "tune.clip_norm")
    for name, v in (("learning_rate", lr), ("clip_norm", clip)):
        if v <= 0:
            raise SpecError(f"tune.{name}: must be positive, got {v}")
    start, horizon, window = window_span(g, "tune")
    k0 = F.number(g["init_k_coup"], "tune.init_k_coup")
    if not 0.0 < k0 < 1.0:
        raise SpecError(f"tune.init_k_coup: must be strictly inside (0, 1), got {k0}")
    w = g.get("weights", {})
    if not isinstance(w, dict):
        raise SpecError("tune.weights: must be a table [tune.weights]")
    F.check_keys(w, "tune.weights", set(LossWeights._fields))
    weights = tuple(F.nonneg(w.get(k, d), f"tune.weights.{k}") for k, d in LossWeights()._asdict().items())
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
        F.check_keys(tr, path, {"scenario", "points"})
        try:
            scen = traj.Scenario(tr.get("scenario"))
        except ValueError:
            raise SpecError(f"{path}.scenario: unknown scenario {tr.get('scenario')!r}; choose from "
                            f"{', '.join(s.value for s in traj.Scenario)}") from None
        if "points" not in tr:
            raise SpecError(f"{path}.points: missing")
        sets.append(TrainSet(scen, limits.points(tr["points"], f"{path}.points")))
        for v in sorted({p[2] for p in sets[-1].points}):  # the training flies the scenario, not past its end
            t1 = float(traj.window(scen, traj.make_params(scen, v))[1])
            if horizon > t1 + 1e-9:
                raise SpecError(f"tune.horizon_s: {horizon} s is past the end of {path}'s {scen.value} scenario "
                                f"({t1:g} s at {v:g} m/s)")
    if g["gradient"] not in GRADIENTS:
        raise SpecError(f"tune.gradient: unknown {g['gradient']!r}; choose from {', '.join(GRADIENTS)}")
    every = F.integer(g["reanchor_every"], "tune.reanchor_every", 1)
    if not isinstance(g["front"], list):
        raise SpecError("tune.front: must be a list of swing weights, e.g. [0.3, 1, 3, 10, 30]")
    front = tuple(F.nonneg(x, "tune.front") for x in g["front"])
    return TuneSpec(mode, plant, steps, lr, clip, start, horizon, window, F.seeds(g["seeds"], "tune.seeds"),
                    F.base_seed(t.get("base_seed", (sweep_base_seed + 1) % (F.MAX_SEED + 1)), "tune.base_seed"), k0,
                    weights, tuple(sets), g["gradient"], every, front, batching_of(g, "tune"), *search_of(g, "tune"))
