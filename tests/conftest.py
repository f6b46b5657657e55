"""Shared fixtures. The suite runs on one XLA CPU device unless ``XLA_FLAGS`` names a count: the
default of a run (one device per usable core, ``mjx_quadarm.set_cpu_flags``) would shard every
sweep of the suite, whose stored rows, program counts and CI budget are for one device; the
default itself and several devices are tested in child processes (tests/test_multihost.py,
tests/test_sweep.py)."""

import os

import pytest

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):  # before any backend start
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=1".strip()
#: The suite's CPU code generation (each unless ``XLA_FLAGS`` names it; the child processes of
#: tests/test_multihost.py get them too): LLVM at -O0 and XLA's CPU fusion emitters off. Measured on
#: 2 AMD EPYC cores (the tuner's reverse-mode program, model plant, 2 vehicles x 3 windows of 50
#: steps): compile 163 -> 78 s, a run 0.23 -> 0.35 s, its loss 6e-7 apart; the suite is mostly
#: compiling. Results stay within every stored tolerance: the numbers tests pass under these flags.
#: A run of quadarm keeps XLA's defaults, and so does .ci/run's numbers phase under
#: --xla_cpu_max_isa=SSE4_2 (``QUADARM_TEST_XLA_DEFAULTS=1``), so the default code generation is tested too.
TEST_COMPILE_FLAGS = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")
for _flag in TEST_COMPILE_FLAGS if os.environ.get("QUADARM_TEST_XLA_DEFAULTS") != "1" else ():
    if _flag.split("=")[0].lstrip("-") not in os.environ["XLA_FLAGS"]:
        os.environ["XLA_FLAGS"] = f"{os.environ['XLA_FLAGS']} {_flag}"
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


# Seconds each file's tests took in .ci/run on a 2-core AMD EPYC VM, per phase (the fast phase's README
# command and the slow phase's ``-m slow``; from the logs' longest tests, less what a later change
# cut): pytest-xdist hands out whole files (--dist loadfile) in collection order, so the longest go
# first and neither core waits alone at the end. A file not listed costs 0.
FAST_SECONDS = {"test_multihost.py": 370, "test_faults.py": 190, "test_search.py": 85, "test_same_numbers.py": 80,
                "test_versions.py": 70, "test_user_plant.py": 60, "test_plant_interface.py": 47, "test_design.py": 40,
                "test_controllers.py": 37, "test_model_vs_mujoco.py": 28, "test_bad_input.py": 22, "test_api.py": 21,
                "test_closed_loop.py": 14, "test_plant_options.py": 13, "test_soa_derivatives.py": 7}
SLOW_SECONDS = {"test_closed_loop.py": 660, "test_windows.py": 450, "test_codesign.py": 380,
                "test_plant_interface.py": 256, "test_model_plant.py": 205, "test_soa.py": 203, "test_sweep.py": 198,
                "test_faults.py": 192, "test_tune.py": 175, "test_plant.py": 160, "test_user_plant.py": 147,
                "test_notebook.py": 143, "test_design.py": 135, "test_objective.py": 102, "test_sysid.py": 98,
                "test_multihost.py": 82, "test_registry.py": 52, "test_estimation.py": 44,
                "test_model_vs_mujoco.py": 29, "test_plant_options.py": 29, "test_cli.py": 20}


def pytest_collection_modifyitems(config, items):
    seconds = SLOW_SECONDS if (config.getoption("markexpr", "") or "").strip() == "slow" else FAST_SECONDS
    items.sort(key=lambda item: -seconds.get(item.path.name, 0))  # stable: a file's own order kept
