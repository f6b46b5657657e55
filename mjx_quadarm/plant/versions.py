"""The MuJoCo release pair: mujoco, mujoco-core and mujoco-mjx must come from one release.

MJX reads an ``MjModel`` field by field (``mujoco/mjx/_src/io.py``), so an MJX older than the
mujoco it runs against fails at the first model with an ``AttributeError`` deep inside MJX
(mujoco 4.1.0 with mujoco-mjx 3.17.0: ``'MjModel' object has no attribute 'geom_solmix'``).
``check_mujoco_pair`` reads the installed versions from the package metadata, without importing
mujoco, and raises :class:`MujocoPairError` with a one-line, actionable message when they differ.
The package calls it before it first imports ``mujoco.mjx`` (``mjx_quadarm.plant``) and the
``quadarm`` command calls it before any subcommand (exit status 2).

Matched means the same release number for all three packages, as MuJoCo publishes them since
4.1.0. Older releases numbered MJX on its own; the one older pair this project has run green is
listed in ``LEGACY_PAIRS``.
"""

from __future__ import annotations

import re
from importlib import metadata

#: (mujoco, mujoco-mjx) pairs from before MuJoCo numbered MJX like mujoco itself, known to work.
LEGACY_PAIRS = frozenset({("4.0.1", "3.17.0")})


class MujocoPairError(ImportError):
    """mujoco, mujoco-core and mujoco-mjx are not one release (or one is missing)."""


def _release(version: str) -> str:
    """The release part of a version string: ``'4.1.0.dev3'`` -> ``'4.1.0'``, ``'4.1'`` -> ``'4.1.0'``."""
    m = re.match(r"(\d+)(?:\.(\d+))?(?:\.(\d+))?", version.strip())
    if m is None:
        return version
    return ".".join(str(int(g or 0)) for g in m.groups())


def installed_versions(get=metadata.version) -> dict[str, str | None]:
    """Installed versions of mujoco, mujoco-core and mujoco-mjx (None where not installed)."""
    out: dict[str, str | None] = {}
    for name in ("mujoco", "mujoco-core", "mujoco-mjx"):
        try:
            out[name] = get(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def pair_problem(versions: dict[str, str | None]) -> str | None:
    """One line saying what is wrong with ``versions`` (see :func:`installed_versions`), or None."""
    mj, core, mjx = versions.get("mujoco"), versions.get("mujoco-core"), versions.get("mujoco-mjx")
    if mj is None:
        return "mujoco is not installed; pip install -e . (the project pins a matched mujoco/mujoco-mjx pair)"
    if mjx is None:
        return f"mujoco-mjx is not installed; pip install mujoco-mjx=={_release(mj)}"
    if core is not None and _release(core) != _release(mj):
        return f"mujoco {mj} and mujoco-core {core} are not one release; pip install mujoco-core=={_release(mj)}"
    if _release(mj) != _release(mjx) and (_release(mj), _release(mjx)) not in LEGACY_PAIRS:
        return (f"mujoco {mj} and mujoco-mjx {mjx} are not a matched pair; "
                f"pip install mujoco-mjx=={_release(mj)}")
    return None


def check_mujoco_pair(get=metadata.version) -> dict[str, str | None]:
    """Raise :class:`MujocoPairError` unless the installed MuJoCo packages are one release."""
    versions = installed_versions(get)
    problem = pair_problem(versions)
    if problem is not None:
        raise MujocoPairError(problem)
    return versions
