"""``DIR/SYSID.md``: identified parameters against the truth, residual variances, fusion weight, correlations.

The paper reports one number for its hybrid model, a validation correlation of 0.691 (section
3.3); we report ours per seed and DOF for the theory (nominal), data (eq. 38) and hybrid
(eq. 42) models, with means and 95 % Student-t intervals over the seeds.
"""

from __future__ import annotations

import time
from pathlib import Path

import pandas as pd

from mjx_quadarm.analysis.tables import markdown_lines, mean_ci_text

PAPER_CORRELATION = 0.691


def _error_table(df: pd.DataFrame, key: str, label: str, information: bool) -> pd.DataFrame:
    out = []
    for p, g in df.groupby(key, sort=False):
        row = {label: p, "nominal (prior)": f"{g['prior'].iloc[0]:.4g}",
               "|error| prior [%]": mean_ci_text(g["error_prior_pct"].abs()),
               "|error| identified [%]": mean_ci_text(g["error_identified_pct"].abs()),
               "max |error| identified [%]": f"{g['error_identified_pct'].abs().max():.3g}",
               "|error| hybrid [%]": mean_ci_text(g["error_hybrid_pct"].abs())}
        if information:
            row["information [-]"] = f"{g['information'].mean():.3g}"
        row["prior share [-]"] = f"{g['prior_share'].mean():.2g}" if "prior_share" in g else ""
        out.append(row)
    return pd.DataFrame(out)


def parameter_table(params: pd.DataFrame) -> pd.DataFrame:
    """The 13 parameters of eq. 38: |error| of prior, identified and hybrid, information and prior share."""
    return _error_table(params, "parameter", "parameter", information=True)


def base_table(base: pd.DataFrame) -> pd.DataFrame:
    """The 11 identifiable (base) parameters: |error| of prior, identified and hybrid, and the prior's share."""
    return _error_table(base, "base_parameter", "base parameter", information=False)


def correlation_table(summary: pd.DataFrame, per_dof: pd.DataFrame) -> pd.DataFrame:
    """Per model: ours (both signals filtered, q_ddot from rate differences) and, where the columns
    exist, the paper's way (only the measured q_ddot filtered, from position second differences)."""
    ways = [("", "")] + ([("_paper", " (paper's way)")] if "corr_theory_paper" in summary else [])

    def cells(df):
        return {f"{m}{label}": mean_ci_text(df[f"corr_{m}{suffix}"]) for suffix, label in ways
                for m in ("theory", "data", "hybrid")}

    rows = [{"DOF": "mean of 10", **cells(summary), "paper (hybrid)": f"{PAPER_CORRELATION}"}]
    for d, g in per_dof.groupby("dof", sort=False):
        rows.append({"DOF": d, **cells(g), "paper (hybrid)": ""})
    return pd.DataFrame(rows)


