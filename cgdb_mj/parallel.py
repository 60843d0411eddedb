"""Where work runs: a local process pool, or a Dask distributed cluster, over models; threads over
the views of one model. No scheduler of our own."""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Hashable, Iterable
from concurrent.futures import BrokenExecutor, ProcessPoolExecutor
from concurrent.futures import as_completed as pool_as_completed
from multiprocessing import get_context

from cgdb_mj.errors import CgdbInputError

log = logging.getLogger(__name__)

THREADS_ENV = "CGDB_MJ_THREADS"


def available_cores() -> int:
    """CPU cores this process may run on (its affinity where the platform tells it)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def model_threads() -> int:
    """Threads for the work inside one model (its views' SIFT): ``$CGDB_MJ_THREADS`` if set, else
    every available core. A local pool's workers get their share of the cores, a Dask cluster's
    tasks one each (:func:`executor`)."""
    value = os.environ.get(THREADS_ENV)
    if value is None:
        return available_cores()
    if not (value.isascii() and value.isdigit()) or int(value) < 1:
        raise CgdbInputError(f"${THREADS_ENV} must be a positive integer, got {value!r}")
    return int(value)


def _share_cores(threads: int, parent: int | None = None) -> None:
    os.environ.setdefault(THREADS_ENV, str(threads))
    import cv2

    # OpenCV's own parallel loops (inside each SIFT call) get no more than the model's threads.
    cv2.setNumThreads(model_threads())
    if parent is not None:
        threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()


def _exit_with_parent(parent: int, every: float = 0.5) -> None:
    """End this pool worker once ``parent``, the process that made the pool, is gone (also when it
    died while the worker was still starting): a command stopped by SIGTERM or SIGKILL runs no
    clean-up, and spawned workers would otherwise run on, orphaned."""
    while os.getppid() == parent:
        time.sleep(every)
    os._exit(1)


def _worker_settings():
    """A Dask worker plugin that sets up a worker as a local pool's workers are.

    - One thread per task for its model unless the worker's environment sets ``$CGDB_MJ_THREADS``:
      a cluster's parallelism is over models, as Dask's nanny pins ``OMP_NUM_THREADS`` to 1 for
      the same reason (the workers of an in-process cluster are threads of the client's process,
      which then takes the setting too).
    - glibc's mmap threshold at 32 MiB: the nanny sets ``MALLOC_TRIM_THRESHOLD_`` (to hand freed
      memory back to the system), and setting it freezes glibc's otherwise adaptive mmap threshold
      at 128 KiB, so every larger numpy temporary (the wrench-facet products of ε, contact
      arrays) becomes a fresh mmap zeroed page by page: 5-8% of a query's time, measured. 32 MiB
      is the ceiling glibc's adaptive threshold would reach itself; the trim threshold stays as
      the nanny set it.
    - The dashboard's statistical profiler stopped: every 10 ms it walks the running task's
      stack under the GIL. With it, an evaluate sweep of 8 models took 1.10× the pool's wall
      time and 1.10× its worker time at the same mj_collision reference (14.1 µs); without it,
      0.92× and 1.01× in two runs (`benchmarks/bench_evaluate.py`, docs/evaluate.md). The
      worker's profile page stays empty.
    """
    from distributed import WorkerPlugin

    class WorkerSettings(WorkerPlugin):
        name = "cgdb_mj-worker-settings"

        def setup(self, worker) -> None:
            _share_cores(1)
            _raise_mmap_threshold()
            for name in ("profile", "profile-cycle"):
                callback = worker.periodic_callbacks.pop(name, None)
                if callback is not None:
                    callback.stop()

    return WorkerSettings()


def _check_saturation(client) -> None:
    """Say so when the scheduler sends a worker more tasks than it has threads: with tasks of
    seconds to minutes (a model each), a task queued behind a busy worker waits there while
    another worker idles at the end of a run (on 8 models: 12% longer than a local pool, and
    equal with 1.0)."""
    try:
        saturation = client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.WORKER_SATURATION)
    except Exception:  # noqa: BLE001 - a scheduler that cannot answer loses the hint, not the run
        return
    if isinstance(saturation, (int, float)) and saturation > 1.0:
        log.warning("the Dask scheduler sends each worker up to %.3g tasks per thread: start it with "
                    "DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION=1.0 so that no model waits behind a busy worker",
                    saturation)


def _glibc(symbol: str) -> Callable | None:
    """glibc's malloc function ``symbol`` from the process's own symbols (libc's, without a library
    search), or None where libc is not glibc."""
    import ctypes

    try:
        return getattr(ctypes.CDLL(None), symbol)
    except (OSError, AttributeError, TypeError):
        return None


def _raise_mmap_threshold(nbytes: int = 32 << 20) -> None:
    """Set glibc's M_MMAP_THRESHOLD (see `_worker_settings`); nothing where libc is not glibc."""
    mallopt = _glibc("mallopt")
    if mallopt is not None:
        mallopt(-3, nbytes)  # -3: M_MMAP_THRESHOLD in glibc's malloc.h


def release_freed_memory() -> bool:
    """Hand the heap's free pages back to the system (glibc's ``malloc_trim(0)``); False where libc
    is not glibc. A worker that frees most of what a task allocated keeps it resident otherwise:
    an evaluate worker on the PSB train split held 60-70 MB more per model that way, on top of the
    planner's bounded model cache (docs/reliability.md)."""
    trim = _glibc("malloc_trim")
    if trim is None:
        return False
    trim(0)
    return True


