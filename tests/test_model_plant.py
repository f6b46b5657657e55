"""The 10-DOF model as a plant (plant/model_plant.py): the interface, its physics, and its agreement
with the rigid MJX plant in closed loop (plant_agreement.py), which a planted parameter error fails."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm.checks import validation
from mjx_quadarm.model import dynamics as dyn
from mjx_quadarm.model import kinematics as kin
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.plant import actuators
from mjx_quadarm.plant.model_plant import ModelPlant, ModelState, accelerations
from mjx_quadarm.plant.registry import PLANTS, make_plant

import row_tolerance


def test_registered_beside_the_mjx_plants_with_their_interface():
    assert {"tendon", "rigid", "model"} <= set(PLANTS.names())
    plant = make_plant("model")
    assert isinstance(plant, ModelPlant) and plant.name == "model"
    p = nominal_params(0.3, 0.9)
    q = jnp.asarray(np.r_[1.0, -2.0, 3.0, 0.1, -0.05, 0.3, 0.2, -0.1, 0.05, -0.02], jnp.float32)
    qd = jnp.linspace(-0.3, 0.3, 10, dtype=jnp.float32)
    s = plant.init(p, q, qd)
    assert isinstance(s, ModelState) and plant.compact(s) is s and plant.expand(p, s) is s
    mq, mqd = plant.measure(p, s)
    np.testing.assert_array_equal(mq, q)
    np.testing.assert_array_equal(mqd, qd)
    np.testing.assert_allclose(s.omega_rotor, actuators.hover_omega(p.vehicle, p.actuator), rtol=1e-6)
    assert float(plant.cable_length(p, s)) == pytest.approx(0.9)
    np.testing.assert_allclose(plant.payload_position(p, s), kin.forward_kinematics(p.vehicle, q).p_world_payload)
    with pytest.raises(ValueError, match="RK4"):
        make_plant("model", integrator="Euler")


def test_hover_holds_and_free_motion_keeps_its_energy(x64):
    """At hover thrust the vehicle stays put (1 s); with no thrust or torque (gravity alone, which is
    conservative), from a swinging, turning start, RK4 keeps T + V to 1e-9 of itself over 1 s."""
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), nominal_params())
    plant = make_plant("model")
    s0 = plant.init(p, jnp.zeros(10).at[2].set(3.0))
    thrusts = actuators.rotor_thrusts(p.actuator, s0.omega_rotor)
    hover = jnp.concatenate([thrusts, jnp.zeros(2)])
    run = jax.jit(lambda s, c: jax.lax.scan(lambda x, _: (plant.step_wrench(p, x, c), None), s, None, length=1000)[0])
    s1 = run(s0, hover)
    assert float(jnp.max(jnp.abs(s1.q - s0.q))) < 1e-9
    q0 = jnp.zeros(10).at[8].set(0.4).at[6].set(0.3)
    qd0 = jnp.zeros(10).at[6].set(1.0).at[9].set(0.5)
    s0 = plant.init(p, q0, qd0)
    s1 = run(s0, jnp.zeros(6))
    e0, e1 = (float(dyn.total_energy(p.vehicle, s.q, s.qd)) for s in (s0, s1))
    assert abs(e1 - e0) < 1e-9 * abs(e0)


def test_a_world_force_on_the_uav_is_a_force_on_the_whole_vehicle(x64):
    """The gust enters as ``Q = [f, 0, ...]``: the centre of mass of the whole vehicle accelerates by
    ``f / m_total`` beside gravity (one step from rest, no thrust)."""
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), nominal_params())
    v = p.vehicle
    q = jnp.zeros(10).at[8].set(0.2).at[6].set(0.4)
    f = jnp.array([2.0, -1.0, 0.5])

    def com(qq):
        fk = kin.forward_kinematics(v, qq)
        return (v.m0 * qq[0:3] + v.m1 * fk.p_world_link1_com + v.m2 * fk.p_world_link2_com + v.mp * fk.p_world_payload) \
            / v.m_total

    qdd = accelerations(p, q, jnp.zeros(10), jnp.zeros(6), f)
    a_com = jax.jvp(com, (q,), (qdd,))[1]  # at rest the centre's acceleration is J q_ddot
    np.testing.assert_allclose(a_com, f / v.m_total - jnp.array([0.0, 0.0, v.g]), atol=1e-12)


@pytest.mark.slow  # two float64 programs of the closed loop (about 1.5 min on 2 cores)
def test_the_model_plant_flies_the_rigid_plants_trajectories_and_a_planted_error_fails():
    """Closed loop, 4 scenarios x (pd, mcg/coop), 10 s, float64: within the validate bound (1e-7 m;
    3.5e-9 m measured); the model plant with link 1's mass 2 % off is far outside it."""
    ok = validation.check_model_plant("float64")
    assert ok.passed, ok
    nominal = nominal_params(0.24, 1.15)
    planted = nominal._replace(vehicle=nominal.vehicle._replace(m1=nominal.vehicle.m1 * 1.02))
    bad = validation.check_model_plant("float64", model_params=planted)
    assert not bad.passed and bad.figure > 100 * ok.bound, bad


