"""What the model is meant for, as checks of one spec field (``SpecError`` naming it): a payload
light enough to hover, a cable no longer than ``L_P_MAX``, a positive speed up to ``SPEED_MAX``, and ``(m_p, l_p,
speed)`` points.
"""

from __future__ import annotations

from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.spec_fields import grid, number
from mjx_quadarm.model.params import nominal_params


L_P_MAX = 5.0  # [m] longest cable a spec or run may ask for (the paper's grid: 0.5-2.0 m)
SPEED_MAX = 20.0  # [m/s] fastest path or cruise a spec or run may ask for (the paper's: 0.5-3 m/s)


def payload_mass(x, path):
    m = number(x, path)
    if m <= 0:
        raise SpecError(f"{path}: payload mass must be positive, got {m} kg")
    v, a = nominal_params(m)
    mg = v.m_total * v.g
    f_hi = min(a.thrust_max_ratio * mg, a.thrust_cap, 4 * a.kf * a.omega_max**2)  # params.thrust_bounds, in floats
    if mg >= f_hi:
        raise SpecError(f"{path}: a {m} kg payload is too heavy to hover with at most {f_hi:.1f} N of thrust")
    return m


def cable_length(x, path):
    v = number(x, path)
    if v <= 0:
        raise SpecError(f"{path}: cable length must be positive, got {v} m")
    if v > L_P_MAX:
        raise SpecError(f"{path}: cable length {v:g} m is longer than the {L_P_MAX:g} m the model is meant for")
    return v


def speed(x, path):
    v = number(x, path)
    if v <= 0:
        raise SpecError(f"{path}: speed must be positive, got {v} m/s")
    if v > SPEED_MAX:
        raise SpecError(f"{path}: speed {v:g} m/s is over the {SPEED_MAX:g} m/s the model is meant for")
    return v


def points(x, path):
    def point(p, pp):
        if not isinstance(p, list) or len(p) != 3:
            raise SpecError(f"{pp}: a point is [m_p, l_p, speed], got {p!r}")
        return payload_mass(p[0], f"{pp}.m_p"), cable_length(p[1], f"{pp}.l_p"), speed(p[2], f"{pp}.speed")

    return tuple(grid(x, path, point, allow_scalar=False))
