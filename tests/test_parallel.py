"""Where work runs: a local pool's workers share the cores among their per-model threads, a Dask task gets one."""

from __future__ import annotations

import pytest

from cgdb_mj import parallel


def test_a_local_pools_workers_share_the_cores(monkeypatch):
    monkeypatch.delenv(parallel.THREADS_ENV, raising=False)
    assert parallel.model_threads() == parallel.available_cores()
    submit, _, close = parallel.executor(2)
    try:
        assert submit(parallel.model_threads).result() == max(1, parallel.available_cores() // 2)
    finally:
        close()


def test_threads_setting_is_a_positive_integer_and_a_pool_keeps_it(monkeypatch):
    """``$CGDB_MJ_THREADS`` set: every model gets that many threads, also in a local pool's
    workers (the share of the cores is only the default)."""
    from cgdb_mj.errors import CgdbInputError

    for bad in ("0", "-2", "two", "1.5", ""):
        monkeypatch.setenv(parallel.THREADS_ENV, bad)
        with pytest.raises(CgdbInputError, match="positive integer"):
            parallel.model_threads()
    monkeypatch.setenv(parallel.THREADS_ENV, "3")
    assert parallel.model_threads() == 3
    submit, _, close = parallel.executor(2)
    try:
        assert submit(parallel.model_threads).result() == 3
    finally:
        close()
    for workers in (0, True, 1.0, "2"):
        with pytest.raises(CgdbInputError, match="give a number of local processes"):
            parallel.executor(workers)


def test_a_failing_task_is_recorded_and_a_dying_worker_returns_its_keys(monkeypatch):
    """One task's exception goes to ``failed`` and the others still finish; a task whose worker
    dies (native crash, kill) is returned as broken, for ``isolate_crashes``, not recorded as failed."""
    import os

    done, failed = {}, {}
    broken = parallel.run_tasks([(0, int, ("x",)), (1, int, ("7",))], 1, None, done.__setitem__, failed.__setitem__)
    assert broken == set() and done == {1: 7}
    assert list(failed) == [0] and isinstance(failed[0], ValueError)
    done.clear(), failed.clear()
    calls = [(0, os._exit, (1,)), (1, os.getpid, ())]
    broken = parallel.run_tasks(calls, 1, None, done.__setitem__, failed.__setitem__)
    assert broken == {0, 1} and done == {} and failed == {}  # the pool died with 1 still waiting
    # A pool per task: the crash is one pool's, the keys of every pool are returned together.
    broken = parallel.run_tasks(calls, 1, None, done.__setitem__, failed.__setitem__, tasks_per_worker=1)
    assert broken == {0} and list(done) == [1] and failed == {}


def _pid_once_both_workers_run(folder: str) -> int:
    """A task that leaves its worker's pid in ``folder`` and returns it once two workers have."""
    import os
    import time

    open(os.path.join(folder, str(os.getpid())), "w").close()
    for _ in range(2000):
        if len(os.listdir(folder)) >= 2:
            break
        time.sleep(0.005)
    return os.getpid()


def test_tasks_per_worker_counts_every_worker_of_the_pool(tmp_path):
    """2 workers, 2 tasks each: 4 tasks are one pool's, so they run on 2 processes only (the first
    two tasks wait for each other, so both workers run)."""
    results: dict[int, int] = {}
    parallel.run_tasks([(i, _pid_once_both_workers_run, (str(tmp_path),)) for i in range(4)], 2, None,
                       results.__setitem__, lambda key, exc: pytest.fail(str(exc)), tasks_per_worker=2)
    assert sorted(results) == list(range(4)) and len(set(results.values())) == 2


def test_a_dask_clusters_tasks_get_one_thread_each_a_pools_malloc_and_no_profiler(caplog):
    distributed = pytest.importorskip("distributed")

    def mmapped_bytes_of_a_1mib_array() -> int | None:
        """What a 1 MiB numpy array adds to glibc's mmapped bytes (0: it came from the heap)."""
        import ctypes

        import numpy as np

        class MallInfo2(ctypes.Structure):
            _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                       "fsmblks", "uordblks", "fordblks", "keepcost")]
        try:
            info = ctypes.CDLL("libc.so.6").mallinfo2
        except (OSError, AttributeError):
            return None  # not glibc >= 2.33
        info.restype = MallInfo2
        before = info().hblkhd
        a = np.ones(1 << 17)
        after = info().hblkhd
        del a
        return int(after - before)

    def profiler_runs() -> bool:
        from distributed import get_worker

        return "profile" in get_worker().periodic_callbacks

    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None) as cluster:
        with caplog.at_level("WARNING", logger="cgdb_mj.parallel"):
            submit, _, close = parallel.executor(1, cluster.scheduler_address)
        try:
            assert submit(parallel.model_threads).result() == 1
            # The nanny's MALLOC_TRIM_THRESHOLD_ would make this array an mmap of its own.
            assert submit(mmapped_bytes_of_a_1mib_array).result() in (0, None)
            # The dashboard's stack sampling, every 10 ms under the GIL, is stopped.
            assert submit(profiler_runs).result() is False
        finally:
            close()
    assert "WORKER_SATURATION=1.0" in caplog.text, "the default saturation (1.1) gets the hint"


