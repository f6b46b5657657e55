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

Resume: with a ``checkpoint`` (``tune.resume.Checkpoint``) the whole loop state is saved after every
evaluation, and a call that finds a saved state for its key goes on from the step after it, so a
stopped run (Ctrl-C, a kill, a time limit) rerun ends with what an uninterrupted run gives.
"""

from __future__ import annotations

import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjx_quadarm.core import interrupt
from mjx_quadarm.loop.loss import LossWeights
from mjx_quadarm.tune.objective import global_norm


def optimize(objective: Callable, anchor: Callable | None, raw0, optimizer, n_steps: int, reanchor_every: int = 5,
             log: Callable | None = None, checkpoint=None):
    """Returns ``(last, best, history)``: the last reals, those of the lowest fresh finite loss, and
    one record per evaluation (step, loss, gradient norm, terms, windows left out, fresh, wall times).
    ``checkpoint``: saved after every evaluation, resumed from when it holds a state (module docstring)."""
    raw, state = raw0, optimizer.init(raw0)
    best, best_loss = raw0, np.inf
    anchors, history, skipped_last, start = None, [], False, 0
    saved = checkpoint.load() if checkpoint is not None else None
    if saved is not None:
        raw, state, best, anchors = jax.tree_util.tree_map(jnp.asarray, (saved["raw"], saved["state"], saved["best"],
                                                                          saved["anchors"]))
        best_loss, skipped_last, start = float(saved["best_loss"]), bool(saved["skipped_last"]), int(saved["next"])
        history = [dict(rec) for rec in saved["history"]]
        if bool(saved["stopped"]):
            return raw, best, history
    every = max(int(reanchor_every), 1)
    for i in range(start, n_steps + 1):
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
        if checkpoint is not None:  # before the log: a stop from there keeps this step
            checkpoint.save({"next": i + 1, "raw": raw, "state": state, "best": best, "best_loss": best_loss,
                             "anchors": anchors, "history": history, "skipped_last": skipped_last, "stopped": stop})
        if log is not None:
            log(rec)
        if stop:
            break
    return raw, best, history
