"""The design study's pieces: design axes as row data of plant and model, integral action, the
square's corner radius, the autodiff sensitivities, and the report's design section."""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from mjx_quadarm.analysis import design as report_design
from mjx_quadarm.control import laws as C
from mjx_quadarm.control.reference import Reference
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.loop import scenarios as T
from mjx_quadarm.loop.closed_loop import I_POS_MAX, Loop, Row, default_extras
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.plant._mjx import mjx
from mjx_quadarm.plant.mjx_plant import BuiltinPlant
from mjx_quadarm.sweep import program, spec
from mjx_quadarm.sweep.rows import expand
from mjx_quadarm.sweep.design import SensitivityPoint
from mjx_quadarm.tune.sensitivity import PARAMS, sensitivities

DESIGN = """
[sweep]
name = "d"
plant = "tendon"
seeds = 1
[[experiment]]
name = "arm"
scenario = "figure8"
controllers = ["mcg/coop"]
l2 = [0.0589, 0.12]
tau_arm_max = [0.2, 1.0]
link_mass = "same_section"
horizon_s = 7.0
"""


def _vehicles(text):
    s = spec.parse(text)
    rows = expand(s)
    inp = program.row_inputs(rows)
    prog = program.Program(BuiltinPlant(s.plant), s.noise_on, s.gust_on, design_on=s.design_on)
    mc = program.monte_carlo(s)
    one = lambda i: jax.tree_util.tree_map(lambda x: x[i], inp)  # noqa: E731
    return s, rows, prog, [prog.vehicle(mc, one(i)) for i in range(len(rows))]


def test_a_design_axis_changes_both_the_plant_and_the_law():
    """A row with l2 = 0.12 flies a 12-cm link in MJX (the hook's site, link 2's centre of mass and
    mass) and its controller's model has the same link; the torque limit reaches the joints' ctrlrange."""
    s, rows, prog, vs = _vehicles(DESIGN)
    assert s.design_on and len(rows) == 4
    i = int(np.flatnonzero((rows["l2"] == 0.12) & (rows["tau_arm_max"] == 1.0))[0])
    pp, model, _, _ = vs[i]
    assert float(pp.vehicle.l2) == pytest.approx(0.12) and float(model.l2) == pytest.approx(0.12)
    assert float(model.m2) == pytest.approx(0.225 * 0.12 / 0.0589, rel=1e-6)  # same section: mass with length
    m = prog.plant.model(pp)
    assert float(m.site_pos[prog.plant.site_hook][2]) == pytest.approx(-0.12)
    assert float(m.body_ipos[prog.plant.body_link2][2]) == pytest.approx(-0.06)
    assert float(m.body_mass[prog.plant.body_link2]) == pytest.approx(float(pp.vehicle.m2))
    np.testing.assert_allclose(np.asarray(m.actuator_ctrlrange)[prog.plant.arm_actuators], [[-1, 1], [-1, 1]])
    # the law reads its model's l2: the same measured state gives another command
    nominal_model = vs[0][1]
    assert float(nominal_model.l2) == pytest.approx(0.0589)
    q = jnp.zeros(10).at[2].set(3.0).at[8].set(0.2)
    ref = T.reference("figure8", T.make_params("figure8"), 5.0)
    law = C.law_of("mcg")
    u = [law.control(C.mcg_gains(1.0), mdl, pp.actuator, ref, C.AttitudeFF(jnp.zeros(3), jnp.zeros(3)), q,
                     jnp.zeros(10), C.mode_index("coop"))[0] for mdl in (nominal_model, model)]
    assert not np.allclose(u[0], u[1])
    # and the MJX plant flies it: the hook sits 12 cm below joint 2 after a few steps
    loop = Loop(prog.plant)
    row = Row(C.LAWS.index("mcg"), C.mode_index("coop"), False, T.SCENARIOS.index("figure8"),
              T.make_params("figure8"), C.gains_by_law("mcg", 1.0), jnp.int32(20))
    carry, _ = jax.jit(lambda: loop.run(pp, model, row, None, 20))()
    d = prog.plant.model(pp)
    data = prog.plant.expand(pp, carry.plant).data
    data = jax.jit(mjx.kinematics)(d, data)
    hook = np.asarray(data.site_xpos[prog.plant.site_hook])
    joint2 = np.asarray(data.xpos[prog.plant.body_link2])
    assert np.linalg.norm(hook - joint2) == pytest.approx(0.12, rel=1e-4)