def test_an_unreachable_scheduler_is_a_clear_error():
    dask = pytest.importorskip("dask")
    pytest.importorskip("distributed")
    from cgdb_mj.errors import CgdbInputError

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        with pytest.raises(CgdbInputError, match="cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'"):
            parallel.executor(1, "tcp://127.0.0.1:9")


def test_a_scheduler_address_that_cannot_be_one_is_refused_before_any_connection():
    pytest.importorskip("distributed")
    import time

    from cgdb_mj.errors import CgdbInputError

    t = time.perf_counter()
    for address, match in (("Ó", "not a scheduler address"), ("tcp://host", "missing port"),
                           ("tcp://Ó:8786", "not a host name")):
        with pytest.raises(CgdbInputError, match=match):
            parallel.executor(1, address)
    assert time.perf_counter() - t < 2  # no name was looked up


def _pool(crash_first_run: bool):
    """A stand-in for a local pool's batch runner (``isolate_crashes``' own argument, not a
    dependency): items run in order; item "X" kills its worker, which fails it and every item
    after it; with ``crash_first_run`` the first pool run dies at once (memory exhausted by the
    pool as a whole), through no item's fault."""
    log = {"done": [], "alone": 0, "pools": 0}

    def run_batch(batch: list, n: int) -> list:
        if n == 1:
            log["alone"] += 1
        else:
            log["pools"] += 1
            if crash_first_run and log["pools"] == 1:
                return list(batch)
        for k, item in enumerate(batch):
            if item == "X":
                return batch[k:]
            log["done"].append(item)
        return []

    return run_batch, log


def test_a_model_that_kills_its_worker_is_found_and_the_rest_computed_once():
    run_batch, log = _pool(crash_first_run=False)
    died: list = []
    parallel.isolate_crashes(list("abcdXefgh"), run_batch, 2, died.append)
    assert died == ["X"] and sorted(log["done"]) == list("abcdefgh")
    assert log["alone"] == 3  # X and the two the pool held with it; the rest back in a pool


def test_a_crash_no_model_repeats_alone_does_not_run_the_sweep_one_model_at_a_time():
    run_batch, log = _pool(crash_first_run=True)
    died: list = []
    parallel.isolate_crashes(list("abcdefghij"), run_batch, 2, died.append)
    assert died == [] and sorted(log["done"]) == list("abcdefghij")
    assert log["alone"] == 3 and log["pools"] == 2


def test_a_local_pool_hands_its_tasks_on_to_a_fresh_pool_after_so_many_per_worker():
    """``tasks_per_worker``: whatever a worker accumulates ends with it; every task still runs once."""
    import os

    results: dict[int, int] = {}
    broken = parallel.run_tasks([(i, os.getpid, ()) for i in range(5)], 1, None, results.__setitem__,
                                lambda key, exc: pytest.fail(str(exc)), tasks_per_worker=2)
    assert broken == set() and sorted(results) == list(range(5))
    pids = [results[i] for i in range(5)]
    assert pids[0] == pids[1] != pids[2] == pids[3] != pids[4]
    results.clear()
    parallel.run_tasks([(i, os.getpid, ()) for i in range(3)], 1, None, results.__setitem__, lambda key, exc: None)
    assert len(set(results.values())) == 1  # without a bound, one pool


def test_a_local_pools_worker_hands_back_the_memory_a_task_freed():
    """A task that frees most of its many small allocations leaves holes glibc keeps resident;
    the pool trims after each task, so the next task starts from what the worker still holds."""
    import sys

    if not sys.platform.startswith("linux"):
        pytest.skip("reads /proc/self/statm and trims glibc's heap")
    rss = "int(open('/proc/self/statm').read().split()[1]) * 4096"
    # 200 MB of 2 KB blocks, every 50th kept alive in the worker after the task: holes everywhere.
    fragment = "setattr(__import__('sys'), 'kept', [bytearray(2000) for _ in range(100_000)][::50])"
    results = {}
    parallel.run_tasks([(0, eval, (rss,)), (1, eval, (fragment,)), (2, eval, (rss,))], 1, None,
                       results.__setitem__, lambda key, exc: results.__setitem__(key, exc))
    assert results[1] is None
    assert results[2] - results[0] < 50 * 2**20, f"the worker kept {(results[2] - results[0]) / 2**20:.0f} MB freed"
