"""Online payload-mass estimation (paper section 4.4): exponentially weighted RLS, one vehicle, pure JAX.

The dynamic residual of the controller's model with mass ``m`` is linear in ``m``
(eq. 43-44): ``eps(m) = M(q, m) q_ddot + h(q, q_dot, m) - B(q) u = Phi m - xi``, so
``Phi = eps(1) - eps(0)`` and ``xi = -eps(0)`` exactly. The closed loop evaluates the model once
per step (``dynamics.model_terms`` and the payload's slope ``dynamics.payload_terms``) for the
controller and hands the same terms to ``update``, which keeps them one step for the regression.
Our readings where the paper is loose (docs/estimation.md):

- ``q_ddot`` is, by default (``acceleration = 0``), the second-order central difference of the
  measured rates, ``(q_dot[k] - q_dot[k-2]) / (2 dt)``; with ``acceleration = 1`` it is the second
  difference of the measured positions, ``(q[k] - 2 q[k-1] + q[k-2]) / dt^2`` (the paper's section
  3.3 reading, noisier by ``sqrt(6) sigma_q / dt^2``). Either way the regression is evaluated one
  step back (at ``k-1``);
  ``u`` is the applied input at ``k-1`` (rotor thrusts from the rotor speeds, lagged joint
  torques: ESC and joint telemetry), not the command;
- the 20-Hz second-order Butterworth low-pass (bilinear, prewarped) filters ``Phi``, ``xi`` and
  ``q_ddot`` alike, so a constant ``m`` still solves the filtered regression exactly;
- the parameter is a scalar, so the covariance ``Gamma`` is a scalar (the paper's
  ``Gamma(0) = 10 I_10`` cannot apply to one parameter; we keep ``Gamma(0) = 10``);
- excitation gate: adapt only when the filtered UAV acceleration ``|q_ddot[0:3]|`` exceeds
  ``accel_gate`` (0.5 m/s^2); the first ``warmup_steps`` steps (filter transient) never adapt;
- projection onto ``[m_min, m_max]`` = [0.05, 1.0] kg after every update.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mjx_quadarm.model import dynamics as dyn
from mjx_quadarm.model.params import VehicleParams


class RLSParams(NamedTuple):
    """RLS settings (paper section 4.4).

    forgetting [-] in (0, 1) (the paper: 0.995-0.999); gamma0 [kg^2]: initial covariance;
    m_init [kg]: initial estimate; m_min, m_max [kg]: projection interval; accel_gate [m/s^2];
    cutoff_hz [Hz]: Butterworth cutoff; warmup_steps: steps before adaptation may start;
    acceleration: ``q_ddot`` from rate differences (0) or position second differences (1).
    """

    forgetting: float = 0.997
    gamma0: float = 10.0
    m_init: float = 0.5
    m_min: float = 0.05
    m_max: float = 1.0
    accel_gate: float = 0.5
    cutoff_hz: float = 20.0
    warmup_steps: int = 50
    acceleration: int = 0


ACCELERATIONS = ("rates", "positions")  # names of ``RLSParams.acceleration``


class Biquad(NamedTuple):
    """Direct-form-II-transposed state of a second-order section over a vector signal."""

    z1: jnp.ndarray
    z2: jnp.ndarray


def butterworth2(cutoff_hz, dt):
    """Coefficients ``(b0, b1, b2, a1, a2)`` of the 2nd-order Butterworth low-pass (bilinear, prewarped)."""
    plain = isinstance(cutoff_hz, (int, float)) and isinstance(dt, (int, float))
    k = math.tan(math.pi * cutoff_hz * dt) if plain else jnp.tan(math.pi * cutoff_hz * dt)  # floats stay float64
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    return b0, 2.0 * b0, b0, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm


def biquad_step(coef, s: Biquad, x):
    b0, b1, b2, a1, a2 = coef
    y = b0 * x + s.z1
    return y, Biquad(b1 * x - a1 * y + s.z2, b2 * x - a2 * y)


class RLSState(NamedTuple):
    m_hat: jnp.ndarray  # current estimate [kg]
    gamma: jnp.ndarray  # covariance [kg^2]
    q_prev: jnp.ndarray  # measured q at k-1
    q_prev2: jnp.ndarray  # measured q at k-2
    qd_prev: jnp.ndarray  # measured q_dot at k-1
    qd_prev2: jnp.ndarray  # measured q_dot at k-2
    u_prev: jnp.ndarray  # applied u at k-1
    f_phi: Biquad
    f_xi: Biquad
    f_acc: Biquad
    k: jnp.ndarray  # samples seen (int32)
    base_prev: dyn.Terms  # model terms at k-1 with m_p = 0
    slope_prev: dyn.Terms  # their derivative in m_p at k-1


def init(p: RLSParams, q, qd, u=None) -> RLSState:
    dtype = q.dtype
    z = jnp.zeros(10, dtype)
    bq = Biquad(z, z)
    u = jnp.zeros(6, dtype) if u is None else u
    zero_terms = dyn.Terms(jnp.zeros((10, 10), dtype), z, z)  # unused: the first two samples do not regress
    return RLSState(jnp.asarray(p.m_init, dtype), jnp.asarray(p.gamma0, dtype), q, q, qd, qd, u, bq, bq, bq,
                    jnp.zeros((), jnp.int32), zero_terms, zero_terms)


def regressor(model: VehicleParams, q, qd, qdd, u):
    """``(Phi, xi)`` with ``M(q, m) q_ddot + h(q, q_dot, m) - B u = Phi m - xi`` for every payload mass ``m``."""

    def eps(m):
        v = model._replace(mp=m)
        return dyn.mass_matrix(v, q) @ qdd + dyn.coriolis_vector(v, q, qd) + dyn.gravity_vector(v, q) - \
            dyn.input_matrix(q) @ u

    e = jax.vmap(eps)(jnp.array([0.0, 1.0], q.dtype))
    return e[1] - e[0], -e[0]


def update(p: RLSParams, s: RLSState, terms: dyn.Terms, slope: dyn.Terms, mp_model, q, qd, dt) -> RLSState:
    """Fold in the measurement at step ``k`` (``q, q_dot``); ``terms`` and ``slope`` are the model's
    ``dynamics.model_terms`` (payload mass ``mp_model``) and ``dynamics.payload_terms`` at it, kept for
    the regression at ``k-1`` of the next step. ``s.u_prev`` must hold the input applied over the step
    ``k-1 -> k`` (the caller sets it after each plant step: ``applied``)."""
    dtype = q.dtype
    coef = tuple(jnp.asarray(c, dtype) for c in butterworth2(p.cutoff_hz, dt))
    qdd_rates = (qd - s.qd_prev2) / (2.0 * dt)  # central difference at k-1
    qdd_positions = (q - 2.0 * s.q_prev + s.q_prev2) / (dt * dt)
    qdd = jnp.where(jnp.asarray(p.acceleration) == 1, qdd_positions, qdd_rates)
    base, sl = s.base_prev, s.slope_prev
    phi = sl.M @ qdd + sl.h + sl.G  # eps(1) - eps(0)
    xi = -(base.M @ qdd + base.h + base.G - dyn.input_matrix(s.q_prev) @ s.u_prev)  # -eps(0)
    first = s.k < 2  # no central difference yet
    phi, xi, qdd = (jnp.where(first, 0.0, x) for x in (phi, xi, qdd))
    phi_f, f_phi = biquad_step(coef, s.f_phi, phi)
    xi_f, f_xi = biquad_step(coef, s.f_xi, xi)
    acc_f, f_acc = biquad_step(coef, s.f_acc, qdd)
    excited = (jnp.linalg.norm(acc_f[0:3]) > p.accel_gate) & (s.k >= p.warmup_steps)
    lam = jnp.asarray(p.forgetting, dtype)
    denom = lam + s.gamma * jnp.dot(phi_f, phi_f)
    gain = s.gamma * phi_f / denom  # K_RLS (10,)
    m_new = jnp.clip(s.m_hat + jnp.dot(gain, xi_f - phi_f * s.m_hat), p.m_min, p.m_max)
    gamma_new = (s.gamma - jnp.dot(gain, phi_f) * s.gamma) / lam
    ok = excited & jnp.isfinite(m_new) & jnp.isfinite(gamma_new)
    return RLSState(jnp.where(ok, m_new, s.m_hat), jnp.where(ok, gamma_new, s.gamma), q, s.q_prev, qd, s.qd_prev,
                    s.u_prev,
                    f_phi, f_xi, f_acc, s.k + 1, dyn.shift_mass(terms, slope, -mp_model), slope)


def applied(s: RLSState, u_applied) -> RLSState:
    """Record the input applied over the step just taken."""
    return s._replace(u_prev=u_applied)


def cast(p: RLSParams, dtype) -> RLSParams:
    return RLSParams(*(jnp.asarray(x, jnp.int32 if k in ("warmup_steps", "acceleration") else dtype)
                       for k, x in p._asdict().items()))
