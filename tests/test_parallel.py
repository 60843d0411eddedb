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
