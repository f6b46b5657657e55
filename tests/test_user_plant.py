"""A plant from the user's own MJCF (plant = "mjcf"): the map's checks, the state maps, hover, and a
sweep of the test vehicle (tests/data/user_vehicle.xml: hinged rotors, a box payload hung off its
centre by a spring cable, air, the arm below the platform's centre of mass, RK4)."""

import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.plant import user_mjcf as U
from mjx_quadarm.sweep import program as P
from mjx_quadarm.sweep.loading import load_inputs
from mjx_quadarm.sweep.spec import load, parse

DATA = Path(__file__).parent / "data"
XML, TOML = DATA / "user_vehicle.xml", DATA / "user_vehicle.toml"
MAP = dict(base="base", arm_joints=["arm_yaw", "arm_pitch"], payload="box", attachment="attach", hook="hook",
           rotors=["m_fl", "m_rl", "m_rr", "m_fr"], arm_actuators=["arm_a1", "arm_a2"])


@pytest.mark.parametrize("change,message", [
    (dict(base="arm1"), r"plant\.map\.base: body 'arm1' has no free joint"),
    (dict(payload="nope"), r"plant\.map\.payload: the model has no body named 'nope'"),
    (dict(arm_joints=["arm_pitch", "arm_yaw"]), r"plant\.map\.arm_joints\[0\]: joint 'arm_pitch' turns about"),
    (dict(arm_joints=["arm_yaw", "spin_fl"]), r"plant\.map\.arm_joints\[1\]: joint 'spin_fl' turns about"),
    (dict(arm_joints=["arm_yaw", "base_free"]), r"plant\.map\.arm_joints\[1\]: joint 'base_free' is not a hinge"),
    (dict(hook="attach"), r"plant\.map\.hook: site 'attach' is not on joint 2's body"),
    (dict(attachment="hook"), r"plant\.map\.attachment: site 'hook' is not on the payload body"),
    (dict(rotors=["m_fl", "m_rl", "m_rr", "arm_a1"]), r"plant\.map\.rotors\[3\]: actuator 'arm_a1' does not act on a site"),
    (dict(rotors=["m_fl", "m_fr", "m_rr", "m_rl"]), r"plant\.map\.rotors\[1\]: actuator 'm_fr' sits at \(\+x, -y\)"),
    (dict(arm_actuators=["arm_a2", "arm_a1"]), r"plant\.map\.arm_actuators\[0\]: actuator 'arm_a2' does not drive"),
    (dict(rotors=["m_fl", "m_rl"]), r"plant\.map\.rotors: must be a list of 4 names"),
    (dict(wings="w"), r"plant\.map\.wings: unknown entry"),
])
def test_a_broken_map_is_a_one_line_error_naming_the_entry(change, message):
    with pytest.raises(ValueError, match=message):
        U.load(XML, U.parse_map({**MAP, **change}))


def test_yaw_signs_must_alternate(tmp_path):
    xml = XML.read_text().replace('name="m_rl" site="motor_rl" gear="0 0 8.25 0 0 -0.1452"',
                                  'name="m_rl" site="motor_rl" gear="0 0 8.25 0 0 0.1452"')
    (tmp_path / "v.xml").write_text(xml)
    with pytest.raises(ValueError, match=r"^plant\.map\.rotors: the yaw gears' signs are \+, \+, \+, -"):
        U.load(tmp_path / "v.xml", U.parse_map(MAP))


def test_a_rotor_that_is_not_a_motor_is_refused(tmp_path):
    xml = XML.read_text().replace('<motor name="m_rr" site="motor_rr" gear="0 0 8.25 0 0 0.1452" ctrlrange="0 1"/>',
                                  '<general name="m_rr" site="motor_rr" gear="0 0 8.25 0 0 0.1452" ctrlrange="0 1" '
                                  'dyntype="filter" dynprm="0.03"/>')
    (tmp_path / "v.xml").write_text(xml)
    with pytest.raises(ValueError, match=r"^plant\.map\.rotors\[2\]: actuator 'm_rr' is not a motor"):
        U.load(tmp_path / "v.xml", U.parse_map(MAP))


