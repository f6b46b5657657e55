"""What a run will use: the package, Python, JAX and its backend and devices, the MuJoCo release,
the compilation cache and the XLA flags (``quadarm info``, ``mq.info``).

A GPU run needs a CUDA build of jax (``pip install -e ".[cuda]"``, README); ``backend`` says
which one this process got (``cpu`` means the GPU is not used, whatever the machine has).
"""

from __future__ import annotations

import importlib.metadata as md
import os
import platform
from pathlib import Path


def compile_cache_dir() -> str | None:
    """The persistent compilation cache a run turns on (``sweep.engine.enable_compile_cache``):
    ``JAX_COMPILATION_CACHE_DIR`` if set, else ``QUADARM_CACHE_DIR`` (default
    ``~/.cache/mjx_quadarm/xla``); ``None`` when ``QUADARM_CACHE_DIR=""`` turns it off."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    path = os.environ.get("QUADARM_CACHE_DIR", str(Path.home() / ".cache" / "mjx_quadarm" / "xla"))
    return path or None


def _version(name: str) -> str:
    try:
        return md.version(name)
    except md.PackageNotFoundError:
        return "not installed"


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what ``platform`` says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def info() -> dict[str, str]:
    """The environment of a run, as ``name -> text`` (starts JAX's backends, as a run would)."""
    from mjx_quadarm import __version__, usable_cores

    import jax

    devices = jax.devices()
    kinds: dict[str, int] = {}
    for d in devices:
        kinds[f"{d.platform}:{d.device_kind}"] = kinds.get(f"{d.platform}:{d.device_kind}", 0) + 1
    plugins = sorted(d.metadata["Name"] for d in md.distributions()
                     if (d.metadata["Name"] or "").lower().startswith(("jax-cuda", "jax_cuda", "jax-rocm")))
    return {
        "mjx_quadarm": __version__,
        "python": platform.python_version(),
        "cpu": f"{cpu_model()} ({usable_cores()} usable cores)",
        "jax": jax.__version__,
        "jaxlib": _version("jaxlib"),
        "jax plugins": ", ".join(f"{p} {_version(p)}" for p in plugins) or "none (CPU only)",
        "backend": jax.default_backend(),
        "devices": ", ".join(f"{n} x {k}" for k, n in kinds.items()),
        "mujoco": _version("mujoco"),
        "mujoco-core": _version("mujoco-core"),
        "mujoco-mjx": _version("mujoco-mjx"),
        "compile cache": compile_cache_dir() or "off (QUADARM_CACHE_DIR is empty)",
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", "") or "(none)",
    }


def format_info(d: dict[str, str]) -> str:
    width = max(map(len, d))
    return "\n".join(f"{k:<{width}}  {v}" for k, v in d.items())
