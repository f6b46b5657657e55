"""Ctrl-C that never lands inside a compiled call: the CLI installs a SIGINT handler that only
records the request; long work calls ``check()`` between jit calls (after compiling, between
segments and chunks) and stops there with ``KeyboardInterrupt``. A second SIGINT exits at once.

A time budget (``set_deadline``, the CLI's ``--max-seconds``) ends the same way: ``check()`` raises
``errors.BudgetSpent`` at the first safe point after the deadline, so the step or chunk under way
is finished and kept, never cut.

Python's default handler raises ``KeyboardInterrupt`` wherever the main thread happens to be; when
that is during XLA's compilation, the interpreter tears down under running compiler threads and
can segfault (seen in 2 of 3 tries); the exit here is ``os._exit`` after flushing, so no teardown
runs under them either. Finished chunk files are on disk already (atomic renames).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

from mjx_quadarm.core.errors import BudgetSpent

_requested = False
_deadline = None  # time.monotonic() after which check() raises BudgetSpent
_message = "interrupted"
_previous = None


def install(message: str) -> None:
    """Take over SIGINT (main thread only): the first records, the second exits 130 with ``message``."""
    global _message, _previous, _requested
    _message, _requested = message, False
    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum, frame):
        global _requested
        if _requested:
            exit_now(130)
        _requested = True
        print("quadarm: stopping at the next safe point (Ctrl-C again to stop now)", file=sys.stderr, flush=True)

    _previous = signal.signal(signal.SIGINT, handler)


def set_deadline(seconds: float | None, since: float | None = None) -> None:
    """Stop at the first safe point ``seconds`` after ``since`` (``time.monotonic()``; default now;
    None: no budget)."""
    global _deadline
    _deadline = None if seconds is None else (time.monotonic() if since is None else since) + float(seconds)


def restore() -> None:
    """Give SIGINT back to whoever had it (in-process callers such as tests); drop the budget."""
    global _previous, _requested, _deadline
    _deadline = None
    if _previous is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _previous)
    _previous, _requested = None, False


def message() -> str:
    return _message


def requested() -> bool:
    return _requested


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a SIGINT was recorded, ``BudgetSpent`` past the deadline."""
    if _requested:
        raise KeyboardInterrupt
    if _deadline is not None and time.monotonic() > _deadline:
        raise BudgetSpent


def exit_now(code: int) -> None:
    """Print the message, flush, and leave without interpreter teardown."""
    print(f"quadarm: {_message}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(code)