def test_the_spec_needs_file_and_map_and_the_cli_says_so_in_one_line(tmp_path):
    text = TOML.read_text()
    with pytest.raises(SpecError, match=r"^plant\.mjcf: sweep\.plant = \"mjcf\" needs the path"):
        parse(text.replace('mjcf = "user_vehicle.xml"', ""), str(TOML))
    with pytest.raises(SpecError, match=r"^plant\.map: only with sweep\.plant = \"mjcf\""):
        parse(text.replace('plant = "mjcf"', 'plant = "tendon"').replace('mjcf = "user_vehicle.xml"', ""), str(TOML))
    shutil.copy(XML, tmp_path / "user_vehicle.xml")
    (tmp_path / "s.toml").write_text(text.replace('"m_rr", "m_fr"]', '"m_fr", "m_rr"]'))
    r = subprocess.run([sys.executable, "-m", "mjx_quadarm.cli", "sweep", str(tmp_path / "s.toml"), "--out",
                        str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("quadarm: error: plant.map.rotors[2]: actuator 'm_fr' sits at"), lines


def test_state_maps_round_trip_and_the_platforms_centre_of_mass(x64):
    """q -> MuJoCo state -> measurement gives q back (the base placed by the platform's centre of
    mass, 1.9 cm above joint 1 in this vehicle; the swing of the box's attachment point)."""
    plant = P.plant_for(load(TOML))
    np.testing.assert_allclose(plant.com_base, [0, 0, 0.0273 / 1.436], atol=1e-6)
    p = nominal_params()
    q = jnp.array([0.1, -0.2, 0.3, 0.1, -0.05, 0.2, 0.3, -0.2, 0.15, -0.1])
    qd = jnp.array([0.1, 0.0, 0.2, 0.1, 0.3, -0.2, 0.5, -0.2, 0.3, 0.1])
    st = plant.init(p, q, qd)
    qm, qdm = jax.jit(plant.measure)(p, st)
    np.testing.assert_allclose(qm, q, atol=1e-12)
    np.testing.assert_allclose(qdm, qd, atol=1e-12)
    assert abs(float(jax.jit(plant.cable_length)(p, st)) - p.vehicle.lp) < 1e-12


def test_hover_thrusts_hold_the_vehicle_level(x64):
    """Equal rotor thrusts of the whole vehicle's weight, arm and cable vertical: the vehicle stays
    level and in place for 0.5 s (the spring cable lets the box bounce vertically only)."""
    plant = P.plant_for(load(TOML))
    p = nominal_params()
    st = plant.init(p, jnp.zeros(10))
    thrust = jnp.full(4, p.vehicle.m_total * p.vehicle.g / 4)
    ctrl = jnp.concatenate([thrust, jnp.zeros(2)])
    run = jax.jit(lambda c: jax.lax.fori_loop(
        0, 500, lambda _, x: plant.compact(plant.step_wrench(p, plant.expand(p, x), ctrl)), c))
    end = plant.expand(p, run(plant.compact(st)))
    q, _ = jax.jit(plant.measure)(p, end)
    assert np.abs(np.asarray(q[3:10])).max() < 1e-6, q
    assert np.abs(np.asarray(q[0:2])).max() < 1e-6 and abs(float(q[2])) < 0.05, q


def _with_contacts(tmp_path) -> Path:
    """The test vehicle as a published model would come: no contact settings of its own (MuJoCo's
    defaults: every geom collides), a mesh leg beside the cylinder rotor discs, and an explicit
    cylinder-mesh <pair>: MJX has no collision function for that pair."""
    xml = XML.read_text().replace('<flag contact="disable"/>', "").replace('<geom contype="0" conaffinity="0"/>', "")
    xml = xml.replace("<worldbody>", '<asset><mesh name="leg" vertex="0 0 0 0.02 0 0 0 0.02 0 0 0 0.02"/></asset>\n'
                      '  <contact><pair geom1="disc_fl" geom2="leg_mesh"/></contact>\n  <worldbody>', 1)
    xml = xml.replace('<geom type="cylinder"', '<geom name="disc_fl" type="cylinder"', 1)
    xml = xml.replace('<geom type="box" size="0.1 0.1 0.005" rgba=".4 .4 .4 1"/>',
                      '<geom type="box" size="0.1 0.1 0.005" rgba=".4 .4 .4 1"/>\n'
                      '        <geom name="leg_mesh" type="mesh" mesh="leg" pos="0.12 0.12 0"/>', 1)
    assert "leg_mesh" in xml and "disc_fl" in xml and "contype" not in xml
    (tmp_path / "user_vehicle.xml").write_text(xml)
    shutil.copy(TOML, tmp_path / "user_vehicle.toml")
    return tmp_path / "user_vehicle.toml"


def test_a_file_with_cylinders_meshes_and_no_contact_settings_flies_with_contacts_off(tmp_path):
    """MJX refuses the file's cylinder-mesh pair even with MuJoCo's contact flag off; the plant flies
    its own copy with no colliding geom and no <pair>, and leaves the caller's model as it was."""
    from mujoco import mjx

    from mjx_quadarm.plant.user_plant import UserConfig, UserPlant

    toml = _with_contacts(tmp_path)
    user = U.load(toml.with_suffix(".xml"), U.parse_map(MAP))
    m = user.mj_model
    with pytest.raises(NotImplementedError, match="collisions not implemented"):
        mjx.put_model(m)  # what the plant would meet without its own copy
    contype, npair = m.geom_contype.copy(), m.npair
    plant = UserPlant(UserConfig.of_model(user))
    assert plant.mj_model.npair == 0 and not plant.mj_model.geom_contype.any()
    assert not plant.mj_model.geom_conaffinity.any() and plant.mj_model is not m
    assert m.npair == npair == 1 and np.array_equal(m.geom_contype, contype) and contype.any()
    assert m.opt.disableflags == 0  # the caller's model is unchanged
    with pytest.raises(ValueError, match=r"^plant\.contacts: MJX cannot collide geom 'disc_fl' \(cylinder\) with "
                                         r"geom 'leg_mesh' \(mesh\)"):
        UserPlant(UserConfig.of_model(user, contacts=True))
    text = toml.read_text().replace('mjcf = "user_vehicle.xml"', 'mjcf = "user_vehicle.xml"\ncontacts = true')
    with pytest.raises(SpecError, match=r"^plant\.contacts: MJX cannot collide geom 'disc_fl'") as e:
        load_inputs(parse(text, str(toml)))  # the file is read where the run starts
    assert "\n" not in str(e.value)
    load_inputs(load(toml))  # contacts off (the default): the spec loads


@pytest.mark.slow  # one sweep program of the user plant (RK4 on 18 dofs): about 2 min on 2 cores
def test_the_test_vehicle_flies_a_sweep(tmp_path):
    """The test vehicle without contact settings, with a mesh and a cylinder-mesh <pair> MJX cannot
    collide (``_with_contacts``): contacts off, it flies as the file with contacts disabled would."""
    from mjx_quadarm.sweep import engine

    res = engine.sweep(load(_with_contacts(tmp_path)), tmp_path / "out", progress=False)
    rows = res.rows
    assert len(rows) == 2 and set(rows["plant"]) == {"mjcf"}
    assert (rows["status"] == "ok").all(), rows[["controller", "mode", "status"]]
    assert (rows["rms_error_m"] < 0.3).all() and (rows["max_swing_deg"] < 45).all()
    # the spring cable stretches (about m_p g / k = 4.7 mm at rest), the constraint cable would not
    assert (rows["tendon_stretch_max"] > 2e-3).all()


@pytest.mark.slow  # one rollout program of the user plant: about 1 min on 2 cores
@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # JAX's warning at imageio's fork-exec of ffmpeg
def test_quadarm_run_flies_the_users_plant_from_its_spec(tmp_path, capsys):
    """``quadarm run --plant mjcf --plant-config SPEC``: the spec's [plant] table (file, map) builds
    the plant, the row's mass and length go into it; without the file it is one line, exit 2; the
    run renders on the user's MJCF."""
    from mjx_quadarm import cli

    base = ["run", "--scenario", "step", "--controller", "mcg", "--mode", "coop", "--mass", "0.3", "--length", "1.0",
            "--plant", "mjcf", "--horizon", "6.0", "--no-plot"]
    assert cli.main(base + ["--out", str(tmp_path / "none")]) == 2
    assert "plant: the 'mjcf' plant needs --plant-config" in capsys.readouterr().err
    assert cli.main(base + ["--plant-config", str(TOML), "--out", str(tmp_path / "run")]) == 0
    row = pd.read_parquet(tmp_path / "run" / "metrics.parquet").iloc[0]
    assert row["plant"] == "mjcf" and row["status"] == "ok" and row["m_p"] == 0.3 and row["l_p"] == 1.0
    assert row["rms_error_m"] < 0.3 and row["tendon_stretch_max"] > 2e-3  # the file's spring cable
    ts = pd.read_parquet(tmp_path / "run" / "timeseries.parquet")
    assert np.isfinite(ts["z_payload"]).all() and abs(ts["cable_length"].iloc[-1] - 1.0) < 0.02
    # quadarm render draws it from the user's own MJCF (the run's plant.json names the spec)
    assert cli.main(["render", str(tmp_path / "run"), "--out", str(tmp_path / "r"), "--fps", "2", "--seconds", "2",
                     "--size", "96x72"]) == 0
    from PIL import Image

    frame = np.asarray(Image.open(tmp_path / "r" / "flight.png").convert("RGB"), dtype=float)
    assert frame.shape == (72, 96, 3) and frame.std() > 10
