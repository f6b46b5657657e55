"""Result rows, provenance and atomic Parquet writes (SPEC section 8)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from pathlib import Path

import numpy as np

from .params import PlantParams

Q_NAMES = ("x0", "y0", "z0", "phi", "theta", "psi", "alpha1", "alpha2", "theta_x", "theta_y")
U_NAMES = ("f_T", "tau_phi", "tau_theta", "tau_psi", "tau_a1", "tau_a2")


def config_hash(config: dict) -> str:
    """Stable 16-hex-digit hash of a JSON-serializable configuration."""
    text = json.dumps(config, sort_keys=True, default=_jsonable)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _jsonable(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if hasattr(x, "value"):
        return x.value
    raise TypeError(f"not serializable: {type(x)}")


def git_commit() -> str:
    """Commit of the source tree the package runs from (``unknown`` outside git; ``+dirty`` if modified)."""
    here = Path(__file__).resolve().parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if sha.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return sha.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance(config: dict, wall_time_s: float) -> dict:
    """Provenance columns: config hash, versions, git commit, device kind, wall time."""
    import jax
    import mujoco

    from . import __version__

    try:
        from importlib.metadata import version

        mjx_version = version("mujoco-mjx")
    except Exception:  # pragma: no cover - metadata missing in odd installs
        mjx_version = "unknown"
    dev = jax.devices()[0]
    return {
        "config_hash": config_hash(config),
        "package_version": __version__,
        "git_commit": git_commit(),
        "jax_version": jax.__version__,
        "mujoco_version": mujoco.__version__,
        "mjx_version": mjx_version,
        "device_kind": f"{dev.platform}:{dev.device_kind}",
        "wall_time_s": float(wall_time_s),
    }


def true_param_columns(params: PlantParams) -> dict:
    """The plant's true physical parameters as ``true_*`` columns."""
    v = params.vehicle
    out = {f"true_{k}": float(getattr(v, k)) for k in ("m0", "m1", "m2", "mp", "l1", "l2", "lp")}
    for k in ("I0", "I1", "I2"):
        for axis, val in zip("xyz", np.asarray(getattr(v, k), dtype=float)):
            out[f"true_{k}_{axis}{axis}"] = float(val)
    return out


def write_parquet_atomic(df, path: str | os.PathLike) -> Path:
    """Write a DataFrame to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    df.to_parquet(tmp, index=False)
    os.replace(tmp, path)
    return path
