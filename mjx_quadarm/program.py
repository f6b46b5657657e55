"""The sweep's traced program: one per plant, serving every row of a sweep (SPEC 8).

Every row is data (``loop.Row`` plus the grid point, seed and model factors: ``RowInputs``), so
rows of any scenario, law, swing mode, estimator, gains and horizon share one compiled program.
The program advances a batch by one *segment* of ``SEGMENT_STEPS`` steps (a ``lax.scan``); the
engine calls it until the batch's longest row has ended, so a chunk costs only its own longest
horizon and one program serves every horizon. The first call (``k0 == 0``) starts every vehicle
(a ``lax.cond`` on the unbatched step counter, not a per-row select). On GPUs the carry's
buffers are donated from call to call.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import estimation
from . import montecarlo as mcarlo
from . import trajectories as traj
from .controllers import LAWS, gains_by_law, law_of, mode_index
from .loop import Carry, Extras, Loop, Row
from .params import PlantParams, nominal_params, scale_vehicle

SEGMENT_STEPS = 1000  # steps per program call (1 s at 1 kHz)


class RowInputs(NamedTuple):
    """The per-rollout leaves a batch holds (leading axis: rollouts)."""

    seed: np.ndarray  # int32, the Monte-Carlo vehicle
    m_p: np.ndarray  # [kg], the grid point (the controller's model; the truth is perturbed around it)
    l_p: np.ndarray  # [m]
    model_factors: np.ndarray  # (13,) the controller's masses and inertias relative to the nominal (sysid)
    row: Row


class MonteCarlo(NamedTuple):
    """The sweep's Monte-Carlo model, an argument of the program (so specs that differ only in
    these numbers share it): base seed (int32), perturbation, sensor noise and gust."""

    base_seed: np.ndarray
    perturbation: mcarlo.Perturbation
    noise: mcarlo.SensorNoise
    gust: mcarlo.Gust


def monte_carlo(spec) -> MonteCarlo:
    f32 = lambda t: jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), t)  # noqa: E731
    return MonteCarlo(np.int32(spec.base_seed), f32(spec.perturbation), f32(spec.noise), f32(spec.gust))


class Output(NamedTuple):
    carry: Carry
    true: object  # VehicleParams of the perturbed truth
    gust_draw: mcarlo.GustDraw


def row_inputs(rows, tuned_gains=None, sysid_models=None, variant_gains=None) -> RowInputs:
    """The inputs of a table of rows (``spec.expand``'s columns), any mix of controllers and scenarios.

    ``tuned`` rows (any variant of ``controllers.VARIANTS``) get ``tuned_gains``
    (or ``variant_gains[name]``); the others their law's defaults at their ``k_coup``.
    """
    from .spec import SpecError

    variant_gains = dict(variant_gains or {})
    if tuned_gains is not None:
        variant_gains.setdefault("tuned", tuned_gains)
    n = len(rows)
    f32 = lambda c: rows[c].to_numpy(np.float32)  # noqa: E731
    gains, laws, modes = [], np.zeros(n, np.int32), np.zeros(n, np.int32)
    cache: dict = {}
    for i, (c, m, k) in enumerate(zip(rows["controller"], rows["mode"], rows["k_coup"])):
        law = law_of(c)
        key = (c, float(k))
        if key not in cache:
            own = None
            if c != law.name:
                if c not in variant_gains:
                    raise SpecError(f"controller: {c!r} rows need tuned gains ([tune] or sweep.gains)")
                own = variant_gains[c]
            cache[key] = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), gains_by_law(c, float(k), own))
        gains.append(cache[key])
        laws[i], modes[i] = LAWS.index(law.name), mode_index(m)
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *gains)
    factors = np.ones((n, 13), np.float32)
    if "model" in rows:
        for i, (s, m) in enumerate(zip(rows["seed"], rows["model"])):
            if m != "nominal":
                if sysid_models is None:
                    raise SpecError(f"model: {m!r} rows need sweep.sysid")
                try:
                    factors[i] = sysid_models.model_factors(int(s), m)
                except ValueError as e:
                    raise SpecError(f"model: {e}") from None
    rls = (rows["estimator"] == "rls").to_numpy() if "estimator" in rows else np.zeros(n, bool)
    scen = np.asarray([traj.SCENARIOS.index(s) for s in rows["scenario"]], np.int32)
    row = Row(laws, modes, rls, scen, traj.ScenarioParams(f32("speed"), f32("accel")), stacked,
              rows["n_steps"].to_numpy(np.int32))
    return RowInputs(rows["seed"].to_numpy(np.int32), f32("m_p"), f32("l_p"), factors, row)


class Program:
    """The compiled-once sweep program of one plant and Monte-Carlo model (see the module docstring)."""

    def __init__(self, plant, noise_on: bool, gust_on: bool, segment_steps: int = SEGMENT_STEPS, unroll: int = 1):
        self.plant, self.segment_steps, self.unroll = plant, int(segment_steps), int(unroll)
        self.loop = Loop(plant, noise=noise_on, gusts=gust_on)
        f32 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
        nominal = nominal_params()
        self.act, self.base = f32(nominal.actuator), f32(nominal.vehicle)
        self.rls = estimation.cast(estimation.RLSParams(), jnp.float32)

    def vehicle(self, mc: MonteCarlo, inp: RowInputs):
        """``(plant params, controller model, extras, Monte-Carlo vehicle)`` of one row."""
        nominal_v = self.base._replace(mp=inp.m_p, lp=inp.l_p)  # the grid point's nominal vehicle
        v = mcarlo.vehicle_for(mc.base_seed, inp.seed, nominal_v, mc.perturbation, mc.gust)
        model = scale_vehicle(nominal_v, inp.model_factors)  # the controller's model (nominal: factors 1)
        extras = Extras(v.keys.noise, mc.noise, mc.gust, v.gust_draw, self.rls)
        return PlantParams(v.true, self.act), model, extras, v

    def _init_one(self, mc: MonteCarlo, inp: RowInputs) -> Carry:
        pp, _, extras, _ = self.vehicle(mc, inp)
        return self.loop.init(pp, inp.row, extras, jnp.float32)

    def _segment_one(self, mc: MonteCarlo, inp: RowInputs, carry: Carry, k0) -> Output:
        pp, model, extras, v = self.vehicle(mc, inp)
        carry, _ = self.loop.run(pp, model, inp.row, extras, self.segment_steps, k0=k0, carry=carry,
                                 unroll=self.unroll)
        return Output(carry, v.true, v.gust_draw)

    def __call__(self, mc: MonteCarlo, inp: RowInputs, carry: Carry, k0) -> Output:
        """Advance the batch ``inp`` from ``carry`` at step ``k0`` by one segment (``k0 == 0``: from the start)."""
        carry = jax.lax.cond(k0 == 0, lambda: jax.vmap(self._init_one, in_axes=(None, 0))(mc, inp), lambda: carry)
        return jax.vmap(self._segment_one, in_axes=(None, 0, 0, None))(mc, inp, carry, k0)

    def carry_shape(self, mc, inp_shape) -> Carry:
        return jax.eval_shape(jax.vmap(self._init_one, in_axes=(None, 0)), mc, inp_shape)
