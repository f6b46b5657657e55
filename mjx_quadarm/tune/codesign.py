"""Co-design by gradient, the objective: a vehicle's arm and both swing modes' gains as one set of reals.

What is trained (``Theta``, every leaf an unconstrained real):

- ``design``: link 2's length ``l2`` [m] (its mass by the same-section rule, its inertia as a
  uniform rod's: ``params.with_links``), the joint torque limit ``tau_arm_max`` [N m] (both
  joints, the plant's clamp) and the arm channel's joint-2 range ``alpha2_max`` [rad]
  (``laws.MCGGains``), each ``lo + (hi - lo) sigmoid(x)`` inside its bounds; l2's upper bound is
  lowered to the longest link that keeps thrust / weight (``sweep.codesign_spec.effective_bounds``),
  so that constraint holds by construction;
- ``coop`` and ``uav``: each swing mode's own platform-channel gains and ``k_coup``
  (``objective.TunableParams``: Assumption 2 by construction), so the platform channel alone is
  not handicapped by gains tuned for the cooperative law;
- ``arm``: the cooperative mode's arm-channel gains (eq. 11's damping and stiffness ratios, its
  gain ``k_arm`` in (0, 1), the arm's hold), ``softplus`` / ``sigmoid`` of the reals.

Each mode ``m`` flies the training vehicles on the sweep's closed loop; per step it measures five
terms (``TERMS``), their means over the span give per vehicle ``log S_m`` (``S``: the
``2p``-power mean of the swing angle, a soft peak) and the mode's loss
``L_m = log S_m + w_t relu(E_m / E_max - 1)^2 + w_d domain + w_r range + w_e effort`` (``E``: rms
tracking error). Each mode's gains descend its own ``L_m``; the design descends
``J = L_coop - log S_uav`` (the log of coop's soft peak over uav's plus coop's penalties), with each
mode's gains at their current values: an alternating scheme whose fixed point has every mode's
gains at their optimum for the design and the design at the optimum of the ratio (each mode's
optimum moves with the design; by the envelope theorem the partial derivatives are the total ones
there).

Gradients as in ``tune.windows``: a forward rollout per mode records the carry at every window's
start and the span means (from which the coefficients ``dL/d(means)`` follow exactly), then every
window of every vehicle is differentiated side by side from its anchor (reverse mode,
``jax.checkpoint`` per step): the truncated gradient of the span loss (exact with one window).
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
from mjx_quadarm.loop.closed_loop import Loop, Row, default_extras
from mjx_quadarm.model.params import ActuatorParams, PlantParams, VehicleParams, with_links
from mjx_quadarm.plant.interface import Plant
from mjx_quadarm.tune.objective import TunableParams, from_gains, softplus, softplus_inv, to_gains

TERMS = ("peak", "error", "domain", "range", "effort")  # per-step terms, their order in every means vector
PEAK, ERROR, DOMAIN, RANGE, EFFORT = range(len(TERMS))
SWING_SCALE = 0.1  # [rad] the soft peak's terms are (swing / SWING_SCALE)^(2p): near 1 in float32
MODES = ("coop", "uav")


class DesignReals(NamedTuple):
    """Unconstrained reals of the design (``box`` of each inside its bounds), each ()."""

    l2: jnp.ndarray
    tau_arm_max: jnp.ndarray
    alpha2_max: jnp.ndarray


class ArmReals(NamedTuple):
    """Unconstrained reals of the cooperative mode's arm channel (``laws.MCGGains``): k_arm
    (sigmoid), arm_stiffness, arm_damping (softplus, ()), kp_hold, kd_hold (softplus, (2,))."""

    k_arm: jnp.ndarray
    arm_stiffness: jnp.ndarray
    arm_damping: jnp.ndarray
    kp_hold: jnp.ndarray
    kd_hold: jnp.ndarray


class Theta(NamedTuple):
    design: DesignReals
    coop: TunableParams
    arm: ArmReals
    uav: TunableParams


class Design(NamedTuple):
    """A design in physical units: l2 [m], m2 [kg], tau_arm_max [N m], alpha2_max [rad]."""

    l2: jnp.ndarray
    m2: jnp.ndarray
    tau_arm_max: jnp.ndarray
    alpha2_max: jnp.ndarray


class Lanes(NamedTuple):
    """The rollouts of one step (leading axis: lanes, every start x mode x training vehicle side by
    side, so a GPU waits on one chain of steps for all of them): start index into a stacked
    ``Theta``; coop (bool: the cooperative mode, else uav); m_p [kg], l_p [m]; Monte-Carlo seed;
    the scenario's ``ScenarioParams``."""

    start: jnp.ndarray
    coop: jnp.ndarray
    m_p: jnp.ndarray
    l_p: jnp.ndarray
    seed: jnp.ndarray
    sp: traj.ScenarioParams


