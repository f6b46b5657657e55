"""How long the processes of one sweep wait for each other (``hosts``): every wait has a deadline.

Three settings, each a positive whole number of seconds, taken in this order (the first that gives
it wins): the command line (``--heartbeat-timeout``, ``--init-timeout``, ``--wait-timeout``), the
environment (``QUADARM_HEARTBEAT_TIMEOUT_S``, ``QUADARM_INIT_TIMEOUT_S``, ``QUADARM_WAIT_TIMEOUT_S``),
the spec's ``[processes]`` table (``heartbeat_timeout_s``, ``init_timeout_s``, ``wait_timeout_s``),
the defaults below.

- ``heartbeat_timeout_s`` (20): a process silent this long counts as dead; JAX's runtime then ends
  the others (``supervisor`` says why in one line).
- ``init_timeout_s`` (300): every process must have joined within this.
- ``wait_timeout_s`` (86,400): the longest one process waits for another at one step of the
  protocol while both are alive (the others wait this long for process 0's tuning, for example);
  past it the waiting process ends with a line naming the step (exit 3).
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import NamedTuple

from mjx_quadarm.core.errors import SpecError

FIELDS = ("heartbeat_timeout_s", "init_timeout_s", "wait_timeout_s")
ENV = {f: f"QUADARM_{f.upper()}" for f in FIELDS}
FLAGS = {f: "--" + f.removesuffix("_s").replace("_", "-") for f in FIELDS}


class Deadlines(NamedTuple):
    """The protocol's time limits [s] (module docstring)."""

    heartbeat_timeout_s: int = 20
    init_timeout_s: int = 300
    wait_timeout_s: int = 86_400


def _positive(value, where: str, text: bool = True) -> int:
    """``value`` as a positive int; a string (a flag, a variable) only where ``text``."""
    if isinstance(value, bool) or not isinstance(value, (int, str) if text else int):
        raise SpecError(f"{where}: expected a positive whole number of seconds, got {value!r}")
    try:
        n = int(value)
    except ValueError:
        raise SpecError(f"{where}: expected a positive whole number of seconds, got {value!r}") from None
    if n < 1:
        raise SpecError(f"{where}: expected a positive whole number of seconds, got {value!r}")
    return n


def parse_table(table, where: str = "processes") -> dict:
    """The spec's ``[processes]`` table, checked: ``{field: seconds}`` of the fields it gives."""
    if not isinstance(table, dict):
        raise SpecError(f"{where}: must be a table [{where}]")
    unknown = sorted(set(table) - set(FIELDS))
    if unknown:
        raise SpecError(f"{where}.{unknown[0]}: unknown key; known keys: {', '.join(FIELDS)}")
    return {k: _positive(v, f"{where}.{k}", text=False) for k, v in table.items()}


def _spec_table(spec_path) -> dict:
    """The ``[processes]`` table of a spec file, or {} where the file cannot be read as TOML (the
    spec's own check reports that, once every process has joined)."""
    try:
        doc = tomllib.loads(Path(spec_path).read_text())
        return parse_table(doc.get("processes", {}))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, SpecError):
        return {}


def resolve(spec_path=None, flags: dict | None = None, env=None) -> Deadlines:
    """The deadlines of this run: ``flags`` ({field: seconds or None}), then ``env``, then the
    spec's ``[processes]`` table, then the defaults."""
    env = os.environ if env is None else env
    table = _spec_table(spec_path) if spec_path is not None else {}
    values = {}
    for f in FIELDS:
        flag = (flags or {}).get(f)
        if flag is not None:
            values[f] = _positive(flag, FLAGS[f].lstrip("-"))
        elif env.get(ENV[f]):
            values[f] = _positive(env[ENV[f]], ENV[f])
        elif f in table:
            values[f] = table[f]
    return Deadlines(**values)
