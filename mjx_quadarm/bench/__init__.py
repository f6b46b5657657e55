"""Benchmarks (SPEC section 10): ``throughput`` (``quadarm bench``: closed-loop steps per second
against batch size, beside physics-only MJX and a MuJoCo-C baseline) and ``scaling`` (the
multi-process sweep's rates from its run logs); ``command`` holds the subcommand's arguments.

This module is callable as the Python API's ``mq.bench(...)`` (``bench.throughput.bench``;
``core.callable_module`` says why a module is callable).
"""

from mjx_quadarm.core.callable_module import make_callable as _make_callable

_make_callable(__name__, "mjx_quadarm.bench.throughput:bench")
