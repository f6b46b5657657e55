"""Closed-loop rollout of one vehicle: measure -> reference -> controller -> plant, in ``lax.scan``.

``make_rollout`` fixes everything structural (plant, controller and mode, scenario, number of
steps, whether to record a time series); the returned function is pure in its pytree
arguments ``(plant_params, model, gains, scenario_params)``, so the sweep engine can ``vmap``
it over any of their leaves.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import estimation as est
from . import metrics
from . import montecarlo as mcarlo
from . import trajectories as traj
from .actuators import applied_input
from .attitude import desired_rotation, feedforward_rates
from .controllers import AttitudeFF, ControllerName, make_controller
from .measurement import cable_length, payload_position
from .params import PlantParams, VehicleParams
from .plant import Plant


class Sample(NamedTuple):
    """One recorded time-series sample (world frame, SI units)."""

    t: jnp.ndarray
    q: jnp.ndarray  # measured 10-DOF state
    qd: jnp.ndarray
    p_ref: jnp.ndarray
    p_payload: jnp.ndarray
    u: jnp.ndarray  # controller command
    tau_joint: jnp.ndarray  # applied (lagged) arm torques
    omega_rotor: jnp.ndarray
    cable_length: jnp.ndarray
    shaping: jnp.ndarray
    mp_hat: jnp.ndarray  # the estimator's payload mass [kg] (the model's m_p without one)


class RolloutExtras(NamedTuple):
    """Per-rollout inputs beyond the physics, each a pytree leaf the engine batches.

    n_active: steps that count (<= the compiled ``n_steps``); later steps freeze state and metrics,
      so rollouts of different horizons share one compiled scan.
    noise_key, noise: sensor-noise key and standard deviations (``montecarlo.SensorNoise``).
    gust, gust_draw: the gust's shape and this rollout's start time and heading.
    rls: the payload-mass estimator's settings (used when the rollout is built with ``estimator="rls"``).
    """

    n_active: jnp.ndarray
    noise_key: jnp.ndarray
    noise: mcarlo.SensorNoise
    gust: mcarlo.Gust
    gust_draw: mcarlo.GustDraw
    rls: est.RLSParams = est.RLSParams()


def default_extras(n_steps: int, dtype=jnp.float32) -> RolloutExtras:
    """No noise, no gust, every step active, the paper's RLS settings."""
    z = jnp.zeros((), dtype)
    return RolloutExtras(jnp.asarray(n_steps, jnp.int32), jax.random.PRNGKey(0),
                         mcarlo.SensorNoise(*([z] * len(mcarlo.SensorNoise._fields))),
                         mcarlo.Gust(z, z + 1, z, z), mcarlo.GustDraw(z, z), est.cast(est.RLSParams(), dtype))


def n_steps_for(horizon_s: float, dt: float) -> int:
    return int(math.ceil(round(horizon_s / dt, 6)))


def initial_q(dtype=jnp.float32):
    """Every scenario starts hovering at ``[0, 0.5, 0.98]`` with arm and cable vertical."""
    return jnp.zeros(10, dtype).at[0:3].set(jnp.asarray(traj.P_INITIAL, dtype))


def attitude_feedforward(scenario: traj.Scenario, sp: traj.ScenarioParams, model: VehicleParams, t,
                         enabled: bool = True) -> AttitudeFF:
    """Desired body rate and its derivative of the attitude the reference acceleration demands (mcg)."""
    dtype = jnp.asarray(t).dtype
    if not enabled:
        z = jnp.zeros(3, dtype)
        return AttitudeFF(z, z)
    g_vec = model.g * jnp.array([0.0, 0.0, 1.0], dtype)

    def R_d_of_t(tt):
        r = traj.reference(scenario, sp, tt)
        return desired_rotation(r.a + g_vec, r.yaw)

    return AttitudeFF(*feedforward_rates(R_d_of_t, t))


ESTIMATORS = ("none", "rls")