class Anchored(NamedTuple):
    """The forward rollouts of every lane at a stacked Theta: carries at every window's start
    (lanes, windows), the span means of ``TERMS`` (lanes, 5), the true peak swing [rad] (lanes,),
    each lane's ``L_m`` and ``log S_m``, and its two coefficient rows (lanes, 2, 5): for its own
    mode's gains ``dL_m/d means``, for the design ``dL_coop/d means`` (coop lanes) or
    ``-d log S_uav/d means`` (uav lanes), so the design's direction is the sum of both modes' means."""

    carries: object
    means: jnp.ndarray
    peak_rad: jnp.ndarray
    loss: jnp.ndarray
    log_s: jnp.ndarray
    coefs: jnp.ndarray


def box(x, lo, hi):
    return lo + (hi - lo) * jax.nn.sigmoid(x)


def box_inv(v, lo, hi):
    r = (np.asarray(v, float) - lo) / (hi - lo)
    return np.log(r) - np.log1p(-r)


def mode_loss(means, weights, e_max: float, power: int):
    """``(L_m, log S_m)`` of one vehicle's span means (module docstring; ``log S`` up to the constant
    ``log SWING_SCALE``)."""
    log_s = jnp.log(means[PEAK]) / (2 * power)
    e = jnp.sqrt(means[ERROR])
    track = jnp.maximum(e / e_max - 1.0, 0.0) ** 2
    full = (log_s + weights.tracking * track + weights.domain * means[DOMAIN] + weights.range * means[RANGE]
            + weights.effort * means[EFFORT])
    return jnp.stack([full, log_s])


