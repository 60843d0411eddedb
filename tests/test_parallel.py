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


def test_a_dask_clusters_tasks_get_one_thread_each():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None) as cluster:
        submit, _, close = parallel.executor(1, cluster.scheduler_address)
        try:
            assert submit(parallel.model_threads).result() == 1
        finally:
            close()


def test_an_unreachable_scheduler_is_a_clear_error():
    dask = pytest.importorskip("dask")
    pytest.importorskip("distributed")
    from cgdb_mj.errors import CgdbInputError

    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        with pytest.raises(CgdbInputError, match="cannot reach the Dask scheduler at 'tcp://127.0.0.1:9'"):
            parallel.executor(1, "tcp://127.0.0.1:9")
