"""The tendon plant's modeling options (plant.options): the default is today's plant, each option
steps as MuJoCo steps it, the measurement keeps its meaning, and bad options are one-line errors."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.plant.mjcf import build_mjcf, example_path
from mjx_quadarm.plant.options import AUTHORS, PlantOptions
from mjx_quadarm.plant.registry import make_plant
from mjx_quadarm.sweep.spec import parse, variants_of

Q = np.array([0.1, -0.2, 0.3, 0.1, -0.05, 0.2, 0.3, -0.2, 0.15, -0.1])
QD = np.array([0.1, 0.0, 0.2, 0.1, 0.3, -0.2, 0.5, -0.2, 0.3, 0.1])


def test_default_options_build_todays_plant():
    p = nominal_params()
    assert build_mjcf("tendon", p.vehicle, p.actuator, options=PlantOptions()) == example_path("tendon").read_text()
    plant = make_plant("tendon", options=PlantOptions())
    assert plant._geometry is None  # the measurement takes the default path, op for op


@pytest.mark.parametrize("opts", [AUTHORS, PlantOptions(payload="box", payload_attach=0.03),
                                  PlantOptions(arm_mount=(0.01, -0.005, -0.019))], ids=["authors", "box", "mount"])
def test_state_maps_round_trip_under_options(x64, opts):
    """q -> MuJoCo state -> measurement gives q back: the hook hangs from the mount, and the swing and
    the cable length are of the vector from the box's attachment point to the hook."""
    p = nominal_params()
    plant = make_plant("tendon", options=opts)
    st = plant.init(p, jnp.asarray(Q), jnp.asarray(QD))
    q, qd = jax.jit(plant.measure)(p, st)
    np.testing.assert_allclose(q, Q, atol=1e-12)
    np.testing.assert_allclose(qd, QD, atol=1e-12)
    assert abs(float(jax.jit(plant.cable_length)(p, st)) - p.vehicle.lp) < 1e-12
    # the attachment is where the options put it: payload_attach above the box's centre
    centre = np.asarray(st.data.qpos[9:12])
    attach = np.asarray(jax.jit(plant.payload_position)(p, st))
    np.testing.assert_allclose(attach - centre, [0, 0, opts.attach_offset], atol=1e-12)


def test_options_step_as_mujoco_steps_them(x64):
    """The MJX plant with every option of the authors' model (Euler here, as the tendon plant's
    default) against MuJoCo C over 300 steps from a moving state with the spring cable taut."""
    p = nominal_params()
    opts = AUTHORS._replace(integrator=None)
    plant = make_plant("tendon", options=opts)
    st = plant.init(p, jnp.asarray(Q), jnp.asarray(QD))
    ctrl = jnp.asarray([2.5, 2.6, 2.5, 2.4, 0.01, -0.02])

    def run(c):  # the compact state as carry (MJX data's integer fields change dtype under x64)
        return jax.lax.fori_loop(0, 300, lambda _, x: plant.compact(plant.step_wrench(p, plant.expand(p, x), ctrl)), c)

    end = plant.expand(p, jax.jit(run)(plant.compact(st)))
    m = plant.mj_model
    assert m.opt.density == pytest.approx(1.225) and m.tendon_stiffness[0] == 500.0
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:], d.ctrl[:] = np.asarray(st.data.qpos), np.asarray(st.data.qvel), np.asarray(ctrl)
    for _ in range(300):
        mujoco.mj_step(m, d)
    np.testing.assert_allclose(np.asarray(end.data.qpos), d.qpos, atol=1e-8)
    np.testing.assert_allclose(np.asarray(end.data.qvel), d.qvel, atol=1e-6)
    # the options act: the spring cable stretches by about m_p g / k, and the air takes energy out
    length = float(jax.jit(plant.cable_length)(p, end))
    assert 0 < length - p.vehicle.lp < 0.05


SPEC = """
[sweep]
name = "opts"
[plant]
{plant}
[variants]
{variants}
[[experiment]]
name = "e"
scenario = "figure8"
horizon_s = 7.0
controllers = ["pd"]
m_p = [0.24]
l_p = [1.15]
"""