class Codesign:
    """The study's two programs on one plant: ``anchors(theta, lanes)`` and ``gradients(theta, lanes,
    carries, coefs)`` over a stacked ``Theta`` (leading axis: starts), every lane's mode as data
    (``laws.mcg_law``: both swing channels computed, each lane keeps its own); the training
    scenario fixed when traced.

    ``bounds``: (lo, hi) of each design real (``effective_bounds``); ``template``: the gains not
    trained (Table 4's, projected); ``base``: Table 3's vehicle, ``act`` its actuators; ``weights``,
    ``e_max`` [m], ``power``: the loss (``mode_loss``); ``joint_range`` [rad]: joint 2's range on the
    held-out plant, its excess penalized (the model plant has no joint limit). ``batching``: "vmap"
    or "soa" (the element form; its gradients by ``core.adjoint``, as ``tune.windows.Windows``').
    """

    def __init__(self, plant: Plant, scenario: str, start_steps: int, window_steps: int, n_windows: int,
                 bounds: dict, template: MCGGains, base: VehicleParams, act: ActuatorParams,
                 perturbation: mcarlo.Perturbation, base_seed: int, weights, e_max: float, power: int,
                 joint_range: float, bound_point: tuple[float, float], batching: str = "vmap"):
        if batching not in ("vmap", "soa"):
            raise ValueError(f"batching: {batching!r} is not one of vmap, soa")
        self.batching = batching
        self.vmap = soa.vmap if batching == "soa" else jax.vmap
        self.loop = Loop(plant)
        self.scenario = traj.SCENARIOS.index(scenario)
        self.law = LAWS.index("mcg")
        self.start_steps, self.window_steps, self.n_windows = int(start_steps), int(window_steps), int(n_windows)
        self.n_total = self.start_steps + self.n_windows * self.window_steps
        self.bounds = {k: (float(lo), float(hi)) for k, (lo, hi) in bounds.items()}
        self.template, self.base, self.act = template, base, act
        self.perturbation, self.base_seed = perturbation, int(base_seed)
        self.weights, self.e_max, self.power, self.joint_range = weights, float(e_max), int(power), float(joint_range)
        self.bound_point = tuple(float(x) for x in bound_point)  # (m_p, l_p) whose vehicle bounds the gains

    # ------------------------------------------------------------------ reals -> design, vehicle, gains
    def design(self, d: DesignReals) -> Design:
        l2 = box(d.l2, *self.bounds["l2"])
        m2 = self.base.m2 * l2 / self.base.l2  # the same-section rule
        return Design(l2, m2, box(d.tau_arm_max, *self.bounds["tau_arm_max"]), box(d.alpha2_max, *self.bounds["alpha2_max"]))

    def nominal(self, design: Design, m_p, l_p) -> VehicleParams:
        """The design's nominal vehicle at payload ``m_p`` [kg] on cable ``l_p`` [m]."""
        v = self.base._replace(mp=m_p, lp=l_p)
        return with_links(v, v.l1, design.l2, v.m1, design.m2)

    def gains(self, theta: Theta, mode: str, design: Design) -> MCGGains:
        """The gains of swing ``mode`` ("coop" or "uav") of one start's reals."""
        bound_model = self.nominal(design, *(jnp.asarray(x, jnp.asarray(design.l2).dtype) for x in self.bound_point))
        if mode == "uav":
            return to_gains(theta.uav, self.template, bound_model)
        a = theta.arm
        g = to_gains(theta.coop, self.template, bound_model)
        return g._replace(k_arm=jax.nn.sigmoid(a.k_arm), arm_stiffness=softplus(a.arm_stiffness),
                          arm_damping=softplus(a.arm_damping), kp_hold=softplus(a.kp_hold),
                          kd_hold=softplus(a.kd_hold), alpha2_max=design.alpha2_max)

    def _parts(self, theta: Theta, coop, m_p, l_p, seed):
        """``(plant params, controller model, gains)`` of one lane from its start's reals: what a
        step reads of them (``gradients`` differentiates through these once a window)."""
        d = self.design(theta.design)
        nominal = self.nominal(d, m_p, l_p)
        truth = mcarlo.vehicle_for(jnp.int32(self.base_seed), seed, nominal, self.perturbation, mcarlo.Gust()).true
        gains = jax.tree_util.tree_map(lambda a, b: jnp.where(coop, a, b), self.gains(theta, "coop", d),
                                       self.gains(theta, "uav", d))
        return PlantParams(truth, self.act._replace(tau_joint_max=d.tau_arm_max)), nominal, gains

    def _row(self, gains: MCGGains, coop, sp) -> Row:
        mode = jnp.where(coop, mode_index("coop"), mode_index("uav")).astype(jnp.int32)
        return Row(self.law, mode, False, self.scenario, sp, {"mcg": gains}, jnp.int32(self.n_total))

    def _vehicle(self, theta: Theta, coop, m_p, l_p, seed, sp):
        """``(plant params, controller model, row)`` of one lane from its start's reals."""
        pp, nominal, gains = self._parts(theta, coop, m_p, l_p, seed)
        return pp, nominal, self._row(gains, coop, sp)

    def terms(self, view, model: VehicleParams):
        """The per-step ``TERMS`` of one view (the true state and the command)."""
        q, u = view.q, view.u
        e = q[0:3] - view.ref.p
        swing2 = q[8] ** 2 + q[9] ** 2
        hover = model.m_total * model.g
        over = lambda x, lim: jnp.maximum(jnp.abs(x) - lim, 0.0) ** 2  # noqa: E731
        domain = over(q[3], np.pi / 6) + over(q[4], np.pi / 6) + over(q[7], np.pi / 3) + jnp.maximum(
            swing2 - (np.pi / 3) ** 2, 0.0) ** 2
        return jnp.stack([(swing2 / SWING_SCALE ** 2) ** self.power, jnp.dot(e, e), domain,
                          over(q[7], self.joint_range), ((u[0] - hover) / hover) ** 2 + jnp.sum(u[1:4] ** 2)])

    def _scan(self, pp, model, row, carry, k0, n: int, checkpoint: bool):
        extras = default_extras(carry.p_err_int.dtype)

        def step(c, k):
            c, view = self.loop.step(pp, model, row, extras, c, k)
            return c, self.terms(view, model)

        return jax.lax.scan(jax.checkpoint(step) if checkpoint else step, carry, k0 + jnp.arange(n))

    # ------------------------------------------------------------------ the forward rollouts
    def anchors(self, theta: Theta, lanes: Lanes) -> Anchored:
        chunk = math.gcd(self.start_steps, self.window_steps)
        n_chunks = self.n_total // chunk
        starts = (self.start_steps + self.window_steps * np.arange(self.n_windows)) // chunk
        theta = jax.lax.stop_gradient(theta)

        def one(start, coop, m_p, l_p, seed, sp):
            th = jax.tree_util.tree_map(lambda x: x[start], theta)
            pp, model, row = self._vehicle(th, coop, m_p, l_p, seed, sp)
            carry = self.loop.init(pp, row, default_extras(pp.vehicle.mp.dtype))

            def advance(c, i):
                c_next, terms = self._scan(pp, model, row, c, i * chunk, chunk, False)
                counted = (i * chunk + jnp.arange(chunk) >= self.start_steps)[:, None]
                return c_next, (c, jnp.sum(jnp.where(counted, terms, 0.0), axis=0),
                                jnp.max(jnp.where(counted[:, 0], terms[:, PEAK], 0.0)))

            _, (kept, sums, peaks) = jax.lax.scan(advance, carry, jnp.arange(n_chunks))
            means = jnp.sum(sums, axis=0) / (self.n_total - self.start_steps)
            peak = SWING_SCALE * jnp.max(peaks) ** (0.5 / self.power)
            return jax.tree_util.tree_map(lambda x: x[starts], kept), means, peak

        carries, means, peak = self.vmap(one)(*lanes)
        f = lambda m: mode_loss(m, self.weights, self.e_max, self.power)  # noqa: E731
        values, jac = jax.vmap(f)(means), jax.vmap(jax.jacrev(f))(means)
        design = jnp.where(lanes.coop[:, None], jac[:, 0], -jac[:, 1])
        coefs = jnp.stack([jac[:, 0], design], axis=1)
        return Anchored(carries, means, peak, values[:, 0], values[:, 1], coefs)

    # ------------------------------------------------------------------ every window side by side
    def _per_window(self, lanes: Lanes, carries, coefs) -> tuple:
        """The arguments of a per-window function, one row a window (lane-major): each lane's
        fields, its anchor carry, its first step and its coefficient rows."""
        n_l = lanes.seed.shape[0]
        tile = lambda x: jnp.repeat(x, self.n_windows, axis=0)  # noqa: E731
        k0 = jnp.tile(self.start_steps + self.window_steps * jnp.arange(self.n_windows, dtype=jnp.int32), n_l)
        flat = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), carries)
        return (*jax.tree_util.tree_map(tile, tuple(lanes)), flat, k0, tile(coefs))

    def gradients(self, theta: Theta, lanes: Lanes, carries, coefs):
        """Per window (lane-major, leading axis lanes x windows): the linearized losses
        ``coefs[lane] . means_w`` (2,) and their gradients in the lane's start's reals (a Theta
        with leading axes (windows, 2)), each through its own window from its anchor only."""

        def window(start, coop, m_p, l_p, seed, sp, carry, k, c):
            def means_of(th):
                pp, model, row = self._vehicle(th, coop, m_p, l_p, seed, sp)
                _, terms = self._scan(pp, model, row, jax.lax.stop_gradient(carry), k, self.window_steps, True)
                return jnp.mean(terms, axis=0)

            means, vjp = jax.vjp(means_of, jax.tree_util.tree_map(lambda x: x[start], theta))
            (grads,) = jax.vmap(vjp)(c)
            return c @ means, grads

        if self.batching == "soa":
            return self.gradients_by_adjoint(theta, lanes, carries, coefs)
        return jax.vmap(window)(*self._per_window(lanes, carries, coefs))

    def gradients_by_adjoint(self, theta: Theta, lanes: Lanes, carries, coefs, batch=soa.vmap):
        """``gradients`` by ``core.adjoint`` (the element form's reverse mode), every window batched by
        ``batch``: the step reads each lane's plant, model and gains, pulled back to the reals once
        a window."""

        def window(start, coop, m_p, l_p, seed, sp, carry, k, c):
            th = jax.tree_util.tree_map(lambda x: x[start], theta)
            parts, pull = adjoint.vjp(lambda t: self._parts(t, coop, m_p, l_p, seed), th)
            extras, n = default_extras(carry.p_err_int.dtype), self.window_steps

            def step(ps, cc, kk):
                pp, model, gains = ps
                cc, view = self.loop.step(pp, model, self._row(gains, coop, sp), extras, cc, kk)
                return cc, self.terms(view, model)

            total, g = adjoint.sum_and_gradient(step, parts, jax.lax.stop_gradient(carry), k + jnp.arange(n), c / n)
            return c @ (total / n), jax.vmap(lambda ct: pull(ct)[0])(g)

        return batch(window)(*self._per_window(lanes, carries, coefs))

    def window_values(self, theta: Theta, lanes: Lanes, carries, coefs):
        """``gradients``' linearized losses alone (forward only): what the gradient check differentiates."""

        def window(start, coop, m_p, l_p, seed, sp, carry, k, c):
            th = jax.tree_util.tree_map(lambda x: x[start], theta)
            pp, model, row = self._vehicle(th, coop, m_p, l_p, seed, sp)
            _, terms = self._scan(pp, model, row, carry, k, self.window_steps, False)
            return c @ jnp.mean(terms, axis=0)

        return jax.vmap(window)(*self._per_window(lanes, carries, coefs))


