"""A controller added through the registry alone (this file: one law and one register line) runs in
``quadarm run`` and in a sweep, beside the built-in ones, in the sweep's one program."""

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from mjx_quadarm import cli
from mjx_quadarm.sweep import engine, program, spec
from mjx_quadarm.control.laws import LAWS, ControlInfo, Law, pd_control, pd_gains


class SoftGains(NamedTuple):
    """pd's gains, all scaled by ``scale`` [-]."""

    pd: object
    scale: np.ndarray


def soft_pd(gains: SoftGains, model, act, ref, ff, q, qd, mode=0):
    """A softer pd: Table 4's traditional law with every gain scaled."""
    scaled = type(gains.pd)(*(g * gains.scale for g in gains.pd))
    u, info = pd_control(scaled, model, act, ref, ff, q, qd)
    return u, ControlInfo.nominal(info.R_d)


@pytest.fixture
def registered():
    LAWS.register("softpd", Law("softpd", soft_pd, lambda k_coup=0.0: SoftGains(pd_gains(), np.float32(0.8))))
    yield
    LAWS.unregister("softpd")
    program._COMPILED.clear()


SPEC = """
[sweep]
name = "reg"
plant = "tendon"
seeds = 1
chunk_size = 8
[montecarlo]
sigma_mass = 0.0
sigma_inertia = 0.0
sigma_length = 0.0
[[experiment]]
name = "e"
scenario = "square"
controllers = ["pd", "softpd"]
m_p = [0.24]
l_p = [1.15]
speed = [1.5]
horizon_s = 4.5
"""


def _run(tmp_path):
    assert cli.main(["run", "--scenario", "square", "--controller", "softpd", "--mass", "0.24", "--length", "1.15",
                     "--speed", "1.5", "--horizon", "4.5", "--out", str(tmp_path / "run"), "--no-plot"]) == 0
    run = pd.read_parquet(tmp_path / "run" / "metrics.parquet")
    assert run["controller"][0] == "softpd" and run["status"][0] == "ok"
    return run


@pytest.mark.slow  # CI's budget (about 28 s on 2 cores); the registry's own checks stay in CI
def test_registered_controller_runs(registered, tmp_path):
    _run(tmp_path)


@pytest.mark.slow  # compiles the sweep program with every law beside the new one: ~95 s on 2 cores (CI's budget)
def test_registered_controller_runs_and_sweeps(registered, tmp_path, capsys):
    run = _run(tmp_path)
    res = engine.sweep(spec.parse(SPEC), tmp_path / "sweep", progress=False)
    rows = res.rows.set_index("controller")
    assert res.n_programs == 1 and set(rows.index) == {"pd", "softpd"}
    assert (rows["status"] == "ok").all()
    # the softer law tracks worse than pd, and the sweep row equals the single run
    assert rows.loc["softpd", "rms_error_m"] > rows.loc["pd", "rms_error_m"]
    np.testing.assert_allclose(rows.loc["softpd", "rms_error_m"], run["rms_error_m"][0], rtol=1e-5)


def test_unknown_controller_names_the_registry(tmp_path, capsys):
    assert cli.main(["run", "--scenario", "figure8", "--controller", "softpd", "--mass", "0.24", "--length", "1.15",
                     "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller" in err[0] and "softpd" in err[0] and "pd, mcg" in err[0]


def test_gains_are_per_row_leaves():
    """Rows of different laws and modes batch together: every registered law's gains are in every row."""
    from mjx_quadarm.sweep.program import row_inputs

    rows = pd.DataFrame({"controller": ["pd", "mcg", "mcg"], "mode": ["none", "uav", "coop"],
                         "k_coup": [0.0, 0.5, 1.0], "scenario": ["step", "figure8", "square"],
                         "estimator": ["none", "none", "rls"], "seed": [0, 1, 2], "m_p": 0.24, "l_p": 1.15,
                         "speed": 1.5, "accel": 3.0, "n_steps": [10, 20, 30]})
    inp = row_inputs(rows)
    assert inp.row.law.tolist() == [0, 1, 1] and inp.row.mode.tolist() == [0, 2, 3]
    assert inp.row.rls.tolist() == [False, False, True] and inp.row.scenario.tolist() == [0, 1, 2]
    assert inp.row.gains["mcg"].k_coup.tolist() == [0.0, 0.5, 1.0]
    assert jnp.shape(inp.row.gains["pd"].kp_pos) == (3, 3)
