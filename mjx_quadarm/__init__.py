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


# The Python API: the subcommands as functions, imported on first use so that ``import mjx_quadarm``
# stays light (no JAX, MuJoCo or pandas until one is called). ``import mjx_quadarm as mq``:
#   res = mq.sweep("sweeps/quick.toml", "out/quick")   # commands.sweep -> engine.SweepResult
#   df = mq.load_rows("out/quick")                     # sweep.store.load_rows -> DataFrame
#   tables = mq.tables("out/quick")                    # commands.tables -> [analysis.tables.Table]
_API = {
    "sweep": ("sweep", None),  # modules callable as their function (core/callable_module.py): Python
    "sysid": ("sysid", None),  # sets a submodule as the package's attribute on import, so the
    "tune": ("tune", None),  # module is the API's name
    "bench": ("bench", None),
    "tables": ("commands", "tables"),
    "load_rows": ("sweep.store", "load_rows"),
    "run": ("one_run", "run"),
    "validate": ("validation", "validate"),
}
__all__ = sorted(_API) + ["__version__"]


def __getattr__(name):
    if name in _API:
        from importlib import import_module

        module, attr = _API[name]
        value = import_module(f".{module}", __name__)
        value = value if attr is None else getattr(value, attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
