"""The tuner without a gradient: CMA-ES or random search over the same reals, loss and vehicles.

``search(evaluate, raw0, method, population, sigma, generations, seed)`` ranks candidates by the
loss of whole rollouts (``windows.Windows.population``: every candidate on every training vehicle,
flown from the start, as lanes of one forward program), so it needs no windows, anchors or
backward pass. The reals are the tuner's unconstrained ones (``objective.TunableParams``, flattened):
every candidate satisfies Assumption 2 by construction, as every Adam iterate does.

- ``cmaes``: the ``cmaes`` library's ``CMA`` (Hansen's CMA-ES, ask/tell, pure NumPy), started at
  ``raw0`` with step size ``sigma`` and ``population`` candidates a generation;
- ``random``: ``population`` draws a generation from the normal distribution of mean ``raw0`` and
  standard deviation ``sigma`` in every real, independent of what came before (the baseline that
  uses no information).

Each generation evaluates one more lane than its population: the search's current centre (CMA's
mean; for random search the start), whose loss is the generation's ``loss`` (the counterpart of an
Adam iterate's); generation 0's centre is the start, so the history begins with the start's loss.
The gains returned are those of the lowest finite loss seen (a candidate or a centre).

Resume: with a ``checkpoint`` (``tune.resume.Checkpoint``) the search's state (CMA's attributes) is
saved after every generation; every generation draws from ``seed`` and its number alone (CMA's
generator is reseeded, since the library does not pickle it), so a stopped run goes on to what an
uninterrupted one gives, bit for bit.
"""

from __future__ import annotations

import pickle
import time
from typing import Callable, NamedTuple

import jax
import numpy as np
from jax.flatten_util import ravel_pytree

from mjx_quadarm.core import interrupt
from mjx_quadarm.loop.loss import LossWeights

#: ``[tune] method``: "adam" (``tune.descent``: the gradient through the simulator) or one of these.
SEARCHES = ("cmaes", "random")
METHODS = ("adam", *SEARCHES)


def default_population(n: int) -> int:
    """CMA-ES's usual population for ``n`` reals: ``4 + floor(3 ln n)`` (Hansen's default)."""
    return 4 + int(np.floor(3 * np.log(max(n, 1))))


def _centre_and_candidates(opt, method: str, x0, population: int, sigma: float, seed: int, g: int):
    if method == "cmaes":
        opt.reseed_rng(int(np.random.SeedSequence([int(seed), int(g)]).generate_state(1)[0]))
        return np.asarray(opt.mean, np.float64), np.stack([opt.ask() for _ in range(population)])
    rng = np.random.default_rng([int(seed), int(g)])
    return np.asarray(x0, np.float64), x0 + sigma * rng.standard_normal((population, x0.size))


def _cma_bytes(opt) -> bytes:
    """CMA's attributes as they are (its own pickling stores the covariance's upper triangle and
    rebuilds it, which changes its last bits; its generator is reseeded every generation)."""
    return pickle.dumps({k: v for k, v in opt.__dict__.items() if k != "_rng"}, protocol=pickle.HIGHEST_PROTOCOL)


def _cma_from(data: bytes):
    from cmaes import CMA

    opt = CMA.__new__(CMA)
    opt.__dict__.update(pickle.loads(data))
    opt._rng = np.random.RandomState(0)  # reseeded before it draws (``_centre_and_candidates``)
    return opt


class Scores(NamedTuple):
    """What ``evaluate`` returns for the ``P + 1`` members of a generation (the centre first)."""

    loss: np.ndarray  # (P+1,) the loss ranked (non-finite: ranked last, never the best)
    n_bad: np.ndarray  # (P+1,) vehicles whose rollout is not finite
    records: list  # P+1 dicts: each member's fields for the history
    infeasible: np.ndarray | None = None  # (P+1,) bool: ranked after every feasible member; None: all feasible


def _ranks(loss: np.ndarray, infeasible: np.ndarray) -> np.ndarray:
    """Each member's rank (0: the best): feasible before infeasible, then by loss, non-finite last."""
    bad = ~np.isfinite(loss)
    order = np.lexsort((np.where(bad, np.inf, loss), infeasible, bad))
    ranks = np.empty(loss.size, np.float64)
    ranks[order] = np.arange(loss.size)
    return ranks