@pytest.mark.parametrize("plant,variants,field", [
    ('cable = "rope"', "", "plant.cable"),
    ("cable_stiffness = -1.0", "", "plant.cable_stiffness"),
    ("stiffness = 1.0", "", "plant.stiffness"),
    ('payload = "box"\npayload_attach = 0.5', "", "plant.payload_attach"),
    ("payload_attach = 0.01", "", "plant.payload_attach"),
    ("arm_mount = [0, 0]", "", "plant.arm_mount"),
    ('integrator = "leapfrog"', "", "plant.integrator"),
    ("", 'a = { air_density = "thick" }', "variants.a.air_density"),
    ("", "a = 3", "variants.a"),
])
def test_bad_options_name_their_field(plant, variants, field):
    with pytest.raises(SpecError, match=f"^{field.replace('.', '[.]')}:"):
        parse(SPEC.format(plant=plant, variants=variants))


def test_options_are_the_tendon_plants():
    text = SPEC.format(plant='cable = "spring"', variants="").replace('name = "opts"', 'name = "opts"\nplant = "rigid"')
    with pytest.raises(SpecError, match="^plant.cable: the 'rigid' plant reads no \\[plant\\] settings$"):
        parse(text)


def test_variants_inherit_plant_and_default_specs_hash_as_before():
    spec = parse(SPEC.format(plant="air_density = 1.2", variants='ours = {}\nspring = { cable = "spring" }\n'
                                                                 'authors = "authors"'))
    (n0, s0), (n1, s1), (n2, s2) = variants_of(spec)
    assert (n0, n1, n2) == ("ours", "spring", "authors")
    assert s0.plant_config.options == PlantOptions(air_density=1.2) and s0.name == "opts-ours"
    assert s1.plant_config.options == PlantOptions(air_density=1.2, cable="spring")
    assert s2.plant_config.options == AUTHORS and not s2.variants
    plain = parse(SPEC.format(plant="", variants=""))
    assert "plant_options" not in plain.normalized() and "variants" not in plain.normalized()


STUDY = """
[sweep]
name = "study"
seeds = 1
[variants]
ours = {}
spring = { cable = "spring", cable_stiffness = 500.0 }
[[experiment]]
name = "e"
scenario = "figure8"
controllers = ["pd"]
m_p = [0.24]
l_p = [1.15]
horizon_s = 7.0
"""


@pytest.mark.slow  # two sweep programs (one per variant): about 2 min on 2 cores
def test_a_variants_study_sweeps_each_variant_and_reports_their_effects(tmp_path):
    """Each variant into its own sweep folder, rows with a variant column, the study's report; the
    variant ``ours`` flies the rows of the plain spec (the same program), and the spring cable
    stretches where the constraint does not."""
    from mjx_quadarm import commands
    from mjx_quadarm.analysis import fidelity
    from mjx_quadarm.sweep import engine

    (tmp_path / "s.toml").write_text(STUDY)
    res = commands.sweep(tmp_path / "s.toml", tmp_path / "out", progress=False)
    rows = res.rows
    assert list(dict.fromkeys(rows["variant"])) == ["ours", "spring"] and len(rows) == 2
    assert (tmp_path / "out" / "variants" / "spring" / "manifest.json").is_file()
    stretch = rows.set_index("variant")["tendon_stretch_max"]
    assert stretch["ours"] < 1e-3 < 2e-3 < stretch["spring"]
    plain = engine.sweep(parse(STUDY.replace("[variants]\nours = {}\n", "").replace(
        'spring = { cable = "spring", cable_stiffness = 500.0 }\n', "")), tmp_path / "plain", progress=False).rows
    ours = rows[rows["variant"] == "ours"]
    for c in ("rms_error_m", "max_swing_deg", "tendon_stretch_max", "max_yaw_deg"):
        assert ours[c].iloc[0] == plain[c].iloc[0], c
    report = fidelity.write_study_report(tmp_path / "out").read_text()
    assert "## What the modeling choices change" in report and "| spring |" in report
