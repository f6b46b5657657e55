"""The tuner's objective in parallel time: truncated windows anchored on a forward reference rollout.

A sequential truncated-backpropagation loss (``objective.make_gain_loss``) flies its windows one after
the other, so a GPU waits on ``horizon / dt`` dependent steps of a tiny batch. Here:

1. ``Windows.anchors``: a forward reference rollout of every training vehicle with the current
   gains (no gradient) records the closed loop's carry (``closed_loop.Carry``) at every window's start;
2. ``Windows.reverse``: every window of every vehicle runs side by side in one ``vmap`` batch from
   its anchor, with the gradient through the window only (reverse mode, ``jax.checkpoint`` per
   step), so the dependent chain is one window long.

At the anchoring gains this is exactly the sequential truncated loss and gradient; between
re-anchorings (every few optimizer steps, ``descent.optimize``) a window starts from the state of
slightly older gains. ``Windows.forward`` is the alternative with no truncation: forward mode
(``jax.jacfwd``, one tangent per tuned real) through the whole span of each vehicle, the exact
gradient of the full loss with no backward pass and no stored activations.

The loop is the sweep's own (``closed_loop.Loop``); the mcg law and its swing mode are fixed when traced
(one branch); the loss weights are an argument, so one compiled objective serves every weighting
of a Pareto front. Guard: a window (reverse) or vehicle (forward) whose loss or gradient is not
finite is left out of the mean and counted (``Estimate.n_bad``) instead of poisoning the step.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_quadarm.control.laws import LAWS, MCGGains, mode_index
from mjx_quadarm.core import adjoint, soa
from mjx_quadarm.loop import montecarlo as mcarlo, scenarios as traj
from mjx_quadarm.loop.closed_loop import Carry, Loop, Row, default_extras
from mjx_quadarm.loop.loss import loss_terms
from mjx_quadarm.model.params import ActuatorParams, PlantParams, VehicleParams
from mjx_quadarm.plant.interface import Plant
from mjx_quadarm.tune.objective import TunableParams, to_gains


class Fleet(NamedTuple):
    """The training vehicles (leading axis: vehicles).

    pp: the perturbed true plants (``PlantParams``); model: the controllers' model, the grid
    point's nominal vehicle; scenario: int32 index of ``scenarios.SCENARIOS``; sp: its
    ``ScenarioParams`` (speed [m/s], accel [m/s^2]).
    """

    pp: PlantParams
    model: VehicleParams
    scenario: jnp.ndarray
    sp: traj.ScenarioParams


def make_fleet(nominal: VehicleParams, act: ActuatorParams, m_p, l_p, scenario, speed, accel, seed, base_seed: int,
               perturbation: mcarlo.Perturbation, dtype=jnp.float32) -> Fleet:
    """The vehicles of per-vehicle arrays ``m_p`` [kg], ``l_p`` [m], scenario index, speed, accel
    and Monte-Carlo ``seed`` (draws of ``base_seed``, as the sweep draws its rows)."""
    cast = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), t)  # noqa: E731
    nominal, act, perturbation = cast(nominal), cast(act), cast(perturbation)

    def one(mp, lp, seed):
        model = nominal._replace(mp=mp, lp=lp)
        truth = mcarlo.vehicle_for(jnp.int32(base_seed), seed, model, perturbation, mcarlo.Gust()).true
        return PlantParams(truth, act), model

    pp, model = jax.vmap(one)(jnp.asarray(m_p, dtype), jnp.asarray(l_p, dtype), jnp.asarray(seed, jnp.int32))
    return Fleet(pp, model, jnp.asarray(scenario, jnp.int32),
                 traj.ScenarioParams(jnp.asarray(speed, dtype), jnp.asarray(accel, dtype),
                                     jnp.full(np.shape(speed), traj.SQUARE_RADIUS, dtype)))


def compiler_options(platform: str, program: str, batching: str = "vmap") -> dict:
    """XLA options of one compile of the tuner's ``program`` ("anchors", "reverse" or "forward") on
    ``platform``: on the CPU the anchoring rollout is compiled with XLA's loop emitters instead of its
    MLIR fusion emitters (as the sweep's element form is, ``sweep.program.compiler_options``), and so
    is every program in element form (``batching`` "soa"). Measured side by side on 2 AMD EPYC cores
    (model plant, two vehicles, one window of 120 steps, compile and run seconds): anchors 15.3 /
    0.057 -> 11.2 / 0.040, so it compiles and runs faster; ``jax.vmap``'s reverse mode 79.3 / 0.132 ->
    63.1 / 0.478 and forward mode 50.8 / 0.241 -> 44.2 / 0.309, quicker to compile but slower to run,
    which a tuning of many steps pays every step: they keep XLA's default (docs/performance.md)."""
    loops = platform == "cpu" and (program == "anchors" or batching == "soa")
    return {"xla_cpu_use_fusion_emitters": False} if loops else {}


#: Plants whose tuning gradient was measured faster in element form on a GPU, compile included
#: (``[tune] batching = "auto"`` takes it for them). None yet: on one H200 the element form of the
#: paper tuning's reverse-mode program had not compiled after 410 s (``jax.vmap``'s: 157 s on an
#: H100), its anchoring rollout compiled in 132 s (docs/performance.md), so "auto" is ``jax.vmap``.
SOA_GRADIENT_PLANTS: frozenset = frozenset()


def resolve_batching(batching: str, platform: str, plant: str) -> str:
    """``[tune] batching`` / ``[codesign] batching`` on a device platform: "auto" is the element form
    on a GPU for ``SOA_GRADIENT_PLANTS``, ``jax.vmap`` otherwise; "vmap" and "soa" as given."""
    if batching == "auto":
        return "soa" if platform != "cpu" and str(plant) in SOA_GRADIENT_PLANTS else "vmap"
    return batching


class Estimate(NamedTuple):
    """The objective at one set of reals: means over the finite windows (or vehicles)."""

    loss: jnp.ndarray  # weighted loss [-]
    terms: jnp.ndarray  # (4,) unweighted term means (``objective.LossWeights`` order)
    grads: TunableParams  # d loss / d reals
    n_bad: jnp.ndarray  # int32: windows (vehicles) left out as not finite


def guarded_mean(losses, terms, grads) -> Estimate:
    """Means over the leading axis of the entries whose loss, terms and gradient are all finite."""
    ok = jnp.isfinite(losses) & jnp.all(jnp.isfinite(terms), axis=1)
    for g in jax.tree_util.tree_leaves(grads):
        ok &= jnp.all(jnp.isfinite(g.reshape(g.shape[0], -1)), axis=1)
    n_ok = jnp.sum(ok)
    den = jnp.maximum(n_ok, 1).astype(losses.dtype)

    def mean(x):
        mask = ok.reshape(ok.shape + (1,) * (x.ndim - 1))
        return jnp.sum(jnp.where(mask, x, 0.0), axis=0) / den

    nan = jnp.where(n_ok > 0, 0.0, jnp.nan).astype(losses.dtype)  # nothing finite: the estimate is not either
    return Estimate(mean(losses) + nan, mean(terms) + nan, jax.tree_util.tree_map(lambda g: mean(g) + nan, grads),
                    (ok.size - n_ok).astype(jnp.int32))


def _flatten(tree, n_lead: int):
    """Merge the ``n_lead`` leading axes into one (empty MJX leaves included)."""
    return jax.tree_util.tree_map(lambda x: x.reshape((int(np.prod(x.shape[:n_lead])),) + x.shape[n_lead:]), tree)


class Windows:
    """The training span of one plant and swing mode: ``start_steps`` flown forward without gradient
    or loss (take-off), then ``n_windows`` windows of ``window_steps`` control periods.

    ``template``: the gains that are not tuned; ``bound_model``: the vehicle whose mass and inertia
    set the parameterization's bounds (``objective.to_gains``), the same for every vehicle.
    ``scenario``: the fleet's one scenario (an index, fixed when traced: one reference branch, a
    third of the compile time on the CPU), or None to fly each vehicle's ``Fleet.scenario``.
    ``batching``: "vmap" (``jax.vmap``; reverse mode is ``value_and_grad`` of each window, a
    checkpoint per step) or "soa" (``core.soa.vmap``, the element form: the anchors are the
    forward program of the sweep's element form, reverse mode is ``core.adjoint``'s loops of one
    step and one step's VJP, so the element form compiles a step, not a window; the same
    derivative to rounding, tests/test_adjoint.py).
    """

    def __init__(self, plant: Plant, mode: str, start_steps: int, window_steps: int, n_windows: int,
                 template: MCGGains, bound_model: VehicleParams, scenario: int | None = None,
                 batching: str = "vmap"):
        if batching not in ("vmap", "soa"):
            raise ValueError(f"batching: {batching!r} is not one of vmap, soa")
        self.batching = batching
        self.vmap = soa.vmap if batching == "soa" else jax.vmap
        self.scenario = None if scenario is None else int(scenario)
        self.loop = Loop(plant)
        self.mode, self.law = mode_index(mode), LAWS.index("mcg")
        self.start_steps, self.window_steps, self.n_windows = int(start_steps), int(window_steps), int(n_windows)
        self.n_total = self.start_steps + self.n_windows * self.window_steps
        self.template, self.bound_model = template, bound_model

    def gains(self, raw: TunableParams) -> MCGGains:
        return to_gains(raw, self.template, self.bound_model)

    def _row(self, gains: MCGGains, scenario, sp) -> Row:
        scenario = scenario if self.scenario is None else self.scenario
        return Row(self.law, self.mode, False, scenario, sp, {"mcg": gains}, jnp.int32(self.n_total))

    def _steps(self, gains, pp, model, scenario, sp, carry, k0, n, with_terms: bool, checkpoint: bool = True):
        """``n`` loop steps from ``carry`` at step ``k0``: the carry and (optionally) each step's loss terms, (n, 4)."""
        row, extras = self._row(gains, scenario, sp), default_extras(carry.plant.omega_rotor.dtype)

        def step(c, k):
            c, view = self.loop.step(pp, model, row, extras, c, k)
            return c, (loss_terms(view.q, view.u, view.ref.p, model) if with_terms else None)

        body = jax.checkpoint(step) if with_terms and checkpoint else step
        return jax.lax.scan(body, carry, k0 + jnp.arange(n))

    # ------------------------------------------------------------------ the reference rollout
    def anchors(self, raw: TunableParams, fleet: Fleet) -> Carry:
        """Carries at every window's start, leading axes (vehicles, windows); no gradient.

        One scan of chunks of ``gcd(start_steps, window_steps)`` steps over the whole span (one
        copy of the loop step in the compiled program), keeping the carry at every chunk's start."""
        gains = jax.lax.stop_gradient(self.gains(raw))
        chunk = math.gcd(self.start_steps, self.window_steps)
        n_chunks = self.n_total // chunk
        starts = (self.start_steps + self.window_steps * np.arange(self.n_windows)) // chunk

        def one(pp, model, scenario, sp):
            carry = self.loop.init(pp, self._row(gains, scenario, sp), default_extras(pp.vehicle.mp.dtype))

            def advance(c, i):
                c_next, _ = self._steps(gains, pp, model, scenario, sp, c, i * chunk, chunk, False)
                return c_next, c

            kept = jax.lax.scan(advance, carry, jnp.arange(n_chunks))[1]
            return jax.tree_util.tree_map(lambda x: x[starts], kept)

        return self.vmap(one)(*fleet)

    # ------------------------------------------------------------------ reverse mode, windows side by side
    def _loss(self, raw: TunableParams, weights, pp, model, scenario, sp, carry: Carry, k0, n: int):
        """``(loss, term means)`` of ``n`` steps from ``carry`` at step ``k0`` (no gradient into ``carry``)."""
        _, terms = self._steps(self.gains(raw), pp, model, scenario, sp, jax.lax.stop_gradient(carry), k0, n, True)
        means = jnp.mean(terms, axis=0)
        return jnp.dot(weights.astype(means.dtype), means), means

    def window_loss(self, raw: TunableParams, weights, pp, model, scenario, sp, carry: Carry, k0):
        """``(loss, term means)`` of one window from its anchor ``carry`` at step ``k0``."""
        return self._loss(raw, weights, pp, model, scenario, sp, carry, k0, self.window_steps)

    def window_value_and_grad(self, raw: TunableParams, weights, pp, model, scenario, sp, carry: Carry, k0):
        """``window_loss`` and its gradient in ``raw`` by ``core.adjoint`` (the element form's reverse
        mode): ``((loss, term means), d loss / d raw)``, the same as ``jax.value_and_grad`` of it."""
        gains, pull = adjoint.vjp(self.gains, raw)
        dtype = carry.p_err_int.dtype
        extras, n = default_extras(dtype), self.window_steps

        def step(g, c, k):
            c, view = self.loop.step(pp, model, self._row(g, scenario, sp), extras, c, k)
            return c, loss_terms(view.q, view.u, view.ref.p, model)

        w = weights.astype(dtype)
        total, g = adjoint.sum_and_gradient(step, gains, jax.lax.stop_gradient(carry), k0 + jnp.arange(n),
                                            (w / n)[None])
        means = total / n
        (grads,) = pull(jax.tree_util.tree_map(lambda x: x[0].astype(dtype), g))
        return (jnp.dot(w, means), means), grads

    def reverse(self, raw: TunableParams, weights, fleet: Fleet, anchors: Carry) -> Estimate:
        """All windows of all vehicles in one batch, each differentiated through itself only."""
        n_v = fleet.scenario.shape[0]
        tile = lambda x: jnp.repeat(x, self.n_windows, axis=0)  # noqa: E731  (vehicle-major, as the anchors)
        k0 = jnp.tile(self.start_steps + self.window_steps * jnp.arange(self.n_windows, dtype=jnp.int32), n_v)
        if self.batching == "soa":
            return self.reverse_by_adjoint(raw, weights, fleet, anchors)
        per_window = jax.vmap(jax.value_and_grad(self.window_loss, has_aux=True), in_axes=(None, None, 0, 0, 0, 0, 0, 0))
        (losses, terms), grads = per_window(raw, weights, *jax.tree_util.tree_map(tile, tuple(fleet)),
                                            _flatten(anchors, 2), k0)
        return guarded_mean(losses, terms, grads)

    def reverse_by_adjoint(self, raw: TunableParams, weights, fleet: Fleet, anchors: Carry, batch=soa.vmap) -> Estimate:
        """``reverse`` by ``window_value_and_grad`` (``core.adjoint``), every window batched by ``batch``."""
        n_v = fleet.scenario.shape[0]
        tile = lambda x: jnp.repeat(x, self.n_windows, axis=0)  # noqa: E731  (vehicle-major, as the anchors)
        k0 = jnp.tile(self.start_steps + self.window_steps * jnp.arange(self.n_windows, dtype=jnp.int32), n_v)
        per_window = batch(self.window_value_and_grad, in_axes=(None, None, 0, 0, 0, 0, 0, 0))
        (losses, terms), grads = per_window(raw, weights, *jax.tree_util.tree_map(tile, tuple(fleet)),
                                            _flatten(anchors, 2), k0)
        return guarded_mean(losses, terms, grads)

    # ------------------------------------------------------------------ forward mode, untruncated
    def span_loss(self, raw: TunableParams, weights, pp, model, scenario, sp, carry: Carry):
        """``(loss, term means)`` of one vehicle over every window's steps as one unbroken rollout
        from ``carry``, its state at ``start_steps`` (the first anchor)."""
        return self._loss(raw, weights, pp, model, scenario, sp, carry, self.start_steps,
                          self.n_total - self.start_steps)

    def forward(self, raw: TunableParams, weights, fleet: Fleet, anchors: Carry) -> Estimate:
        """The exact gradient of every vehicle's span loss by ``jax.jacfwd`` (one tangent per real),
        from the first anchor of fresh ``anchors`` (``descent.optimize`` re-anchors every step)."""

        def one(pp, model, scenario, sp, carry):
            def f(r):
                value, means = self.span_loss(r, weights, pp, model, scenario, sp, carry)
                return value, (value, means)

            grads, (value, means) = jax.jacfwd(f, has_aux=True)(raw)
            return value, means, grads

        first = jax.tree_util.tree_map(lambda x: x[:, 0], anchors)
        losses, terms, grads = self.vmap(one)(*fleet, first)
        return guarded_mean(losses, terms, grads)

    # ------------------------------------------------------------------ no gradient: a population
    def rollout_loss(self, raw: TunableParams, weights, pp, model, scenario, sp):
        """``(loss, term means)`` of one vehicle flown from the start with the gains of ``raw``: the
        take-off (``start_steps``, no loss) and then every window's steps as one rollout (the span
        loss of gains that were never anchored; what a gradient-free method ranks)."""
        gains = self.gains(raw)
        carry = self.loop.init(pp, self._row(gains, scenario, sp), default_extras(pp.vehicle.mp.dtype))
        carry, _ = self._steps(gains, pp, model, scenario, sp, carry, 0, self.start_steps, False)
        _, terms = self._steps(gains, pp, model, scenario, sp, carry, self.start_steps,
                               self.n_total - self.start_steps, True, checkpoint=False)
        means = jnp.mean(terms, axis=0)
        return jnp.dot(weights.astype(means.dtype), means), means

    def population(self, raws: TunableParams, weights, fleet: Fleet):
        """Every candidate of ``raws`` (leading axis: candidates) on every vehicle of ``fleet``, all as
        lanes of one forward program: ``(loss (P,), term means (P, 4), vehicles not finite (P,))``.
        A candidate's loss is its vehicles' mean, or +inf where one of them is not finite."""
        n_p, n_v = jax.tree_util.tree_leaves(raws)[0].shape[0], fleet.scenario.shape[0]
        lanes_raw = jax.tree_util.tree_map(lambda x: jnp.repeat(x, n_v, axis=0), raws)
        lanes_fleet = jax.tree_util.tree_map(lambda x: jnp.tile(x, (n_p,) + (1,) * (x.ndim - 1)), tuple(fleet))
        losses, terms = self.vmap(self.rollout_loss, in_axes=(0, None, 0, 0, 0, 0))(lanes_raw, weights, *lanes_fleet)
        losses, terms = losses.reshape(n_p, n_v), terms.reshape(n_p, n_v, -1)
        ok = jnp.isfinite(losses) & jnp.all(jnp.isfinite(terms), axis=2)
        n_bad = jnp.sum(~ok, axis=1).astype(jnp.int32)
        loss = jnp.where(n_bad == 0, jnp.mean(jnp.where(ok, losses, 0.0), axis=1), jnp.inf)
        return loss, jnp.mean(jnp.where(ok[..., None], terms, 0.0), axis=1), n_bad


def n_reals(raw: TunableParams) -> int:
    return int(sum(np.size(x) for x in jax.tree_util.tree_leaves(raw)))
