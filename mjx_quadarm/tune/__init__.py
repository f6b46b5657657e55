"""Gain tuning by gradient descent through the simulator (docs/tuning.md): the parameterization
that keeps Assumption 2 and the sequential loss (``objective``), the parallel-time windows
(``windows``), the optax loop (``descent``), the front (``front``), and the ``[tune]`` run with
validation and held-out evaluation (``run``).

Calling this module calls ``commands.tune`` (the Python API's ``mq.tune``; see
``core.callable_module``).
"""

from mjx_quadarm.core.callable_module import make_callable as _make_callable

_make_callable(__name__, "mjx_quadarm.commands:tune")
