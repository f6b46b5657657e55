"""The MJX plants: cable, hover, actuator bounds, batching, example models."""

import mujoco
import numpy as np

from mjx_quadarm import validation as V
from mjx_quadarm.mjcf import PlantKind, build_mjcf, example_path
from mjx_quadarm.params import nominal_params


def test_tendon_hanging_at_rest():
    tension, stretch = V.check_tendon_at_rest()
    assert tension.figure <= 0.01, tension
    assert stretch.figure <= 1e-3, stretch


def test_slack_cable_pushes_nothing():
    force, fall = V.check_tendon_slack()
    assert force.passed, force
    assert fall.passed, fall


def test_hover_rotor_speeds_hold_rigid_plant():
    c = V.check_hover(duration=5.0)
    assert c.figure <= 1e-3, c


def test_thrust_and_torque_clipping():
    for c in V.check_thrust_clipping():
        assert c.passed, c


def test_batched_equals_looped():
    batched, looped = V.batched_and_looped()
    np.testing.assert_allclose(batched, looped, atol=1e-5)
    # the 8 plants really differ (the batch axis reaches the model fields)
    assert np.ptp(batched[:, 11]) > 0.1


def test_example_models_are_current_and_compile():
    p = nominal_params()
    for kind in PlantKind:
        path = example_path(kind)
        assert path.read_text() == build_mjcf(kind, p.vehicle, p.actuator), f"regenerate {path}: python -m mjx_quadarm.mjcf"
        m = mujoco.MjModel.from_xml_path(str(path))
        assert m.nu == 6
        assert m.ntendon == (1 if kind is PlantKind.TENDON else 0)
