"""Provenance and atomic writes (SPEC section 8): the config hash, the git commit, the versions and
device behind a result, and Parquet files written through a temporary file and a rename. Every
layer that writes results reaches it from below.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import jax
import mujoco
import numpy as np

from mjx_quadarm import __version__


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
    try:
        mjx_version = version("mujoco-mjx")
    except PackageNotFoundError:  # pragma: no cover - metadata missing in odd installs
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


def write_parquet_atomic(df, path: str | os.PathLike) -> Path:
    """Write a DataFrame to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    df.to_parquet(tmp, index=False)
    os.replace(tmp, path)
    return path
