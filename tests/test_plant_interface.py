"""The plant interface (plant/interface.py): every registered plant passes one conformance test, and
a plant registered from this file (a model plant with linear air drag on the UAV, its own typed
config read from the spec's ``[plant]`` table) flies a sweep.

Conformance, for each plant in ``PLANTS`` (the mjcf plant with tests/data/user_vehicle.xml):
- it is a ``Plant`` (the protocol's methods) and names itself;
- state round trip: ``measure(init(q, q_dot))`` is ``(q, q_dot)``, and ``expand(compact(s))``
  measures as ``s`` does;
- saturated controls: ``step_wrench`` with thrusts and torques far outside their ranges equals
  ``step_wrench`` with them clamped to the ranges of ``actuators.clamp_controls`` (one actuator
  semantics), and ``step`` under an absurd command stays finite;
- ``measure`` against an independent kinematics after a second of flight: plants with an
  ``MjModel`` (the MJX plants) against MuJoCo C's ``mj_kinematics`` at the same ``qpos`` (swing
  angles of the hook-to-payload sites, ``cable_length`` as their distance, ``payload_position``
  as the payload site); the others against the 10-DOF model's forward kinematics;
- the rates ``measure`` gives agree with the finite difference of its positions over one step;
- a derivative through two steps (forward mode: the mjcf plant's solver loops) is finite and not zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.model import kinematics as kin
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.plant import actuators
from mjx_quadarm.plant import user_mjcf as U
from mjx_quadarm.plant.interface import Plant, PlantConfig, PlantEntry
from mjx_quadarm.plant.options import PlantOptions
from mjx_quadarm.plant.model_plant import ModelPlant, ModelState, rk4
from mjx_quadarm.plant.registry import PLANTS, make_plant
from mjx_quadarm.plant.user_plant import UserConfig

DATA = Path(__file__).parent / "data"
MAP = dict(base="base", arm_joints=["arm_yaw", "arm_pitch"], payload="box", attachment="attach", hook="hook",
           rotors=["m_fl", "m_rl", "m_rr", "m_fr"], arm_actuators=["arm_a1", "arm_a2"])


# ---------------------------------------------------------------- a plant of this file's own
@dataclass(frozen=True)
class DragConfig(PlantConfig):
    """Linear air drag on the UAV's centre of mass, ``f = -drag v`` [N s/m] (the ``[plant]`` key ``drag``)."""

    drag: float = 0.0

    @classmethod
    def from_spec(cls, plant_table, sweep_table, source, plant):
        for k in plant_table:
            if k != "drag":
                raise SpecError(f"plant.{k}: the {plant!r} plant reads only drag")
        drag = plant_table.get("drag", 0.0)
        if isinstance(drag, bool) or not isinstance(drag, (int, float)) or not drag >= 0:
            raise SpecError(f"plant.drag: must be a non-negative number, got {drag!r}")
        return cls(float(drag))

    def hashed(self):
        return {"drag": self.drag}


class DragPlant(ModelPlant):
    """The model plant with linear drag on the UAV (held over the period, as a gust is)."""

    name = "dragged"

    def __init__(self, config: DragConfig, nominal=None):
        super().__init__(None, nominal)
        self.drag = config.drag

    def step(self, params, state, u, f_ext_world=None):
        f_drag = -jnp.asarray(self.drag, state.qd.dtype) * state.qd[0:3]
        f = f_drag if f_ext_world is None else f_drag + f_ext_world
        return super().step(params, state, u, f)


@pytest.fixture
def dragged():
    PLANTS.register("dragged", PlantEntry(DragPlant, DragConfig, "the model plant with air drag"))
    yield "dragged"
    PLANTS.unregister("dragged")


# ---------------------------------------------------------------- conformance
def _plant(name: str) -> Plant:
    if name == "mjcf":
        return make_plant("mjcf", config=UserConfig.of_model(U.load(DATA / "user_vehicle.xml", U.parse_map(MAP))))
    return make_plant(name)