def _then_release(fn: Callable, *args):
    """``fn(*args)`` in a local pool's worker, then its freed memory handed back (`release_freed_memory`)."""
    try:
        return fn(*args)
    finally:
        release_freed_memory()


def executor(workers: int, scheduler: str | None = None) -> tuple[Callable, Callable, Callable]:
    """``(submit, as_completed, close)`` over a local pool of ``workers`` processes, or over the
    Dask distributed cluster whose scheduler is at ``scheduler`` (e.g. ``tcp://host:8786``)."""
    if not scheduler and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise CgdbInputError(f"workers={workers!r}: give a number of local processes >= 1")
    if scheduler is not None and not isinstance(scheduler, str):
        raise CgdbInputError(f"scheduler={scheduler!r}: give an address such as tcp://host:8786")
    if scheduler:
        try:
            from distributed import Client, as_completed
        except ImportError as exc:
            raise CgdbInputError("--scheduler needs Dask distributed: pip install 'cgdb_mj[distributed]'") from exc
        _check_address(scheduler)
        try:
            client = Client(scheduler)
        except (OSError, ValueError, TypeError) as exc:  # a timeout is an OSError, a malformed address a ValueError
            raise CgdbInputError(
                f"cannot reach the Dask scheduler at {scheduler!r} ({exc}): start it, or check the address") from exc
        client.register_plugin(_worker_settings())
        _check_saturation(client)
        return (lambda fn, *a: client.submit(fn, *a, pure=False)), as_completed, client.close
    # spawn: coacd, OpenCV and MuJoCo hold threads and GL state that a fork would copy half-made.
    # Each worker's threads get its share of the cores, so that the pool does not oversubscribe them.
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_share_cores,
                               initargs=(max(1, available_cores() // workers), os.getpid()))
    return (lambda fn, *a: pool.submit(_then_release, fn, *a)), pool_as_completed, lambda: pool.shutdown(cancel_futures=True)


def _check_address(scheduler: str) -> None:
    """A CgdbInputError for a scheduler address that cannot be one (no port, a host name that is
    not ASCII), before any connection is tried: resolving such a name can take the whole timeout."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(scheduler)
        host = parse_host_port(location)[0] if scheme in ("tcp", "tls") else location
    except ValueError as exc:
        raise CgdbInputError(f"--scheduler {scheduler!r} is not a scheduler address ({exc}): give one such as "
                             "tcp://host:8786") from None
    if not host.isascii() or any(c.isspace() for c in host):
        raise CgdbInputError(f"--scheduler {scheduler!r}: the host {host!r} is not a host name: give an address such "
                             "as tcp://host:8786")


def run_tasks(calls: Iterable[tuple[Hashable, Callable, tuple]], workers: int, scheduler: str | None,
              done: Callable[[Hashable, object], None], failed: Callable[[Hashable, Exception], None],
              tasks_per_worker: int | None = None) -> set:
    """Run each ``(key, fn, args)`` on a new `executor`, calling ``done(key, result)`` or
    ``failed(key, exception)`` as each finishes; returns the keys a dying local pool failed instead
    of computing (nothing of theirs was handed on), for `isolate_crashes`. ``tasks_per_worker``:
    a local pool runs at most this many tasks per worker and the next ones go to a new pool, so
    that whatever a worker process accumulates (caches, fragmented memory) ends with it; CPython's
    own ``max_tasks_per_child`` deadlocks with a backlog (gh-115634, Python 3.11 to 3.14)."""
    calls = list(calls)
    step = len(calls) if scheduler or not tasks_per_worker else tasks_per_worker * workers
    broken: set = set()
    for start in range(0, len(calls), max(1, step)):
        broken |= _run_on_executor(calls[start:start + step], workers, scheduler, done, failed)
    return broken


def _run_on_executor(calls: list, workers: int, scheduler: str | None, done: Callable, failed: Callable) -> set:
    submit, as_completed, close = executor(workers, scheduler)
    broken = set()
    try:
        futures = {submit(fn, *args): key for key, fn, args in calls}
        for fut in as_completed(futures):
            key = futures[fut]
            try:
                result = fut.result()
            except BrokenExecutor:
                broken.add(key)
                continue
            except Exception as exc:  # noqa: BLE001 - one task's failure is the caller's record, never the batch's end
                failed(key, exc)
                continue
            done(key, result)
    finally:
        close()
    return broken


def isolate_crashes(items: list, run_batch: Callable[[list, int], list], workers: int,
                    died: Callable[[object], None]) -> None:
    """Run ``items`` through ``run_batch(batch, n)`` on ``n`` workers, which handles what it
    computes and returns the items a dying local pool failed instead (a worker that crashes in
    native code, or is killed, takes the whole pool and every pending item with it, through no
    fault of theirs). A pool takes its items in order, so those it was running when it died are
    the first ``workers + 1`` it failed (one more waits in its call queue): they run again one at a
    time, an item that kills its worker alone goes to ``died``, and the rest, which only waited,
    go back to a new pool of ``workers``. Each round settles its suspects, so it ends; a crash that
    no item repeats alone (memory exhausted by the pool as a whole) costs a few lone runs, not a
    sweep run one model at a time."""
    broken = run_batch(items, workers)
    while broken:
        suspects, rest = broken[: workers + 1], broken[workers + 1:]
        for item in suspects:
            if run_batch([item], 1):
                died(item)
        broken = run_batch(rest, workers) if rest else []
