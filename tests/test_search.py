"""The tuner without a gradient (``tune.search``): CMA-ES and random search on a known optimum, a
stopped search resumed bit for bit, the population's lanes against single rollouts and against the
gradient tuner's loss, the one-line errors of ``[tune] method``, ``population`` and ``sigma``."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_quadarm import cli
from mjx_quadarm.sweep import spec
from mjx_quadarm.tune.resume import Checkpoint
from mjx_quadarm.tune.search import Scores, default_population, search

TARGET = {"a": np.array([1.0, -2.0, 0.25]), "b": np.array(0.5)}


def _bowl(raws):
    """A shifted, scaled quadratic of a pytree of reals (minimum 0 at ``TARGET``): the search's
    ``evaluate`` contract, a batch of candidates in, losses, terms and bad counts out."""
    loss = jnp.sum((raws["a"] - TARGET["a"]) ** 2 * jnp.array([1.0, 4.0, 0.5]), axis=1) + 3.0 * (raws["b"] - 0.5) ** 2
    return loss, jnp.zeros((loss.shape[0], 4)), jnp.zeros(loss.shape[0], jnp.int32)


RAW0 = {"a": jnp.zeros(3), "b": jnp.array(0.0)}


def test_cmaes_reaches_the_optimum_of_a_known_objective_and_random_search_does_not_beat_it():
    centre, best, hist = search(_bowl, RAW0, "cmaes", 8, 0.5, 80, seed=3)
    assert hist[0]["loss"] == pytest.approx(float(_bowl(jax.tree_util.tree_map(lambda x: x[None], RAW0))[0][0]))
    for k in TARGET:
        np.testing.assert_allclose(np.asarray(best[k]), TARGET[k], atol=1e-3)
        np.testing.assert_allclose(np.asarray(centre[k]), TARGET[k], atol=1e-3)
    assert hist[-1]["best_loss"] < 1e-6 and hist[-1]["candidates"] == 81 * 9
    assert all(b["best_loss"] <= a["best_loss"] for a, b in zip(hist, hist[1:]))
    _, _, rand = search(_bowl, RAW0, "random", 8, 0.5, 80, seed=3)
    assert rand[-1]["best_loss"] > 100 * hist[-1]["best_loss"]


def test_a_candidate_that_is_not_finite_is_ranked_last_not_fatal():
    def bowl_with_a_hole(raws):
        loss, terms, bad = _bowl(raws)
        hole = raws["a"][:, 0] > 0.6
        return jnp.where(hole, jnp.inf, loss), terms, jnp.where(hole, 1, bad)

    _, best, hist = search(bowl_with_a_hole, RAW0, "cmaes", 8, 0.5, 40, seed=1)
    assert np.isfinite(hist[-1]["best_loss"]) and float(best["a"][0]) <= 0.6
    assert sum(h["n_candidates_bad"] for h in hist) > 0


def test_feasible_first_ranking_reaches_the_constrained_optimum_and_holds_the_fixed_reals():
    """Deb's rule (``Scores.infeasible``, the co-design's ranking): minimize the bowl subject to
    a[0] >= 1.5 (its unconstrained optimum, 1.0, is infeasible), searching every real but ``b``
    (``free``); the resumed search with a checkpoint is the uninterrupted one, bit for bit."""
    def constrained(raws):
        loss, _, bad = _bowl(raws)
        loss, a0 = np.asarray(loss, np.float64), np.asarray(raws["a"][:, 0])
        return Scores(loss, np.asarray(bad), [{"a0": float(x)} for x in a0], a0 < 1.5)

    free = np.array([True, True, True, False])  # ravel order: a (3), then b
    raw0 = {"a": jnp.array([2.0, 0.0, 0.0]), "b": jnp.array(0.0)}
    centre, best, hist = search(constrained, raw0, "cmaes", 8, 0.3, 80, seed=5, free=free, record="best")
    assert float(best["b"]) == 0.0 and float(centre["b"]) == 0.0
    np.testing.assert_allclose(np.asarray(best["a"]), [1.5, -2.0, 0.25], atol=2e-3)
    assert float(best["a"][0]) >= 1.5 and all(h["a0"] >= 1.5 for h in hist)  # every generation has a feasible best
    assert [h["step"] for h in hist] == list(range(81)) and all(0 <= h["member"] <= 8 for h in hist)
    assert hist[-1]["best_loss"] == pytest.approx(0.25 + 0.75, abs=1e-4)  # (1.5 - 1)^2 + 3 (0 - 0.5)^2


class _Stop(Exception):
    pass


@pytest.mark.parametrize("method", ["cmaes", "random"])
def test_a_stopped_search_resumed_equals_an_uninterrupted_one_bit_for_bit(tmp_path, method):
    whole = search(_bowl, RAW0, method, 6, 0.4, 12, seed=7)
    ck = Checkpoint(tmp_path / "w0.pkl", "key")

    def stop_after(g):
        def log(rec):
            if rec["step"] == g:
                raise _Stop  # after the generation's state is saved, as a kill after the write
        return log

    for g in (3, 8):
        with pytest.raises(_Stop):
            search(_bowl, RAW0, method, 6, 0.4, 12, seed=7, log=stop_after(g), checkpoint=ck)
    resumed = search(_bowl, RAW0, method, 6, 0.4, 12, seed=7, checkpoint=ck)
    for a, b in zip(jax.tree_util.tree_leaves(whole[:2]), jax.tree_util.tree_leaves(resumed[:2])):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    def drop(h):  # the wall times apart; NaN (a search has no gradient norm) as a value equal to itself
        return [{k: ("nan" if isinstance(v, float) and np.isnan(v) else v) for k, v in r.items() if k != "wall_s"}
                for r in h]

    assert drop(whole[2]) == drop(resumed[2])


def test_default_population_is_cmaes_rule():
    assert [default_population(n) for n in (1, 2, 10, 19)] == [4, 6, 10, 12]


TUNE_SPEC = """
[sweep]
name = "ts"
plant = "tendon"
seeds = 1
[[experiment]]
name = "e"
scenario = "square"
controllers = ["tuned/coop"]
points = [[0.24, 1.15, 1.5]]
[tune]
mode = "coop"
steps = 2
start_s = 0.5
horizon_s = 0.7
window_s = 0.1
seeds = 1
[[tune.train]]
scenario = "figure8"
points = [[0.24, 1.15, 1.5], [0.40, 0.80, 1.25]]
"""


@pytest.mark.parametrize("edit, field", [
    ('method = "nelder-mead"', "tune.method"),
    ("population = 3", "tune.population"),
    ("population = 2.5", "tune.population"),
    ("sigma = -0.1", "tune.sigma"),
    ("sigma = 0", "tune.sigma"),
])
def test_bad_method_population_or_sigma_is_one_line_naming_the_field(tmp_path, capsys, edit, field):
    p = tmp_path / "s.toml"
    p.write_text(TUNE_SPEC.replace("steps = 2", f"steps = 2\n{edit}"))
    assert cli.main(["tune", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and "\n" not in err and "Traceback" not in err


def test_the_default_method_leaves_the_tuning_hash_as_it_was():
    from mjx_quadarm.tune.run import tune_hash

    plain = spec.parse(TUNE_SPEC)
    assert "method" not in plain.tune.normalized()
    assert tune_hash(plain) == tune_hash(spec.parse(TUNE_SPEC.replace("steps = 2", 'steps = 2\nmethod = "adam"')))
    assert tune_hash(plain) != tune_hash(spec.parse(TUNE_SPEC.replace("steps = 2", 'steps = 2\nmethod = "cmaes"')))


def test_quadarm_tune_by_cmaes_writes_the_same_outputs_and_ranks_adams_loss(tmp_path):
    """The search through ``tune.run.tune``: the tuner's folder and files, the best no worse than the
    start, gains inside Assumption 2, the method in ``tune.json``; and the start's loss of the
    population program (whole rollouts) is the loss Adam's windows give on fresh anchors: both
    methods rank the same objective."""
    import json

    from mjx_quadarm.tune.run import TuneJob, make_objective, tune
    from mjx_quadarm.tune.windows import _flatten

    s = spec.parse(TUNE_SPEC.replace("steps = 2", 'steps = 3\nmethod = "cmaes"\npopulation = 4\nsigma = 0.3'))
    res = tune(TuneJob.of(s), tmp_path, progress=False)
    info = json.loads((Path(tmp_path) / "tuning" / "tune.json").read_text())
    assert info["method"] == "cmaes" and info["population"] == 4
    assert info["loss_best"] <= info["loss_start"] and all(v <= 0 for v in info["violations"].values())
    assert (Path(tmp_path) / "tuning" / "gains.toml").exists() and len(res.history) == 4
    assert not (Path(tmp_path) / "tuning" / "resume").exists()

    obj = make_objective(s)
    w, fleet, weights = obj.windows, obj.fleet, jnp.asarray(s.tune.weights, jnp.float32)
    anchors = jax.jit(w.anchors)(obj.raw0, fleet)
    n_v = fleet.scenario.shape[0]
    k0 = jnp.tile(w.start_steps + w.window_steps * jnp.arange(w.n_windows, dtype=jnp.int32), n_v)
    tiled = jax.tree_util.tree_map(lambda x: jnp.repeat(x, w.n_windows, axis=0), tuple(fleet))
    per_window, _ = jax.jit(jax.vmap(w.window_loss, in_axes=(None, None, 0, 0, 0, 0, 0, 0)))(
        obj.raw0, weights, *tiled, _flatten(anchors, 2), k0)
    np.testing.assert_allclose(res.history["loss"].iloc[0], float(jnp.mean(per_window)), rtol=2e-5)
