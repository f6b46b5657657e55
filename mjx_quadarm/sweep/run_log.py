"""The sweep folder's machine-readable log, ``run_log.jsonl``: one JSON object a line, appended by
every process of every run of the folder, for programs and people that follow a sweep
(``bench.scaling`` reads it; ``pandas.read_json(path, lines=True)`` reads it as a table).

Every event has ``event``, ``time`` (UTC, ISO 8601), ``process`` and ``processes``; then

- ``started``: ``spec``, ``config_hash``, ``rows``, ``chunks`` (of the plan), ``chunks_todo`` (this
  process's missing ones), ``devices``, ``platform``;
- ``compiled``: ``seconds`` (tracing, lowering and XLA's compile), ``trace_s`` (of them, tracing and
  lowering to StableHLO), ``batch``, ``new`` (false: this process's program reused);
- ``chunk``: ``chunk``, ``rollouts``, ``batch``, ``seconds``, ``vehicle_steps``, ``steps_per_s``,
  ``rollouts_per_s``;
- ``finished``: ``seconds`` (the whole call), ``rollouts_computed``, ``vehicle_steps``,
  ``simulating_s``, ``programs``;
- ``stopped``: ``reason`` (the exception's type: ``BudgetSpent``, ``KeyboardInterrupt``, ...) and
  ``message``, when a run ends early (the finished chunks are kept; a rerun goes on).

A line is written whole with one ``write`` in append mode; a reader skips a last line cut short
by a killed process (``read_log``).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

RUN_LOG = "run_log.jsonl"


def append(out: str | Path, event: str, process: int = 0, processes: int = 1, **fields) -> None:
    """Append one event to ``out/run_log.jsonl`` (the folder exists: the manifest is written first)."""
    rec = {"event": event, "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "process": int(process),
           "processes": int(processes), **fields}
    line = json.dumps(rec, default=float) + "\n"
    with open(Path(out) / RUN_LOG, "a", encoding="utf-8") as f:
        f.write(line)


def read_log(out: str | Path) -> list[dict]:
    """Every whole event of ``out/run_log.jsonl`` in order (none when there is no log)."""
    path = Path(out) / RUN_LOG
    if not path.exists():
        return []
    events = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:  # a line cut short by a kill
            continue
    return events
