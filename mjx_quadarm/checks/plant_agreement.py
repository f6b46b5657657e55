"""The model plant against the rigid MJX plant in closed loop: every scenario, pd and mcg/coop, 10 s.

Both plants fly the same closed loop (``loop.closed_loop.Loop``) from the same start, with the same
laws, gains and references; the eight rows (4 scenarios x 2 laws) are batch data of one program
per plant. Recorded every 10 ms: the 10-DOF state and the payload's world position. The rigid
plant integrates MuJoCo's quaternion and hinge coordinates with MuJoCo's RK4, the model plant
its Euler and world swing angles with classical RK4, so their trajectories differ by the
integrators' truncation (and float rounding), which closed-loop feedback keeps bounded.
``quadarm validate`` (``model_plant``) and ``tests/test_model_plant.py`` use it.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjx_quadarm.control.laws import LAWS, gains_by_law, law_of, mode_index
from mjx_quadarm.loop import scenarios as traj
from mjx_quadarm.loop.closed_loop import Extras, Loop, Row
from mjx_quadarm.loop.rollout import default_extras, stack_trees
from mjx_quadarm.model.params import PlantParams, nominal_params
from mjx_quadarm.plant.registry import make_plant

CASES = tuple((s, c, m) for s in traj.SCENARIOS for c, m in (("pd", "none"), ("mcg", "coop")))
SPEEDS = {"figure8": 1.5, "accel_brake": 3.0}  # the paper's settings; the others keep their defaults


class Agreement(NamedTuple):
    """Largest differences over the rows and the recorded samples (model minus rigid)."""

    payload_m: float  # world payload position [m]
    position_m: float  # UAV position [m]
    angles_rad: float  # attitude, arm and swing angles [rad]
    per_case: dict  # (scenario, controller/mode) -> payload difference [m]


def _rows(dtype):
    rows = []
    for scenario, controller, mode in CASES:
        sp = traj.make_params(scenario, SPEEDS.get(scenario))
        gains = gains_by_law(controller, 1.0 if controller == "mcg" else 0.0)
        rows.append(Row(np.int32(LAWS.index(law_of(controller).name)), np.int32(mode_index(mode)), np.bool_(False),
                        np.int32(traj.SCENARIOS.index(scenario)), sp, gains, np.int32(0)))
    return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype) if np.issubdtype(np.asarray(x).dtype, np.floating)
                                  else jnp.asarray(x), stack_trees(rows))


@functools.lru_cache(maxsize=8)
def _program(kind: str, dtype_name: str, n_steps: int, every: int):
    """One jitted program per plant, dtype and length: ``(plant_params, model, rows) -> (q, payload)``."""
    dtype = jnp.dtype(dtype_name)
    plant = make_plant(kind)
    loop = Loop(plant)
    d = default_extras(n_steps, dtype)
    extras = Extras(d.noise_key, d.noise, d.gust, d.gust_draw, d.rls)

    def one(pp, model, r):
        observe = lambda v: (v.q, plant.payload_position(pp, v.state))  # noqa: E731
        _, out = loop.run(pp, model, r, extras, n_steps, observe=observe, every=every)
        return out

    return jax.jit(jax.vmap(one, in_axes=(None, None, 0)))


def trajectories(kind: str, dtype=jnp.float64, duration_s: float = 10.0, model_params: PlantParams | None = None):
    """``(q (8, n, 10), payload (8, n, 3))`` of ``CASES`` on plant ``kind``, sampled every 10 ms.

    ``model_params`` (default: nominal) is the plant's vehicle; the controller always uses the nominal
    one. Under ``jax.enable_x64`` for float64."""
    cast = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), t)  # noqa: E731
    nominal = cast(nominal_params(0.24, 1.15))
    pp = nominal if model_params is None else cast(model_params)
    n_steps = int(round(duration_s / float(nominal.actuator.dt)))
    row = _rows(dtype)._replace(n_active=jnp.full(len(CASES), n_steps, jnp.int32))
    q, payload = _program(kind, jnp.dtype(dtype).name, n_steps, 10)(pp, nominal.vehicle, row)
    return np.asarray(q), np.asarray(payload)


@functools.lru_cache(maxsize=4)
def _nominal_rigid(dtype_name: str, duration_s: float):
    """The nominal rigid plant's ``trajectories``, flown once per dtype and length in a process (a
    check of a changed model plant compares with the same reference); read-only arrays."""
    q, payload = trajectories("rigid", jnp.dtype(dtype_name), duration_s)
    q.flags.writeable = payload.flags.writeable = False
    return q, payload


def agreement(dtype=jnp.float64, duration_s: float = 10.0, model_params: PlantParams | None = None) -> Agreement:
    """The model plant (with ``model_params``, default nominal) against the nominal rigid MJX plant."""
    q_r, p_r = _nominal_rigid(jnp.dtype(dtype).name, float(duration_s))
    q_m, p_m = trajectories("model", dtype, duration_s, model_params)
    dp = np.linalg.norm(p_m - p_r, axis=-1).max(axis=1)
    per_case = {(s, f"{c}/{m}"): float(x) for (s, c, m), x in zip(CASES, dp)}
    return Agreement(float(dp.max()), float(np.abs(q_m[..., 0:3] - q_r[..., 0:3]).max()),
                     float(np.abs(q_m[..., 3:] - q_r[..., 3:]).max()), per_case)
