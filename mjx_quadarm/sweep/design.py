"""Design axes of a sweep experiment: the vehicle's arm and its actuators as row data.

An experiment may give grids of ``l1``, ``l2`` [m] (link lengths), ``m1``, ``m2`` [kg] (link
masses), ``tau_arm_max`` [N m] (joint torque limit, both joints), ``T_j`` [s] (joint torque lag),
``alpha2_range`` [rad] (joint 2's range where the plant limits it: the tendon plant) and
``alpha2_guard`` [rad] (the mcg arm channel's range guard, ``MCGGains.alpha2_max``). Each design
point defines the true plant's nominal (Monte-Carlo perturbations act around it) and the
controllers' model alike. ``link_mass = "same_section"`` scales a link's mass with its length
(a link of the same section) where the mass is not given; ``"fixed"`` (the default) keeps
Table 3's. Inertias scale as a uniform rod's (``params.with_links``). Every grid multiplies the
experiment's rows; an absent key is Table 3's / Section 5.1's value (the guard: the gains' own).
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

from mjx_quadarm.control.laws import law_of
from mjx_quadarm.core import spec_fields as F
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.loop import scenarios as traj
from mjx_quadarm.model.params import nominal_params

KEYS = ("l1", "l2", "m1", "m2", "tau_arm_max", "T_j", "alpha2_range", "alpha2_guard")
LINK_MASS = ("fixed", "same_section")
MAX_LINK_M = 1.0  # [m] longest link a spec may ask for


class DesignPoint(NamedTuple):
    """One design: l1, l2 [m]; m1, m2 [kg]; tau_arm_max [N m]; T_j [s]; alpha2_range [rad];
    alpha2_guard [rad] (None: the gains' own; a NaN row column)."""

    l1: float
    l2: float
    m1: float
    m2: float
    tau_arm_max: float
    T_j: float
    alpha2_range: float
    alpha2_guard: float | None


def nominal_design() -> DesignPoint:
    v, a = nominal_params()
    return DesignPoint(v.l1, v.l2, v.m1, v.m2, a.tau_joint_max, a.tau_joint_lag, a.alpha2_max, None)


def _length(x, path):
    v = F.positive(x, path)
    if v > MAX_LINK_M:
        raise SpecError(f"{path}: a {v:g} m link is longer than the {MAX_LINK_M:g} m a design may ask for")
    return v


def _angle(x, path):
    v = F.positive(x, path)
    if v >= math.pi:
        raise SpecError(f"{path}: must be below pi rad, got {v}")
    return v


CHECKS = {"l1": _length, "l2": _length, "m1": F.positive, "m2": F.positive, "tau_arm_max": F.positive,
          "T_j": F.positive, "alpha2_range": _angle, "alpha2_guard": _angle}


def parse(t: dict, path: str) -> tuple[tuple[DesignPoint, ...], dict]:
    """The design points of an experiment table ``t`` and what of it enters the config hash (only
    the keys it sets, so specs without design axes keep their hash)."""
    given = {k: tuple(F.grid(t[k], f"{path}.{k}", CHECKS[k])) for k in KEYS if k in t}
    link_mass = t.get("link_mass", "fixed")
    if link_mass not in LINK_MASS:
        raise SpecError(f"{path}.link_mass: unknown {link_mass!r}; choose from {', '.join(LINK_MASS)}")
    nom = nominal_design()
    grids = [given.get(k, (getattr(nom, k),)) for k in KEYS]
    n = math.prod(len(g) for g in grids)
    if n > F.MAX_ROWS:
        raise SpecError(f"{path}: the design grids hold {n:,} designs, more than one sweep may hold")
    points = []
    for combo in itertools.product(*grids):
        d = DesignPoint(*combo)
        if link_mass == "same_section":
            d = d._replace(m1=d.m1 if "m1" in given else nom.m1 * d.l1 / nom.l1,
                           m2=d.m2 if "m2" in given else nom.m2 * d.l2 / nom.l2)
        if d.alpha2_guard is not None and d.alpha2_guard > d.alpha2_range:
            raise SpecError(f"{path}.alpha2_guard: {d.alpha2_guard:g} rad is wider than alpha2_range "
                            f"{d.alpha2_range:g} rad")
        points.append(d)
    normalized = {k: list(v) for k, v in given.items()}
    if "link_mass" in t:
        normalized["link_mass"] = link_mass
    return tuple(points), normalized


def columns(d: DesignPoint) -> dict:
    """A design's row columns (the guard NaN where the gains' own applies)."""
    return {k: (float("nan") if v is None else float(v)) for k, v in d._asdict().items()}


class SensitivityPoint(NamedTuple):
    """A spec's ``[sensitivity]`` (``tune.sensitivity``): where the sensitivities are taken: scenario, swing mode, (m_p [kg], l_p [m], speed [m/s]),
    k_coup, the window [start_s, horizon_s] [s], the plant, the finite-difference step (relative)."""

    scenario: str = "figure8"
    mode: str = "coop"
    m_p: float = 0.24
    l_p: float = 1.15
    speed: float = 1.5
    k_coup: float = 1.0
    start_s: float = 6.0
    horizon_s: float = 16.0
    plant: str = "rigid"
    fd_step: float = 0.02


def parse_sensitivity(t, path: str = "sensitivity") -> SensitivityPoint:
    """``[sensitivity]``: every key optional (``SensitivityPoint``'s defaults: Table 7's point)."""
    if not isinstance(t, dict):
        raise SpecError(f"{path}: must be a table [sensitivity]")
    d = SensitivityPoint()
    F.check_keys(t, path, set(d._fields))
    scenarios, modes = [s.value for s in traj.Scenario], law_of("mcg").modes
    if t.get("scenario", d.scenario) not in scenarios:
        raise SpecError(f"{path}.scenario: unknown scenario {t['scenario']!r}; choose from {', '.join(scenarios)}")
    if t.get("mode", d.mode) not in modes:
        raise SpecError(f"{path}.mode: unknown swing mode {t['mode']!r}; choose from {', '.join(modes)}")
    if t.get("plant", d.plant) != "rigid":
        raise SpecError(f"{path}.plant: only the rigid plant is differentiable (the tendon's slack is not)")
    vals = {k: F.nonneg(t.get(k, getattr(d, k)), f"{path}.{k}")
            for k in ("m_p", "l_p", "speed", "k_coup", "start_s", "horizon_s", "fd_step")}
    for k in ("m_p", "l_p", "speed", "fd_step"):
        if vals[k] <= 0:
            raise SpecError(f"{path}.{k}: must be positive, got {vals[k]}")
    if vals["horizon_s"] <= vals["start_s"]:
        raise SpecError(f"{path}.horizon_s: {vals['horizon_s']} s must come after start_s = {vals['start_s']} s")
    return d._replace(scenario=t.get("scenario", d.scenario), mode=t.get("mode", d.mode), **vals)