def make_rollout(plant: Plant, controller: str, mode: str, scenario: str, n_steps: int,
                 record_every: int | None = None, noise: bool = False, gusts: bool = False,
                 estimator: str = "none"):
    """Build ``rollout(plant_params, model, gains, sp, extras=None) -> (MetricsCarry, samples | None)``.

    ``record_every``: record a ``Sample`` every that many steps (``None``: no time series).
    ``noise``, ``gusts``: compile in sensor noise and the wind gust of ``extras``
    (``RolloutExtras``; without it every step is active and there is neither).
    ``estimator="rls"``: the payload-mass RLS of ``estimation`` runs on the measurements, and the
    controller's model uses its estimate (certainty equivalence: thrust and ``M``); the
    estimate is recorded and its metrics accumulated.
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator: unknown estimator {estimator!r}; choose from {', '.join(ESTIMATORS)}")
    rls = estimator == "rls"
    scenario = traj.Scenario(scenario)
    control = make_controller(controller, mode)
    needs_ff = ControllerName(controller).law is ControllerName.MCG
    if record_every is not None and n_steps % record_every:
        raise ValueError(f"record_every={record_every} must divide n_steps={n_steps}")

    def rollout(plant_params: PlantParams, model: VehicleParams, gains, sp: traj.ScenarioParams,
                extras: RolloutExtras | None = None):
        if extras is None:
            if noise or gusts:
                raise ValueError("noise and gusts need RolloutExtras")
            extras = default_extras(n_steps)
        act = plant_params.actuator
        dtype = jnp.zeros(()).dtype  # float32 unless the caller enabled x64
        window = tuple(jnp.asarray(w, dtype) for w in traj.window(scenario, sp))
        lp_true = plant_params.vehicle.lp

        def attitude_ff(t):
            return attitude_feedforward(scenario, sp, model, t, needs_ff)

        def step(carry, k):
            state, mc, e = carry
            t = k.astype(dtype) * act.dt
            active = k < extras.n_active
            q, qd = plant.measure(plant_params, state)
            ref = traj.reference(scenario, sp, t)
            q_meas, qd_meas = q, qd
            if noise:
                n = mcarlo.noise_vector(extras.noise_key, k, extras.noise, dtype)
                q_meas, qd_meas = q + n[:10], qd + n[10:]
            ctrl_model = model
            if rls:
                e = est.update(extras.rls, e, model, q_meas, qd_meas, act.dt)
                ctrl_model = model._replace(mp=e.m_hat)
            u, info = control(gains, ctrl_model, act, ref, attitude_ff(t), q_meas, qd_meas)
            length = cable_length(plant.kind, plant_params.vehicle, state.data.qpos)
            mc_new = metrics.update(scenario, mc, t, window, q, qd, ref.p, length, lp_true)
            if rls:
                mc_new = metrics.update_estimate(mc_new, t, e.m_hat, plant_params.vehicle.mp)
            mc = jax.tree_util.tree_map(lambda a, b: jnp.where(active, a, b), mc_new, mc)
            f_ext = mcarlo.gust_force(extras.gust, extras.gust_draw, t) if gusts else None
            new_state = plant.step(plant_params, state, u, f_ext)
            if rls:
                e = est.applied(e, applied_input(act, new_state.omega_rotor, new_state.tau_joint))
            freeze = mc.diverged | ~active
            new_state = jax.tree_util.tree_map(lambda a, b: jnp.where(freeze, a, b), state, new_state)
            sample = Sample(t, q, qd, ref.p, payload_position(plant.kind, plant_params.vehicle, state.data.qpos),
                            u, state.tau_joint, state.omega_rotor, length, info.shaping, ctrl_model.mp)
            return (new_state, mc, e), sample

        state0 = plant.init(plant_params, initial_q(dtype))
        q0, qd0 = plant.measure(plant_params, state0)
        e0 = est.init(extras.rls, q0, qd0) if rls else None
        carry = (state0, metrics.init(dtype), e0)
        if record_every is None:
            (_, mc, _), _ = jax.lax.scan(lambda c, k: (step(c, k)[0], None), carry, jnp.arange(n_steps))
            return mc, None

        def chunk(c, k0):
            c, samples = jax.lax.scan(step, c, k0 + jnp.arange(record_every))
            return c, jax.tree_util.tree_map(lambda x: x[0], samples)

        (_, mc, _), samples = jax.lax.scan(chunk, carry, record_every * jnp.arange(n_steps // record_every))
        return mc, samples

    return rollout


def stack_trees(trees):
    """Stack a list of identically structured pytrees along a new leading axis."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def index_tree(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def run_batch(plant: Plant, controller: str, mode: str, scenario: str, plant_params: list, models: list,
              gains: list, scenario_params: list, n_steps: int | None = None) -> list[dict]:
    """Roll out a batch of vehicles in one ``vmap`` and return one metrics dict per vehicle.

    The lists hold one pytree per vehicle; ``n_steps`` defaults to the longest horizon.
    """
    scenario = traj.Scenario(scenario)
    if n_steps is None:
        n_steps = max(n_steps_for(traj.horizon(scenario, sp), float(pp.actuator.dt))
                      for sp, pp in zip(scenario_params, plant_params))
    roll = make_rollout(plant, controller, mode, scenario, n_steps)
    batched = jax.jit(jax.vmap(lambda pp, m, g, sp: roll(pp, m, g, sp)[0]))
    mc = batched(stack_trees(plant_params), stack_trees(models), stack_trees(gains), stack_trees(scenario_params))
    mc = jax.device_get(mc)
    return [metrics.finalize(scenario, index_tree(mc, i), traj.window(scenario, sp), float(pp.actuator.dt))
            for i, (sp, pp) in enumerate(zip(scenario_params, plant_params))]
