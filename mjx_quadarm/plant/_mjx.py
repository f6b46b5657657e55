"""Imports ``mujoco.mjx``, once the installed MuJoCo packages are checked to be one release.

The check (``versions.check_mujoco_pair``) turns a mismatched mujoco/mujoco-mjx pair into one
actionable ``MujocoPairError`` here, instead of an ``AttributeError`` deep inside MJX at the first
model. The import also hides the notice MJX prints when the optional Warp backend is absent.
"""

import contextlib
import io

from mjx_quadarm.plant.versions import check_mujoco_pair

check_mujoco_pair()

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx  # noqa: F401,E402

__all__ = ["mjx"]
