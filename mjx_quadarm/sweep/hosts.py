"""The processes of one sweep: process 0 owns the folder, the others wait for it (JAX's distributed runtime).

A sweep run by ``n`` processes (one per host, or per GPU) shares one ``--out`` folder:

- **process 0 owns it**: it takes the folder's lock (``store.lock``), removes stale temporaries,
  checks or writes the manifest, tunes a ``[tune]`` spec and computes ``[sensitivity]``, then
  *announces* each step in the runtime's key-value store; the other processes *wait* for the
  announcement there, never on the folder lock (an unrelated second invocation on the folder
  still gets the lock's one-line refusal at once);
- every process computes the chunks ``c`` with ``c % n == i`` and writes each through an atomic
  rename, as one process does; at the end each says it is done and waits until all are
  (``finishing``); then process 0 checks every chunk of the plan, whoever wrote it.

**Failures.** A process that fails, at any stage and for any reason (its folder check, its spec or
gains file, the tuning, a chunk, the report, a Ctrl-C), posts its one-line message under
``quadarm/failed/<i>`` (``post_failure``; ``leave`` in the CLI, after printing it). Every other
process sees it within ``POLL_S``: the CLI's ``watch`` thread prints ``process i of n failed:
<message>`` and ends the process with exit 3 (``errors.EXIT_RUN``) even in the middle of a compiled
call (finished chunks and tuning steps are on disk already, atomically); in the Python API the next
wait raises it as ``PeerFailed``. The processes then leave in an order that keeps the runtime quiet:
each acknowledges the message, the failing process waits for the acknowledgements, and process 0
(which hosts the runtime's coordinator) leaves last. A process that dies without a word (``kill
-9``, a lost host) stops sending heartbeats: after ``heartbeat_timeout_s`` the runtime ends every
other process (``mjx_quadarm.sweep.supervisor`` turns that into one line, exit 3).

Every wait has a deadline (``deadlines``: ``wait_timeout_s``; the runtime's own ``init_timeout_s``
and ``heartbeat_timeout_s``). Rerunning the same commands resumes: finished chunks and tuning
steps are kept, a chunk cut short left only a hidden temporary.

**The store.** JAX has no public name for its key-value store (``jax.distributed`` offers
``initialize``, ``is_initialized`` and ``shutdown`` only; ``jax.experimental.multihost_utils``
moves arrays, not messages), so it is reached through ``jax._src.distributed.global_state.client``;
``check_store`` tests that it and the methods used here exist when the processes join, and refuses
with one line naming the JAX version otherwise.

Keys are numbered per process in the order of the calls (``Processes.step``), so every process,
running the same sweep, names the same step alike.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import sys
import threading
import time
from pathlib import Path
from typing import NamedTuple

import jax

from mjx_quadarm.core.errors import EXIT_RUN, RunFailure, SpecError
from mjx_quadarm.sweep.deadlines import Deadlines
from mjx_quadarm.sweep.store import lock

POLL_S = 0.25  # how often a waiting process looks at the key-value store
ACK_S = 10.0  # how long a leaving process waits for the others to acknowledge its message
_FAILED, _ACK, _LEFT = "quadarm/failed/", "quadarm/ack/", "quadarm/left/"
STORE_METHODS = ("key_value_set", "key_value_try_get", "blocking_key_value_get", "key_value_dir_get")
_calls = [0]  # this process's steps so far (keys of one sweep's steps match across processes)
_deadlines = [Deadlines()]
_leaving = threading.Lock()  # held by whichever thread ends this process (main or the watcher)
_posted = [False]
_watching = [False]  # the CLI's watcher thread runs (it, not the waits, reports another's failure)


class PeerFailed(RunFailure):
    """Another process of the sweep failed; the message is its own."""


def requested(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
              cluster: bool = False) -> bool:
    """Whether these arguments or the ``QUADARM_*`` variables ask for a multi-process sweep."""
    env = os.environ
    return bool(cluster or coordinator or num_processes is not None or process_id is not None
                or env.get("QUADARM_COORDINATOR") or env.get("QUADARM_NUM_PROCESSES")
                or env.get("QUADARM_PROCESS_ID") or env.get("QUADARM_CLUSTER"))


def _env_int(name: str) -> int | None:
    v = os.environ.get(name)
    if v is None or v == "":
        return None
    try:
        return int(v)
    except ValueError:
        raise SpecError(f"{name}: expected an integer, got {v!r}") from None


def init_distributed(coordinator: str | None = None, num_processes: int | None = None,
                     process_id: int | None = None, cluster: bool = False,
                     deadlines: Deadlines | None = None) -> bool:
    """Join a multi-process sweep through ``jax.distributed.initialize`` (before any JAX computation).

    Arguments left ``None`` come from the environment (``QUADARM_COORDINATOR``,
    ``QUADARM_NUM_PROCESSES``, ``QUADARM_PROCESS_ID``); with none of them, and neither ``cluster``
    nor ``QUADARM_CLUSTER=1``, nothing is initialized (returns False). What is not given, JAX's
    cluster detection (SLURM, Open MPI, Kubernetes) supplies. ``deadlines``: default
    ``deadlines.resolve()`` (the environment, then the defaults). Every process then creates its
    backend at once (on CPU that exchanges the global topology), so a process that fails later
    cannot leave the others waiting for it there. Bad arguments are ``SpecError``; a runtime that
    does not start, ``RunFailure``."""
    from mjx_quadarm.sweep import deadlines as D

    env = os.environ
    coordinator = coordinator or env.get("QUADARM_COORDINATOR")
    if num_processes is None:
        num_processes = _env_int("QUADARM_NUM_PROCESSES")
    if process_id is None:
        process_id = _env_int("QUADARM_PROCESS_ID")
    cluster = cluster or env.get("QUADARM_CLUSTER", "") not in ("", "0")
    if coordinator is None and num_processes is None and process_id is None and not cluster:
        return False
    if num_processes is not None and num_processes < 1:
        raise SpecError(f"num-processes: expected a positive integer, got {num_processes}")
    if process_id is not None and num_processes is not None and not 0 <= process_id < num_processes:
        raise SpecError(f"process-id: expected 0 to {num_processes - 1}, got {process_id}")
    if coordinator is not None and (":" not in coordinator or not coordinator.rsplit(":", 1)[1].isdigit()):
        raise SpecError(f"coordinator: expected HOST:PORT, got {coordinator!r}")
    dl = deadlines or D.resolve()
    _deadlines[0] = dl
    try:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                   process_id=process_id, initialization_timeout=dl.init_timeout_s,
                                   heartbeat_timeout_seconds=dl.heartbeat_timeout_s, shutdown_timeout_seconds=60)
        jax.devices()
    except (RuntimeError, ValueError) as e:  # a timeout, a refused connection, missing cluster parameters
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise RunFailure(f"coordinator: the distributed runtime did not start ({first[:300]}); "
                         f"every process must be started within {dl.init_timeout_s} s (init_timeout_s)") from None
    check_store(_client())
    return True


def check_store(client=None) -> None:
    """The runtime's key-value store is where this module reaches it (module docstring), else
    ``RunFailure`` naming the JAX version. ``client``: the joined runtime's; None checks the class."""
    try:
        from jax._src import distributed
        from jax._src.lib import _jax

        target = client if client is not None else _jax.DistributedRuntimeClient
        missing = [m for m in STORE_METHODS if not hasattr(target, m)]
        ok = hasattr(distributed, "global_state") and hasattr(distributed.global_state, "client")
    except (ImportError, AttributeError):
        missing, ok = list(STORE_METHODS), False
    if missing or not ok:
        raise RunFailure(f"coordinator: jax {jax.__version__} does not offer the distributed key-value store where "
                         f"mjx_quadarm reaches it (jax._src.distributed.global_state.client; missing: "
                         f"{', '.join(missing) or 'global_state.client'}); install jax>=0.10,<0.12")


