"""Sensitivities of the paper's swing and tracking claims to the design, by autodiff through the
closed loop, with a finite-difference check (a sweep spec's ``[sensitivity]`` section).

At one nominal design point (no Monte-Carlo perturbation, no noise) the mcg law with swing
``mode`` flies ``scenario`` on the (differentiable) rigid plant. Two smooth measures over the
window ``[start_s, horizon_s]``:

- ``rms_swing_deg``: ``sqrt(mean(theta_x^2 + theta_y^2))``, the world swing angle's RMS [deg];
- ``rms_error_m``: ``sqrt(mean(|p - p_d|^2))``, the UAV's RMS tracking error [m];

and their derivatives with respect to ``PARAMS``: ``l2`` (link 2's length, its mass and inertia
following as a link of the same section, ``sweep.design``), ``tau_arm_max`` (joint torque limit),
``m_p``, ``l_p`` (true plant and controller model alike) and ``k_coup``. Reverse mode
(``jax.jacrev``) runs through the whole span as one window with every step rematerialized
(``jax.checkpoint``, as the tuner's windows are), so the derivative is the full one, not a
truncated one. ``check`` compares it with central differences of relative steps ``fd_step`` and
``fd_step / 4``, all perturbed rollouts in one ``vmap``: where the two differ from each other, the
measure is not smooth at that scale (the law's switches: shaping, the tilt room, the arm's guard),
and the derivative holds only locally. Elasticities ``(theta / metric) d metric / d theta`` make
the parameters comparable: the largest is what the claim is most sensitive to.
"""

from __future__ import annotations

import time
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from mjx_quadarm.control.laws import LAWS, mcg_gains, mode_index
from mjx_quadarm.core.numerics import precise
from mjx_quadarm.loop import scenarios as traj
from mjx_quadarm.loop.closed_loop import Loop, Row, default_extras
from mjx_quadarm.loop.loss import loss_terms
from mjx_quadarm.loop.rollout import n_steps_for
from mjx_quadarm.model.params import PlantParams, nominal_params, with_links
from mjx_quadarm.plant.interface import Plant
from mjx_quadarm.plant.registry import make_plant
from mjx_quadarm.sweep.design import SensitivityPoint

PARAMS = ("l2", "tau_arm_max", "m_p", "l_p", "k_coup")
FILE = "sensitivity.parquet"  # in a sweep folder whose spec has a [sensitivity] section
METRICS = ("rms_swing_deg", "rms_error_m")


def theta0(point: SensitivityPoint) -> np.ndarray:
    """The nominal values of ``PARAMS`` at ``point`` (Table 3's link, Section 5.1's torque limit)."""
    v, a = nominal_params(point.m_p, point.l_p)
    return np.array([v.l2, a.tau_joint_max, point.m_p, point.l_p, point.k_coup])


def make_measures(point: SensitivityPoint, plant: Plant | None = None, dtype=jnp.float32):
    """``measures(theta) -> (rms_swing_deg, rms_error_m)`` for one vehicle, ``theta`` as ``PARAMS``."""
    plant = plant or make_plant(point.plant)
    loop = Loop(plant)
    nominal = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), nominal_params(point.m_p, point.l_p))
    gains0 = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), mcg_gains(point.k_coup))
    law, mode, scen = LAWS.index("mcg"), mode_index(point.mode), traj.SCENARIOS.index(point.scenario)
    sp = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), traj.make_params(point.scenario, point.speed))
    n_total, k_start = n_steps_for(point.horizon_s, 1e-3), n_steps_for(point.start_s, 1e-3)
    v0 = nominal.vehicle

    def measures(theta):
        l2, tau, mp, lp, k = (theta[i] for i in range(5))
        # link 2 of the same section: its mass with its length, its inertia as a rod's
        v = with_links(v0, v0.l1, l2, v0.m1, v0.m2 * l2 / v0.l2)._replace(mp=mp, lp=lp)
        pp = PlantParams(v, nominal.actuator._replace(tau_joint_max=tau))
        row = Row(law, mode, False, scen, sp, {"mcg": gains0._replace(k_coup=k)}, jnp.int32(n_total))
        extras = default_extras(dtype)

        def step(c, kk):
            c, view = loop.step(pp, v, row, extras, c, kk)
            on = (kk >= k_start).astype(dtype)
            return c, loss_terms(view.q, view.u, view.ref.p, v)[:2] * on

        _, terms = jax.lax.scan(jax.checkpoint(step), loop.init(pp, row, extras, dtype), jnp.arange(n_total))
        mean = jnp.sum(terms, axis=0) / (n_total - k_start)
        return jnp.stack([jnp.degrees(jnp.sqrt(mean[1])), jnp.sqrt(mean[0])])

    return measures


def sensitivities(point: SensitivityPoint, check: bool = True, progress=print, plant: Plant | None = None) -> pd.DataFrame:
    """One row per (metric, parameter): the value, ``d_autodiff``, ``d_fd`` and ``d_fd_quarter_step``
    (central differences, when ``check``), the relative differences of autodiff to each and of the
    two to each other (``fd_step_spread``), and the elasticity. ``plant``: another build of
    ``point.plant`` (the tests use a semi-implicit Euler rigid plant, quicker to compile)."""
    measures = make_measures(point, plant)
    theta = jnp.asarray(theta0(point), jnp.float32)
    with precise():
        t0 = time.perf_counter()
        values, jac = jax.jit(lambda th: (measures(th), jax.jacrev(measures)(th)))(theta)
        values, jac = np.asarray(values, float), np.asarray(jac, float)
        t_rev = time.perf_counter() - t0
        if progress:
            progress(f"sensitivity: reverse mode through {point.horizon_s:g} s in {t_rev:.0f} s (compile included)")
        fd = fd_small = np.full_like(jac, np.nan)
        if check:
            t0 = time.perf_counter()
            th = np.asarray(theta, float)
            hs = [point.fd_step * np.abs(th), 0.25 * point.fd_step * np.abs(th)]
            shifted = np.concatenate([th[None] + s * np.diag(h) for h in hs for s in (1, -1)])
            out = np.asarray(jax.jit(jax.vmap(measures))(jnp.asarray(shifted, jnp.float32)), float).reshape(2, 2, 5, 2)
            fd, fd_small = (((out[i, 0] - out[i, 1]) / (2 * hs[i][:, None])).T for i in range(2))
            if progress:
                progress(f"sensitivity: finite differences (20 rollouts) in {time.perf_counter() - t0:.0f} s")
    rows = []
    for i, m in enumerate(METRICS):
        for j, p in enumerate(PARAMS):
            d, f, f4 = jac[i, j], fd[i, j], fd_small[i, j]
            rel = lambda a, b: abs(a - b) / max(abs(b), 1e-12) if check else np.nan  # noqa: E731
            rows.append({"metric": m, "parameter": p, "value": float(theta[j]), "metric_value": values[i],
                         "d_autodiff": d, "d_fd": f, "d_fd_quarter_step": f4,
                         "rel_diff": rel(d, f), "rel_diff_quarter_step": rel(d, f4),
                         "fd_step_spread": rel(f4, f),
                         "elasticity": d * float(theta[j]) / values[i]})
    df = pd.DataFrame(rows)
    for k, v in point._asdict().items():
        df[f"at_{k}"] = v
    return df
