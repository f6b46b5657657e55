"""The analytic 10-DOF model against MuJoCo (float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.model import dynamics as dyn
from mjx_quadarm.checks import validation as V
from mjx_quadarm.plant.measurement import measure
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.plant.mjx_plant import BuiltinPlant

pytestmark = pytest.mark.numbers  # .ci/run reruns these under --xla_cpu_max_isa=SSE4_2


def test_mass_matrix_and_gravity_match_mujoco():
    mass, grav = V.check_mass_and_gravity(n=20)
    assert mass.figure <= 1e-6, mass
    assert grav.figure <= 1e-6, grav


def test_mass_matrix_check_detects_a_wrong_model():
    v = nominal_params().vehicle
    mass, grav = V.check_mass_and_gravity(n=3, model_vehicle=v._replace(m2=1.01 * v.m2))
    assert not mass.passed and not grav.passed


@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
def test_trajectory_matches_mujoco_rigid_plant():
    c = V.check_trajectory(duration=2.0)
    assert c.passed, c


def test_skew_symmetry_and_energy():
    skew = V.check_skew_symmetry()
    assert skew.figure <= 1e-8, skew
    energy = V.check_energy()
    assert energy.figure <= 1e-6, energy


def test_forward_dynamics_matches_mujoco_acceleration(x64):
    """``qacc = J q_ddot + J_dot q_dot`` with MuJoCo C forward dynamics under an input."""
    import mujoco

    p = nominal_params()
    plant = BuiltinPlant("rigid", p)
    A_inv = jnp.linalg.inv(V.actuators.allocation_matrix(p.actuator))
    q_all, qd_all = V.random_states(5, seed=7)
    for q, qd in zip(jnp.asarray(q_all), jnp.asarray(qd_all)):
        u = jnp.array([21.0, 0.01, -0.02, 0.005, 0.01, -0.01])
        qpos, qvel = plant.q10_to_mj(p, q, qd)
        d = mujoco.MjData(plant.mj_model)
        d.qpos[:], d.qvel[:] = np.asarray(qpos), np.asarray(qvel)
        d.ctrl[:] = np.asarray(jnp.concatenate([A_inv @ u[:4], u[4:]]))
        mujoco.mj_forward(plant.mj_model, d)
        qdd = dyn.forward_dynamics(p.vehicle, q, qd, u)
        J = plant.velocity_jacobian(p, q)
        J_dot_qd = jax.jvp(lambda qq: plant.velocity_jacobian(p, qq) @ qd, (q,), (qd,))[1]
        # tolerance: the rigid plant's point payload carries a 1e-10 kg m^2 inertia for MuJoCo
        np.testing.assert_allclose(J @ qdd + J_dot_qd, d.qacc, rtol=1e-6, atol=1e-6 * np.abs(d.qacc).max())


@pytest.mark.parametrize("kind", ["rigid", "tendon"])
def test_measurement_inverts_state_map(kind, x64):
    p = nominal_params()
    plant = BuiltinPlant(kind, p)
    q_all, qd_all = V.random_states(10, seed=8)
    for q, qd in zip(jnp.asarray(q_all), jnp.asarray(qd_all)):
        qpos, qvel = plant.q10_to_mj(p, q, qd)
        qm, qdm = measure(kind, p.vehicle, qpos, qvel)
        np.testing.assert_allclose(qm, q, atol=1e-10)
        np.testing.assert_allclose(qdm, qd, atol=1e-10)


def test_block_partition_and_input_matrix(x64):
    v = nominal_params().vehicle
    q, qd = (jnp.asarray(a[0]) for a in V.random_states(1, seed=9))
    t = dyn.mcg_terms(v, q, qd)
    assert t.M_aa.shape == (8, 8) and t.M_au.shape == (8, 2) and t.M_ua.shape == (2, 8) and t.M_uu.shape == (2, 2)
    np.testing.assert_allclose(t.M_ua, t.M_au.T, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(np.asarray(t.M)) > 0)
    assert np.linalg.matrix_rank(np.asarray(t.B)) == 6
    np.testing.assert_allclose(t.B[8:], 0.0)
