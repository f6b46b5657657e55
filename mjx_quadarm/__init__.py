"""mjx_quadarm: batched MJX simulation of a quadrotor with a 2-DOF arm and a cable-suspended payload.

Importing the package changes nothing outside it. Where a run starts (the ``quadarm`` command,
and the first use of a Python API function such as ``mq.sweep``), ``set_cpu_flags`` adds two XLA
CPU flags to ``XLA_FLAGS`` (SPEC section 9), each unless the user's flags already name it; other
flags the user sets are kept beside them:

- ``--xla_cpu_multi_thread_eigen=false``: on small CPU machines XLA's CPU backend can hang on
  vmapped MJX batches without it, and runs faster with it;
- ``--xla_force_host_platform_device_count=N``, N the cores this process may use
  (``os.sched_getaffinity`` and a cgroup CPU quota, ``usable_cores``): one CPU device per core,
  so a sweep shards its batch over every core of a workstation (``--devices N`` uses fewer).

Both only concern XLA's CPU backend; on a GPU they change nothing. A program whose JAX has
already started its backends is left as it is (the flags could no longer act): set ``XLA_FLAGS``
yourself before JAX starts, or call ``mjx_quadarm.set_cpu_flags()`` first.
"""

import os as _os

_EIGEN_FLAG = "--xla_cpu_multi_thread_eigen=false"
_DEVICES_FLAG = "xla_force_host_platform_device_count"


def usable_cores(cgroup: str = "/sys/fs/cgroup") -> int:
    """The CPU cores this process may run on: its affinity mask, capped by a cgroup CPU quota
    (v2 ``cpu.max``, v1 ``cpu/cpu.cfs_quota_us / cpu/cpu.cfs_period_us`` under ``cgroup``; a
    fractional quota rounds down, at least 1)."""
    n = len(_os.sched_getaffinity(0)) if hasattr(_os, "sched_getaffinity") else (_os.cpu_count() or 1)
    for path, read in ((f"{cgroup}/cpu.max", lambda t: t.split()[:2]), (f"{cgroup}/cpu/cpu.cfs_quota_us", None)):
        try:
            if read is not None:
                quota, period = read(open(path).read())
            else:
                quota = open(path).read().strip()
                period = open(f"{cgroup}/cpu/cpu.cfs_period_us").read().strip()
        except (OSError, ValueError):
            continue
        if quota not in ("max", "-1") and int(period) > 0:
            n = min(n, max(1, int(quota) // int(period)))
        break
    return max(1, n)


def _backends_started() -> bool:
    import sys

    bridge = sys.modules.get("jax._src.xla_bridge")  # private; absent: JAX has not been imported
    return bool(getattr(bridge, "_backends", None))


def set_cpu_flags() -> bool:
    """Add the CPU flags of the module docstring to ``XLA_FLAGS`` (each unless named there);
    returns False, changing nothing, when JAX's backends have already started."""
    if _backends_started():
        return False
    flags = _os.environ.get("XLA_FLAGS", "")
    extra = []
    if "xla_cpu_multi_thread_eigen" not in flags:
        extra.append(_EIGEN_FLAG)
    if _DEVICES_FLAG not in flags:
        extra.append(f"--{_DEVICES_FLAG}={usable_cores()}")
    if extra:
        _os.environ["XLA_FLAGS"] = " ".join([flags, *extra]).strip()
    return True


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
    "codesign": ("commands", "codesign"),
    "load_rows": ("sweep.store", "load_rows"),
    "run": ("sweep.one_run", "run"),
    "validate": ("checks.validation", "validate"),
    "info": ("core.environment", "info"),
}
__all__ = sorted(_API) + ["__version__", "set_cpu_flags", "usable_cores"]


def __getattr__(name):
    if name in _API:
        from importlib import import_module

        set_cpu_flags()  # a run starts here (the module docstring)
        module, attr = _API[name]
        value = import_module(f".{module}", __name__)
        value = value if attr is None else getattr(value, attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_API))