def _mujoco_c(plant, qpos):
    """Hook and payload sites by MuJoCo C's own kinematics at ``qpos``."""
    m = plant.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(qpos, float)
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[plant.site_hook].copy(), d.site_xpos[plant.site_payload].copy()


def _conformance(name: str):
    plant = _plant(name)
    assert isinstance(plant, Plant) and isinstance(plant.name, str) and plant.name
    p = nominal_params()
    act = p.actuator
    q0 = jnp.zeros(10).at[6:10].set(jnp.array([0.2, -0.3, 0.1, -0.15]))
    qd0 = jnp.zeros(10).at[0].set(0.3).at[3:10].set(jnp.array([0.05, -0.04, 0.1, 0.2, -0.1, 0.3, -0.2]))

    s0 = plant.init(p, q0, qd0)
    wild = jnp.array([-3.0, 40.0, 1e3, 0.5, 50.0, -50.0])
    t_c, tau_c = actuators.clamp_controls(act, wild[0:4], wild[4:6])
    assert float(t_c[1]) == pytest.approx(float(act.kf * act.omega_max**2)) and float(t_c[0]) == 0.0
    assert float(tau_c[0]) == pytest.approx(float(act.tau_joint_max))

    u_hover = jnp.array([p.vehicle.m_total * p.vehicle.g, 0, 0, 0, 0, 0])
    absurd = jnp.array([1e4, 1e3, -1e3, 1e3, 1e3, -1e3])
    us = jnp.concatenate([jnp.tile(u_hover, (299, 1)), absurd[None]])  # hover, then one absurd command

    def flight(dz):  # 300 steps; its derivative along a thrust offset by forward mode (every plant has one)
        scan = lambda x, u: (plant.step(p, x, u.at[0].add(dz)), plant.measure(p, x))  # noqa: E731
        last, traj = jax.lax.scan(scan, s0, us)
        return (jnp.sum(plant.payload_position(p, last)) + jnp.sum(plant.measure(p, last)[1])), (last, traj)

    @jax.jit  # one program a plant, each step function traced once
    def flights(s):
        wrench = jax.vmap(lambda c: plant.measure(p, plant.step_wrench(p, s, c)))(
            jnp.stack([wild, jnp.concatenate([t_c, tau_c])]))
        _, slope, (last, traj) = jax.jvp(flight, (jnp.float32(0.0),), (jnp.float32(1.0),), has_aux=True)
        ends = plant.measure(p, last), plant.cable_length(p, last), plant.payload_position(p, last)
        return (plant.measure(p, s), plant.measure(p, plant.expand(p, plant.compact(s))), wrench, last, traj,
                ends, slope)

    (q, qd), (q_e, qd_e), ((qw, qc), (qdw, qdc)), last, (traj_q, traj_qd), ends, slope = flights(s0)

    # state round trip
    np.testing.assert_allclose(q, q0, atol=2e-5)
    np.testing.assert_allclose(qd, qd0, atol=2e-4)
    np.testing.assert_array_equal(q_e, q)
    np.testing.assert_array_equal(qd_e, qd)

    # saturated controls: clamped to the same ranges on every plant
    np.testing.assert_array_equal(qw, qc)
    np.testing.assert_array_equal(qdw, qdc)
    assert all(np.isfinite(np.asarray(x)).all() for x in ends[0])  # after the absurd command

    # the rates against the positions' finite difference over one step of 1 ms: between the rates
    # at its two ends (semi-implicit Euler takes the later one, RK4 about their mean)
    cols = [0, 1, 2, 6, 7, 8, 9]  # positions and angles whose rates are their derivatives
    dq = (np.diff(np.asarray(traj_q), axis=0) / float(act.dt))[:, cols]
    rate_ends = np.stack([np.asarray(traj_qd)[1:], np.asarray(traj_qd)[:-1]])[:, :, cols]
    assert (dq >= rate_ends.min(0) - 2e-3).all() and (dq <= rate_ends.max(0) + 2e-3).all()

    # measure, cable length and payload position against an independent kinematics (after the absurd step)
    (q1, _), length, payload = ends
    if hasattr(plant, "mj_model"):
        hook, pay = _mujoco_c(plant, last.data.qpos)
        np.testing.assert_allclose(q1[8:10], kin.swing_from_dir(jnp.asarray(hook - pay)), atol=1e-4)
        np.testing.assert_allclose(float(length), np.linalg.norm(hook - pay), atol=1e-5)
        np.testing.assert_allclose(payload, pay, atol=1e-5)
    else:
        v = p.vehicle
        np.testing.assert_allclose(payload, kin.forward_kinematics(v, q1).p_world_payload, atol=1e-5)
        np.testing.assert_allclose(float(length), float(v.lp), atol=1e-6)

    # a derivative through the plant
    assert np.isfinite(slope) and slope != 0.0


