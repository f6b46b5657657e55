"""Imports ``mujoco.mjx`` without the notice it prints when the optional Warp backend is absent."""

import contextlib
import io

with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx  # noqa: F401

__all__ = ["mjx"]
