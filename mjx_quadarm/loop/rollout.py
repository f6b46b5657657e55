"""Whole rollouts of one vehicle on the closed loop of ``closed_loop.Loop`` (the loop itself lives there).

``make_rollout`` fixes a controller, mode, scenario and number of steps for callers that fly one
structure (single runs, tests): it builds the ``closed_loop.Row`` once and returns a pure function of
``(plant_params, model, gains, scenario_params, extras)``, which a caller may ``vmap``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_quadarm.control import estimation as est
from mjx_quadarm.control.laws import AttitudeFF, LAWS, law_of, mode_index
from mjx_quadarm.loop import metrics, montecarlo as mcarlo, scenarios as traj
from mjx_quadarm.loop.closed_loop import (Extras, Loop, Row, Sample, attitude_feedforward as _feedforward, initial_q,
                                          n_steps_for, sample_observer)
from mjx_quadarm.model.params import PlantParams, VehicleParams
from mjx_quadarm.plant.interface import Plant

__all__ = ["ESTIMATORS", "RolloutExtras", "Sample", "attitude_feedforward", "default_extras", "index_tree",
           "initial_q", "make_rollout", "n_steps_for", "run_batch", "stack_trees"]

ESTIMATORS = ("none", "rls")


class RolloutExtras(NamedTuple):
    """Per-rollout inputs beyond the physics (``closed_loop.Extras`` plus the active step count)."""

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


def attitude_feedforward(scenario: traj.Scenario | str, sp: traj.ScenarioParams, model: VehicleParams, t,
                         enabled: bool = True) -> AttitudeFF:
    """Desired body rate and its derivative of the attitude the reference acceleration demands (mcg)."""
    if not enabled:
        z = jnp.zeros(3, jnp.asarray(t).dtype)
        return AttitudeFF(z, z)
    return _feedforward(lambda tt: traj.reference(scenario, sp, tt), model, t)


def make_rollout(plant: Plant, controller: str, mode: str, scenario: str, n_steps: int,
                 record_every: int | None = None, noise: bool = False, gusts: bool = False,
                 estimator: str = "none"):
    """Build ``rollout(plant_params, model, gains, sp, extras=None) -> (MetricsCarry, samples | None)``.

    ``record_every``: record a ``closed_loop.Sample`` every that many steps (``None``: no time series).
    ``noise``, ``gusts``: compile in sensor noise and the wind gust of ``extras``
    (``RolloutExtras``; without it every step is active and there is neither).
    ``estimator="rls"``: the payload-mass RLS feeds the controller's model (certainty equivalence).
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"estimator: unknown estimator {estimator!r}; choose from {', '.join(ESTIMATORS)}")
    law = law_of(controller)
    law_i, mode_i, scen_i = LAWS.index(law.name), mode_index(mode), traj.SCENARIOS.index(scenario)
    if record_every is not None and n_steps % record_every:
        raise ValueError(f"record_every={record_every} must divide n_steps={n_steps}")
    loop = Loop(plant, noise=noise, gusts=gusts)

    def rollout(plant_params: PlantParams, model: VehicleParams, gains, sp: traj.ScenarioParams,
                extras: RolloutExtras | None = None):
        if extras is None:
            if noise or gusts:
                raise ValueError("noise and gusts need RolloutExtras")
            extras = default_extras(n_steps)
        others = {lw.name: lw.default_gains(0.0) for lw in LAWS.entries() if lw.name != law.name}
        g = jax.tree_util.tree_map(jnp.asarray, {**others, law.name: gains})
        row = Row(law_i, mode_i, estimator == "rls", scen_i, sp, g,  # Python ints: this structure only
                  jnp.asarray(extras.n_active, jnp.int32))
        ex = Extras(extras.noise_key, extras.noise, extras.gust, extras.gust_draw, extras.rls)
        observe = None if record_every is None else sample_observer(plant, plant_params)
        carry, samples = loop.run(plant_params, model, row, ex, n_steps, observe=observe, every=record_every or 1)
        return carry.metrics, samples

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
    if n_steps is None:
        n_steps = max(n_steps_for(traj.horizon(scenario, sp), float(pp.actuator.dt))
                      for sp, pp in zip(scenario_params, plant_params))
    roll = make_rollout(plant, controller, mode, scenario, n_steps)
    batched = jax.jit(jax.vmap(lambda pp, m, g, sp: roll(pp, m, g, sp)[0]))
    mc = batched(stack_trees(plant_params), stack_trees(models), stack_trees(gains), stack_trees(scenario_params))
    mc = jax.device_get(mc)
    return [metrics.finalize(scenario, index_tree(mc, i), traj.window(scenario, sp), float(pp.actuator.dt))
            for i, (sp, pp) in enumerate(zip(scenario_params, plant_params))]
