"""System identification (paper section 3.3): eq. 38 recovers the truth, fusion, correlations, the CLI."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mjx_quadarm import cli, sysid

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


def test_sysid_recovers_perturbed_parameters_on_noise_free_data_and_hybrid_beats_theory_with_noise(flights_spec):
    """Issue 7's acceptance on the tendon plant: noise-free, masses within 1 % and inertias within 5 %;
    with the spec's sensor noise, the hybrid model's validation correlation is at least the theory's."""
    clean = sysid.parse_spec(flights_spec.split("[montecarlo.noise]")[0])
    params, summary, _ = sysid.identify(clean)
    masses = params[params["parameter"].isin(["m0", "m1", "m2", "mp"])]
    assert masses["error_prior_pct"].abs().max() > 1.0  # the truth really is away from the prior
    assert masses["error_identified_pct"].abs().max() <= 1.0, masses
    # inertias the flight determines (information x N >= 1, i.e. >= 100 lambda: the prior's pull under 1 %)
    n = summary["n_train"].iloc[0]
    info = params.groupby("parameter")["information"].mean() * n
    determined = [p for p in info.index if p.startswith("I") and info[p] >= 1.0]
    assert set(determined) >= {"I0_xx", "I0_yy", "I0_zz"}
    inertias = params[params["parameter"].isin(determined)]
    assert inertias["error_identified_pct"].abs().max() <= 5.0, inertias
    # link 1 turns only about its own axis relative to the UAV, so its x and y inertias add to the
    # UAV's in every equation: only the sums are identifiable, and they are
    hidden = ["I1_xx", "I1_yy"]
    by = params.set_index(["seed", "parameter"])
    for seed in params["seed"].unique():
        for a in "xy":
            total = lambda c: by.loc[(seed, f"I0_{a}{a}"), c] + by.loc[(seed, f"I1_{a}{a}"), c]  # noqa: E731
            assert total("identified") == pytest.approx(total("truth"), rel=0.01)
    assert (info[hidden] < 0.1).all()  # and the data say so: less information than 10 lambda
    noisy = sysid.parse_spec(flights_spec)
    _, summary_n, per_dof = sysid.identify(noisy)
    assert np.all(np.isfinite(summary_n[["corr_theory", "corr_data", "corr_hybrid", "alpha"]].to_numpy()))
    assert (summary_n["corr_hybrid"] >= summary_n["corr_theory"]).all(), summary_n
    assert len(per_dof) == 2 * 10


@pytest.mark.parametrize("edit,field", [
    (lambda t: t.replace("train_fraction = 0.7", "train_fraction = 1.5"), "sysid.train_fraction"),
    (lambda t: t.replace("m_p = 0.24", "m_p = -0.24"), "sysid.m_p"),
    (lambda t: t.replace('plant = "tendon"', 'plant = "soft"'), "sysid.plant"),
    (lambda t: t.replace("[sysid.excitation]", "[sysid.excitation]\nfoo = 1"), "sysid.excitation.foo"),
    (lambda t: t.replace("[sysid]", "[sysid"), "malformed TOML"),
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
scenario = "figure8"
controllers = ["mcg/coop"]
m_p = [0.24]
l_p = [1.15]
speed = [1.5]
horizon_s = 4.5
model = "MODEL"
"""


def test_identified_and_hybrid_models_reach_the_controller_in_sweeps(tmp_path, capsys):
    from mjx_quadarm import engine, spec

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
