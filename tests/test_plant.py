"""The MJX plants: cable, hover, actuator bounds, batching, example models."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pandas as pd
import pytest

from mjx_quadarm.loop import closed_loop as L
from mjx_quadarm.loop import scenarios as traj
from mjx_quadarm.checks import validation as V
from mjx_quadarm.plant.measurement import payload_position
from mjx_quadarm.plant.mjcf import MJCFKind, build_mjcf, compile_model, example_path
from mjx_quadarm.model.params import PlantParams, nominal_params
from mjx_quadarm.plant.mjx_plant import TENDON_SOLVER, BuiltinPlant
from mjx_quadarm.sweep.program import row_inputs


def test_tendon_hanging_at_rest():
    tension, stretch = V.check_tendon_at_rest()
    assert tension.figure <= 0.01, tension
    assert stretch.figure <= 1e-3, stretch


@pytest.mark.slow  # quadarm validate runs the same check; CI's budget
def test_slack_cable_pushes_nothing():
    force, fall = V.check_tendon_slack()
    assert force.passed, force
    assert fall.passed, fall


@pytest.mark.slow  # quadarm validate runs the same check; CI's budget
def test_hover_rotor_speeds_hold_rigid_plant():
    c = V.check_hover(duration=5.0)
    assert c.figure <= 1e-3, c


def test_thrust_and_torque_clipping():
    for c in V.check_thrust_clipping():
        assert c.passed, c


@pytest.mark.slow  # quadarm validate runs the same check, and test_sweep's sweep rows equal single runs; CI's budget
def test_batched_equals_looped():
    batched, looped = V.batched_and_looped()
    np.testing.assert_allclose(batched, looped, atol=1e-5)
    # the 8 plants really differ (the batch axis reaches the model fields)
    assert np.ptp(batched[:, 11]) > 0.1


def test_example_models_are_current_and_compile():
    """The checked-in examples are MuJoCo's own text of the plants' specs (``mjcf.build_spec``,
    written by ``MjSpec.to_xml`` to six significant digits) and compile to the plants' models to
    those digits."""
    p = nominal_params()
    for kind in MJCFKind:
        path = example_path(kind)
        assert path.read_text() == build_mjcf(kind, p.vehicle, p.actuator), \
            f"regenerate {path}: python -m mjx_quadarm.plant.mjcf"
        m = mujoco.MjModel.from_xml_path(str(path))
        assert m.nu == 6
        assert m.ntendon == (1 if kind is MJCFKind.TENDON else 0)
        ref = compile_model(kind, p.vehicle, p.actuator)
        for name in ("body_mass", "body_inertia", "body_pos", "body_ipos", "site_pos", "jnt_range", "actuator_gear",
                     "actuator_ctrlrange", "tendon_range", "dof_armature"):
            np.testing.assert_allclose(getattr(m, name), getattr(ref, name), rtol=1e-5, atol=1e-9, err_msg=name)
        assert (m.opt.integrator, m.opt.timestep, m.opt.disableflags) == \
            (ref.opt.integrator, ref.opt.timestep, ref.opt.disableflags)


@pytest.mark.slow  # two sweep programs of 24 rows, 10 s each: about 4 min on 2 cores
def test_tendon_solver_default_tracks_mujocos_default_solver():
    """The tendon plant's solver (iterations 1, ls_iterations 4) against MuJoCo's default (100, 50):
    every paper scenario, pd and mcg/coop at three (m_p, l_p) points, the first 10 s: the payload
    within 1 cm of the default's trajectory and the stretch under 1 % of l_p (docs/model.md)."""
    n = 10000
    base = [{"m_p": mp, "l_p": lp, "speed": float(traj.make_params(s, 1.5 if s == "figure8" else None).speed),
             "accel": float(traj.make_params(s, 1.5 if s == "figure8" else None).accel), "controller": c, "mode": m,
             "scenario": s, "k_coup": 1.0, "estimator": "none", "n_steps": n, "seed": 0}
            for s in ("step", "figure8", "square", "accel_brake") for c, m in (("pd", "none"), ("mcg", "coop"))
            for mp, lp in ((0.10, 0.50), (0.50, 2.00), (0.24, 1.15))]
    inp = row_inputs(pd.DataFrame(base))
    p = nominal_params()
    f32 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
    act, v0 = f32(p.actuator), f32(p.vehicle)

    def flown(plant):
        loop = L.Loop(plant)

        def one(mp, lp, row):
            v = v0._replace(mp=mp, lp=lp)
            obs = lambda view: (payload_position(plant.kind, v, view.state.data.qpos), view.cable_length)  # noqa
            return loop.run(PlantParams(v, act), v, row, L.default_extras(), n, observe=obs, every=10)[1]

        args = (jnp.asarray(inp.m_p), jnp.asarray(inp.l_p), jax.tree_util.tree_map(jnp.asarray, inp.row))
        return (np.asarray(x) for x in jax.jit(jax.vmap(one))(*args))

    assert TENDON_SOLVER == (1, 4) and BuiltinPlant("tendon").mj_model.opt.iterations == 1
    pay_ref, _ = flown(BuiltinPlant("tendon", solver_iterations=100, ls_iterations=50))
    pay, length = flown(BuiltinPlant("tendon"))
    dev = np.linalg.norm(pay - pay_ref, axis=-1).max(axis=1)
    stretch = ((length - np.asarray(inp.l_p)[:, None]) / np.asarray(inp.l_p)[:, None]).max(axis=1)
    assert np.isfinite(pay).all() and dev.max() < 0.01, dev
    assert stretch.max() < 0.01, stretch
