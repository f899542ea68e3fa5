"""Where the work of a study or an experiment runs: in this process, on a local process pool,
or on a Dask distributed cluster (`--scheduler ADDRESS`).

Every backend runs the same pure function `fn(shared, item)` on every item and yields the
results as they arrive, so results are the same bit for bit whatever the backend and the
worker count; only their order differs (callers key them by item). `shared` — what every
item needs (a mission, likelihood tables, a policy, a verifier) — travels once per worker,
not once per item: as the pool's initializer argument, or scattered to every Dask worker.

* **local** (`jobs` workers): a `ProcessPoolExecutor` in the spawn context (no worker inherits
  a process holding pgmpy or matplotlib). A worker that dies (killed, out of memory) breaks
  the pool; the items that had not finished are resubmitted to a fresh pool, up to
  `MAX_RESTARTS` times. Workers ignore SIGINT: on Ctrl-C the parent stops them and the caller
  keeps whatever already arrived.
* **dask**: `distributed.Client(address)`; a worker lost mid-task has its tasks rescheduled by
  the scheduler (up to its `allowed-failures`). Each worker process runs one item at a time
  (a process-wide lock): the verifier's z3 and pgmpy are not thread-safe, so start workers with
  `dask worker ADDRESS --nthreads 1 --nworkers <cores>`. Dask is the optional extra
  `lifedet[cluster]`; without it a scheduler address is an `InputError`.
"""
from __future__ import annotations

import contextlib
import importlib.util
import multiprocessing
import os
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable, Generator, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from lifedet.errors import InputError

T = TypeVar("T")
R = TypeVar("R")

INSTALL_HINT = "pip install 'lifedet[cluster]'"
MAX_RESTARTS = 3  # fresh local pools after a worker died, per run
CONNECT_TIMEOUT_S = 20


def dask_available() -> bool:
    return importlib.util.find_spec("distributed") is not None


def check_scheduler(address: str) -> None:
    """An `InputError` unless Dask is installed (the address itself is tried on connect)."""
    if not address.strip():
        raise InputError("scheduler address: expected host:port or tcp://host:port, got ''")
    if not dask_available():
        raise InputError(f"a Dask scheduler needs the optional extra: {INSTALL_HINT}")


def run_unordered(fn: Callable[[Any, T], R], shared: Any, items: Sequence[T], *, jobs: int = 1,
                  scheduler: str | None = None, tag: str = "lifedet") -> Generator[R, None, None]:
    """`fn(shared, item)` for every item, yielded in completion order. `fn` must be a module
    level function (it is pickled by reference). Closing the iterator (or an exception, e.g.
    KeyboardInterrupt, while it waits) stops the workers."""
    if scheduler is not None and items:
        return _dask(fn, shared, items, scheduler, tag)
    if jobs <= 1 or len(items) <= 1:
        return (fn(shared, it) for it in items)
    return _pool(fn, shared, items, jobs)


# ---------------------------------------------------------------------------------------------
# local process pool

_STATE: dict[str, Any] = {}  # in a pool worker: the function and the shared data


PARENT_POLL_S = 0.5  # how often a pool worker checks that the process that started it lives


def _init_worker(fn: Callable, shared: Any) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    _STATE["fn"], _STATE["shared"] = fn, shared
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True,
                     name="lifedet-parent-watch").start()


def _exit_with_parent(parent: int) -> None:
    """End this worker when its parent is gone (killed with SIGKILL or SIGTERM, it cannot stop
    its pool): otherwise the worker finishes its item, blocks on the dead pipe and stays."""
    while os.getppid() == parent:
        time.sleep(PARENT_POLL_S)
    os._exit(1)


def _call(item: Any) -> Any:
    return _STATE["fn"](_STATE["shared"], item)


