"""The processes of one sweep: process 0 owns the folder, the others wait for it (JAX's distributed runtime).

A sweep run by ``n`` processes (one per host, or per GPU) shares one ``--out`` folder:

- **process 0 owns it**: it takes the folder's lock (``store.lock``), removes stale temporaries,
  checks or writes the manifest, tunes a ``[tune]`` spec and computes ``[sensitivity]``, then
  *announces* each step in the runtime's key-value store; the other processes *wait* for the
  announcement there, never on the folder lock (an unrelated second invocation on the folder
  still gets the lock's one-line refusal at once);
- a step that fails on process 0 (another spec's folder, a folder in use) is announced as an
  error, and every process ends with that one line (exit 2);
- every process computes the chunks ``c`` with ``c % n == i`` and writes each through an atomic
  rename, as one process does; at the end each announces that it is done and waits until all are
  (``finish``: a poll of the key-value store, so a long sweep needs no barrier timeout); then
  process 0 checks every chunk of the plan, whoever wrote it.

A process that dies (``kill -9``, a lost host) stops sending heartbeats; after
``heartbeat_timeout_s`` the runtime ends every other process (``mjx_quadarm.supervisor`` turns
that into one line). Rerunning the same commands resumes: finished chunks are kept, a chunk cut
short left only a hidden temporary.

Keys are numbered per process in the order of the calls (``Processes.step``), so every process,
running the same sweep, names the same step alike.
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path
from typing import NamedTuple

import jax

from mjx_quadarm.core.errors import SpecError
from mjx_quadarm.sweep.store import lock

HEARTBEAT_TIMEOUT_S = 20  # a process silent this long counts as dead (QUADARM_HEARTBEAT_TIMEOUT_S)
INIT_TIMEOUT_S = 300  # all processes must join within this (QUADARM_INIT_TIMEOUT_S)
SHUTDOWN_TIMEOUT_S = 60  # the runtime's exit barrier, reached once every process is done
POLL_S = 0.25  # how often a waiting process looks at the key-value store
_ERROR = "error:"
_calls = [0]  # this process's steps so far (keys of one sweep's steps match across processes)


def _env_int(name: str, default: int) -> int:
    v = os.environ.get(name)
    if v is None or v == "":
        return default
    try:
        n = int(v)
    except ValueError:
        raise SpecError(f"{name}: expected a positive integer, got {v!r}") from None
    if n < 1:
        raise SpecError(f"{name}: expected a positive integer, got {v!r}")
    return n


def requested(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
              cluster: bool = False) -> bool:
    """Whether these arguments or the ``QUADARM_*`` variables ask for a multi-process sweep."""
    env = os.environ
    return bool(cluster or coordinator or num_processes is not None or process_id is not None
                or env.get("QUADARM_COORDINATOR") or env.get("QUADARM_NUM_PROCESSES")
                or env.get("QUADARM_PROCESS_ID") or env.get("QUADARM_CLUSTER"))


def init_distributed(coordinator: str | None = None, num_processes: int | None = None,
                     process_id: int | None = None, cluster: bool = False) -> bool:
    """Join a multi-process sweep through ``jax.distributed.initialize`` (before any JAX computation).

    Arguments left ``None`` come from the environment (``QUADARM_COORDINATOR``,
    ``QUADARM_NUM_PROCESSES``, ``QUADARM_PROCESS_ID``); with none of them, and neither ``cluster``
    nor ``QUADARM_CLUSTER=1``, nothing is initialized (returns False). What is not given, JAX's
    cluster detection (SLURM, Open MPI, Kubernetes) supplies. Timeouts: ``QUADARM_HEARTBEAT_TIMEOUT_S`` (default 20 s),
    ``QUADARM_INIT_TIMEOUT_S`` (default 300 s). Every process then creates its backend at once
    (on CPU that exchanges the global topology), so a process that fails later cannot leave the
    others waiting for it there."""
    env = os.environ
    coordinator = coordinator or env.get("QUADARM_COORDINATOR")
    if num_processes is None and env.get("QUADARM_NUM_PROCESSES"):
        num_processes = _env_int("QUADARM_NUM_PROCESSES", 1)
    if process_id is None and env.get("QUADARM_PROCESS_ID"):
        try:
            process_id = int(env["QUADARM_PROCESS_ID"])
        except ValueError:
            raise SpecError(f"QUADARM_PROCESS_ID: expected an integer, got {env['QUADARM_PROCESS_ID']!r}") from None
    cluster = cluster or env.get("QUADARM_CLUSTER", "") not in ("", "0")
    if coordinator is None and num_processes is None and process_id is None and not cluster:
        return False
    if num_processes is not None and num_processes < 1:
        raise SpecError(f"num-processes: expected a positive integer, got {num_processes}")
    if process_id is not None and num_processes is not None and not 0 <= process_id < num_processes:
        raise SpecError(f"process-id: expected 0 to {num_processes - 1}, got {process_id}")
    if coordinator is not None and (":" not in coordinator or not coordinator.rsplit(":", 1)[1].isdigit()):
        raise SpecError(f"coordinator: expected HOST:PORT, got {coordinator!r}")
    heartbeat = _env_int("QUADARM_HEARTBEAT_TIMEOUT_S", HEARTBEAT_TIMEOUT_S)
    init_s = _env_int("QUADARM_INIT_TIMEOUT_S", INIT_TIMEOUT_S)
    try:
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                   process_id=process_id, initialization_timeout=init_s,
                                   heartbeat_timeout_seconds=heartbeat, shutdown_timeout_seconds=SHUTDOWN_TIMEOUT_S)
        jax.devices()
    except (RuntimeError, ValueError) as e:  # a timeout, a refused connection, missing cluster parameters
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise SpecError(f"coordinator: the distributed runtime did not start ({first[:300]}); "
                        f"every process must be started within {init_s} s") from None
    return True


def _client():
    from jax._src import distributed  # the runtime's key-value store (jax has no public name for it)

    return distributed.global_state.client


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

    def announce(self, key: str, error: str | None = None) -> None:
        """Process 0: ``key`` is done (or failed with the one-line ``error``)."""
        if self.shared:
            _client().key_value_set(key, _ERROR + error if error is not None else "ok")

    def wait(self, key: str) -> None:
        """The other processes: wait until process 0 announces ``key``; its error is raised here."""
        if not self.shared:
            return
        client = _client()
        while True:
            try:
                v = client.blocking_key_value_get(key, int(POLL_S * 1000))
                break
            except Exception as e:  # jax's JaxRuntimeError; only its deadline means "not announced yet"
                if "DEADLINE_EXCEEDED" not in str(e):
                    raise SpecError(f"coordinator: lost the distributed runtime ({str(e).splitlines()[0][:200]})") \
                        from None
        if v.startswith(_ERROR):
            raise SpecError(v[len(_ERROR):])

    @contextlib.contextmanager
    def announcing(self, key: str):
        """Process 0: announce ``key`` when the block ends, or its ``SpecError`` (then re-raised)."""
        try:
            yield
        except SpecError as e:
            self.announce(key, str(e))
            raise
        except BaseException as e:  # any other end: the others must not wait for it
            self.announce(key, f"process 0 stopped ({type(e).__name__})")
            raise
        self.announce(key)

    @contextlib.contextmanager
    def finishing(self, key: str):
        """Every process: the block is its share; then it says it is done (or how it failed) and
        waits until every process is; a failure of another process is raised here as one line."""
        if not self.shared:
            yield
            return
        client = _client()
        try:
            yield
        except BaseException as e:
            client.key_value_set(f"{key}/{self.index}", _ERROR + (str(e) or type(e).__name__).splitlines()[0])
            raise
        client.key_value_set(f"{key}/{self.index}", "done")
        while True:
            states = dict(client.key_value_dir_get(f"{key}/"))
            failed = sorted((k, v) for k, v in states.items() if v.startswith(_ERROR))
            if failed:
                k, v = failed[0]
                raise SpecError(f"process {k.rsplit('/', 1)[1]} of {self.count} failed: {v[len(_ERROR):]}; "
                                f"finished chunks are kept: rerun the same commands to resume")
            if len(states) >= self.count:
                return
            time.sleep(POLL_S)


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
