"""The tuning loss's weights and per-step terms: a measure of one closed-loop step that the tuner
(``tune``), a sweep spec's ``[tune.weights]`` and the design sensitivities share.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from mjx_quadarm.model.params import VehicleParams


# ---------------------------------------------------------------------------------------------- the loss
class LossWeights(NamedTuple):
    """Weights of the tuning loss terms (means over the simulated steps).

    tracking [1/m^2]: squared UAV position error; swing [1/rad^2]: squared world swing angles;
    effort [-]: squared thrust deviation from hover (relative) plus squared body torques [1/(N m)^2];
    domain [-]: squared excess over the working domain (|phi|, |theta| < pi/6, |alpha2| < pi/3,
    swing < pi/3), zero inside it.
    """

    tracking: float = 1.0
    swing: float = 1.0
    effort: float = 0.0
    domain: float = 100.0


def loss_terms(q, u, p_ref, model: VehicleParams):
    """The four per-step terms of ``LossWeights`` (unweighted) at the true state ``q`` and command ``u``."""
    e = q[0:3] - p_ref
    swing2 = q[8] ** 2 + q[9] ** 2
    hover = model.m_total * model.g
    effort = ((u[0] - hover) / hover) ** 2 + jnp.sum(u[1:4] ** 2)
    over = lambda x, lim: jnp.maximum(jnp.abs(x) - lim, 0.0) ** 2  # noqa: E731
    domain = over(q[3], np.pi / 6) + over(q[4], np.pi / 6) + over(q[7], np.pi / 3) + jnp.maximum(
        swing2 - (np.pi / 3) ** 2, 0.0) ** 2
    return jnp.stack([jnp.dot(e, e), swing2, effort, domain])