def write_sysid_report(out, spec, params, summary, per_dof, meta, base=None) -> Path:
    out = Path(out)
    s = summary
    lines = [f"# System identification: {spec.name}", "",
             f"Written {time.strftime('%Y-%m-%d %H:%M')} on {meta['device']} (jax {meta['jax_version']}, mjx_quadarm "
             f"{meta['package_version']}, commit {meta['git_commit']}), {meta['wall_time_s']:.0f} s.", "",
             f"- {len(spec.seeds)} Monte-Carlo vehicles (base seed {spec.base_seed}) around m_p = {spec.m_p:g} kg, "
             f"l_p = {spec.l_p:g} m; true masses perturbed {spec.perturbation.sigma_mass:g}, inertias "
             f"{spec.perturbation.sigma_inertia:g} (relative sigma); the {spec.plant} plant.",
             f"- Excitation: {spec.excitation.duration_s:g} s at 1 kHz (horizontal chirp {spec.excitation.a_xy:g} m / {spec.excitation.acc_xy:g} m/s², "
             f"vertical steps {spec.excitation.a_z:g} m, yaw and arm torque chirps {spec.excitation.a_yaw:g} / "
             f"{spec.excitation.a_arm:g} N m); first {spec.skip_s:g} s left out; "
             f"{spec.train_fraction:.0%} train / {1 - spec.train_fraction:.0%} validation (chronological).",
             "- Sensor noise (per sample): " + (", ".join(f"{k} {v:g}" for k, v in spec.noise._asdict().items() if v)
                                                 or "none") + ".",
             f"- Eq. 38: lambda = {spec.reg_lambda:g}, prior tolerances {spec.prior_sigma_mass:g} (masses) and "
             f"{spec.prior_sigma_inertia:g} (inertias), rows weighted by "
             + ("each DOF's residual standard deviation (feasible GLS)" if spec.weighting == "residual"
                else "each DOF's RMS generalized force") + f"; Butterworth {spec.cutoff_hz:g} Hz (zero phase).",
             f"- The flights ({spec.integrator} integrator): max |alpha2| {s['alpha2_max_abs_rad'].max():.2f} rad (joint-2 limit of the tendon "
             f"plant: 1.05 rad), max swing angle {s['swing_max_rad'].max():.2f} rad; identified model physical "
             f"(every mass and inertia positive) in {int(s['physical_identified'].sum())}/{len(s)} seeds, hybrid in "
             f"{int(s['physical_hybrid'].sum())}/{len(s)}.", ""]
    if base is not None:
        lines += ["## Identifiable (base) parameters (over seeds: mean ± 95 % interval of |error| against the truth)",
                  "",
                  "Two directions of the 13 parameters change no equation of motion for any motion of the assembled "
                  "vehicle (link 1 turns relative to the UAV only about z, link 2 relative to link 1 only about y): "
                  "`I1_xx + I1_yy` moved into `I0_xx, I0_yy`, and the mean of `I2_xx, I2_zz` moved into "
                  "`I1_xx, I1_zz` (`sysid.NULL_DIRECTIONS`). No flight identifies them; what any flight can identify "
                  "are these 11 combinations (`sysid.BASE_PARAMS`, I1_yy and I2_zz eliminated). On these data the "
                  f"data term's curvature along the null directions is at most {s['null_information_max'].max():.2g} "
                  f"lambda (rounding), against {s['weakest_base_information'].min():.3g} lambda for the weakest "
                  "identifiable direction (the third-smallest eigenvalue of the normal matrix).",
                  "",
                  "`prior share`: the share of the estimate that eq. 38's prior decides on exact data (0: the data "
                  "alone, 1: the prior alone; lambda / (h + lambda) along an eigenvector of the normal matrix).", ""]
        lines += markdown_lines(base_table(base))
        lines += [""]
    lines += ["## The 13 parameters (over seeds: mean ± 95 % interval of |error| against the truth)", "",
              "`information`: the diagonal of the data term's normal matrix per training sample, in prior-sigma "
              "units (large: the data determine the parameter; near 0: the prior does). Individual link inertias "
              "inside the null directions are decided by the prior (see above).", ""]
    lines += markdown_lines(parameter_table(params))
    lines += ["", "## Residual variances and fusion weight (validation set)", "",
              f"sigma^2_theory {mean_ci_text(s['sigma2_theory'])}, sigma^2_data {mean_ci_text(s['sigma2_data'])} (row-scaled, "
              f"dimensionless), alpha = sigma^2_data / (sigma^2_theory + sigma^2_data) = {mean_ci_text(s['alpha'])}.", "",
              "## Correlation of predicted and measured accelerations (validation set)", ""]
    lines += markdown_lines(correlation_table(summary, per_dof))
    hyb, th = s["corr_hybrid"].mean(), s["corr_theory"].mean()
    lines += ["", f"Hybrid {hyb:.3f} vs theory {th:.3f} (mean over seeds; hybrid ≥ theory in "
                  f"{int((s['corr_hybrid'] >= s['corr_theory'] - 1e-12).sum())}/{len(s)} seeds); the paper's "
                  f"{PAPER_CORRELATION} (its hybrid model, its data) is beside it for reference only: the value depends "
                  f"on the data's noise and excitation as much as on the model. Neither of our statistics is "
                  f"comparable with the paper's 0.691: its models carry a model mismatch (massless cable, rigid links, "
                  f"no aerodynamics against its plant, section 3.3), ours are built from the plant's own nominal "
                  f"parameters and start close to the truth. \"Paper's way\": the measured q_ddot from position "
                  f"second differences and filtered, the prediction unfiltered (section 3.3); ours filters both and "
                  f"differentiates the rates. The paper's way lands near 0.69-0.73 for every model, near-exact ones "
                  f"included: it measures the noise of twice-differentiated positions more than the model.", "",
              "Files: `params.parquet` (per seed and parameter: truth, prior, identified, hybrid, errors, factors), "
              "`base_params.parquet` (per seed and base parameter), "
              "`summary.parquet`, `correlation_per_dof.parquet`, `sysid.json`.", ""]
    path = out / "SYSID.md"
    path.write_text("\n".join(lines))
    return path
