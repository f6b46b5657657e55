"""Monte-Carlo sweeps (SPEC 8): the spec (``spec``, with its ``[tune]`` section in ``tune_spec``),
its row table (``rows``), the chunk plan (``plan``), the one program
per plant (``program``), the sweep folder (``store``) and the engine that chains them (``engine``).

``quadarm sweep`` is ``mjx_quadarm.commands.sweep`` (it tunes first when the spec asks);
``engine.sweep(spec, out)`` runs the rows alone; ``store.load_rows(out)`` reads them back.
"""

from mjx_quadarm.core.callable_module import make_callable as _make_callable

_make_callable(__name__, "mjx_quadarm.commands:sweep")  # mq.sweep(spec, out) is commands.sweep