# ---------------------------------------------------------------------------------------------- host side
def reduce(values, grads, lanes: Lanes, n_starts: int, n_windows: int):
    """Each start's update direction from the per-window gradients (``Codesign.gradients``):
    ``(Theta stacked over starts, windows left out per start)``. A mode's mean is over its windows
    whose values and gradients are all finite; the design takes the sum of both modes' means of its
    coefficient row (``Anchored``), each mode's own gains their mode's mean of the first row."""
    values = np.asarray(values, float)
    grads = jax.tree_util.tree_map(lambda g: np.asarray(g, float), grads)
    ok = np.all(np.isfinite(values), axis=1)
    for g in jax.tree_util.tree_leaves(grads):
        ok &= np.all(np.isfinite(g.reshape(g.shape[0], -1)), axis=1)
    start = np.repeat(np.asarray(lanes.start), n_windows)
    coop = np.repeat(np.asarray(lanes.coop, bool), n_windows)
    out, n_bad = [], np.zeros(n_starts, int)

    def mean(g, sel, row):
        n = int(sel.sum())
        return g[sel, row].sum(0) / n if n else np.full(g.shape[2:], np.nan)

    for s in range(n_starts):
        c, u = ok & (start == s) & coop, ok & (start == s) & ~coop
        n_bad[s] = int(((start == s) & ~ok).sum())
        m = lambda sel, row: jax.tree_util.tree_map(lambda g: mean(g, sel, row), grads)  # noqa: E731
        gc, gu, dc, du = m(c, 0), m(u, 0), m(c, 1), m(u, 1)
        out.append(Theta(jax.tree_util.tree_map(lambda a, b: a + b, dc.design, du.design), gc.coop, gc.arm, gu.uav))
    return jax.tree_util.tree_map(lambda *xs: np.stack(xs), *out), n_bad


