"""Gain tuning, part one: a parameterization of the mcg gains that keeps Assumption 2; the loss terms.

Gradient descent works on unconstrained reals ``TunableParams``; ``to_gains`` maps them to
``MCGGains`` that satisfy, for every value of the reals, the stability conditions of the paper's
Assumption 2 / Table 2 (our reading, in the units of ``laws.MCGGains``):

- position: ``K_P,p > 0`` and ``K_D,p >= 2 sqrt(K_P,p)`` element-wise (gains per unit mass,
  1/s^2 and 1/s, so this is "overdamped");
- attitude: ``K_P,phi > 0`` and ``K_D,omega >= 2 sqrt(K_P,phi J)`` per axis (torque gains, N m/rad and
  N m s/rad, divided by the UAV inertia ``J`` in eq. 23: overdamped per axis);
- time-scale separation: ``omega_att >= 10 omega_pos`` with the paper's
  ``omega_pos = sqrt(lambda_min(K_P,p) / m_total)`` and ``omega_att = sqrt(lambda_min(K_P,phi) / lambda_max(J_b))``;
- arm joints (ours): ``K_D,m >= 2 sqrt(K_P,m)``, both positive; swing stiffness and damping
  ratios positive; ``0 < k_coup < 1`` (Assumption 2 allows 1; a sigmoid does not reach it).

Each constrained gain is ``bound * (1 + softplus(x))`` or ``softplus(x)``, so the constraint holds
by construction and the map is smooth. ``from_gains`` inverts it for gains strictly inside; Table
4's mcg gains are not: under the paper's own formulas they give ``omega_att / omega_pos = 9.91``,
just under 10 (their yaw stiffness 3 N m/rad is 1.8 % under the 3.06 needed), so ``project`` raises the attitude
stiffnesses to the bound (plus a margin) before tuning starts. The solver settings of the MCG
law (``eps_wls``, ``svd_tol``, ``tilt_max``) are not tuned.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_quadarm.control.laws import LAWS, MCGGains, mode_index
from mjx_quadarm.loop.closed_loop import Loop, Row, default_extras
from mjx_quadarm.loop.loss import LossWeights, loss_terms
from mjx_quadarm.loop.scenarios import SCENARIOS
from mjx_quadarm.model.params import VehicleParams

SEPARATION = 10.0  # omega_att / omega_pos, Assumption 2
MARGIN = 1e-3  # relative room kept inside a bound by ``project``


def softplus(x):
    return jnp.logaddexp(x, 0.0)


def softplus_inv(y):
    y = jnp.asarray(y)
    return jnp.where(y > 20.0, y, jnp.log(jnp.expm1(jnp.maximum(y, 1e-12))))


class TunableParams(NamedTuple):
    """Unconstrained reals behind the tuned gains (see the module docstring); shapes as the gains."""

    kp_pos: jnp.ndarray  # (3,)
    kd_pos: jnp.ndarray  # (3,) over the overdamped bound
    kp_att: jnp.ndarray  # (3,) over the time-scale-separation bound
    kd_att: jnp.ndarray  # (3,) over the overdamped bound
    kp_arm: jnp.ndarray  # (2,)
    kd_arm: jnp.ndarray  # (2,) over the overdamped bound
    swing_stiffness: jnp.ndarray  # (2,)
    swing_damping: jnp.ndarray  # (2,)
    k_coup: jnp.ndarray  # ()


def omega_pos(kp_pos, model: VehicleParams):
    """Position-loop bandwidth of Assumption 2 [rad/s] (the paper's formula, with its ``/ m_total``)."""
    return jnp.sqrt(jnp.min(kp_pos) / model.m_total)


def attitude_stiffness_bound(kp_pos, model: VehicleParams):
    """Smallest ``lambda_min(K_P,phi)`` [N m/rad] with ``omega_att >= SEPARATION * omega_pos``."""
    return jnp.max(jnp.asarray(model.I0)) * (SEPARATION * omega_pos(kp_pos, model)) ** 2


def to_gains(p: TunableParams, template: MCGGains, model: VehicleParams) -> MCGGains:
    """The gains of ``p``; fields that are not tuned come from ``template``."""
    kp_pos = softplus(p.kp_pos)
    kd_pos = 2.0 * jnp.sqrt(kp_pos) * (1.0 + softplus(p.kd_pos))
    kp_att = attitude_stiffness_bound(kp_pos, model) * (1.0 + softplus(p.kp_att))
    J = jnp.asarray(model.I0)
    kd_att = 2.0 * jnp.sqrt(kp_att * J) * (1.0 + softplus(p.kd_att))
    kp_arm = softplus(p.kp_arm)
    kd_arm = 2.0 * jnp.sqrt(kp_arm) * (1.0 + softplus(p.kd_arm))
    return template._replace(kp_pos=kp_pos, kd_pos=kd_pos, kp_att=kp_att, kd_att=kd_att, kp_arm=kp_arm,
                             kd_arm=kd_arm, swing_stiffness=softplus(p.swing_stiffness),
                             swing_damping=softplus(p.swing_damping), k_coup=jax.nn.sigmoid(p.k_coup))


def violations(g: MCGGains, model: VehicleParams) -> dict:
    """How far each condition is from holding (<= 0: holds), relative to its bound."""
    J = np.asarray(model.I0, float)
    kp_pos, kd_pos = np.asarray(g.kp_pos, float), np.asarray(g.kd_pos, float)
    kp_att, kd_att = np.asarray(g.kp_att, float), np.asarray(g.kd_att, float)
    kp_arm, kd_arm = np.asarray(g.kp_arm, float), np.asarray(g.kd_arm, float)
    bound_att = float(attitude_stiffness_bound(kp_pos, model))
    return {
        "kp_pos > 0": float(np.max(-kp_pos)),
        "kd_pos >= 2 sqrt(kp_pos)": float(np.max(1 - kd_pos / (2 * np.sqrt(kp_pos)))),
        "omega_att >= 10 omega_pos": float(1 - np.min(kp_att) / bound_att),
        "kd_att >= 2 sqrt(kp_att J)": float(np.max(1 - kd_att / (2 * np.sqrt(kp_att * J)))),
        "kd_arm >= 2 sqrt(kp_arm)": float(np.max(1 - kd_arm / (2 * np.sqrt(kp_arm)))),
        "0 < k_coup < 1": float(max(-float(g.k_coup), float(g.k_coup) - 1)),
    }


def project(g: MCGGains, model: VehicleParams, margin: float = MARGIN) -> MCGGains:
    """The nearest gains (per field, upward) strictly inside the conditions: the tuner's start."""
    J = np.asarray(model.I0, float)
    kp_pos = np.maximum(np.asarray(g.kp_pos, float), 1e-6)
    kd_pos = np.maximum(np.asarray(g.kd_pos, float), 2 * np.sqrt(kp_pos) * (1 + margin))
    kp_att = np.maximum(np.asarray(g.kp_att, float), float(attitude_stiffness_bound(kp_pos, model)) * (1 + margin))
    kd_att = np.maximum(np.asarray(g.kd_att, float), 2 * np.sqrt(kp_att * J) * (1 + margin))
    kp_arm = np.maximum(np.asarray(g.kp_arm, float), 1e-6)
    kd_arm = np.maximum(np.asarray(g.kd_arm, float), 2 * np.sqrt(kp_arm) * (1 + margin))
    k = float(np.clip(float(g.k_coup), margin, 1 - margin))
    return g._replace(kp_pos=kp_pos, kd_pos=kd_pos, kp_att=kp_att, kd_att=kd_att, kp_arm=kp_arm, kd_arm=kd_arm,
                      k_coup=k)


def from_gains(g: MCGGains, model: VehicleParams) -> TunableParams:
    """Inverse of ``to_gains`` for gains strictly inside the conditions (``project`` first)."""
    J = jnp.asarray(model.I0)
    kp_pos = jnp.asarray(g.kp_pos)
    kp_att = jnp.asarray(g.kp_att)
    kp_arm = jnp.asarray(g.kp_arm)
    over = lambda value, bound: softplus_inv(jnp.asarray(value) / bound - 1.0)  # noqa: E731
    k = jnp.asarray(g.k_coup)
    return TunableParams(
        kp_pos=softplus_inv(kp_pos), kd_pos=over(g.kd_pos, 2 * jnp.sqrt(kp_pos)),
        kp_att=over(kp_att, attitude_stiffness_bound(kp_pos, model)), kd_att=over(g.kd_att, 2 * jnp.sqrt(kp_att * J)),
        kp_arm=softplus_inv(kp_arm), kd_arm=over(g.kd_arm, 2 * jnp.sqrt(kp_arm)),
        swing_stiffness=softplus_inv(g.swing_stiffness), swing_damping=softplus_inv(g.swing_damping),
        k_coup=jnp.log(k) - jnp.log1p(-k))


def make_gain_loss(plant, mode: str, scenario: str, window_steps: int, n_windows: int,
                   weights: LossWeights = LossWeights(), checkpoint: bool = True, start_steps: int = 0):
    """``loss(gains, plant_params, model, sp) -> (loss, term means)`` for one vehicle and its mcg gains.

    The mcg law with swing ``mode`` flies the scenario on the sweep's own closed loop
    (``closed_loop.Loop``) from its start: ``start_steps`` steps forward with no gradient and no loss
    (the take-off the tuning should not be about), then ``n_windows`` windows of ``window_steps``
    steps. The state is carried from window to window with its gradient stopped (truncated
    backpropagation), and each step is rematerialized in the backward pass (``jax.checkpoint``), so
    memory grows with ``window_steps``, not with the horizon. With ``n_windows > 1`` the gradient is
    therefore the truncated one (each window's dependence on the gains through its initial state
    is dropped), not the derivative of the full loss. The loss is ``weights . (means of the four
    terms over the windows' steps)``.
    """
    loop = Loop(plant)
    law_i, mode_i, scen_i = LAWS.index("mcg"), mode_index(mode), SCENARIOS.index(scenario)
    n_total = start_steps + n_windows * window_steps
    w = jnp.asarray(weights, dtype=jnp.zeros(()).dtype)

    def loss(gains: MCGGains, plant_params, model: VehicleParams, sp):
        dtype = jnp.zeros(()).dtype
        extras = default_extras(dtype)
        others = {law.name: jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), law.default_gains(0.0))
                  for law in LAWS.entries() if law.name != "mcg"}

        def row_of(g):
            return Row(law_i, mode_i, False, scen_i, sp, {**others, "mcg": g}, jnp.int32(n_total))

        def step_with(g, carry, k):
            carry, view = loop.step(plant_params, model, row_of(g), extras, carry, k)
            return carry, loss_terms(view.q, view.u, view.ref.p, model)

        def step(carry, k):
            return step_with(gains, carry, k)

        body = jax.checkpoint(step) if checkpoint else step

        def window(carry, i):
            carry = jax.lax.stop_gradient(carry)
            carry, terms = jax.lax.scan(body, carry, start_steps + i * window_steps + jnp.arange(window_steps))
            return carry, jnp.mean(terms, axis=0)

        carry = loop.init(plant_params, row_of(gains), extras, dtype)
        if start_steps:
            frozen = jax.lax.stop_gradient(gains)  # no tangents through the pre-roll at all
            carry, _ = jax.lax.scan(lambda c, k: (step_with(frozen, c, k)[0], None), carry, jnp.arange(start_steps))
        _, per_window = jax.lax.scan(window, carry, jnp.arange(n_windows))
        means = jnp.mean(per_window, axis=0)
        return jnp.dot(w.astype(means.dtype), means), means

    return loss


def make_window_loss(plant, mode: str, scenario: str, window_steps: int, n_windows: int,
                     weights: LossWeights = LossWeights(), checkpoint: bool = True, start_steps: int = 0,
                     param_model: VehicleParams | None = None):
    """``loss(raw, template, plant_params, model, sp) -> (loss, term means)``: ``make_gain_loss`` of
    ``to_gains(raw, template, param_model)``, the tuner's objective for one vehicle.

    ``param_model`` is the vehicle whose mass and inertia set the bounds of the parameterization
    (default: the controller's ``model``); the tuner passes the nominal vehicle so that one set
    of reals is one set of gains at every training point.
    """
    gain_loss = make_gain_loss(plant, mode, scenario, window_steps, n_windows, weights, checkpoint, start_steps)

    def loss(raw: TunableParams, template: MCGGains, plant_params, model: VehicleParams, sp):
        return gain_loss(to_gains(raw, template, model if param_model is None else param_model), plant_params,
                         model, sp)

    return loss


def global_norm(tree) -> jnp.ndarray:
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in jax.tree_util.tree_leaves(tree)))