# one BLAS/OpenMP thread per worker (as Dask's nanny sets): J workers on J cores, not J × cores
# threads; the numbers do not depend on it (the tests compare the backends bit for bit)
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@contextlib.contextmanager
def _worker_env() -> Iterator[None]:
    """The environment spawned workers inherit (variables the user set are kept)."""
    added = {k: v for k, v in WORKER_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


def _pool(fn: Callable, shared: Any, items: Sequence, jobs: int) -> Generator[Any, None, None]:
    ctx = multiprocessing.get_context("spawn")
    pending = dict(enumerate(items))
    restarts = 0
    while pending:
        ex = ProcessPoolExecutor(max_workers=min(jobs, len(pending)), mp_context=ctx,
                                 initializer=_init_worker, initargs=(fn, shared))
        with _worker_env():  # the workers start on the first submissions
            futures = {ex.submit(_call, it): k for k, it in pending.items()}
        broken = False
        try:
            while futures:
                done, _ = wait(futures, return_when=FIRST_COMPLETED)
                for f in done:
                    k = futures.pop(f)
                    try:
                        result = f.result()
                    except BrokenProcessPool:
                        broken = True
                        continue
                    del pending[k]
                    yield result
                if broken:  # every other future resolves now; keep the results that made it
                    wait(futures)
                    for f, k in list(futures.items()):
                        if f.exception() is None:
                            del pending[k]
                            yield f.result()
                    break
        except BaseException:
            _stop(ex)
            raise
        if broken:
            _stop(ex)
            restarts += 1
            if restarts > MAX_RESTARTS:
                raise RuntimeError(f"local workers died {restarts} times; {len(pending)} items unfinished")
            continue
        ex.shutdown(wait=True)


def _stop(ex: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel what has not started and terminate the running workers."""
    procs = list(getattr(ex, "_processes", {}).values())  # no public handle on the workers
    ex.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(Exception):
            p.terminate()
    for p in procs:
        with contextlib.suppress(Exception):
            p.join(5)
    # The queue's feeder thread may be blocked writing a large item (an experiment job carries
    # its likelihood tables) into the workers' pipe, which nobody reads now; it would block the
    # interpreter's exit forever. Close our end of the pipe, as CPython does for a broken pool
    # (gh-94777), so that the write fails, and do not wait for that thread.
    queue = getattr(ex, "_call_queue", None)
    if queue is not None:
        with contextlib.suppress(Exception):
            queue._reader.close()
        with contextlib.suppress(Exception):
            queue.cancel_join_thread()


# ---------------------------------------------------------------------------------------------
# Dask distributed

_DASK_LOCK = threading.Lock()  # one item at a time per worker process (z3, pgmpy)
_MALLOC_TUNED: list[bool] = []
M_MMAP_THRESHOLD = -3  # glibc mallopt parameter
MMAP_THRESHOLD = 32 << 20  # glibc's largest (64-bit): arrays below it come from the heap


def _dask_call(fn: Callable, shared: Any, item: Any) -> Any:
    with _DASK_LOCK:
        if not _MALLOC_TUNED:
            _MALLOC_TUNED.append(_tune_malloc())
        return fn(shared, item)


def _tune_malloc() -> bool:
    """Dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_ set, which freezes glibc's mmap
    threshold at 128 KiB: every rollout array (about 1 MB) is then mapped and zeroed afresh and
    a draw takes about 1.5× as long (measured). Raise the threshold again, once per worker
    process (glibc only; the trim threshold, which returns memory to the system, is kept)."""
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ or not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        return bool(ctypes.CDLL("libc.so.6").mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD))
    except (OSError, AttributeError):  # not glibc
        return False


def connect(address: str):
    """A `distributed.Client` for `address`, or an `InputError` saying why not."""
    check_scheduler(address)
    from distributed import Client

    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, ValueError, TypeError) as e:
        raise InputError(f"cannot reach the Dask scheduler at {address}: {e}") from None


def probe_scheduler(address: str) -> None:
    """An `InputError` unless the Dask scheduler at `address` answers: a caller checks it
    before it creates or changes any output, so a wrong address leaves nothing behind."""
    connect(address).close()


def _dask(fn: Callable, shared: Any, items: Sequence, address: str, tag: str) -> Generator[Any, None, None]:
    from distributed import as_completed

    client = connect(address)
    tag = f"{tag}-{uuid.uuid4().hex[:12]}"  # keys unique on a cluster shared with other runs
    futures: list = []
    try:
        shared_f = client.scatter(shared, broadcast=True, hash=False)
        futures = [client.submit(_dask_call, fn, shared_f, it, key=f"{tag}-{k}", pure=False)
                   for k, it in enumerate(items)]
        for f in as_completed(futures, loop=client.loop):
            result = f.result()
            f.release()
            yield result
    finally:
        with contextlib.suppress(Exception):
            client.cancel(futures)
        with contextlib.suppress(Exception):
            client.close()