@pytest.mark.slow  # compiles the sweep program on both plants, and a replay of one row
@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # JAX's warning at imageio's fork-exec of ffmpeg
def test_a_sweep_on_the_model_plant_gives_the_rigid_plants_rows(tmp_path):
    """Perturbed truth, sensor noise and a gust act on the model plant as on the rigid one: a Monte-Carlo
    sweep's rows agree within the float32 spread (row_tolerance), and say which plant they came from.
    A row of it rendered with ``--row`` is flown again to the same metrics."""
    from mjx_quadarm.sweep import engine, spec
    from test_sweep import MC_SPEC

    rows = {}
    for kind in ("rigid", "model"):
        p = tmp_path / f"{kind}.toml"
        p.write_text(MC_SPEC.replace('plant = "tendon"', f'plant = "{kind}"'))
        rows[kind] = engine.sweep(spec.load(p), tmp_path / kind, progress=False).rows
    assert set(rows["model"]["plant"]) == {"model"} and set(rows["rigid"]["plant"]) == {"rigid"}
    assert (rows["model"]["tendon_stretch_max"] == 0).all() and (rows["model"]["slack_fraction"] == 0).all()
    bad = row_tolerance.mismatches(rows["rigid"], rows["model"], ["row"],
                                   row_tolerance.NOT_RESULTS | {"plant", "config_hash", "tendon_stretch_max"})
    assert not bad, "\n".join(bad[:20])

    # a row flown again (quadarm render DIR --row N): its Monte-Carlo vehicle, noise and gust as the sweep
    # flew them, so its metrics are the stored row's; another seed's stored row at the same point is not
    import pandas as pd

    from mjx_quadarm import cli
    from mjx_quadarm.sweep.replay import metrics_agree

    m = rows["model"]
    row = int(m[(m["seed"] == 1) & (m["m_p"] == 0.5)]["row"].iloc[0])
    other = m[(m["seed"] == 0) & (m["m_p"] == 0.5)].iloc[0]
    assert cli.main(["render", str(tmp_path / "model"), "--row", str(row), "--out", str(tmp_path / "r"),
                     "--fps", "2", "--seconds", "2", "--size", "96x72"]) == 0
    run = tmp_path / "r" / "rows" / f"row-{row}"
    assert metrics_agree(run) == {}, metrics_agree(run)
    again = pd.read_parquet(run / "metrics.parquet").iloc[0]
    assert not np.isclose(again["replay_rms_error_m"], other["rms_error_m"], rtol=1e-3)
    ts = pd.read_parquet(run / "timeseries.parquet")
    assert ts["t"].iloc[-1] == pytest.approx(again["horizon_s"], abs=0.011)
    assert {"flight.gif", "flight.png", "flight.mp4"} <= {p.name for p in (tmp_path / "r").iterdir()}


def test_the_written_out_cholesky_solves_the_mass_matrix_as_lapack_does(x64):
    """``solve_spd`` against ``jnp.linalg.solve`` on the model's mass matrix at random states (float64),
    and its compiled program has no custom call and no loop."""
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), nominal_params())
    q, qd = validation.random_states(16, seed=5)
    rng = np.random.default_rng(0)
    solve = jax.jit(dyn.solve_spd)
    for i in range(16):
        M = dyn.model_terms(p.vehicle, jnp.asarray(q[i]), jnp.asarray(qd[i])).M
        b = jnp.asarray(rng.normal(size=10))
        x = solve(M, b)
        np.testing.assert_allclose(x, jnp.linalg.solve(M, b), rtol=1e-12, atol=1e-12)
    hlo = jax.jit(jax.vmap(dyn.solve_spd)).lower(jnp.ones((4, 10, 10)) + 10 * jnp.eye(10), jnp.ones((4, 10))).as_text()
    assert "custom_call" not in hlo and "while" not in hlo