def _client():
    from jax._src import distributed  # private: jax has no public name for the store (module docstring)

    return distributed.global_state.client


def joined() -> bool:
    """Whether this process joined a runtime of several processes."""
    try:
        return _client() is not None and jax.process_count() > 1
    except Exception:  # noqa: BLE001 (no runtime at all)
        return False


def _failures(client, count: int, exclude: int) -> list[tuple[int, str]]:
    """``(process, message)`` of every failure posted by a process other than ``exclude``."""
    out = []
    for k, v in client.key_value_dir_get(_FAILED):
        j = int(k.rsplit("/", 1)[1])
        if j != exclude:
            out.append((j, v.split(":", 1)[1] if ":" in v else v))
    return sorted(out)


def peer_message(j: int, count: int, message: str) -> str:
    return f"process {j} of {count} failed: {message}"


class Processes(NamedTuple):
    """This process's place among the sweep's processes (``index`` of ``count``)."""

    index: int
    count: int

    @property
    def first(self) -> bool:
        return self.index == 0

    @property
    def shared(self) -> bool:
        """Whether other processes share the folder through the runtime (else nothing to announce)."""
        return self.count > 1 and _client() is not None

    def step(self, name: str) -> str:
        """The key of this process's next step called ``name`` (the same on every process)."""
        _calls[0] += 1
        return f"quadarm/{_calls[0]}/{name}"

    def announce(self, key: str) -> None:
        """Process 0: ``key`` is done."""
        if self.shared:
            _client().key_value_set(key, "ok")

    def _check_peers(self, client, what: str, t0: float) -> None:
        """Raise another process's failure, or a deadline passed while waiting for ``what``."""
        failed = [] if _watching[0] else _failures(client, self.count, self.index)  # else: the watcher reports it
        if failed:
            raise PeerFailed(peer_message(failed[0][0], self.count, failed[0][1]))
        limit = _deadlines[0].wait_timeout_s
        if time.monotonic() - t0 > limit:
            raise RunFailure(f"wait_timeout_s: waited {limit} s for {what}; the processes are alive but one is stuck "
                             f"(raise wait_timeout_s for a longer [tune])")

    def wait(self, key: str) -> None:
        """The other processes: wait until process 0 announces ``key`` (at most ``wait_timeout_s``);
        another process's failure is raised here (``PeerFailed``)."""
        if not self.shared:
            return
        client, t0 = _client(), time.monotonic()
        while _try_get(client, key) is None:
            self._check_peers(client, f"process 0's step {key}", t0)
            time.sleep(POLL_S)

    @contextlib.contextmanager
    def announcing(self, key: str):
        """Process 0: announce ``key`` when the block ends; its failure is posted for the others."""
        try:
            yield
        except BaseException as e:
            if self.shared:
                post_failure(self.index, one_line(e))
            raise
        self.announce(key)

    @contextlib.contextmanager
    def finishing(self, key: str):
        """Every process: the block is its share; then it says it is done and waits until every
        process is (at most ``wait_timeout_s``); another process's failure is raised here."""
        if not self.shared:
            yield
            return
        client = _client()
        try:
            yield
        except BaseException as e:
            post_failure(self.index, one_line(e))
            raise
        client.key_value_set(f"{key}/{self.index}", "done")
        t0 = time.monotonic()
        while len(client.key_value_dir_get(f"{key}/")) < self.count:
            self._check_peers(client, "every process to finish its chunks", t0)
            time.sleep(POLL_S)


