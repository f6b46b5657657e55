"""Closed-loop rollouts: no divergence in batches, cable fidelity, divergence isolation.

Gradients through the loop are checked elsewhere, against finite differences: reverse mode on the
rigid plant (tests/test_design.py), the tuner's window loss on the model plant
(tests/test_objective.py), and forward mode through every registered plant's step
(tests/test_plant_interface.py)."""

import jax
import numpy as np
import pytest

from mjx_quadarm.control import laws as C
from mjx_quadarm.loop import metrics
from mjx_quadarm.loop import scenarios as T
from mjx_quadarm.model.params import nominal_params
from mjx_quadarm.plant.mjx_plant import BuiltinPlant
from mjx_quadarm.loop.rollout import make_rollout

TABLE8_PAIRS = [(m, l) for m in (0.10, 0.24, 0.50) for l in (0.50, 1.15, 2.00)]
TABLE9_ROWS = [(0.24, 1.15, 3.0), (0.50, 1.15, 3.0), (0.24, 2.00, 3.0), (0.24, 2.00, 5.0), (0.50, 2.00, 3.0),
               (0.50, 2.00, 5.0)]
CONTROLLERS = [("pd", "none"), ("mcg", "none"), ("mcg", "arm"), ("mcg", "uav"), ("mcg", "coop")]


@pytest.fixture(scope="module")
def tendon_plant():
    return BuiltinPlant("tendon")


def _assert_healthy(rows, results):
    for (m, l, s), r in zip(rows, results):
        assert r["status"] != "diverged", ((m, l, s), r)
        assert r["tendon_stretch_max"] < 0.01 * l, ((m, l, s), r["tendon_stretch_max"])


ACCEPTANCE_POINTS = {"figure8": [[m, l, s] for m, l in TABLE8_PAIRS for s in (1.0, 1.25, 1.5)],
                     "accel_brake": [list(r) for r in TABLE9_ROWS]}
ACCEPTANCE_SPEC = """
[sweep]
name = "acceptance"
plant = "tendon"
seeds = 1
chunk_size = 83  # 165 rows in two full chunks (128 padded the second chunk's 37 rows to 128 rollouts)
[montecarlo]
sigma_mass = 0.0
sigma_inertia = 0.0
sigma_length = 0.0
""" + "".join(f"""
[[experiment]]
name = "{name}"
scenario = "{name}"
controllers = ["pd", "mcg/none", "mcg/arm", "mcg/uav", "mcg/coop"]
points = {points!r}
k_coup = [1.0]
""" for name, points in ACCEPTANCE_POINTS.items())


@pytest.fixture(scope="module")
def acceptance_rows(tmp_path_factory):
    """Every controller on the figure-8 at 1.0/1.25/1.5 m/s for the nine Table 8 pairs and on the
    Table 9 accelerate-brake rows, nominal vehicles, full horizons: rows of one sweep program."""
    from mjx_quadarm.sweep import engine, spec

    d = tmp_path_factory.mktemp("acceptance")
    (d / "a.toml").write_text(ACCEPTANCE_SPEC)
    return engine.sweep(spec.load(d / "a.toml"), d / "out", progress=False).rows


@pytest.mark.slow  # one sweep program for all five (it was ten rollout programs: 5.7 min on 2 cores)
@pytest.mark.parametrize("controller,mode", CONTROLLERS)
def test_acceptance_no_divergence_full(acceptance_rows, controller, mode):
    """The loop's acceptance: figure8 at 1.0/1.25/1.5 m/s for all nine pairs and accel_brake (Table 9 rows):
    no divergence, and the cable's stretch under 1 % of its length.

    (It covers the CI-sized subsets that ran before the slow tests ran in CI: the hardest Table 8
    corners at 1.5 m/s over the first 9 s, and accel_brake at 5 m/s for pd and mcg/coop.)"""
    r = acceptance_rows[(acceptance_rows["controller"] == controller) & (acceptance_rows["mode"] == mode)]
    assert len(r) == 27 + 6 and set(r["experiment"]) == {"figure8", "accel_brake"}
    rows = list(zip(r["m_p"], r["l_p"], r["speed"]))
    _assert_healthy(rows, r.to_dict("records"))


def test_forced_divergence_is_marked_and_isolated(tendon_plant):
    """A vehicle with destabilizing gains diverges inside a batch; its neighbours equal the same vehicles
    in a batch without it (one compiled program serves both batches). The figure-8's lift-off moves
    sideways, so the reference itself tilts the vehicle: a vertical lift-off (the step's) leaves the
    unstable attitude loop at its equilibrium until rounding seeds it, which took 0.66 s with the
    default XLA CPU code and 5.3 s under --xla_cpu_max_isa=SSE4_2; this lift-off diverges at 0.255 s
    under both."""
    n = 3000
    p = nominal_params()
    good = C.pd_gains()
    bad = good._replace(kp_att=-20.0 * good.kp_att)
    sp = T.make_params("figure8")
    roll = make_rollout(tendon_plant, "pd", "none", "figure8", n)
    batch = jax.jit(jax.vmap(lambda g: roll(p, p.vehicle, g, sp)[0]))
    from mjx_quadarm.loop.rollout import stack_trees, index_tree

    mc = jax.device_get(batch(stack_trees([good, bad, good])))
    clean = jax.device_get(batch(stack_trees([good, good, good])))
    res = [metrics.finalize(T.Scenario.FIGURE8, index_tree(mc, i), T.window("figure8", sp), 1e-3) for i in range(3)]
    assert res[1]["status"] == "diverged" and np.isfinite(res[1]["status_time_s"])
    for i in (0, 2):
        assert res[i]["status"] != "diverged"
        for a, b in zip(jax.tree_util.tree_leaves(index_tree(mc, i)), jax.tree_util.tree_leaves(index_tree(clean, 1))):
            np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-5, atol=1e-6)
