"""The tuner's optimizer loop: optax steps on a ``tune.windows`` objective, re-anchored every few steps.

``optimize(objective, anchor, raw0, optimizer, n_steps, reanchor_every)`` evaluates the objective
at the start and after each update (``n_steps + 1`` evaluations). ``anchor(raw)`` runs the forward
reference rollout (``parallel_time.Windows.anchors``; ``None`` for forward mode, which needs none)
at the start, every ``reanchor_every`` steps and before the last evaluation. An evaluation on
fresh anchors is the exact truncated loss of its gains, so the gains returned as best are those of
the lowest *fresh* loss (forward mode: every evaluation is fresh).

Guards: windows (vehicles) whose loss or gradient is not finite are already left out of each
estimate and counted there (``Estimate.n_bad``); if nothing finite is left, the step is skipped,
counted (``n_skipped``), and the next evaluation re-anchors, so a skip never repeats the same
computation; a second skip in a row ends the run early (the history says so).
"""

from __future__ import annotations

import time
from typing import Callable

import jax
import numpy as np
import optax

from mjx_quadarm.core import interrupt
from mjx_quadarm.loop.loss import LossWeights
from mjx_quadarm.tune.objective import global_norm


def optimize(objective: Callable, anchor: Callable | None, raw0, optimizer, n_steps: int, reanchor_every: int = 5,
             log: Callable | None = None):
    """Returns ``(last, best, history)``: the last reals, those of the lowest fresh finite loss, and
    one record per evaluation (step, loss, gradient norm, terms, windows left out, fresh, wall times)."""
    raw, state = raw0, optimizer.init(raw0)
    best, best_loss = raw0, np.inf
    anchors, history, skipped_last = None, [], False
    every = max(int(reanchor_every), 1)
    for i in range(n_steps + 1):
        interrupt.check()  # a Ctrl-C stops between optimizer steps
        t0 = time.perf_counter()
        fresh = anchor is None or anchors is None or skipped_last or i % every == 0 or i == n_steps
        t_anchor = 0.0
        if anchor is not None and fresh:
            anchors = jax.block_until_ready(anchor(raw))
            t_anchor = time.perf_counter() - t0
        est = jax.device_get(objective(raw, anchors))
        value, gnorm = float(est.loss), float(global_norm(est.grads))
        finite = bool(np.isfinite(value) and np.isfinite(gnorm))
        rec = {"step": i, "loss": value, "grad_norm": gnorm, "finite": finite, "fresh": bool(fresh),
               "n_bad": int(est.n_bad)}
        rec.update({f"term_{k}": float(v) for k, v in zip(LossWeights._fields, np.ravel(np.asarray(est.terms)))})
        if finite and fresh and value < best_loss:
            best, best_loss = raw, value
        stop = False
        if finite and i < n_steps:
            updates, state = optimizer.update(est.grads, state, raw)
            raw = optax.apply_updates(raw, updates)
        elif not finite:
            stop = skipped_last  # a skip on fresh anchors, twice: nothing left to move on to
        skipped_last = not finite
        rec["anchor_s"] = t_anchor
        rec["wall_s"] = time.perf_counter() - t0
        history.append(rec)
        if log is not None:
            log(rec)
        if stop:
            break
    return raw, best, history
