"""Names of result columns (SPEC section 8): the 10-DOF coordinates, the six inputs, and the true
plant parameters of a row as ``true_*`` columns.
"""

from __future__ import annotations

import numpy as np

from mjx_quadarm.model.params import PlantParams


Q_NAMES = ("x0", "y0", "z0", "phi", "theta", "psi", "alpha1", "alpha2", "theta_x", "theta_y")


U_NAMES = ("f_T", "tau_phi", "tau_theta", "tau_psi", "tau_a1", "tau_a2")


def true_param_columns(params: PlantParams) -> dict:
    """The plant's true physical parameters as ``true_*`` columns."""
    v = params.vehicle
    out = {f"true_{k}": float(getattr(v, k)) for k in ("m0", "m1", "m2", "mp", "l1", "l2", "lp")}
    for k in ("I0", "I1", "I2"):
        for axis, val in zip("xyz", np.asarray(getattr(v, k), dtype=float)):
            out[f"true_{k}_{axis}{axis}"] = float(val)
    return out
