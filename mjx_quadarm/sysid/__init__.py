"""Data-driven model enhancement (paper section 3.3): the sysid spec (``spec``), excitation flights
(``flights``), eq. 38 and the fusion of eqs. 39-42 (``identification``), and the pipeline behind
``quadarm sysid`` with the identified models that runs and sweeps read (``pipeline``).

Calling this module calls ``commands.sysid`` (the Python API's ``mq.sysid``; see
``core.callable_module``).
"""

from mjx_quadarm.core.callable_module import make_callable as _make_callable

_make_callable(__name__, "mjx_quadarm.commands:sysid")
