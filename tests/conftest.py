"""Shared fixtures. The suite runs on one XLA CPU device unless ``XLA_FLAGS`` names a count: the
package's default (one device per usable core, ``mjx_quadarm.usable_cores``) would shard every
sweep of the suite, whose stored rows, program counts and CI budget are for one device; the
default itself and several devices are tested in child processes (tests/test_multihost.py,
tests/test_sweep.py)."""

import os

import jax
import pytest

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=1".strip()  # before any backend starts


@pytest.fixture
def x64():
    """float64 for the duration of one test (comparisons with MuJoCo); never enabled at import."""
    with jax.enable_x64(True):
        yield
