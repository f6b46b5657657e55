"""mjx_quadarm: batched MJX simulation of a quadrotor with a 2-DOF arm and a cable-suspended payload.

Importing the package sets ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false`` when the user has
not set ``XLA_FLAGS`` (SPEC section 9): on small CPU machines XLA's CPU backend can hang on
vmapped MJX batches without it, and runs faster with it. The flag only concerns XLA's CPU
backend; on a GPU it changes nothing. It takes effect only if JAX has not started yet.
"""

import os as _os

if "XLA_FLAGS" not in _os.environ:
    _os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false"

__version__ = "0.1.0"


def __getattr__(name):
    # Python API of the CLI subcommands, imported lazily to keep ``import mjx_quadarm`` light.
    if name == "validate":
        from .validation import validate

        return validate
    if name == "run":
        from .single import run

        return run
    raise AttributeError(name)
