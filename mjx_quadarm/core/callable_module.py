"""Modules callable as a function of the Python API (``mq.sweep(...)``, ``mq.tune(...)``, ``mq.bench(...)``).

The API's names ``sweep``, ``sysid``, ``tune`` and ``bench`` are also the names of the package's own modules,
and Python sets a module as its parent package's attribute whenever it is imported, so
``mjx_quadarm.sweep`` is the subpackage as soon as anything imports it. So those modules are
themselves callable: calling one calls its API function (imported on the call: it lives above them).
"""

from __future__ import annotations

import sys
import types
from importlib import import_module


class _CallableModule(types.ModuleType):
    _target: str = ""

    def __call__(self, *args, **kwargs):
        import mjx_quadarm

        mjx_quadarm.set_cpu_flags()  # a run starts here (the package's docstring), however the module was reached
        module, attr = type(self)._target.rsplit(":", 1)
        return getattr(import_module(module), attr)(*args, **kwargs)


def make_callable(name: str, target: str) -> None:
    """Make the module ``name`` callable as ``target`` (``"package.module:function"``)."""
    module = sys.modules[name]
    fn_doc = f"Calling this module calls ``{target.replace(':', '.')}`` (the Python API's name)."
    cls = type(f"_Callable_{name.replace('.', '_')}", (_CallableModule,), {"_target": target, "__doc__": fn_doc})
    module.__class__ = cls
