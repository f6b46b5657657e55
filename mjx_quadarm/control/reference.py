"""What a law sees of a scenario at one instant (SPEC section 6): the desired UAV position and its
derivatives in the world frame, and the yaw. The scenarios (``loop.scenarios``) produce it; the
closed loop adds the integral of the position error for the laws' integral action (``ki_pos``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class Reference(NamedTuple):
    p: jnp.ndarray  # desired UAV position, world [m]
    v: jnp.ndarray  # [m/s]
    a: jnp.ndarray  # [m/s^2]
    yaw: jnp.ndarray  # [rad]
    e_int: jnp.ndarray | None = None  # the loop's integral of the position error int (p_d - p) dt [m s]