@pytest.mark.parametrize("name", [pytest.param("tendon", marks=pytest.mark.slow), pytest.param("rigid", marks=pytest.mark.slow),
                                  "model", pytest.param("mjcf", marks=pytest.mark.slow)])
def test_every_registered_plant_conforms(name):
    """~30-45 s a plant on a 2-core CPU (one compiled program each): the MJX plants' run with the slow tests."""
    assert set(PLANTS.names()) == {"tendon", "rigid", "model", "mjcf"}  # a new plant is added to this list
    _conformance(name)


@pytest.mark.slow
def test_a_plant_registered_here_conforms(dragged):
    _conformance(dragged)


@pytest.mark.slow
def test_a_broken_plant_fails_the_conformance(dragged):
    """The test can fail: a plant whose ``step_wrench`` skips the clamp is caught."""

    class Unclamped(DragPlant):
        def step_wrench(self, params, state, ctrl):
            u = jnp.concatenate([actuators.allocation_matrix(params.actuator) @ ctrl[0:4], ctrl[4:6]])
            q, qd = rk4(params, state.q, state.qd, u.astype(state.q.dtype), params.actuator.dt)
            return ModelState(q, qd, state.omega_rotor, state.tau_joint)

    PLANTS.register(dragged, PlantEntry(Unclamped, DragConfig), replace=True)
    with pytest.raises(AssertionError):
        _conformance(dragged)


def test_settings_are_typed_per_plant():
    with pytest.raises(ValueError, match=r"^plant: the 'model' plant has no setting 'solver_iterations'"):
        make_plant("model", solver_iterations=3)
    with pytest.raises(ValueError, match=r"^plant: the 'rigid' plant has no setting 'options'"):
        make_plant("rigid", options=PlantOptions(air_density=1.0))
    with pytest.raises(ValueError, match=r"^integrator: the model plant integrates with RK4"):
        make_plant("model", integrator="Euler")


SPEC = """
[sweep]
name = "dragged"
plant = "{plant}"
seeds = 1
{extra}
[[experiment]]
name = "step"
scenario = "step"
controllers = ["pd"]
m_p = [0.2]
l_p = [0.5]
horizon_s = 5.5
"""


def test_a_plant_registered_from_a_test_file_flies_a_sweep(dragged, tmp_path):
    from mjx_quadarm.sweep import engine
    from mjx_quadarm.sweep.spec import parse

    with pytest.raises(SpecError, match=r"^plant\.drag: must be a non-negative number"):
        parse(SPEC.format(plant=dragged, extra="[plant]\ndrag = -1.0\n"))
    with pytest.raises(SpecError, match=r"^sweep\.solver_iterations: the 'dragged' plant has no constraint solver"):
        parse(SPEC.format(plant=dragged, extra="solver_iterations = 2\n"))
    spec = parse(SPEC.format(plant=dragged, extra="[plant]\ndrag = 0.4\n"))
    assert spec.plant_config == DragConfig(0.4) and spec.normalized()["drag"] == 0.4
    rows = engine.sweep(spec, tmp_path / "out", progress=False).rows
    assert list(rows["plant"]) == ["dragged"] and list(rows["status"]) == ["ok"]
    assert np.isfinite(rows["rms_error_m"]).all()