def test_without_design_axes_the_arm_is_the_programs_constant():
    s = spec.parse(DESIGN.replace("l2 = [0.0589, 0.12]\ntau_arm_max = [0.2, 1.0]\nlink_mass = \"same_section\"\n", ""))
    assert not s.design_on and len(expand(s)) == 1
    assert "design" not in s.normalized()["experiments"][0]  # specs without the axes keep their hash


@pytest.mark.parametrize("edit, field", [
    (("l2 = [0.0589, 0.12]", "l2 = [0.0589, -0.12]"), "experiment.arm.l2[1]"),
    (("l2 = [0.0589, 0.12]", "l2 = [3.0]"), "experiment.arm.l2[0]"),
    (('link_mass = "same_section"', 'link_mass = "heavy"'), "experiment.arm.link_mass"),
    (("tau_arm_max = [0.2, 1.0]", "tau_arm_max = [0.2, 1.0]\nalpha2_guard = [2.0]\nalpha2_range = [1.0]"),
     "experiment.arm.alpha2_guard"),
    (("tau_arm_max = [0.2, 1.0]", "tau_arm_max = [0.2, 1.0]\nki_pos = [-1.0]"), "experiment.arm.ki_pos[0]"),
    (("tau_arm_max = [0.2, 1.0]", "tau_arm_max = [0.2, 1.0]\ncorner_radius = [0.2]"), "experiment.arm.corner_radius"),
])
def test_bad_design_axes_name_their_field(edit, field):
    with pytest.raises(SpecError) as e:
        spec.parse(DESIGN.replace(*edit))
    assert str(e.value).startswith(field)


def test_ki_zero_is_table4s_law_exactly_and_ki_acts_through_the_integral():
    """``ki_pos = 0`` gives the command of the law without integral action to the bit (whatever the
    loop's integral); ``ki_pos > 0`` adds ``ki_pos * integral`` to the position loop."""
    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.normal(size=10) * 0.1).at[2].add(3.0)
    qd = jnp.asarray(rng.normal(size=10) * 0.1)
    ref = T.reference("figure8", T.make_params("figure8"), 7.0)
    e_int = jnp.asarray([0.3, -0.2, 0.4])
    v, a = nominal_params()
    ff = C.AttitudeFF(jnp.zeros(3), jnp.zeros(3))
    for name, gains in (("pd", C.pd_gains()), ("mcg", C.mcg_gains(1.0))):
        law = C.law_of(name)
        u0 = law.control(gains, v, a, ref, ff, q, qd, C.mode_index("coop") if name == "mcg" else 0)[0]
        u_int = law.control(gains, v, a, ref._replace(e_int=e_int), ff, q, qd,
                            C.mode_index("coop") if name == "mcg" else 0)[0]
        assert np.array_equal(np.asarray(u0), np.asarray(u_int)), name
        u_ki = law.control(gains._replace(ki_pos=np.full(3, 0.5)), v, a, ref._replace(e_int=e_int), ff, q, qd,
                           C.mode_index("coop") if name == "mcg" else 0)[0]
        assert not np.allclose(u0, u_ki), name
    assert isinstance(ref, Reference) and ref.e_int is None


def test_the_loops_integral_is_clamped():
    """Anti-windup: far from the reference the integral stops at ``I_POS_MAX`` per axis."""
    plant = BuiltinPlant("rigid")
    pp = nominal_params()
    loop = Loop(plant, reference=lambda t: Reference(jnp.asarray([50.0, -50.0, 3.0]), jnp.zeros(3), jnp.zeros(3),
                                                     jnp.zeros(())))
    row = Row(C.LAWS.index("pd"), 0, False, 0, T.make_params("step"), C.gains_by_law("pd", 0.0), jnp.int32(2000))
    carry, _ = jax.jit(lambda: loop.run(pp, pp.vehicle, row, default_extras(), 2000))()
    np.testing.assert_allclose(np.asarray(carry.p_err_int)[:2], [I_POS_MAX, -I_POS_MAX])


