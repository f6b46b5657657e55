"""The co-design without a gradient: CMA-ES or random search (``tune.search``) from each start.

The same study as ``codesign_run.train`` (the same reals, bounds by construction, lanes, objective,
penalties and feasibility), searched instead of descended: from each start, ``steps`` generations of
``population`` candidates in that start's free reals (``codesign.free_mask``: the design and the
gains named by ``parameters``; the ``gains_only`` start keeps its design), each candidate and the
search's centre flown over the whole span as one virtual start of one compiled forward program
(``codesign_run.make_programs`` with ``population + 1`` starts: the anchoring rollouts' program,
no windows, no backward pass). The uav mode's gains are not searched: they stay at the start's
(Table 4's, projected into Assumption 2), the baseline that coop's swing is measured against
(``searched_mask``). Ranking is Deb's feasibility rule, as ``train`` picks its best step:
a feasible member (both rms tracking errors within bound, domain and joint range kept) before any
infeasible one, then the lower objective. The starts are searched one after another, each resumable
per generation (its own checkpoint); a start's history records, every generation, its best member.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from jax.flatten_util import ravel_pytree

from mjx_quadarm.tune import codesign as C
from mjx_quadarm.tune.resume import Checkpoint
from mjx_quadarm.tune.search import Scores, default_population, search


def member_starts(pr_base, n_members: int) -> tuple:
    """The virtual starts of the population's program: one a member (centre and candidates), each
    on the first start's design (a placeholder: every generation replaces all of its reals)."""
    _, design, _ = pr_base.starts[0]
    return tuple((f"member{j}", design, True) for j in range(n_members))


def searched_mask(theta, parameters, free: bool):
    """``codesign.free_mask`` less the uav mode's gains, which stay at the start: the objective is
    coop's loss less log(uav's soft peak), so a search of the uav's gains on it raises the baseline's
    swing instead of lowering coop's (measured: held-out uav swings of 66-83 deg against 21; the
    gradient descends each mode's gains on that mode's own loss, docs/codesign.md)."""
    m = C.free_mask(theta, parameters, free)
    return m._replace(uav=jax.tree_util.tree_map(np.zeros_like, m.uav))


def population_of(cs, pr_base) -> int:
    """``[codesign] population``, or CMA-ES's default for the most free reals of a start."""
    theta = pr_base.theta()
    n_free = 0
    for s, (_, _, free) in enumerate(pr_base.starts):
        mask = searched_mask(jax.tree_util.tree_map(lambda x: x[s], theta), cs.parameters, free)
        n_free = max(n_free, int(sum(np.sum(np.asarray(x)) for x in jax.tree_util.tree_leaves(mask))))
    return cs.population or default_population(n_free)


def search_starts(pr_base, pr_members, study, records, log=None, checkpoint_dir=None, key: str = ""):
    """``(best theta stacked over pr_base's starts, history)`` of ``[codesign] method`` from each of
    ``pr_base``'s starts; ``pr_members``: the forward program of ``population + 1`` members;
    ``records(pr, theta, a)``: each member's numbers of one generation (``codesign_run._records``)."""
    cs = study.codesign
    n_members = pr_members.n_starts
    starts = pr_base.theta()
    bests, hist = [], []
    for s, (name, _, free) in enumerate(pr_base.starts):
        theta0 = jax.tree_util.tree_map(lambda x: x[s], starts)
        mask = searched_mask(theta0, cs.parameters, free)
        free_flat = np.asarray(ravel_pytree(jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), mask))[0]) > 0

        def evaluate(raws, name=name):
            theta = jax.tree_util.tree_map(lambda x: jnp.asarray(x, pr_members.dtype), raws)
            a = pr_members.anchors(theta, pr_members.lanes)
            recs = records(pr_members, theta, a)
            lane_loss = np.asarray(jax.device_get(a.loss))
            member = np.asarray(pr_members.lanes.start)
            n_bad = np.array([int(np.sum(~np.isfinite(lane_loss[member == j]))) for j in range(n_members)])
            for r in recs:
                r["start"] = name
            loss = np.array([r["objective"] for r in recs], np.float64)
            return Scores(loss, n_bad, recs, np.array([not r["feasible"] for r in recs]))

        ck = None if checkpoint_dir is None else Checkpoint(checkpoint_dir / f"search_{name}.ckpt", f"{key}:{name}")
        _, best, h = search(evaluate, theta0, cs.method, n_members - 1, cs.sigma, cs.steps,
                            int(np.random.SeedSequence([cs.base_seed, s]).generate_state(1)[0]), log, ck,
                            free=free_flat, record="best")
        bests.append(best)
        hist += h
    best = jax.tree_util.tree_map(lambda *xs: jnp.asarray(np.stack(xs), pr_base.dtype), *bests)
    return best, pd.DataFrame(hist)


def clear(checkpoint_dir, pr_base) -> None:
    for name, _, _ in pr_base.starts:
        Checkpoint(checkpoint_dir / f"search_{name}.ckpt", "").clear()
