"""System identification (paper section 3.3): eq. 38 recovers the truth, fusion, correlations, the CLI."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mjx_quadarm import cli
from mjx_quadarm.model.params import to_vector
from mjx_quadarm.sysid import identification as sysid
from mjx_quadarm.sysid.pipeline import identify
from mjx_quadarm.sysid.spec import parse_spec

ROOT = Path(__file__).resolve().parents[1]


def test_filtfilt_is_zero_phase_and_passes_dc():
    t = np.arange(4000) * 1e-3
    x = 2.0 + np.sin(2 * np.pi * 2.0 * t)
    y = sysid.filtfilt(x, 20.0, 1e-3)
    np.testing.assert_allclose(y[500:-500], x[500:-500], atol=2e-3)  # 2 Hz passes, no delay
    noisy = x + np.random.default_rng(0).standard_normal(len(x))
    assert np.std(sysid.filtfilt(noisy, 20.0, 1e-3) - x) < 0.25  # white noise mostly removed


def test_eq38_recovers_a_linear_model_exactly_and_the_prior_holds_unexcited_parameters():
    rng = np.random.default_rng(1)
    xi_true = np.array([1.5, 0.1, 0.2, 0.3, 2e-2, 1e-2, 1e-2, 2e-4, 2e-4, 5e-5, 2e-4, 2e-4, 1e-4])
    A = rng.standard_normal((500, 10, 13)) * xi_true[None, None, :] ** -1 * 1e-2
    A[:, :, 12] = 0.0  # parameter 12 never excited
    b = np.einsum("nij,j->ni", A, xi_true)
    prior = xi_true * 1.05
    ident = sysid.fuse(A[:350], b[:350], A[350:], b[350:], prior, 0.05 * prior, 0.01)
    np.testing.assert_allclose(ident.xi_data[:12], xi_true[:12], rtol=1e-3)
    assert ident.xi_data[12] == pytest.approx(prior[12])
    assert ident.sigma2_data < 1e-3 * ident.sigma2_theory and ident.alpha < 1e-3


@pytest.fixture(scope="module")
def flights_spec():
    text = (ROOT / "sweeps" / "sysid.toml").read_text()
    return text.replace("seeds = 4", "seeds = 2")


def test_two_null_directions_change_no_equation_and_eleven_combinations_are_identifiable(x64):
    """The structural identifiability of eq. 38's 13 parameters, on random states (float64): both
    ``NULL_DIRECTIONS`` leave every row of the regression unchanged, the stacked actuated rows have
    rank 11, and the 11 ``BASE_PARAMS`` are orthogonal to the null directions and complete."""
    import jax
    import jax.numpy as jnp

    from mjx_quadarm.model.params import nominal_vehicle

    v = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), nominal_vehicle())
    rng = np.random.default_rng(3)
    n = 64
    q = np.concatenate([rng.normal(0, 1, (n, 3)), rng.uniform(-0.8, 0.8, (n, 3)), rng.uniform(-3, 3, (n, 1)),
                        rng.uniform(-1, 1, (n, 3))], axis=1)
    qd, qdd, u = rng.normal(0, 2, (n, 10)), rng.normal(0, 5, (n, 10)), rng.normal(0, 1, (n, 6))
    rows_of = jax.jit(jax.vmap(sysid.regression_rows, in_axes=(None, 0, 0, 0, 0)))  # (eager dispatch is slow)
    A, _ = rows_of(v, *(jnp.asarray(x) for x in (q, qd, qdd, u)))
    A = np.asarray(A)  # (n, 10, 13)
    C_null = sysid.combination_matrix(sysid.NULL_DIRECTIONS)
    for d in C_null:
        assert np.linalg.norm(A @ d) <= 1e-12 * np.linalg.norm(A) * np.linalg.norm(d)
    xi = np.asarray(to_vector(v))
    s = np.linalg.svd((A[:, sysid.ACTUATED] * xi).reshape(-1, 13), compute_uv=False)
    assert s[10] > 1e-8 * s[0] and s[11] < 1e-12 * s[0], s / s[0]  # exactly two null directions
    C_base = sysid.combination_matrix([c for _, c in sysid.BASE_PARAMS])
    np.testing.assert_array_equal(C_base @ C_null.T, 0.0)
    assert np.linalg.matrix_rank(np.vstack([C_base, C_null])) == 13


@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
def test_sysid_recovers_perturbed_parameters_on_noise_free_data_and_hybrid_beats_theory_with_noise(flights_spec):
    """Issue 7's acceptance on the tendon plant: noise-free (rows weighted by their residuals), the masses within
    1 % and every identifiable inertia (the seven base combinations; the individual link inertias
    are not identifiable by any data) within 5 %; with the spec's sensor noise, the hybrid model's
    validation correlation is at least the theory's (the spec's defaults)."""
    # noise-free data are weighed by their (small) residuals: eq. 38 as feasible GLS (docs/sysid.md)
    text = flights_spec.split("[montecarlo.noise]")[0].replace('weighting = "force"', 'weighting = "residual"')
    clean = parse_spec(text)
    assert (clean.integrator, clean.weighting, clean.reg_lambda) == ("RK4", "residual", 0.01)
    params, summary, _, base = identify(clean)
    masses = params[params["parameter"].isin(["m0", "m1", "m2", "mp"])]
    assert masses["error_prior_pct"].abs().max() > 1.0  # the truth really is away from the prior
    assert masses["error_identified_pct"].abs().max() <= 1.0, masses
    inertias = base[base["base_parameter"].str.startswith("I")]
    assert inertias["base_parameter"].nunique() == 7
    assert inertias["error_prior_pct"].abs().max() > 5.0  # the prior alone would miss them
    assert inertias["error_identified_pct"].abs().max() <= 5.0, inertias
    # on the flight's data the null directions carry no information, every base direction some
    assert (summary["null_information_max"] < 1e-6 * summary["weakest_base_information"]).all()
    assert summary["physical_identified"].all()
    noisy = parse_spec(flights_spec)
    _, summary_n, per_dof, _ = identify(noisy)
    assert np.all(np.isfinite(summary_n[["corr_theory", "corr_data", "corr_hybrid", "alpha"]].to_numpy()))
    assert (summary_n["corr_hybrid"] >= summary_n["corr_theory"]).all(), summary_n
    assert len(per_dof) == 2 * 10


@pytest.mark.parametrize("edit,field", [
    (lambda t: t.replace("train_fraction = 0.7", "train_fraction = 1.5"), "sysid.train_fraction"),
    (lambda t: t.replace("m_p = 0.24", "m_p = -0.24"), "sysid.m_p"),
    (lambda t: t.replace('plant = "tendon"', 'plant = "soft"'), "sysid.plant"),
    (lambda t: t.replace("[sysid.excitation]", "[sysid.excitation]\nfoo = 1"), "sysid.excitation.foo"),
    (lambda t: t.replace("[sysid]", "[sysid"), "malformed TOML"),
    (lambda t: t.replace('integrator = "RK4"', 'integrator = "implicit"'), "sysid.integrator"),
    (lambda t: t.replace('weighting = "force"', 'weighting = "none"'), "sysid.weighting"),
])
def test_bad_sysid_spec_exits_2_naming_the_field(tmp_path, capsys, edit, field):
    p = tmp_path / "s.toml"
    p.write_text(edit((ROOT / "sweeps" / "sysid.toml").read_text()))
    assert cli.main(["sysid", str(p), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and field in err[0], err


def _fake_sysid(folder: Path, factors: dict, base_seed=0, perturbation=(0.05, 0.0, 0.0)):
    """A sysid folder with given per-seed factors (what a sweep reads), without flying."""
    import json

    rows = []
    for (seed, kind), f in factors.items():
        for j, p in enumerate(sysid.PARAMS):
            rows.append({"seed": seed, "parameter": p, "kind": kind, "f": f[j]})
    df = pd.DataFrame(rows).pivot_table(index=["seed", "parameter"], columns="kind", values="f").reset_index()
    df = df.rename(columns={"identified": "factor_identified", "hybrid": "factor_hybrid"})
    folder.mkdir(parents=True)
    df.to_parquet(folder / "params.parquet")
    (folder / "sysid.json").write_text(json.dumps({"spec": {"base_seed": base_seed, "perturbation": dict(
        zip(("sigma_mass", "sigma_inertia", "sigma_length"), perturbation))}}))


SPEC = """
[sweep]
name = "tt"
plant = "tendon"
seeds = 1
chunk_size = 4
sysid = "sys"
[montecarlo]
sigma_mass = 0.05
sigma_inertia = 0.0
sigma_length = 0.0
[[experiment]]
name = "e"
scenario = "square"
controllers = ["mcg/coop"]
m_p = [0.24]
l_p = [1.15]
speed = [1.5]
horizon_s = 4.5
model = "MODEL"
"""


@pytest.mark.slow  # compiles its own program: over a minute on 2 cores (CI's budget)
def test_identified_and_hybrid_models_reach_the_controller_in_sweeps(tmp_path, capsys):
    from mjx_quadarm.sweep import engine, spec

    ones, scaled = np.ones(13), np.r_[1.1, np.ones(12)]
    _fake_sysid(tmp_path / "sys", {(0, "identified"): scaled, (0, "hybrid"): ones})
    rows = {}
    for m in ("nominal", "hybrid", "identified"):
        p = tmp_path / f"{m}.toml"
        p.write_text(SPEC.replace("MODEL", m))
        rows[m] = engine.sweep(spec.load(p), tmp_path / m, progress=False).rows
    cols = ["rms_error_m", "max_swing_deg", "true_mp"]
    pd.testing.assert_frame_equal(rows["nominal"][cols], rows["hybrid"][cols])  # factors 1: the nominal model
    assert rows["identified"]["rms_error_m"].iloc[0] != rows["nominal"]["rms_error_m"].iloc[0]
    assert list(rows["identified"]["model"]) == ["identified"]
    p = tmp_path / "bad.toml"
    p.write_text(SPEC.replace("MODEL", "hybrid").replace("seeds = 1", "seeds = 2"))
    assert cli.main(["sweep", str(p), "--out", str(tmp_path / "x")]) == 2
    assert "experiment.e.seeds" in capsys.readouterr().err
    p.write_text(SPEC.replace("MODEL", "hybrid").replace('sysid = "sys"\n', ""))
    assert cli.main(["sweep", str(p), "--out", str(tmp_path / "x")]) == 2
    assert "experiment.e.model" in capsys.readouterr().err
    # a model with a mass that is not positive (noisy data can give one) is refused, naming it
    _fake_sysid(tmp_path / "neg", {(0, "identified"): np.r_[1.0, -0.3, np.ones(11)], (0, "hybrid"): ones})
    p.write_text(SPEC.replace("MODEL", "identified").replace('sysid = "sys"', 'sysid = "neg"'))
    assert cli.main(["sweep", str(p), "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err
    assert "m1" in err and "not physical" in err and len(err.strip().splitlines()) == 1
