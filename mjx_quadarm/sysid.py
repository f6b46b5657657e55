"""Data-driven model enhancement (paper section 3.3): excitation flights, eq. 38, fusion (eqs. 39-42).

``identify(spec)`` flies one excitation flight per Monte-Carlo seed (the true vehicle perturbed
as in a sweep, keys ``row_keys(base_seed, seed)``), on the spec's plant, sampled at 1 kHz:

1. **Excitation.** The pd controller (Table 4 gains, stiffer arm joints) tracks the hover point
   plus a horizontal chirp (0.1 -> 1.0 Hz) and a sequence of vertical steps; chirp torques are
   added on yaw and on both arm joints. Sensor noise (``[sysid.noise]``) is added to the recorded
   ``(q, q_dot)`` exactly as the sweep adds it (``montecarlo.noise_vector``).
2. **Data.** ``q_ddot`` is the second-order central difference of the measured rates
   ``(q_dot[k+1] - q_dot[k-1]) / 2 dt``; ``u`` is the applied input (rotor speeds through the
   allocation, lagged joint torques). The dynamics are linear in
   ``xi = [m0, m1, m2, mp, I0 (3), I1 (3), I2 (3)]`` (13 entries: the model's inertias are
   diagonal, so the paper's "25" does not apply), ``M(q, xi) q_ddot + h(q, q_dot, xi) - B u = A(q,
   q_dot, q_ddot) xi - b``; every column of ``A`` and ``b`` is filtered by the zero-phase
   (forward-backward) second-order Butterworth low-pass at 20 Hz, which keeps a constant ``xi`` an
   exact solution. The first 70 % of the samples train, the last 30 % validate.
3. **Eq. 38.** ``min sum_i ||A_i xi - b_i||^2 + lambda ||(xi - xi_prior) / sigma||^2``, solved
   exactly by the regularized normal equations over the eight actuated rows (the swing rows are
   homogeneous in ``m_p`` and identify nothing, see ``fuse``), each DOF's rows divided by the RMS
   of that DOF's generalized force under the prior, ``A xi_prior`` (forces and torques count alike) and ``sigma`` the prior tolerances (5 % masses,
   10 % inertias; the paper's ``W = diag(sigma^2)`` read as the Mahalanobis weight ``diag(1/sigma^2)``).
   As in the paper the data term is a sum over the training samples, so with ``lambda = 0.01``
   the prior decides only the directions the data do not excite. The cable length is taken as measured (the truth's
   ``l_p``, as a tape measure gives it), not identified: it is geometry, and the model is not
   linear in it.
   ``weighting = "residual"`` solves it a second time with each DOF's rows divided by its residual
   standard deviation from the first solve (feasible GLS: on clean data the prior then has almost
   no say; with noisy data it lets the errors-in-variables bias through, see docs/sysid.md).
   The flights use ``integrator = "RK4"`` by default: MuJoCo's semi-implicit Euler at 1 kHz, seen
   through the central differences, leaves an O(dt) residual that biases weak combinations.
4. **Fusion (eqs. 39-42).** ``sigma^2_theory``, ``sigma^2_data``: mean squared (row-scaled)
   residual on the validation set; ``alpha = s_data / (s_theory + s_data)``;
   ``X_hybrid = alpha X_theory + (1 - alpha) X_data``. M, C and G are linear in ``xi``, so the hybrid
   model is the model of ``xi_hybrid = alpha xi_theory + (1 - alpha) xi_data`` (exactly).
5. **Correlation (section 3.3).** Pearson correlation of ``M^-1 (B u - h)`` and the measured
   (filtered) ``q_ddot`` on the validation set, per DOF and averaged over the 10 DOFs, for the
   theory, data and hybrid models: ``corr_*`` with both signals filtered and ``q_ddot`` from rate
   differences (ours), ``corr_*_paper`` the paper's way (only the measured ``q_ddot`` filtered, from
   position second differences). Neither is comparable with the paper's 0.691: its models carry
   a model mismatch (CAD parameters against a different plant) that ours, built from
   the plant's own Monte-Carlo nominal, does not.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import dynamics as dyn
from ._callable import make_callable
from .params import VehicleParams, from_vector, scale_vehicle, to_vector  # noqa: F401 (re-exported)

PARAMS = ("m0", "m1", "m2", "mp") + tuple(f"I{b}_{a}{a}" for b in range(3) for a in "xyz")
DOF_NAMES = ("x0", "y0", "z0", "phi", "theta", "psi", "alpha1", "alpha2", "theta_x", "theta_y")


def residual(v: VehicleParams, q, qd, qdd, u):
    """``M q_ddot + C q_dot + G - B u`` (10,) (the left side of eq. 38's data term)."""
    return dyn.mass_matrix(v, q) @ qdd + dyn.coriolis_vector(v, q, qd) + dyn.gravity_vector(v, q) - \
        dyn.input_matrix(q) @ u


def regression_rows(template: VehicleParams, q, qd, qdd, u):
    """``(A, b)`` (10 x 13, 10) with ``residual(xi) = A xi - b`` at one sample (exact: linear in ``xi``)."""
    xi0 = jnp.zeros(13, q.dtype)
    f = lambda xi: residual(from_vector(template, xi), q, qd, qdd, u)  # noqa: E731
    r0 = f(xi0)
    A = jax.jacfwd(f)(xi0)
    return A, -r0


def predicted_acceleration(v: VehicleParams, q, qd, u):
    """``M^-1 (B u - C q_dot - G)`` (eq. 9)."""
    return dyn.forward_dynamics(v, q, qd, u)


# ---------------------------------------------------------------------------------------------- filters
def butterworth_coefficients(cutoff_hz: float, dt: float):
    """``(b, a)`` of the second-order Butterworth low-pass (``estimation.butterworth2``, as NumPy float64)."""
    from .estimation import butterworth2

    b0, b1, b2, a1, a2 = (float(c) for c in butterworth2(cutoff_hz, dt))
    return np.array([b0, b1, b2]), np.array([1.0, a1, a2])


def _lfilter(b, a, x):
    """Direct-form-II-transposed IIR filter along axis 0 (NumPy, float64), started at rest on ``x[0]``."""
    y = np.empty_like(x)
    # start in the steady state of a constant input x[0] (unit DC gain), so no start transient
    z1 = x[0] * (1.0 - b[0])
    z2 = x[0] * (b[2] - a[2])
    for i in range(len(x)):
        xi = x[i]
        yi = b[0] * xi + z1
        z1 = b[1] * xi - a[1] * yi + z2
        z2 = b[2] * xi - a[2] * yi
        y[i] = yi
    return y


def filtfilt(x, cutoff_hz: float, dt: float):
    """Zero-phase forward-backward Butterworth low-pass of ``x`` (time along axis 0)."""
    b, a = butterworth_coefficients(cutoff_hz, dt)
    x = np.asarray(x, np.float64)
    flat = x.reshape(len(x), -1)
    y = _lfilter(b, a, flat)
    y = _lfilter(b, a, y[::-1])[::-1]
    return y.reshape(x.shape)


# ---------------------------------------------------------------------------------------------- identifiability
# Two directions of ``xi`` change no equation of motion for any motion of the assembled vehicle
# (structural, so no flight can identify them; the "regrouping" of Gautier & Khalil's base
# parameters). Link 1 turns relative to the UAV only about the body z axis, so the UAV and link 1
# share the angular velocity's x and y components: link 1's x-y inertia enters the UAV's
# equations only through its rotation-invariant part, added to the UAV's I_xx and I_yy, plus its
# anisotropy, which turns with alpha1. Link 2 turns relative to link 1 only about link 1's y axis,
# so the mean of link 2's x and z inertias adds to link 1's x and z inertias in the same way.
NULL_DIRECTIONS = (
    {"I0_xx": -1.0, "I0_yy": -1.0, "I1_xx": 1.0, "I1_yy": 1.0},
    {"I1_xx": 1.0, "I1_zz": 1.0, "I2_xx": -1.0, "I2_zz": -1.0},
)
# The 11 identifiable (base) parameters: the masses and seven inertia combinations, each orthogonal
# to both null directions, chosen by eliminating I1_yy and I2_zz (Khalil's grouping).
BASE_PARAMS = (
    ("m0", {"m0": 1.0}), ("m1", {"m1": 1.0}), ("m2", {"m2": 1.0}), ("mp", {"mp": 1.0}),
    ("I0_xx+I1_yy", {"I0_xx": 1.0, "I1_yy": 1.0}),
    ("I0_yy+I1_yy", {"I0_yy": 1.0, "I1_yy": 1.0}),
    ("I0_zz", {"I0_zz": 1.0}),
    ("I1_xx-I1_yy+I2_zz", {"I1_xx": 1.0, "I1_yy": -1.0, "I2_zz": 1.0}),
    ("I1_zz+I2_zz", {"I1_zz": 1.0, "I2_zz": 1.0}),
    ("I2_xx-I2_zz", {"I2_xx": 1.0, "I2_zz": -1.0}),
    ("I2_yy", {"I2_yy": 1.0}),
)


def combination_matrix(combos) -> np.ndarray:
    """(len(combos), 13) coefficients of named combinations ``{parameter: coefficient}`` of ``xi``."""
    C = np.zeros((len(combos), len(PARAMS)))
    for i, c in enumerate(combos):
        for name, w in c.items():
            C[i, PARAMS.index(name)] = w
    return C


def prior_share(H, sigma, lam: float, C) -> np.ndarray:
    """Share of each combination's estimate that eq. 38's prior decides, in [0, 1], one per row of ``C``.

    ``H``: the data term's normal matrix (summed over samples) in prior-sigma units. For exact data
    the estimate's error in the sigma-unit direction ``w = C sigma`` is ``lambda (H + lambda I)^-1``
    applied to the prior's error; its share ``lambda w^T (H + lambda I)^-1 w / w^T w`` is 0 when the data
    alone decide and 1 when the data say nothing (``lambda / (h + lambda)`` along an eigenvector of ``H``).
    """
    W = np.asarray(C) * sigma[None, :]
    K = np.linalg.inv(H + lam * np.eye(len(sigma)))
    return lam * np.einsum("ij,jk,ik->i", W, K, W) / np.einsum("ij,ij->i", W, W)


# ---------------------------------------------------------------------------------------------- eq. 38 and fusion
class Identification(NamedTuple):
    xi_prior: np.ndarray  # (13,)
    xi_data: np.ndarray
    xi_hybrid: np.ndarray
    sigma2_theory: float
    sigma2_data: float
    alpha: float
    row_scale: np.ndarray  # (8,) per-DOF divisors of the actuated rows
    information: np.ndarray  # (13,) diagonal of the data term's normal matrix in prior-sigma units
    normal_matrix: np.ndarray  # (13, 13) the data term's normal matrix, summed, in prior-sigma units


def solve_eq38(A, b, xi_prior, sigma, lam: float, row_scale):
    """Regularized normal equations of eq. 38 (float64 NumPy). ``A`` (N, 10, 13), ``b`` (N, 10).

    Returns ``(xi, H)``: the estimate and the data term's normal matrix in prior-sigma units.
    """
    As = (A / row_scale[None, :, None]).reshape(-1, A.shape[-1])
    bs = (b / row_scale[None, :]).reshape(-1)
    # unknowns in prior-sigma units: xi = xi_prior + sigma * z  -> well conditioned despite 1e-4 inertias
    D = As * sigma[None, :]
    r = bs - As @ xi_prior
    H = D.T @ D
    z = np.linalg.solve(H + lam * np.eye(len(sigma)), D.T @ r)
    return xi_prior + sigma * z, H


def mean_sq_residual(A, b, xi, row_scale) -> float:
    res = (np.einsum("nij,j->ni", A, xi) - b) / row_scale[None, :]
    return float(np.mean(np.sum(res * res, axis=1)))


ACTUATED = slice(0, 8)  # the rows eq. 38 uses (see ``fuse``)


def fuse(A_train, b_train, A_val, b_val, xi_prior, sigma, lam: float, weighting: str = "force") -> Identification:
    """Eq. 38 on the training rows, then eqs. 39-42 on the validation rows.

    Only the eight actuated rows enter: the two swing rows have no input (``b = B u = 0``) and
    every term in them is proportional to ``m_p`` (only the payload moves with the swing angles),
    so they read ``m_p f(q, q_dot, q_ddot) = 0`` with ``f`` zero up to the data's error: they fix no
    parameter and would only pull ``m_p`` towards 0.
    """
    A_train, b_train = A_train[:, ACTUATED], b_train[:, ACTUATED]
    A_val, b_val = A_val[:, ACTUATED], b_val[:, ACTUATED]
    # each DOF's typical generalized force under the prior
    row_scale = np.sqrt(np.mean(np.einsum("nij,j->ni", A_train, xi_prior) ** 2, axis=0)) + 1e-12
    xi_data, H = solve_eq38(A_train, b_train, xi_prior, sigma, lam, row_scale)
    if weighting == "residual":
        # feasible generalized least squares: weight each DOF's rows by the inverse of its residual
        # variance at the first estimate, so the data term is a sum of squared standardized residuals
        # and lambda weighs the prior against what the data are worth (exact data: nothing)
        res = np.einsum("nij,j->ni", A_train, xi_data) - b_train
        w_scale = np.sqrt(np.mean(res * res, axis=0)) + 1e-9 * row_scale
        xi_data, H = solve_eq38(A_train, b_train, xi_prior, sigma, lam, w_scale)
    s_t = mean_sq_residual(A_val, b_val, xi_prior, row_scale)
    s_d = mean_sq_residual(A_val, b_val, xi_data, row_scale)
    alpha = s_d / (s_t + s_d)
    return Identification(xi_prior, xi_data, alpha * xi_prior + (1 - alpha) * xi_data, s_t, s_d, alpha, row_scale,
                          np.diag(H) / len(A_train), H)


def correlations(pred, meas) -> np.ndarray:
    """Pearson correlation per DOF (10,) of predicted and measured accelerations (N, 10)."""
    p = pred - pred.mean(axis=0)
    m = meas - meas.mean(axis=0)
    den = np.sqrt(np.sum(p * p, axis=0) * np.sum(m * m, axis=0))
    return np.where(den > 0, np.sum(p * m, axis=0) / np.where(den > 0, den, 1.0), np.nan)


# ---------------------------------------------------------------------------------------------- the spec
class SysidSpec(NamedTuple):
    """``[sysid]`` (with ``[sysid.excitation]``) and ``[montecarlo]`` (with ``[montecarlo.noise]``) of a sysid spec."""

    name: str
    plant: str
    seeds: tuple
    base_seed: int
    m_p: float  # [kg] nominal point whose perturbed vehicles are identified
    l_p: float  # [m]
    train_fraction: float
    reg_lambda: float
    cutoff_hz: float
    prior_sigma_mass: float
    prior_sigma_inertia: float
    skip_s: float  # [s] left out at the start (take-off)
    excitation: object  # excitation.Excitation
    perturbation: object  # montecarlo.Perturbation
    noise: object  # montecarlo.SensorNoise
    integrator: str = "RK4"  # MuJoCo integrator of the excitation flights (see ``_flights``)
    weighting: str = "force"  # eq. 38's row weights: "force" or "residual" (feasible GLS; see ``fuse``)

    def normalized(self) -> dict:
        d = self._asdict()
        for k in ("excitation", "perturbation", "noise"):
            d[k] = d[k]._asdict()
        d["seeds"] = list(self.seeds)
        return d


def parse_spec(text: str, source: str = "<string>") -> SysidSpec:
    """Parse and validate a sysid spec; ``SpecError`` naming the first bad field."""
    import tomllib

    from .sweep import spec as S
    from .excitation import Excitation
    from .montecarlo import Perturbation, SensorNoise

    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise S.SpecError(f"{source}: malformed TOML: {e}") from None
    S._keys(doc, "spec", {"sysid", "montecarlo"})
    t = doc.get("sysid")
    if not isinstance(t, dict):
        raise S.SpecError("sysid: the spec has no [sysid] table")
    defaults = {"plant": "tendon", "seeds": 4, "base_seed": 0, "m_p": 0.24, "l_p": 1.15, "train_fraction": 0.7,
                "reg_lambda": 0.01, "cutoff_hz": 20.0, "prior_sigma_mass": 0.05, "prior_sigma_inertia": 0.10,
                "skip_s": 0.5, "integrator": "RK4", "weighting": "force"}
    S._keys(t, "sysid", set(defaults) | {"name", "excitation"})
    g = {**defaults, **t}
    if g["plant"] not in ("tendon", "rigid"):
        raise S.SpecError(f"sysid.plant: unknown plant {g['plant']!r}; choose from tendon, rigid")
    if g["integrator"] not in ("RK4", "Euler"):
        raise S.SpecError(f"sysid.integrator: unknown integrator {g['integrator']!r}; choose from RK4, Euler")
    if g["weighting"] not in ("residual", "force"):
        raise S.SpecError(f"sysid.weighting: unknown weighting {g['weighting']!r}; choose from residual, force")
    m_p, l_p = S._mass(g["m_p"], "sysid.m_p"), S._length(g["l_p"], "sysid.l_p")
    frac = S._number(g["train_fraction"], "sysid.train_fraction")
    if not 0.1 <= frac <= 0.9:
        raise S.SpecError(f"sysid.train_fraction: must be in [0.1, 0.9], got {frac}")
    lam = S._nonneg(g["reg_lambda"], "sysid.reg_lambda")
    cutoff = S._number(g["cutoff_hz"], "sysid.cutoff_hz")
    if not 0 < cutoff < 500:
        raise S.SpecError(f"sysid.cutoff_hz: must be in (0, 500) Hz (the Nyquist frequency at 1 kHz), got {cutoff}")
    sig_m, sig_i = (S._number(g[k], f"sysid.{k}") for k in ("prior_sigma_mass", "prior_sigma_inertia"))
    if sig_m <= 0 or sig_i <= 0:
        raise S.SpecError("sysid.prior_sigma_mass: prior tolerances must be positive")
    skip = S._nonneg(g["skip_s"], "sysid.skip_s")
    ex = g.get("excitation", {})
    if not isinstance(ex, dict):
        raise S.SpecError("sysid.excitation: must be a table [sysid.excitation]")
    S._keys(ex, "sysid.excitation", set(Excitation._fields))
    exc = Excitation(**{k: S._nonneg(ex.get(k, d), f"sysid.excitation.{k}") for k, d in Excitation()._asdict().items()})
    if exc.duration_s < 2.0 + skip + 1.0:
        raise S.SpecError(f"sysid.excitation.duration_s: {exc.duration_s} s is too short (at least {3 + skip:g} s)")
    mc = doc.get("montecarlo", {})
    S._keys(mc, "montecarlo", set(Perturbation._fields) | {"noise"})
    pert = Perturbation(**{k: S._nonneg(mc.get(k, d), f"montecarlo.{k}") for k, d in Perturbation()._asdict().items()})
    nz = mc.get("noise", {})
    S._keys(nz, "montecarlo.noise", set(SensorNoise._fields))
    noise = SensorNoise(**{k: S._nonneg(nz.get(k, 0.0), f"montecarlo.noise.{k}") for k in SensorNoise._fields})
    from pathlib import Path

    return SysidSpec(str(g.get("name", Path(source).stem)), g["plant"], S._seeds(g["seeds"], "sysid.seeds"),
                     S._int(g["base_seed"], "sysid.base_seed"), m_p, l_p, frac, lam, cutoff, sig_m, sig_i, skip, exc,
                     pert, noise, g["integrator"], g["weighting"])


def load_spec(path) -> SysidSpec:
    from .sweep.spec import read_spec_text

    return parse_spec(read_spec_text(path), str(path))


# ---------------------------------------------------------------------------------------------- the pipeline
_FLIGHTS: dict = {}  # noise-free flights of this process, by everything that determines them


def _flights(spec: SysidSpec):
    """Measured ``(q, q_dot)`` and applied ``u`` of every seed's flight, and the true vehicles (NumPy)."""
    from . import montecarlo as mcarlo
    from .excitation import make_flight
    from .params import PlantParams, nominal_params
    from .plant import Plant

    f32 = lambda t: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), t)  # noqa: E731
    nominal = f32(nominal_params(spec.m_p, spec.l_p))
    dt = float(nominal.actuator.dt)
    n = int(round(spec.excitation.duration_s / dt))
    seeds = jnp.asarray(spec.seeds, jnp.int32)
    key = (spec.plant, spec.integrator, n, tuple(spec.seeds), spec.base_seed, tuple(spec.perturbation), tuple(spec.excitation),
           spec.m_p, spec.l_p)
    if key not in _FLIGHTS:  # the flight does not depend on the sensor noise: fly once per process
        flight = make_flight(Plant(spec.plant, integrator=spec.integrator), n)
        pert, ex = f32(spec.perturbation), f32(spec.excitation)

        def one(seed):
            truth = mcarlo.vehicle_for(spec.base_seed, seed, nominal.vehicle, pert, mcarlo.Gust()).true
            rec = flight(PlantParams(truth, nominal.actuator), nominal.vehicle, ex)
            return rec.q, rec.qd, rec.u_applied, to_vector(truth), truth.lp

        _FLIGHTS[key] = jax.device_get(jax.jit(jax.vmap(one))(seeds))
    q, qd, u, xi_true, lp = _FLIGHTS[key]
    noise = f32(spec.noise)

    def add_noise(seed, q, qd):
        e = jax.vmap(lambda k: mcarlo.noise_vector(mcarlo.row_keys(spec.base_seed, seed).noise, k, noise))(
            jnp.arange(n))
        return q + e[:, :10], qd + e[:, 10:]

    q, qd = jax.device_get(jax.jit(jax.vmap(add_noise))(seeds, q, qd))
    return (np.asarray(q, np.float64), np.asarray(qd, np.float64), np.asarray(u, np.float64),
            np.asarray(xi_true, np.float64), np.asarray(lp, np.float64), nominal.vehicle, dt)


def identify(spec: SysidSpec, progress=None):
    """Run the three stages for every seed; return ``(params, summary, per_dof)`` DataFrames."""
    import pandas as pd

    q_all, qd_all, u_all, xi_true_all, lp_all, nominal, dt = _flights(spec)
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
    import json
    import time
    from pathlib import Path

    from . import __version__
    from .io import config_hash, git_commit, write_parquet_atomic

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
    import json
    from pathlib import Path

    import pandas as pd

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


make_callable(__name__, "mjx_quadarm.commands:sysid")  # the Python API's mq.sysid(...) (mjx_quadarm/_callable.py)
