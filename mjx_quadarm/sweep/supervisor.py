"""A process of a multi-process sweep, supervised: when the distributed runtime ends it, one line.

When another process of the sweep dies (``kill -9``, a lost host), JAX's distributed runtime
notices the missing heartbeats (``QUADARM_HEARTBEAT_TIMEOUT_S``, default 20 s) and aborts every
other process from C++ (``LOG(FATAL)``, a stack trace, SIGABRT); Python cannot catch that. So
``quadarm sweep`` with several processes runs its work in a child process (the *worker*: the same
command line) and waits for it. The worker sends the C++ runtime's own log (file descriptor 2)
to ``OUT/logs/runtime-HOST-PID.log`` and keeps Python's messages (the progress bar, one-line
errors) on the terminal. If the worker ends by a signal, the supervisor prints one line naming
why, taken from that log, and exits 3; any other exit status is passed on. The supervisor ignores
Ctrl-C (the worker, in the same process group, gets it and stops at its next safe point) and
passes SIGTERM on. A worker whose supervisor is gone (``kill -9``) leaves within a second.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

WORKER_OF = "QUADARM_WORKER_OF"  # set in the worker's environment: the supervisor's pid
RUNTIME_LOG = "QUADARM_RUNTIME_LOG"  # the worker's C++ log file
EXIT_PEER_LOST = 3


def is_worker() -> bool:
    return bool(os.environ.get(WORKER_OF))


def supervise(argv: list[str] | None, out: str | Path) -> int:
    """Run the worker and wait for it (see the module docstring): the same command line as this
    process (``sys.orig_argv``) when ``argv`` is None or this process's own arguments, else
    ``quadarm ARGV``."""
    log = _log_path(out)
    env = {**os.environ, WORKER_OF: str(os.getpid()), RUNTIME_LOG: str(log)}
    same = argv is None or list(argv) == sys.argv[1:]  # this process's own command line (a script, -m or -c)
    cmd = list(sys.orig_argv) if same else [sys.executable, "-m", "mjx_quadarm.cli", *argv]
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    proc = subprocess.Popen(cmd, env=env)
    signal.signal(signal.SIGTERM, lambda signum, frame: proc.terminate())
    try:
        rc = proc.wait()
    finally:
        signal.signal(signal.SIGINT, previous)
    if rc >= 0:
        return rc
    print(f"quadarm: error: sweep: this process stopped (signal {-rc}: {_reason(log)}); finished chunks are kept "
          f"under {out}: rerun the same commands to resume (runtime log {log})", file=sys.stderr, flush=True)
    return EXIT_PEER_LOST


def _log_path(out) -> Path:
    """``OUT/logs/runtime-HOST-PID.log``, or the same name in the temporary folder where ``OUT``
    cannot hold it (a bad ``--out`` is reported by the worker, once every process has joined)."""
    name = f"runtime-{socket.gethostname()}-{os.getpid()}.log"
    try:
        (Path(out) / "logs").mkdir(parents=True, exist_ok=True)
        return Path(out) / "logs" / name
    except OSError:
        return Path(tempfile.gettempdir()) / "quadarm-logs" / name


def _reason(log: Path) -> str:
    """Why the runtime ended the worker, from its log (one phrase)."""
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return "no runtime log"
    if "Terminating process because the JAX distributed service detected fatal errors" in text:
        m = re.search(r"tasks are unhealthy \(stopped sending heartbeats\):\s*([\d\s,]+)", text)
        if m:
            ids = ", ".join(m.group(1).split())
            return f"the distributed runtime lost process {ids} (no heartbeats)"
        if "Socket closed" in text or "UNAVAILABLE" in text:
            return "the distributed runtime lost its coordinator (process 0)"
        return "the distributed runtime reported another process failed"
    fatal = [ln for ln in text.splitlines() if re.match(r"F\d{4} ", ln)]
    return re.sub(r"^F\S+ \S+\s+\d+ ", "", fatal[-1])[:200] if fatal else "see the runtime log"


def become_worker() -> None:
    """In the worker: the C++ log to its file, Python's stderr kept on the terminal; leave if the
    supervisor is gone."""
    log = os.environ.get(RUNTIME_LOG)
    if log:
        Path(log).parent.mkdir(parents=True, exist_ok=True)
        terminal = os.dup(2)
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(fd, 2)
        os.close(fd)
        sys.stderr = os.fdopen(terminal, "w", buffering=1)
    parent = int(os.environ[WORKER_OF])

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(EXIT_PEER_LOST)

    threading.Thread(target=watch, name="quadarm-supervisor-watch", daemon=True).start()
