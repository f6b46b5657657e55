"""Data-driven model enhancement (paper section 3.3): the regression, eq. 38, fusion (eqs. 39-42),
the correlations and the identifiable base parameters. The stages below are run by
``pipeline.identify`` on the flights of ``flights.excitation_flights``.

``pipeline.identify(spec)`` flies one excitation flight per Monte-Carlo seed (the true vehicle perturbed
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

from mjx_quadarm.control.estimation import butterworth2
from mjx_quadarm.model import dynamics as dyn
from mjx_quadarm.model.params import VehicleParams, from_vector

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
