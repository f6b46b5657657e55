"""mjx_quadarm: batched MJX simulation of a quadrotor with a 2-DOF arm and a cable-suspended payload.

Importing the package adds ``--xla_cpu_multi_thread_eigen=false`` to ``XLA_FLAGS`` unless the
user's flags already set ``xla_cpu_multi_thread_eigen`` (SPEC section 9): on small CPU machines
XLA's CPU backend can hang on vmapped MJX batches without it, and runs faster with it. Other
flags the user sets (``--xla_force_host_platform_device_count=4``, say) are kept beside it. The
flag only concerns XLA's CPU backend; on a GPU it changes nothing. It takes effect only if JAX
has not started yet.
"""

import os as _os

_EIGEN_FLAG = "--xla_cpu_multi_thread_eigen=false"
_flags = _os.environ.get("XLA_FLAGS", "")
if "xla_cpu_multi_thread_eigen" not in _flags:
    _os.environ["XLA_FLAGS"] = f"{_flags} {_EIGEN_FLAG}".strip()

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