def test_square_corner_radius():
    """The path keeps its speed; corners of radius r accelerate v^2 / r; at r = 0 the acceleration
    reference is zero and the velocity turns by 90 degrees at the corner; the loop is shorter."""
    for r in (0.5, 0.2, 0.0):
        sp = T.make_params("square", 1.0, corner_radius=r)
        t = jnp.linspace(T.T_PREFIX + 0.01, T.T_PREFIX + T.square_perimeter(r) - 0.01, 4001)
        refs = jax.vmap(lambda tt: T.reference("square", sp, tt))(t)
        np.testing.assert_allclose(np.linalg.norm(refs.v, axis=1), 1.0, rtol=1e-5)
        amax = float(np.linalg.norm(refs.a, axis=1).max())
        assert amax == (pytest.approx(1.0 / r, rel=1e-4) if r else 0.0)
        assert T.window("square", sp)[1] - T.T_PREFIX == pytest.approx(T.square_perimeter(r))
    sp = T.make_params("square", 1.0, corner_radius=0.0)
    v = jax.vmap(lambda tt: T.reference("square", sp, tt).v)(jnp.asarray([T.T_PREFIX + 1.4, T.T_PREFIX + 1.6]))
    np.testing.assert_allclose(np.asarray(v), [[1, 0, 0], [0, 1, 0]], atol=1e-6)  # the first corner at 1.5 m


@pytest.mark.slow  # 2 min on 2 cores (the reverse-mode compile); results/design has the full-size check
def test_sensitivities_match_finite_differences():
    """Reverse mode through the loop equals central differences (2 % of the step), on a short span of
    the figure-8 on the rigid plant (semi-implicit Euler here: the same loop, quicker to compile)."""
    df = sensitivities(SensitivityPoint(start_s=1.0, horizon_s=2.0), progress=None,
                       plant=BuiltinPlant("rigid", integrator="Euler"))
    assert set(df["parameter"]) == set(PARAMS) and len(df) == 10
    big = df[df["d_fd"].abs() > 1e-3 * df["metric_value"]]
    assert len(big) >= 6  # l2, m_p, l_p, k_coup move both measures
    assert big["rel_diff"].max() < 0.02
    # a planted error shows: the derivative of another parameter does not match
    wrong = np.roll(big["d_autodiff"].to_numpy(), 1)
    assert np.max(np.abs(wrong - big["d_fd"].to_numpy()) / np.abs(big["d_fd"].to_numpy())) > 0.1


def test_the_report_pairs_coop_with_uav_and_marks_21_percent():
    base = dict(experiment="arm_figure8", m_p=0.24, l_p=1.15, speed=1.5, tau_arm_max=0.2, m1=0.118,
                settling_time_s=np.nan, settled=False, max_alpha2_rad=0.3, max_tau_a1_nm=0.01, max_tau_a2_nm=0.1, status="ok")
    rows = []
    for l2, m2, coop_swing in ((0.0589, 0.225, 24.0), (0.12, 0.458, 18.0), (0.48, 1.83, 10.0)):
        for seed in range(3):
            rows.append({**base, "l2": l2, "m2": m2, "seed": seed, "mode": "uav", "max_swing_deg": 25.0})
            rows.append({**base, "l2": l2, "m2": m2, "seed": seed, "mode": "coop", "max_swing_deg": coop_swing})
    cells = report_design.arm_cells(pd.DataFrame(rows)).set_index("l2")
    np.testing.assert_allclose(cells["swing_reduction_pct"], [4.0, 28.0, 60.0])
    assert cells.loc[0.48, "hover_margin"] < 1 < cells.loc[0.12, "hover_margin"]
    text = "\n".join(report_design._arm_lines(pd.DataFrame(rows), []))
    assert "1 of 2 hoverable cells reach 21 %" in text and "cannot hover" in text
