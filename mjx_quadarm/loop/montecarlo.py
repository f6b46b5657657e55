"""The Monte-Carlo model of a sweep: perturbed true plant parameters, sensor noise, wind gusts.

Everything here is a pure JAX function of one vehicle and an explicit PRNG key; the sweep engine
``vmap``s it. Keys are derived from the sweep's base seed and the row's seed index only
(``row_keys``), so a seed gets the same draws at every grid point, controller and experiment
(common random numbers: controllers are compared on the same perturbed vehicles), and a row's
draws never depend on which other rows share its batch.

- ``perturb``: the true plant's masses (``m0, m1, m2, mp``) times ``1 + sigma_mass * e``, the nine
  principal inertias times ``1 + sigma_inertia * e``, the cable length times
  ``1 + sigma_length * e``, with ``e`` standard normal truncated at +-3 (so a 5 % sigma can never
  make a mass negative). The controller keeps the nominal model of the grid point.
- ``noise_vector``: additive white Gaussian measurement noise on the 10-DOF ``(q, q_dot)`` the
  controller sees (metrics always use the true state).
- ``gust_force``: one ``1 - cos`` gust per rollout, a horizontal world-frame force on the UAV of
  peak ``force_n`` and length ``duration_s``, its start uniform in ``[t_min, t_max]`` and its
  heading uniform in ``[0, 2 pi)``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_quadarm.model.params import VehicleParams

TRUNCATE = 3.0  # standard deviations


class Perturbation(NamedTuple):
    """Relative standard deviations of the true plant parameters [-] (issue: 5 %, 10 %, 1 %)."""

    sigma_mass: float = 0.05
    sigma_inertia: float = 0.10
    sigma_length: float = 0.01


class SensorNoise(NamedTuple):
    """Standard deviations of additive measurement noise, per sample (SI units).

    position_m, velocity_m_s: UAV position and world velocity; attitude_rad, rate_rad_s: ZYX Euler
    angles and their rates; encoder_rad, encoder_rate_rad_s: arm joints; swing_rad,
    swing_rate_rad_s: the two world swing angles of the cable.
    """

    position_m: float = 0.0
    velocity_m_s: float = 0.0
    attitude_rad: float = 0.0
    rate_rad_s: float = 0.0
    encoder_rad: float = 0.0
    encoder_rate_rad_s: float = 0.0
    swing_rad: float = 0.0
    swing_rate_rad_s: float = 0.0


class Gust(NamedTuple):
    """One ``1 - cos`` horizontal gust on the UAV: peak force [N], length [s], start window [s]."""

    force_n: float = 0.0
    duration_s: float = 2.0
    t_min: float = 4.0
    t_max: float = 10.0


class RowKeys(NamedTuple):
    perturb: jax.Array
    noise: jax.Array
    gust: jax.Array


def row_keys(base_seed, seed) -> RowKeys:
    """Independent keys for one rollout, from the sweep's base seed and the row's seed index."""
    key = jax.random.fold_in(jax.random.PRNGKey(base_seed), seed)
    return RowKeys(*(jax.random.fold_in(key, i) for i in range(3)))


def _factor(key, sigma, shape=(), dtype=jnp.float32):
    e = jax.random.truncated_normal(key, -TRUNCATE, TRUNCATE, shape, dtype)
    return 1.0 + sigma * e


def perturb(key, v: VehicleParams, p: Perturbation) -> VehicleParams:
    """The true vehicle of one Monte-Carlo draw around ``v`` (see the module docstring)."""
    km, ki, kl = jax.random.split(key, 3)
    dtype = jnp.asarray(v.mp).dtype if jnp.issubdtype(jnp.asarray(v.mp).dtype, jnp.floating) else jnp.float32
    fm = _factor(km, p.sigma_mass, (4,), dtype)
    fi = _factor(ki, p.sigma_inertia, (3, 3), dtype)
    fl = _factor(kl, p.sigma_length, (), dtype)
    return v._replace(m0=v.m0 * fm[0], m1=v.m1 * fm[1], m2=v.m2 * fm[2], mp=v.mp * fm[3], lp=v.lp * fl,
                      I0=v.I0 * fi[0], I1=v.I1 * fi[1], I2=v.I2 * fi[2])


def noise_sigmas(n: SensorNoise):
    """Per-component standard deviations of ``(q, q_dot)``, shape (20,)."""
    def rep(x, k):
        return jnp.full((k,), x, jnp.float32) if jnp.ndim(x) == 0 else jnp.broadcast_to(x, (k,))

    q = jnp.concatenate([rep(n.position_m, 3), rep(n.attitude_rad, 3), rep(n.encoder_rad, 2), rep(n.swing_rad, 2)])
    qd = jnp.concatenate([rep(n.velocity_m_s, 3), rep(n.rate_rad_s, 3), rep(n.encoder_rate_rad_s, 2),
                          rep(n.swing_rate_rad_s, 2)])
    return jnp.concatenate([q, qd])


def noise_vector(key, step, n: SensorNoise, dtype=jnp.float32):
    """The noise added at time step ``step`` (a fresh draw per step from ``fold_in(key, step)``)."""
    e = jax.random.normal(jax.random.fold_in(key, step), (20,), dtype)
    return e * noise_sigmas(n).astype(dtype)


class GustDraw(NamedTuple):
    t_start: jax.Array  # [s]
    heading: jax.Array  # [rad], direction of the force in the horizontal plane


def draw_gust(key, g: Gust, dtype=jnp.float32) -> GustDraw:
    kt, kh = jax.random.split(key)
    t0 = g.t_min + (g.t_max - g.t_min) * jax.random.uniform(kt, (), dtype)
    return GustDraw(t0, 2 * jnp.pi * jax.random.uniform(kh, (), dtype))


def gust_force(g: Gust, d: GustDraw, t):
    """World-frame force on the UAV [N] at time ``t`` [s], shape (3,)."""
    s = (t - d.t_start) / g.duration_s
    on = (s >= 0) & (s <= 1)
    mag = jnp.where(on, 0.5 * g.force_n * (1 - jnp.cos(2 * jnp.pi * s)), 0.0)
    return mag * jnp.stack([jnp.cos(d.heading), jnp.sin(d.heading), jnp.zeros_like(d.heading)])


class Vehicle(NamedTuple):
    """One Monte-Carlo vehicle: its true parameters, its keys and its gust draw."""

    true: VehicleParams
    keys: RowKeys
    gust_draw: GustDraw


def vehicle_for(base_seed, seed, nominal: VehicleParams, p: Perturbation, g: Gust) -> Vehicle:
    """The Monte-Carlo vehicle ``seed`` of a sweep (or tuning set) with base seed ``base_seed``
    around the grid point's ``nominal`` vehicle: the one place every caller draws it from."""
    keys = row_keys(base_seed, seed)
    return Vehicle(perturb(keys.perturb, nominal, p), keys, draw_gust(keys.gust, g))
