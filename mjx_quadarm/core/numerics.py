"""The arithmetic of every compiled program: float32 throughout, float32 matrix products in full.

XLA may run float32 dots on NVIDIA GPUs (Ampere and later: A100, H100, H200) in TF32, with a
10-bit mantissa, unless the program is traced with another ``jax_default_matmul_precision``. The
closed loop is a chain of small products (10 x 10 mass matrices and their solves, rotations, the
MCG law's weighted least squares), where TF32 leaves about three significant digits, so the same
sweep or gradient would differ between a CPU and a GPU by far more than float32 rounding.
``precise()`` is the context the package traces its programs in (the sweep program, the tuner's
objective, single runs, the benchmark): full float32 products on every backend (on a CPU it
changes nothing).
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp

MATMUL_PRECISION = "highest"


def float_dtype():
    """The programs' float dtype: float32, or float64 inside ``jax.enable_x64`` (the float64 reference
    runs of the tests and the spread measurements; never enabled at import)."""
    return jnp.dtype(jax.dtypes.canonicalize_dtype(jnp.float64))  # no array made: called per column at start-up


def precise():
    """``with precise(): jax.jit(f).lower(...)``: trace with float32 products in full float32."""
    return jax.default_matmul_precision(MATMUL_PRECISION)


@contextlib.contextmanager
def float64(enabled: bool = True):
    """``jax.enable_x64(enabled)`` that clears JAX's trace caches when it ends.

    Measured with jax 0.10.2: after the closed loop was traced in float64 inside ``enable_x64``, a
    later float32 trace of it in the same process failed ("lax.mul requires arguments to have the
    same dtypes, got float32, float64", raised while batching a control-flow branch of the loop's
    scan): JAX reused a branch traced under float64. ``jax.clear_caches()`` on leaving the scope
    avoids it (later programs compile again; the persistent compilation cache still serves them).
    The same happens the other way (a float32 trace reused inside the float64 scope: "got float64,
    float32" in the tuner's loss after float32 tests in the same process, seen once in CI), so the
    caches are cleared on entering too. The float64 checks of ``quadarm validate`` and the tests'
    ``x64`` fixture run in this."""
    if enabled:
        jax.clear_caches()
    try:
        with jax.enable_x64(enabled):
            yield
    finally:
        if enabled:
            jax.clear_caches()