def search(evaluate: Callable, raw0, method: str, population: int, sigma: float, generations: int, seed: int = 0,
           log: Callable | None = None, checkpoint=None, free=None, record: str = "centre"):
    """``(centre, best, history)`` after ``generations`` generations (module docstring).

    ``evaluate(raws)`` takes reals with a leading axis of ``population + 1`` (the centre first) and
    returns ``Scores`` (or ``(loss, term means (P+1, 4), vehicles not finite)``, the tuner's). With
    ``Scores.infeasible`` the ranking is Deb's rule: every feasible member before every infeasible
    one, each by its loss (CMA is told ranks; it uses only their order). ``free``: a boolean mask
    over ``raw0``'s flattened reals, the ones searched (the rest stay at ``raw0``; default all).
    One history record a generation: step, the loss and fields of the centre (``record="centre"``)
    or of the generation's best member (``"best"``, its index in ``member``), the best loss so far,
    the population's best, the candidates evaluated so far (``candidates``; times the vehicles:
    rollouts), CMA's sigma, wall time."""
    if method not in SEARCHES:
        raise ValueError(f"method: {method!r} is not one of {', '.join(SEARCHES)}")
    x_full, unravel = ravel_pytree(raw0)
    dtype = x_full.dtype
    x_full = np.asarray(x_full, np.float64)
    free = np.ones(x_full.size, bool) if free is None else np.asarray(free, bool).ravel()
    x0 = x_full[free]

    def filled(xs):  # searched reals (N, n_free) -> every real (N, n), the rest at raw0's
        full = np.tile(x_full, (len(xs), 1))
        full[:, free] = xs
        return np.asarray(full, dtype)

    def as_raws(xs):
        return jax.vmap(unravel)(filled(xs))

    def full_of(x):
        return unravel(filled(x[None])[0])

    opt, best, best_key, history, start = None, x0, (True, True, np.inf), [], 0
    if method == "cmaes":
        from cmaes import CMA

        opt = CMA(mean=x0.copy(), sigma=float(sigma), population_size=int(population), seed=int(seed))
    saved = checkpoint.load() if checkpoint is not None else None
    if saved is not None:
        opt = _cma_from(np.asarray(saved["opt"]).tobytes()) if method == "cmaes" else None
        best = np.asarray(saved["best"], np.float64)
        best_key = (not np.isfinite(float(saved["best_loss"])), bool(saved.get("best_infeasible", False)),
                    float(saved["best_loss"]))
        start, history = int(saved["next"]), [dict(rec) for rec in saved["history"]]
    n_cand = int(history[-1]["candidates"]) if history else 0
    for g in range(start, generations + 1):
        interrupt.check()  # a Ctrl-C stops between generations
        t0 = time.perf_counter()
        centre, xs = _centre_and_candidates(opt, method, x0, population, sigma, seed, g)
        everything = np.concatenate([centre[None], xs])
        sc = evaluate(as_raws(everything))
        if not isinstance(sc, Scores):  # the tuner's (loss, term means, vehicles not finite)
            loss, terms, n_bad = jax.device_get(sc)
            terms = np.asarray(terms, np.float64)
            sc = Scores(np.asarray(loss), np.asarray(n_bad),
                        [{f"term_{k}": float(v) for k, v in zip(LossWeights._fields, t)} for t in terms])
        loss, n_bad = np.asarray(sc.loss, np.float64), np.asarray(sc.n_bad)
        infeasible = np.zeros(loss.size, bool) if sc.infeasible is None else np.asarray(sc.infeasible, bool)
        finite = np.isfinite(loss)
        ranks = _ranks(loss, infeasible)
        j = int(np.argmin(ranks))
        key = (not finite[j], bool(infeasible[j]), float(loss[j]))
        if finite[j] and key < best_key:
            best, best_key = everything[j].copy(), key
        if opt is not None and g < generations:  # the last generation only evaluates (the final centre)
            if sc.infeasible is None:
                worst = float(np.max(loss[finite])) if finite.any() else 0.0
                told = np.where(finite[1:], loss[1:], worst + 1.0 + np.abs(worst))  # not finite: ranked last
            else:
                told = ranks[1:]
            opt.tell([(x, float(v)) for x, v in zip(xs, told)])
        n_cand += int(loss.size)
        m = 0 if record == "centre" else j
        rec = {"step": g, **({} if record == "centre" else {"member": m}), "loss": float(loss[m]),
               "grad_norm": float("nan"), "finite": bool(finite[m]), "fresh": True, "n_bad": int(n_bad[m]),
               "best_loss": best_key[2], "population_best": float(np.min(np.where(finite[1:], loss[1:], np.inf))),
               "n_candidates_bad": int(np.sum(~finite[1:])), "candidates": n_cand,
               "sigma": float(opt.__dict__.get("_sigma", sigma)) if opt is not None else float(sigma)}
        rec.update(sc.records[m])
        if record != "centre":
            rec["step"], rec["centre_loss"] = g, float(loss[0])
        rec["anchor_s"] = 0.0
        rec["wall_s"] = time.perf_counter() - t0
        history.append(rec)
        if checkpoint is not None:
            state = {"next": g + 1, "best": best, "best_loss": best_key[2], "best_infeasible": best_key[1],
                     "history": history}
            if opt is not None:
                state["opt"] = np.frombuffer(_cma_bytes(opt), np.uint8)
            checkpoint.save(state)
        if log is not None:
            log(rec)
    centre = np.asarray(opt.mean, np.float64) if opt is not None else x0
    return full_of(centre), full_of(best), history
