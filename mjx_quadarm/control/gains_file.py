"""Gains files: mcg-law gains (``laws.MCGGains``) as TOML that ``quadarm run --gains``, sweeps
(``sweep.gains``) and the tuner write and read.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from mjx_quadarm.control.laws import MCGGains, SwingMode
from mjx_quadarm.core.spec_fields import read_toml


# ---------------------------------------------------------------------------------------------- gains files
GAIN_SHAPES = {"kp_pos": 3, "kd_pos": 3, "kp_att": 3, "kd_att": 3, "kp_arm": 2, "kd_arm": 2, "swing_stiffness": 2,
               "swing_damping": 2, "k_coup": 0, "eps_wls": 0, "svd_tol": 0, "tilt_max": 0,
               "k_arm": 0, "arm_stiffness": 0, "arm_damping": 0, "kp_hold": 2, "kd_hold": 2, "steer_swing": 0,
               "alpha2_max": 0, "ki_pos": 3}


#: Keys a gains file may leave out (files written before the arm channel existed): ``MCGGains``'s defaults.
OPTIONAL_GAINS = ("k_arm", "arm_stiffness", "arm_damping", "kp_hold", "kd_hold", "steer_swing", "alpha2_max", "ki_pos")


def write_gains(path: str | os.PathLike, gains, mode: str, meta: dict | None = None) -> Path:
    """Write mcg-law gains (``MCGGains``) as a gains TOML that ``quadarm run --gains`` and sweeps read.

    ``[gains]`` holds every field of ``MCGGains`` (units in its docstring) and the swing ``mode``
    they were tuned for; ``[provenance]`` holds ``meta`` (strings and numbers) for the reader.
    """

    def fmt(v):
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        a = np.asarray(v, dtype=float)
        return "[" + ", ".join(repr(float(x)) for x in a) + "]" if a.ndim else repr(float(a))

    lines = ["# mcg-law gains (controller variant 'tuned'); units as in mjx_quadarm.controllers.MCGGains", "[gains]",
             f"mode = {json.dumps(str(mode))}"]
    lines += [f"{k} = {fmt(getattr(gains, k))}" for k in GAIN_SHAPES]
    if meta:
        lines += ["", "[provenance]"] + [f"{k} = {fmt(v)}" for k, v in meta.items() if v is not None]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, path)
    return path


def read_gains(path: str | os.PathLike, field: str = "gains"):
    """``(MCGGains, mode)`` from a gains TOML; ``ValueError`` naming the first bad field otherwise."""
    path = Path(path)
    doc = read_toml(path, field)
    g = doc.get("gains")
    if not isinstance(g, dict):
        raise ValueError(f"{field}: {path} has no [gains] table")
    unknown = set(g) - set(GAIN_SHAPES) - {"mode"}
    if unknown:
        raise ValueError(f"{field}.{sorted(unknown)[0]}: unknown key in {path}")
    try:
        mode = SwingMode(g.get("mode", "coop")).value
    except ValueError:
        raise ValueError(f"{field}.mode: unknown swing mode {g.get('mode')!r} in {path}") from None
    vals = {}
    for k, n in GAIN_SHAPES.items():
        if k not in g and k in OPTIONAL_GAINS:
            continue
        if k not in g:
            raise ValueError(f"{field}.{k}: missing in {path}")
        v = g[k]
        ok = (isinstance(v, list) and len(v) == n and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                           for x in v)) if n else (
            isinstance(v, (int, float)) and not isinstance(v, bool))
        if not ok:
            raise ValueError(f"{field}.{k}: expected {'a list of ' + str(n) + ' numbers' if n else 'a number'}, "
                             f"got {v!r}")
        a = np.asarray(v, dtype=float)
        if not np.all(np.isfinite(a)) or np.any(a < 0) or (k != "k_coup" and k.startswith(("kp", "kd", "swing", "steer", "alpha"))
                                                            and np.any(a <= 0)):
            raise ValueError(f"{field}.{k}: gains must be finite and positive, got {v!r}")
        vals[k] = a if n else float(a)
    for k in ("k_coup", "k_arm"):
        if k in vals and not 0.0 <= vals[k] <= 1.0:
            raise ValueError(f"{field}.{k}: must be in [0, 1], got {vals[k]}")
    return MCGGains(**vals), mode
