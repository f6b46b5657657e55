"""Sysid specs in TOML (docs/sysid.md): ``[sysid]`` with ``[sysid.excitation]``, and
``[montecarlo]`` with ``[montecarlo.noise]``; one-line errors naming the field (``SpecError``).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import NamedTuple

from mjx_quadarm.core import spec_fields as F
from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.core.spec_fields import read_spec_text
from mjx_quadarm.loop.montecarlo import Perturbation, SensorNoise
from mjx_quadarm.model import limits


class Excitation(NamedTuple):
    """Amplitudes of the excitation: a_xy [m] (horizontal chirp, at most), acc_xy [m/s^2] (its
    acceleration, at most: the amplitude falls as 1/f^2 above the crossover), a_z [m] (steps),
    a_yaw [N m], a_arm [N m] (torque chirps); duration [s]."""

    a_xy: float = 0.5
    acc_xy: float = 3.0
    a_z: float = 0.3
    a_yaw: float = 0.015
    a_arm: float = 0.04
    duration_s: float = 10.0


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
    excitation: object  # Excitation
    perturbation: object  # montecarlo.Perturbation
    noise: object  # montecarlo.SensorNoise
    integrator: str = "RK4"  # MuJoCo integrator of the excitation flights (see ``flights.excitation_flights``)
    weighting: str = "force"  # eq. 38's row weights: "force" or "residual" (feasible GLS; see ``fuse``)

    def normalized(self) -> dict:
        d = self._asdict()
        for k in ("excitation", "perturbation", "noise"):
            d[k] = d[k]._asdict()
        d["seeds"] = list(self.seeds)
        return d


MAX_DURATION_S = 600.0  # excitation flights: 600,000 samples a seed at most


def parse_spec(text: str, source: str = "<string>") -> SysidSpec:
    """Parse and validate a sysid spec; ``SpecError`` naming the first bad field."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{source}: malformed TOML: {e}") from None
    F.check_keys(doc, "spec", {"sysid", "montecarlo"})
    t = doc.get("sysid")
    if not isinstance(t, dict):
        raise SpecError("sysid: the spec has no [sysid] table")
    defaults = {"plant": "tendon", "seeds": 4, "base_seed": 0, "m_p": 0.24, "l_p": 1.15, "train_fraction": 0.7,
                "reg_lambda": 0.01, "cutoff_hz": 20.0, "prior_sigma_mass": 0.05, "prior_sigma_inertia": 0.10,
                "skip_s": 0.5, "integrator": "RK4", "weighting": "force"}
    F.check_keys(t, "sysid", set(defaults) | {"name", "excitation"})
    g = {**defaults, **t}
    if g["plant"] not in ("tendon", "rigid"):
        raise SpecError(f"sysid.plant: unknown plant {g['plant']!r}; choose from tendon, rigid")
    if g["integrator"] not in ("RK4", "Euler"):
        raise SpecError(f"sysid.integrator: unknown integrator {g['integrator']!r}; choose from RK4, Euler")
    if g["weighting"] not in ("residual", "force"):
        raise SpecError(f"sysid.weighting: unknown weighting {g['weighting']!r}; choose from residual, force")
    m_p, l_p = limits.payload_mass(g["m_p"], "sysid.m_p"), limits.cable_length(g["l_p"], "sysid.l_p")
    frac = F.number(g["train_fraction"], "sysid.train_fraction")
    if not 0.1 <= frac <= 0.9:
        raise SpecError(f"sysid.train_fraction: must be in [0.1, 0.9], got {frac}")
    lam = F.nonneg(g["reg_lambda"], "sysid.reg_lambda")
    cutoff = F.number(g["cutoff_hz"], "sysid.cutoff_hz")
    if not 0 < cutoff < 500:
        raise SpecError(f"sysid.cutoff_hz: must be in (0, 500) Hz (the Nyquist frequency at 1 kHz), got {cutoff}")
    sig_m, sig_i = (F.number(g[k], f"sysid.{k}") for k in ("prior_sigma_mass", "prior_sigma_inertia"))
    for k, v in (("prior_sigma_mass", sig_m), ("prior_sigma_inertia", sig_i)):
        if v <= 0:
            raise SpecError(f"sysid.{k}: prior tolerances must be positive, got {v}")
    skip = F.nonneg(g["skip_s"], "sysid.skip_s")
    ex = g.get("excitation", {})
    if not isinstance(ex, dict):
        raise SpecError("sysid.excitation: must be a table [sysid.excitation]")
    F.check_keys(ex, "sysid.excitation", set(Excitation._fields))
    exc = Excitation(**{k: F.nonneg(ex.get(k, d), f"sysid.excitation.{k}") for k, d in Excitation()._asdict().items()})
    if exc.duration_s < 2.0 + skip + 1.0:
        raise SpecError(f"sysid.excitation.duration_s: {exc.duration_s} s is too short (at least {3 + skip:g} s)")
    if exc.duration_s > MAX_DURATION_S:
        raise SpecError(f"sysid.excitation.duration_s: {exc.duration_s:g} s is over {MAX_DURATION_S:g} s (eq. 38's "
                        f"regression holds every 1-ms sample of every seed in memory)")
    mc = doc.get("montecarlo", {})
    F.check_keys(mc, "montecarlo", set(Perturbation._fields) | {"noise"})
    pert = Perturbation(**{k: F.nonneg(mc.get(k, d), f"montecarlo.{k}") for k, d in Perturbation()._asdict().items()})
    for k, v in pert._asdict().items():
        if v >= 1 / 3:
            raise SpecError(f"montecarlo.{k}: must be below 1/3 (draws are truncated at 3 sigma), got {v}")
    nz = mc.get("noise", {})
    F.check_keys(nz, "montecarlo.noise", set(SensorNoise._fields))
    noise = SensorNoise(**{k: F.nonneg(nz.get(k, 0.0), f"montecarlo.noise.{k}") for k in SensorNoise._fields})
    name = g.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        raise SpecError(f"sysid.name: must be a non-empty string, got {name!r}")
    return SysidSpec(name, g["plant"], F.seeds(g["seeds"], "sysid.seeds"),
                     F.integer(g["base_seed"], "sysid.base_seed"), m_p, l_p, frac, lam, cutoff, sig_m, sig_i, skip, exc,
                     pert, noise, g["integrator"], g["weighting"])


def load_spec(path) -> SysidSpec:
    return parse_spec(read_spec_text(path), str(path))