def _try_get(client, key: str):
    try:
        return client.key_value_try_get(key)
    except Exception as e:  # jax's JaxRuntimeError: NOT_FOUND until the key is set
        if "NOT_FOUND" in str(e):
            return None
        raise RunFailure(f"coordinator: lost the distributed runtime ({str(e).splitlines()[0][:200]})") from None


def one_line(e: BaseException) -> str:
    if isinstance(e, KeyboardInterrupt):
        return "interrupted (Ctrl-C)"
    text = str(e).strip()
    return text.splitlines()[0][:500] if text else type(e).__name__


def post_failure(index: int, message: str) -> None:
    """This process failed with ``message``: tell the others (once)."""
    if _posted[0]:
        return
    try:
        _client().key_value_set(f"{_FAILED}{index}", f"x:{message}")
        _posted[0] = True
    except Exception:  # noqa: BLE001 (the runtime is gone: the others see the missing heartbeats)
        pass


def _wait_for(client, keys, limit_s: float) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        try:
            if all(_try_get(client, k) is not None for k in keys):
                return
        except RunFailure:
            return
        time.sleep(0.05)


def leave(code: int, message: str | None = None) -> None:
    """End this joined process with ``code`` after telling the others: its own failure
    (``message``, posted unless it was) or another's (``message`` None: acknowledged). Process 0,
    which hosts the coordinator, leaves after the others. Never returns."""
    if not _leaving.acquire(blocking=False):  # the watcher is ending this process already
        while True:
            time.sleep(1.0)
    _leave(code, message)