def free_mask(theta: Theta, parameters, design_free: bool = True) -> Theta:
    """1 where a real is trained (``parameters``: ``codesign_spec.PARAMETERS``), 0 where it is held."""
    ones = lambda t, on: jax.tree_util.tree_map(lambda x: np.full(np.shape(x), float(on)), t)  # noqa: E731

    def gains(t: TunableParams) -> TunableParams:
        m = ones(t, "platform" in parameters)
        return m._replace(k_coup=np.full(np.shape(t.k_coup), float("k_coup" in parameters)))

    d = DesignReals(*(np.full(np.shape(getattr(theta.design, k)), float(design_free and k in parameters))
                      for k in DesignReals._fields))
    return Theta(d, gains(theta.coop), ones(theta.arm, "arm" in parameters), gains(theta.uav))


def initial_theta(cd: Codesign, start, template: MCGGains) -> Theta:
    """The reals of a start ``(l2, tau_arm_max, alpha2_max)``: both modes on ``template`` (inside
    Assumption 2 for the start's vehicle), the arm channel on its defaults (``arm_stiffness``
    from 0.01: a softplus does not reach 0; ``k_arm`` from sigmoid(3) = 0.95 where it is 1); NumPy
    float64 (the caller casts)."""
    d = DesignReals(*(np.float64(box_inv(v, *cd.bounds[k])) for k, v in zip(DesignReals._fields, start)))
    design = jax.tree_util.tree_map(np.asarray, cd.design(jax.tree_util.tree_map(jnp.asarray, d)))
    model = jax.tree_util.tree_map(np.asarray, cd.nominal(design, *cd.bound_point))
    raw = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), from_gains(template, model))
    t = template
    k_arm = float(t.k_arm)
    arm = ArmReals(np.float64(np.log(k_arm / (1 - k_arm)) if 0 < k_arm < 1 else 3.0),
                   np.float64(softplus_inv(max(float(t.arm_stiffness), 0.01))),
                   np.float64(softplus_inv(float(t.arm_damping))),
                   np.asarray(softplus_inv(np.asarray(t.kp_hold)), np.float64),
                   np.asarray(softplus_inv(np.asarray(t.kd_hold)), np.float64))
    return Theta(d, raw, arm, raw)
