"""Shared fixtures. The suite runs on one XLA CPU device unless ``XLA_FLAGS`` names a count: the
default of a run (one device per usable core, ``mjx_quadarm.set_cpu_flags``) would shard every
sweep of the suite, whose stored rows, program counts and CI budget are for one device; the
default itself and several devices are tested in child processes (tests/test_multihost.py,
tests/test_sweep.py)."""

import os

import pytest

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):  # before any backend start
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=1".strip()
os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering (tests/test_render.py), as quadarm sets it
import mjx_quadarm  # noqa: E402

mjx_quadarm.set_cpu_flags()  # the rest of SPEC section 9's flags, as a run sets them (the import sets none)

from mjx_quadarm.core.numerics import float64  # noqa: E402  (after the flag above)

if os.environ.get("QUADARM_PYTEST_CACHE"):
    # .ci/run: one compilation cache for the run's test processes (empty at its start); read here only,
    # so the child processes that tests start keep the cache settings those tests give them
    import jax  # noqa: E402

    jax.config.update("jax_compilation_cache_dir", os.environ["QUADARM_PYTEST_CACHE"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


@pytest.fixture
def x64():
    """float64 for the duration of one test (comparisons with MuJoCo); never enabled at import. JAX's
    trace caches are cleared at its end (``core.numerics.float64``: a float64 trace of the loop
    otherwise poisons later float32 traces in the same process)."""
    with float64():
        yield


# Seconds each file's tests took in .ci/run on a 2-core AMD EPYC VM (fast and slow phases together;
# the slowest tests' durations): pytest-xdist hands out whole files (--dist loadfile) in collection
# order, so the longest go first and neither core waits alone at the end. A file not listed costs 0.
FILE_SECONDS = {"test_windows.py": 750, "test_closed_loop.py": 450, "test_soa.py": 350, "test_tune.py": 500,
                "test_multihost.py": 450, "test_plant_interface.py": 450, "test_faults.py": 420,
                "test_model_plant.py": 330, "test_design.py": 260, "test_objective.py": 200, "test_user_plant.py": 200,
                "test_same_numbers.py": 120, "test_sweep.py": 100, "test_api.py": 60, "test_model_vs_mujoco.py": 60, "test_notebook.py": 250}


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: -FILE_SECONDS.get(item.path.name, 0))  # stable: a file's own order kept