def _leave(code: int, message: str | None) -> None:
    procs = processes()
    try:
        client = _client()
        others = [j for j in range(procs.count) if j != procs.index]
        if message is not None:
            post_failure(procs.index, message)
            failed = {j for j, _ in _failures(client, procs.count, procs.index)}
            _wait_for(client, [f"{_ACK}{procs.index}/{j}" for j in others if j not in failed], ACK_S)
        if procs.first:
            _wait_for(client, [f"{_LEFT}{j}" for j in others], ACK_S)
            time.sleep(0.2)
        else:
            client.key_value_set(f"{_LEFT}{procs.index}", "1")
    except Exception:  # noqa: BLE001 (the runtime is gone: nothing left to tell)
        pass
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def watch(out) -> None:
    """Start the thread that ends this process when another fails (the CLI's workers): it
    acknowledges the message, prints ``quadarm: error: process j of n failed: ...`` and leaves
    with exit 3; while this process is leaving on its own failure it only acknowledges."""
    procs = processes()
    client = _client()
    stop = threading.Event()

    def run():
        seen = set()
        while not stop.wait(POLL_S):
            try:
                failed = _failures(client, procs.count, procs.index)
                for j, _ in failed:
                    if j not in seen:
                        client.key_value_set(f"{_ACK}{j}/{procs.index}", "1")
                        seen.add(j)
            except Exception:  # noqa: BLE001 (shutting down, or the runtime is gone: the heartbeats say it)
                return
            if failed and _leaving.acquire(blocking=False):  # else: the main thread is leaving; keep acking
                j, msg = failed[0]
                print(f"quadarm: error: {peer_message(j, procs.count, msg)}; finished chunks are kept under {out}: "
                      f"rerun the same commands to resume", file=sys.stderr, flush=True)
                _leave(EXIT_RUN, None)

    thread = threading.Thread(target=run, name="quadarm-peer-watch", daemon=True)
    thread.start()
    _watching[0] = True

    def stop_watching():  # before the runtime's own exit handler (registered earlier, so run later):
        stop.set()  # a thread inside the store's C++ at interpreter exit aborts ("exception not rethrown")
        thread.join(timeout=5.0)

    atexit.register(stop_watching)


@contextlib.contextmanager
def owned(out, procs: Processes):
    """The sweep folder: process 0 holds its lock (``store.lock``: an unrelated second invocation is
    refused at once) for the whole block; the other processes work in it without the lock."""
    if procs.first or not procs.shared:
        with lock(out) as out:
            yield out
    else:
        yield Path(out)


def processes(index: int | None = None, count: int | None = None) -> Processes:
    """The current process's ``Processes`` (default: JAX's process index and count)."""
    return Processes(jax.process_index() if index is None else int(index),
                     jax.process_count() if count is None else int(count))
