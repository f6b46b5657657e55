"""``quadarm sysid``'s pipeline (paper section 3.3): the flights, eq. 38 per seed, the fusion of
eqs. 39-42 and the correlations, written as Parquet; and the identified models that runs and
sweeps read back (``load_models``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from mjx_quadarm import __version__
from mjx_quadarm.core.provenance import config_hash, git_commit, write_parquet_atomic
from mjx_quadarm.model.params import from_vector, to_vector
from mjx_quadarm.sysid.flights import excitation_flights
from mjx_quadarm.sysid.identification import (BASE_PARAMS, DOF_NAMES, NULL_DIRECTIONS, PARAMS, combination_matrix,
                                              correlations, filtfilt, fuse, predicted_acceleration, prior_share,
                                              regression_rows)
from mjx_quadarm.sysid.spec import SysidSpec, load_spec


def identify(spec: SysidSpec, progress=None):
    """Run the three stages for every seed; return ``(params, summary, per_dof)`` DataFrames."""
    q_all, qd_all, u_all, xi_true_all, lp_all, nominal, dt = excitation_flights(spec)
    xi_prior = np.asarray(to_vector(jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), nominal)))
    sigma = xi_prior * np.r_[np.full(4, spec.prior_sigma_mass), np.full(9, spec.prior_sigma_inertia)]
    rows_fn = jax.jit(jax.vmap(regression_rows, in_axes=(None, 0, 0, 0, 0)))
    pred_fn = jax.jit(jax.vmap(lambda v, xi, q, qd, u: predicted_acceleration(from_vector(v, xi), q, qd, u),
                               in_axes=(None, None, 0, 0, 0)))

    params, summary, per_dof, base = [], [], [], []
    C_base = combination_matrix([c for _, c in BASE_PARAMS])
    C_null = combination_matrix(NULL_DIRECTIONS)
    for i, seed in enumerate(spec.seeds):
        q, qd, u = q_all[i], qd_all[i], u_all[i]
        k0 = max(1, int(round(spec.skip_s / dt)))
        k = np.arange(k0, len(q) - 1)
        qdd = (qd[k + 1] - qd[k - 1]) / (2 * dt)
        uk = 0.5 * (u[k - 1] + u[k])  # the inputs over the two steps the central difference spans
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        template = nominal._replace(lp=jnp.float32(lp_all[i]))  # the cable length is measured, not identified
        A, b = (np.asarray(x, np.float64) for x in jax.device_get(rows_fn(template, f32(q[k]), f32(qd[k]), f32(qdd),
                                                                           f32(uk))))
        A = filtfilt(A, spec.cutoff_hz, dt)
        b = filtfilt(b, spec.cutoff_hz, dt)
        qdd_f = filtfilt(qdd, spec.cutoff_hz, dt)
        # the paper's section 3.3 statistic: q_ddot from position second differences, filtered, against
        # the unfiltered prediction
        qdd_pos_f = filtfilt((q[k + 1] - 2 * q[k] + q[k - 1]) / dt**2, spec.cutoff_hz, dt)
        n_train = int(round(spec.train_fraction * len(k)))
        tr, va = slice(0, n_train), slice(n_train, None)
        ident = fuse(A[tr], b[tr], A[va], b[va], xi_prior, sigma, spec.reg_lambda, spec.weighting)
        xi_true = xi_true_all[i]
        share = prior_share(ident.normal_matrix, sigma, spec.reg_lambda, np.eye(len(PARAMS)))
        share_base = prior_share(ident.normal_matrix, sigma, spec.reg_lambda, C_base)
        # the structural null directions, checked on the data: the data term's curvature along them,
        # in units of lambda (0 up to rounding; the weakest identifiable direction is far above it)
        V = C_null / sigma[None, :]
        null_info = np.einsum("ij,jk,ik->i", V, ident.normal_matrix, V) / np.einsum("ij,ij->i", V, V) / spec.reg_lambda
        eig = np.linalg.eigvalsh(ident.normal_matrix) / spec.reg_lambda
        corr, corr_paper = {}, {}
        for name, xi in (("theory", ident.xi_prior), ("data", ident.xi_data), ("hybrid", ident.xi_hybrid)):
            pred = np.asarray(jax.device_get(pred_fn(template, f32(xi), f32(q[k][va]), f32(qd[k][va]), f32(uk[va]))),
                              np.float64)
            corr[name] = correlations(filtfilt(pred, spec.cutoff_hz, dt), qdd_f[va])
            corr_paper[name] = correlations(pred, qdd_pos_f[va])
        for j, p in enumerate(PARAMS):
            params.append({"seed": seed, "parameter": p, "truth": xi_true[j], "prior": ident.xi_prior[j],
                           "identified": ident.xi_data[j], "hybrid": ident.xi_hybrid[j],
                           "error_prior_pct": 100 * (ident.xi_prior[j] / xi_true[j] - 1),
                           "error_identified_pct": 100 * (ident.xi_data[j] / xi_true[j] - 1),
                           "error_hybrid_pct": 100 * (ident.xi_hybrid[j] / xi_true[j] - 1),
                           "information": ident.information[j], "prior_share": share[j],
                           "factor_identified": ident.xi_data[j] / ident.xi_prior[j],
                           "factor_hybrid": ident.xi_hybrid[j] / ident.xi_prior[j]})
        for j, (name, _) in enumerate(BASE_PARAMS):
            val = {m: float(C_base[j] @ x) for m, x in (("truth", xi_true), ("prior", ident.xi_prior),
                                                        ("identified", ident.xi_data), ("hybrid", ident.xi_hybrid))}
            base.append({"seed": seed, "base_parameter": name, **val,
                         **{f"error_{m}_pct": 100 * (val[m] / val["truth"] - 1) for m in ("prior", "identified", "hybrid")},
                         "prior_share": share_base[j]})
        summary.append({"seed": seed, "n_train": n_train, "n_validation": len(k) - n_train,
                        "physical_identified": bool(np.all(ident.xi_data > 0)),
                        "physical_hybrid": bool(np.all(ident.xi_hybrid > 0)),
                        "null_information_max": float(null_info.max()),
                        "weakest_base_information": float(eig[len(NULL_DIRECTIONS)]),
                        "alpha2_max_abs_rad": float(np.abs(q_all[i][:, 7]).max()),
                        "swing_max_rad": float(np.abs(q_all[i][:, 8:10]).max()),
                        "sigma2_theory": ident.sigma2_theory, "sigma2_data": ident.sigma2_data, "alpha": ident.alpha,
                        **{f"corr_{m}": float(np.nanmean(c)) for m, c in corr.items()},
                        **{f"corr_{m}_paper": float(np.nanmean(c)) for m, c in corr_paper.items()}})
        for j, d in enumerate(DOF_NAMES):
            per_dof.append({"seed": seed, "dof": d, **{f"corr_{m}": float(c[j]) for m, c in corr.items()},
                            **{f"corr_{m}_paper": float(c[j]) for m, c in corr_paper.items()}})
        if progress is not None:
            progress(f"seed {seed}: alpha {ident.alpha:.3f}, correlation theory {np.nanmean(corr['theory']):.3f}, "
                     f"data {np.nanmean(corr['data']):.3f}, hybrid {np.nanmean(corr['hybrid']):.3f}")
    return pd.DataFrame(params), pd.DataFrame(summary), pd.DataFrame(per_dof), pd.DataFrame(base)


def run_sysid(spec, out, progress=print):
    """Identify and write the Parquet files and ``sysid.json`` (``commands.sysid``, the Python function
    of ``quadarm sysid``, adds ``SYSID.md``); return ``(params, summary, per_dof, base, meta)``."""
    if not isinstance(spec, SysidSpec):
        spec = load_spec(spec)
    out = Path(out)
    t0 = time.perf_counter()
    params, summary, per_dof, base = identify(spec, progress)
    wall = time.perf_counter() - t0
    dev = jax.devices()[0]
    meta = {"spec": spec.normalized(), "config_hash": config_hash(spec.normalized()), "package_version": __version__,
            "git_commit": git_commit(), "jax_version": jax.__version__, "device": f"{dev.platform}:{dev.device_kind}",
            "wall_time_s": wall, "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    for df in (params, summary, per_dof, base):
        df["config_hash"] = meta["config_hash"]
    write_parquet_atomic(params, out / "params.parquet")
    write_parquet_atomic(base, out / "base_params.parquet")
    write_parquet_atomic(summary, out / "summary.parquet")
    write_parquet_atomic(per_dof, out / "correlation_per_dof.parquet")
    (out / "sysid.json").write_text(json.dumps(meta, indent=1))
    return params, summary, per_dof, base, meta


class IdentifiedModels(NamedTuple):
    """What a sweep or run needs from a sysid folder: per-seed factors and how they were drawn."""

    factors: dict  # {(seed, "identified" | "hybrid"): (13,) factors relative to the nominal model}
    base_seed: int
    perturbation: tuple
    folder: str

    def model_factors(self, seed: int, model: str) -> np.ndarray:
        """The factors of one seed's model; ``ValueError`` naming the parameter if it is not physical
        (a mass or inertia that is not positive: noisy data can give that, see docs/sysid.md)."""
        f = self.factors[(int(seed), model)]
        bad = [PARAMS[j] for j in range(len(PARAMS)) if not np.isfinite(f[j]) or f[j] <= 0]
        if bad:
            raise ValueError(f"sysid: {self.folder} seed {seed}: the {model} model's {bad[0]} is {f[PARAMS.index(bad[0])]:.3g}"
                             f" x nominal, not physical; use another model or re-identify (docs/sysid.md)")
        return f


def load_models(folder) -> IdentifiedModels:
    """Read ``params.parquet`` and ``sysid.json`` of a ``quadarm sysid`` folder; ``ValueError`` naming it."""
    folder = Path(folder)
    try:
        params = pd.read_parquet(folder / "params.parquet")
        meta = json.loads((folder / "sysid.json").read_text())
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"sysid: {folder} is not a quadarm sysid folder ({type(e).__name__}: {e})") from None
    factors = {}
    for seed, g in params.groupby("seed"):
        g = g.set_index("parameter").loc[list(PARAMS)]
        factors[(int(seed), "identified")] = g["factor_identified"].to_numpy(np.float64)
        factors[(int(seed), "hybrid")] = g["factor_hybrid"].to_numpy(np.float64)
    try:
        s = meta["spec"]
        return IdentifiedModels(factors, int(s["base_seed"]), tuple(s["perturbation"].values()), str(folder))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"sysid: {folder}/sysid.json lacks the spec's base seed or perturbation ({e})") from None
