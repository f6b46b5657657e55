"""Physical and actuator parameters as pytrees (paper Table 3 and Section 5.1; SPEC section 2).

Every quantity a sweep may vary is a pytree leaf (a float or an array), never a module
constant, so ``jax.vmap`` can batch over it. All units are SI.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

G_WORLD = 9.81  # m/s^2, world frame is z up (SPEC section 1)


class VehicleParams(NamedTuple):
    """Masses, lengths and inertias of the quadrotor-arm-payload system (Table 3).

    Attributes:
      m0, m1, m2: UAV, arm link 1 and arm link 2 masses [kg].
      mp: payload (point) mass [kg].
      l1, l2: arm link lengths [m]; each link's centre of mass is at mid-length.
      lp: cable length [m].
      I0, I1, I2: diagonal principal inertias of UAV, link 1, link 2 in their own frames,
        shape (3,) [kg m^2].
      g: gravitational acceleration [m/s^2].
    """

    m0: float
    m1: float
    m2: float
    mp: float
    l1: float
    l2: float
    lp: float
    I0: np.ndarray
    I1: np.ndarray
    I2: np.ndarray
    g: float = G_WORLD

    @property
    def m_total(self):
        """Total mass of UAV, arm and payload [kg]."""
        return self.m0 + self.m1 + self.m2 + self.mp


class ActuatorParams(NamedTuple):
    """Rotor, mixer and arm-joint actuator parameters (Section 5.1, SPEC section 2).

    Attributes:
      kf: rotor thrust coefficient [N/(rad/s)^2].
      km: rotor drag-moment coefficient [N m/(rad/s)^2].
      arm_length: rotor distance from the UAV centre, quad X layout [m].
      omega_min, omega_max: rotor speed bounds [rad/s].
      tau_rotor: first-order rotor-speed time constant T_m [s].
      thrust_min_ratio, thrust_max_ratio: total thrust bounds as multiples of m_total g [-].
      thrust_cap: hard cap on total thrust [N].
      tau_joint_max: arm joint torque limit (symmetric) [N m].
      tau_joint_lag: first-order joint torque time constant T_j [s].
      alpha2_max: joint 2 range limit (symmetric) [rad].
      dt: control and physics period [s].
    """

    kf: float = 1.276e-5
    km: float = 2.245e-7
    arm_length: float = 0.225
    omega_min: float = 518.4
    omega_max: float = 804.2
    tau_rotor: float = 0.0261
    thrust_min_ratio: float = 0.3
    thrust_max_ratio: float = 2.5
    thrust_cap: float = 28.0
    tau_joint_max: float = 0.2
    tau_joint_lag: float = 0.05
    alpha2_max: float = math.pi / 3
    dt: float = 1e-3


class PlantParams(NamedTuple):
    """Everything the high-fidelity plant needs: the true vehicle and its actuators."""

    vehicle: VehicleParams
    actuator: ActuatorParams


def nominal_vehicle(mp: float = 0.240, lp: float = 1.150) -> VehicleParams:
    """Table 3 parameters, with payload mass ``mp`` [kg] and cable length ``lp`` [m]."""
    return VehicleParams(
        m0=1.436,
        m1=0.118,
        m2=0.225,
        mp=float(mp),
        l1=0.0548,
        l2=0.0589,
        lp=float(lp),
        I0=np.array([0.02054, 0.01050, 0.01039]),
        I1=np.array([1.843e-4, 1.525e-4, 0.515e-4]),
        I2=np.array([2.465e-4, 1.763e-4, 1.090e-4]),
    )


def nominal_params(mp: float = 0.240, lp: float = 1.150) -> PlantParams:
    """Nominal plant parameters (Table 3 and Section 5.1)."""
    return PlantParams(nominal_vehicle(mp, lp), ActuatorParams())


def check_vehicle(v: VehicleParams) -> None:
    """Raise ``ValueError`` naming the first field that is not physically meaningful."""
    for name in ("m0", "m1", "m2", "mp", "l1", "l2", "lp", "g"):
        val = np.asarray(getattr(v, name))
        if not np.all(np.isfinite(val)) or np.any(val <= 0):
            raise ValueError(f"{name} must be a positive finite number, got {val.tolist()}")
    for name in ("I0", "I1", "I2"):
        val = np.asarray(getattr(v, name))
        if val.shape[-1:] != (3,) or not np.all(np.isfinite(val)) or np.any(val <= 0):
            raise ValueError(f"{name} must be three positive principal inertias, got {val.tolist()}")


def thrust_bounds(vehicle: VehicleParams, act: ActuatorParams):
    """Total-thrust interval [N] after all bounds of SPEC section 2 (the tighter applies).

    The rotor-speed bounds alone give 4 kf omega_min^2 = 13.7 N to 4 kf omega_max^2 = 33.0 N;
    the ratio bounds use the vehicle's total mass, and the hard cap 28 N applies on top.
    """

    mg = vehicle.m_total * vehicle.g
    f_lo = jnp.maximum(act.thrust_min_ratio * mg, 4 * act.kf * act.omega_min**2)
    f_hi = jnp.minimum(jnp.minimum(act.thrust_max_ratio * mg, act.thrust_cap), 4 * act.kf * act.omega_max**2)
    return f_lo, f_hi


# The 13 masses and principal inertias as one vector xi (sysid, eq. 38; identified models).
def to_vector(v: VehicleParams):
    """``xi`` (13,) of a vehicle."""
    return jnp.concatenate([jnp.stack([jnp.asarray(v.m0), jnp.asarray(v.m1), jnp.asarray(v.m2), jnp.asarray(v.mp)]),
                            jnp.asarray(v.I0), jnp.asarray(v.I1), jnp.asarray(v.I2)])


def from_vector(template: VehicleParams, xi) -> VehicleParams:
    """``template`` with its masses and inertias from ``xi`` (geometry and g kept)."""
    return template._replace(m0=xi[0], m1=xi[1], m2=xi[2], mp=xi[3], I0=xi[4:7], I1=xi[7:10], I2=xi[10:13])


def scale_vehicle(nominal: VehicleParams, factors) -> VehicleParams:
    """``nominal`` with every entry of ``xi`` multiplied by ``factors`` (13,) (identified / nominal)."""
    return from_vector(nominal, to_vector(nominal) * jnp.asarray(factors, jnp.asarray(nominal.mp).dtype))


def with_links(nominal: VehicleParams, l1, l2, m1, m2) -> VehicleParams:
    """``nominal`` with arm links of lengths ``l1, l2`` [m] and masses ``m1, m2`` [kg], each link's
    inertia scaled as a uniform rod's: ``I_xx, I_yy`` with ``m l^2`` (about the centre of mass,
    across the link), ``I_zz`` with ``m`` (along it). Lengths and masses of shape ``(...)`` give
    inertias of shape ``(..., 3)``. NumPy inputs stay NumPy (the sweep computes its designs on the
    host in float64, so Table 3's link is Table 3's to the bit); JAX inputs stay JAX (the
    sensitivities differentiate through it)."""
    xp = jnp if any(isinstance(x, jax.Array) for x in (l1, l2, m1, m2)) else np

    def scaled(I, m, l, m0, l0):
        across = (m / m0) * (l / l0) ** 2
        return xp.asarray(I) * xp.stack([across, across, m / m0], axis=-1)

    return nominal._replace(l1=l1, l2=l2, m1=m1, m2=m2,
                            I1=scaled(nominal.I1, m1, l1, nominal.m1, nominal.l1),
                            I2=scaled(nominal.I2, m2, l2, nominal.m2, nominal.l2))
